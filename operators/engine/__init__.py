"""Operators that talk to the engine: jobs on a background thread, the session, the job operator base, results and model info."""

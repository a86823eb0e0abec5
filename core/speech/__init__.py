"""Speech in: audio files, transcripts of every format, word timing, the model's vocabulary and the checks of words against audio."""

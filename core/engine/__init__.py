"""The engine: a separate process that owns the model and answers generate / reroll requests (protocol, request parsing, server, and the light client Blender uses)."""

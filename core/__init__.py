"""Blender-free pipeline: audio, transcripts, motion, rotations, windows, engine, training, CLI.

Nothing here imports ``bpy``. Modules that need torch import it themselves, so the light modules
(rotations, motion, transcripts, the engine client) stay usable from Blender's Python.
"""

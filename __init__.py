"""Speech Gestures: speech to co-speech gesture animation for Blender.

This file is the Blender extension entry point. It must stay importable without Blender
(``import speech_gestures`` works in a plain Python with no ``bpy``) and must never import torch:
generation runs in a separate engine process (``core/engine/server.py``).
"""


def register() -> None:
    from . import operators, panels

    operators.register()
    panels.register()


def unregister() -> None:
    from . import operators, panels

    panels.unregister()
    operators.unregister()

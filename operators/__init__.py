"""Blender operators and the adapter to Blender's data (strips, actions, rigs, engine client).

This module only registers: one ``classes`` tuple in dependency order (a PropertyGroup before the
property that points at it), ``bpy.utils.register_classes_factory`` for the classes, and an
``unregister()`` that undoes ``register()`` in mirror image. Nothing here may import torch.
"""

from __future__ import annotations

import bpy

from ..panels.preferences import SpeechGesturesPreferences
from .properties import SpeechGesturesSceneSettings

classes = (
    SpeechGesturesPreferences,
    SpeechGesturesSceneSettings,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    _register_classes()
    bpy.types.Scene.speech_gestures = bpy.props.PointerProperty(
        type=SpeechGesturesSceneSettings,
        name="Speech Gestures",
        description="Speech Gestures settings of this scene",
    )


def unregister() -> None:
    del bpy.types.Scene.speech_gestures
    _unregister_classes()

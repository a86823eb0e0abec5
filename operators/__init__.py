"""Blender operators and the adapter to Blender's data (strips, actions, rigs, the engine session).

This module only registers: one ``classes`` tuple in dependency order (a PropertyGroup before the
property that points at it), ``bpy.utils.register_classes_factory`` for the classes, and an
``unregister()`` that undoes ``register()`` in mirror image. Nothing here may import torch.
"""

from __future__ import annotations

import bpy

from .rig import map_operators, map_storage
from . import batch_command
from .engine import jobs
from .takes.bake import SPEECH_GESTURES_OT_bake_to_action
from .rig.add_armature import SPEECH_GESTURES_OT_add_armature
from .export import SPEECH_GESTURES_OT_export
from .generate import SPEECH_GESTURES_OT_generate
from .engine.model_info import SPEECH_GESTURES_OT_load_model
from .preferences import SpeechGesturesPreferences
from .properties import SpeechGesturesSceneSettings
from .reroll import SPEECH_GESTURES_OT_reroll_slot
from .takes.take_operators import (SPEECH_GESTURES_OT_delete_take, SPEECH_GESTURES_OT_jump_to_slot, SPEECH_GESTURES_OT_use_candidate)
from .transcript_source import SPEECH_GESTURES_OT_pick_transcript_file
from .transcribe import SPEECH_GESTURES_OT_transcribe

classes = (
    SpeechGesturesPreferences,
    SpeechGesturesSceneSettings,
    *map_storage.classes,
    *map_operators.classes,
    SPEECH_GESTURES_OT_generate,
    SPEECH_GESTURES_OT_reroll_slot,
    SPEECH_GESTURES_OT_load_model,
    SPEECH_GESTURES_OT_use_candidate,
    SPEECH_GESTURES_OT_delete_take,
    SPEECH_GESTURES_OT_add_armature,
    SPEECH_GESTURES_OT_jump_to_slot,
    SPEECH_GESTURES_OT_export,
    SPEECH_GESTURES_OT_bake_to_action,
    SPEECH_GESTURES_OT_pick_transcript_file,
    SPEECH_GESTURES_OT_transcribe,
)

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    _register_classes()
    bpy.types.Scene.speech_gestures = bpy.props.PointerProperty(
        type=SpeechGesturesSceneSettings,
        name="Speech Gestures",
        description="Speech Gestures settings of this scene",
    )
    map_storage.register_properties()
    jobs.register()
    batch_command.register()


def unregister() -> None:
    batch_command.unregister()
    jobs.unregister()
    map_storage.unregister_properties()
    del bpy.types.Scene.speech_gestures
    _unregister_classes()

"""The bone map stored on an armature: its property groups, reading it and writing it.

The map lives on the Armature data block (``armature.speech_gestures``, saved with the .blend): one
row per SMPL-X joint (pelvis, the 21 body joints, 30 finger joints) naming the bone that plays it,
empty where the rig has none. Map Bones fills it (operators/rig/map_detection.py), the panel edits it,
operators/rig/map_files.py writes it to a file and applies one. On a linked armature the map is only
read (operators/rig/linked.py).
"""

from __future__ import annotations

from typing import Any

import bpy
from bpy.props import CollectionProperty, IntProperty, StringProperty

from ...core.rig.bone_names import MAP_JOINTS

SMPLX_SCHEME = "SMPL-X"
MANUAL_SCHEME = "Manual"

_storing = False  # store_map writes rows: not an edit by hand


def _edited(row: Any, _context: Any = None) -> None:
    """A bone picked by hand: the map is the user's now (Manual)."""
    if _storing:
        return
    settings = getattr(row.id_data, "speech_gestures", None)
    if settings is not None and settings.scheme != MANUAL_SCHEME:
        settings.scheme = MANUAL_SCHEME


def map_settings(obj: Any) -> Any | None:
    """The armature's ``speech_gestures`` settings (its map), None when ``obj`` has none."""
    data = getattr(obj, "data", None)
    return getattr(data, "speech_gestures", None) if data is not None else None


class SpeechGesturesJointBone(bpy.types.PropertyGroup):
    """One row of a bone map: an SMPL-X joint and the bone that plays it."""

    joint: StringProperty(name="Joint", description="SMPL-X joint name", default="")
    bone: StringProperty(name="Bone", description="Bone of this armature that plays the joint (empty: none)",
                         default="", update=_edited)


class SpeechGesturesRigSettings(bpy.types.PropertyGroup):
    """Per-armature settings: the SMPL-X joint -> bone map (``armature.speech_gestures``)."""

    joints: CollectionProperty(type=SpeechGesturesJointBone, name="Bone Map",
                               description="Which bone plays each SMPL-X joint")
    active_index: IntProperty(name="Active Row", description="Selected row of the bone map", default=0, min=0)
    scheme: StringProperty(name="Detected As", description="Naming scheme the map was detected from, or Manual",
                           default="")


def stored_map(obj: Any) -> dict[str, str] | None:
    """The armature's stored map (joint -> bone, mapped joints only), or None when it has none."""
    s = map_settings(obj)
    if s is None or not len(s.joints):
        return None
    return {row.joint: row.bone for row in s.joints if row.bone}


def store_map(obj: Any, bones: dict[str, str], scheme: str) -> None:
    """Write ``bones`` (joint -> bone) as the armature's map: one row per joint of :data:`MAP_JOINTS`."""
    global _storing
    s = map_settings(obj)
    s.joints.clear()
    _storing = True
    try:
        for joint in MAP_JOINTS:
            row = s.joints.add()
            row.joint = joint
            row.bone = bones.get(joint, "")
    finally:
        _storing = False
    s.scheme = scheme
    s.active_index = 0


classes = (SpeechGesturesJointBone, SpeechGesturesRigSettings)


def register_properties() -> None:
    bpy.types.Armature.speech_gestures = bpy.props.PointerProperty(
        type=SpeechGesturesRigSettings, name="Speech Gestures", description="Speech Gestures bone map of this armature")


def unregister_properties() -> None:
    del bpy.types.Armature.speech_gestures

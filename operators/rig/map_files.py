"""Bone maps as files: save an armature's map as JSON, apply a saved one or a bundled preset to a rig.

The file format and the presets are core/rig/bone_map_file.py's; a map applies to another rig with
the same bone names (the bones it lacks are reported and left unmapped).
"""

from __future__ import annotations

from typing import Any

import bpy

from ...core.rig.bone_map_file import BoneMapFile, match_bones, read_bone_map_file, save_bone_map_file
from ...core.rig.retarget import REQUIRED_JOINTS
from ...errors import InputError
from . import armature, linked
from .map_detection import detect, use_rigify_fk
from .map_storage import MANUAL_SCHEME, map_settings, store_map, stored_map


def map_to_save(obj: Any) -> BoneMapFile:
    """The armature's map as a file holds it: the stored map, else the one detection finds (not
    stored: saving changes nothing in the scene). InputError when there is none."""
    armature.check_armature(obj)
    bones = stored_map(obj)
    if bones is not None:
        scheme = map_settings(obj).scheme or MANUAL_SCHEME
    else:
        bones, scheme = detect(obj)
    if not bones:
        raise InputError(f"{obj.name!r} has no bone map to save.", "Map its bones first (Gestures panel > Rig).")
    return BoneMapFile(joints=bones, scheme=scheme, armature=obj.name)


def save_bone_map(obj: Any, filepath: str) -> tuple[str, BoneMapFile]:
    """Write ``obj``'s map (:func:`map_to_save`) to ``filepath`` (blend-relative ``//`` allowed)."""
    bone_map = map_to_save(obj)
    return str(save_bone_map_file(bpy.path.abspath(filepath), bone_map)), bone_map


def apply_map(obj: Any, bone_map: BoneMapFile) -> tuple[dict[str, str], list[str]]:
    """Store ``bone_map`` on ``obj`` as Map Bones would (a Rigify map switches the limbs to FK).

    Returns (joint -> bone stored, the map's bone names ``obj`` lacks). Nothing changes when the
    armature data is linked or none of the map's bones is there (InputError)."""
    armature.check_armature(obj)
    linked.check_map_editable(obj)
    found, missing = match_bones(bone_map, list(obj.data.bones.keys()))
    if not found:
        shown = ", ".join(missing[:4]) + (", ..." if len(missing) > 4 else "")
        raise InputError(f"None of the bones of this bone map is in {obj.name!r} (looked for {shown}).",
                         "Pick the map or preset made for this rig's bone names.")
    store_map(obj, found, bone_map.scheme or MANUAL_SCHEME)
    if bone_map.scheme == "Rigify":
        use_rigify_fk(obj)
    return found, missing


def load_bone_map(obj: Any, filepath: str) -> tuple[dict[str, str], list[str]]:
    """Apply the bone map file ``filepath`` to ``obj`` (:func:`apply_map`); a missing, damaged or
    foreign file raises InputError before anything changes."""
    armature.check_armature(obj)
    return apply_map(obj, read_bone_map_file(bpy.path.abspath(filepath)))


def applied_report(obj: Any, found: dict[str, str], missing: list[str], source: str) -> tuple[set[str], str]:
    """(report level, text) after a map was applied: WARNING naming what the rig lacks."""
    text = f"{obj.name}: {len(found)} joints mapped from {source}"
    arms = [j for j in REQUIRED_JOINTS if j not in found]
    if not missing and not arms:
        return {"INFO"}, text
    if missing:
        text += f"; bones not found: {', '.join(missing)}"
    if arms:
        text += f"; Generate needs bones for {', '.join(arms)} (pick them in the Bone Map list)"
    return {"WARNING"}, text

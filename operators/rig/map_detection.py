"""Detect which bone of a rig plays each SMPL-X joint (from its bone names and tree) and store it.

``bpy.ops.speech_gestures.map_bones()`` calls :func:`map_bones`: an SMPL-X armature's bones are found
by name (operators/rig/armature.py), any other rig's by its naming scheme (core/rig/bone_names.py).
A generated Rigify rig is keyed on its FK controls; its limbs are switched to FK (and made to follow
their parents) through Rigify's own properties, since its DEF bones follow constraints.
"""

from __future__ import annotations

import logging
from typing import Any

from ...core.rig.bone_names import MAP_JOINTS, detect_bone_map
from ...core.rig.retarget import REQUIRED_JOINTS
from ...errors import InputError
from . import armature, linked
from .map_storage import MANUAL_SCHEME, SMPLX_SCHEME, store_map

log = logging.getLogger(__name__)

# Rigify's own switches (pose bone custom properties of the generated rig), set for FK keying.
# 1 = FK; FK_limb_follow 0 keeps the FK arm in the chest's bone tree (measured: 1 isolates its rotation)
_RIGIFY_LIMB_PROPS = {"IK_FK": 1.0, "FK_limb_follow": 0.0}
_RIGIFY_LIMBS = ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R")
_RIGIFY_TORSO_PROPS = {"neck_follow": 1.0, "head_follow": 1.0}  # neck and head follow the chest fully


def detect(obj: Any) -> tuple[dict[str, str], str]:
    """(joint -> bone, scheme) detected from the armature's bone names and tree."""
    armature.check_armature(obj)
    found = armature.smplx_bones_or_none(obj)
    if found is not None:
        return {j: pb.name for j, pb in found.items() if j in MAP_JOINTS}, SMPLX_SCHEME
    bones = list(obj.data.bones)
    index = {b.name: i for i, b in enumerate(bones)}
    names = [b.name for b in bones]
    parents = [index[b.parent.name] if b.parent is not None else -1 for b in bones]
    d = detect_bone_map(names, parents)
    return d.bones, d.scheme


def missing_arms(obj: Any, bones: dict[str, str], hint: str) -> InputError | None:
    """The InputError naming the joints a take needs that ``bones`` lacks (with ``hint``), None when none."""
    missing = [j for j in REQUIRED_JOINTS if j not in bones]
    if not missing:
        return None
    return InputError(f"Could not recognise the bones of {obj.name!r} (no bone found for {', '.join(missing)}).", hint)


def map_bones(obj: Any) -> tuple[dict[str, str], str]:
    """Detect and store the armature's map (replacing any); switch a Rigify rig to FK. Raises
    InputError naming the missing arm joints when the names are not recognised, and when the
    armature data is linked (nothing is stored then)."""
    armature.check_armature(obj)
    linked.check_map_editable(obj)
    bones, scheme = detect(obj)
    err = missing_arms(obj, bones, "Pick the bones in the Gestures panel's Bone Map (Rig), one per joint.")
    if err is not None:
        # Keep what was found as rows to complete by hand in the panel.
        store_map(obj, bones, MANUAL_SCHEME)
        raise err
    store_map(obj, bones, scheme)
    if scheme == "Rigify":
        use_rigify_fk(obj)
    return bones, scheme


def use_rigify_fk(obj: Any) -> list[str]:
    """Switch a generated Rigify rig's limbs to FK through its own properties; returns what was set."""
    changed = []
    for name, props in [(n, _RIGIFY_LIMB_PROPS) for n in _RIGIFY_LIMBS] + [("torso", _RIGIFY_TORSO_PROPS)]:
        pb = obj.pose.bones.get(name)
        if pb is None:
            continue
        for key, value in props.items():
            if key in pb.keys() and pb[key] != value:
                pb[key] = value
                changed.append(f"{name}[{key}]")
    if changed:
        obj.update_tag()
        log.info("Rigify rig %s switched to FK: %s", obj.name, ", ".join(changed))
    return changed

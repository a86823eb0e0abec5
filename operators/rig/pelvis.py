"""Pelvis weight shifts on a rig: the model's slow torso motion as a small root rotation (optional).

Root motion stays the artist's by default. With the option on (Generate's ``weight_shift``, stored
in the take's tags, honoured by its rerolls), the take also keys the rig's pelvis bone: at every
frame, the rotation that plays under the take (the artist's action, or the bone's pose when nothing
animates it) times the weight shift of core/motion/weight_shift.py, turned into the bone's own frame. Only
``rotation_quaternion`` is keyed; the pelvis location (the walk, the root path) is never touched.
Because the take plays in REPLACE mode, the shift is composed with the artist's rotation when the
take is made or rerolled; an artist who edits the pelvis rotation under the take afterwards rerolls
or generates again to pick the edit up.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ...core.motion.clip import continuous_quats
from ...core.motion.rotations import matrix_to_quat, quat_conjugate, quat_mul, quat_normalize
from ...core.motion.weight_shift import pelvis_weight_shift
from ...errors import InputError
from . import armature
from ..takes.bake import stack_bone_quats
from .target import RigTarget


def pelvis_bone(target: RigTarget) -> str:
    """The rig's bone that plays the SMPL-X pelvis; InputError when it has none."""
    obj = target.obj
    if target.plan is None:
        bone = armature.find_smplx_bones(obj, required=()).get("pelvis")
        name = bone.name if bone is not None else None
    else:  # the map the plan was built from (a linked rig's is detected each time, not stored)
        name = target.joint_bones.get("pelvis")
    if not name or obj.pose.bones.get(name) is None:
        raise InputError(f"Armature {obj.name!r} has no bone mapped to the pelvis, so it cannot get weight shifts.",
                         "Map the pelvis bone in the Rig panel, or turn Pelvis Weight Shifts off.")
    return name


def _to_bone(target: RigTarget, bone: str, shift: np.ndarray) -> np.ndarray:
    """SMPL-X pelvis-frame rotations (N, 4) -> the same rotations in ``bone``'s local frame (N, 4).

    ``L = c^-1 g c`` with ``c`` the bone's rest orientation seen from the SMPL frame: on an SMPL-X
    armature its rest correction (operators/rig/armature.py); on a retargeted rig ``B^T R`` with B the plan's
    SMPL -> world body frame and R the bone's world rest orientation (its parents at rest)."""
    if target.plan is None:
        return armature.smplx_to_bone_quats(target.obj, [bone], shift[:, None])[:, 0]
    plan = target.plan  # its rest orientations are the rig's (plan built from target_skeleton)
    c = matrix_to_quat(plan.frame.T @ plan.rest_rot[plan.bones.index(bone)])  # (4,)
    c = np.broadcast_to(c, shift.shape)
    return quat_mul(quat_mul(quat_conjugate(c), shift), c)


def pelvis_keys(target: RigTarget, body_quats: np.ndarray, frames: np.ndarray, fps: float,
                center: np.ndarray, modes: Mapping[str, str] | None = None) -> tuple[str, np.ndarray]:
    """(pelvis bone, its ``rotation_quaternion`` keys (N, 4)) for a take whose SMPL-X body motion is
    ``body_quats`` (N, 21, 4) on scene ``frames`` (N,) at ``fps``, its posture ``center`` (3,)
    (core/motion/weight_shift.py torso_center, stored in the tags): what plays under the take times the weight
    shift. The take must be the rig's playing action (the stack under it is read). ``modes``: the
    bones' rotation modes before our takes keyed them (operators/takes/rotation_modes.py): the artist's
    pelvis animation is read in its own mode (an Euler pelvis keeps its Euler keys under the take,
    while the bone itself plays our quaternions)."""
    bone = pelvis_bone(target)
    shift = _to_bone(target, bone, pelvis_weight_shift(body_quats, fps, center))  # (N, 4)
    under = quat_normalize(stack_bone_quats(target.obj, [bone], frames, with_take=False, modes=modes)[:, 0])  # (N, 4)
    return bone, continuous_quats(quat_normalize(quat_mul(under, shift))[:, None])[:, 0]

"""How takes land on one rig: :func:`rig_target`, the converter generate, reroll and export call.

An SMPL-X armature (SMPL-X bone names, bones along the SMPL-X axes, as ours and the official
add-on's) keeps the exact per-bone change of frame of operators/rig/armature.py; any other rig is
retargeted by world-space directions (core/rig/retarget.py) from its bone map
(operators/rig/map_storage.py, detected by operators/rig/map_detection.py when missing) and the rest
pose read here once: joint positions and world rest orientations through ``matrix_world`` (object
transform, unit scale and facing included), never bone tails or rolls.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...core.motion.body_mask import hands_in
from ...core.motion.hand_pose import FINGER_JOINT_NAMES
from ...core.motion.skeleton import BODY_JOINT_NAMES, SMPLX_JOINT_NAMES
from ...core.rig.retarget import RetargetPlan, TargetSkeleton
from ...errors import InputError
from . import armature, linked
from .map_detection import detect, map_bones, missing_arms, use_rigify_fk
from .map_storage import MANUAL_SCHEME, SMPLX_SCHEME, map_settings, stored_map

log = logging.getLogger(__name__)


def target_skeleton(obj: Any) -> TargetSkeleton:
    """The armature's rest pose in world space (joint positions and world rest orientations)."""
    bones = list(obj.data.bones)
    index = {b.name: i for i, b in enumerate(bones)}
    world = np.array(obj.matrix_world, dtype=np.float64)  # (4, 4)
    local = np.empty((len(bones), 16), dtype=np.float32)
    bones_coll = obj.data.bones
    bones_coll.foreach_get("matrix_local", local.reshape(-1))
    # foreach_get flattens matrices column-major (Blender's Matrix memory order)
    local = local.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)
    mats = world[None] @ local  # (B, 4, 4)
    rot = mats[:, :3, :3]
    rot = rot / np.linalg.norm(rot, axis=1, keepdims=True)  # drop object / unit scale
    heads = mats[:, :3, 3]
    parents = tuple(index[b.parent.name] if b.parent is not None else -1 for b in bones)
    return TargetSkeleton(names=tuple(index), parents=parents, rest_rot=rot, heads=heads)


@dataclass
class RigTarget:
    """How takes land on one armature: its keyed body bones and the conversions both ways."""

    obj: Any
    bones: list[str]                 # keyed body bones, in the order of to_bones' output
    plan: RetargetPlan | None        # None: an SMPL-X armature (exact change of frame)
    scheme: str
    joint_bones: dict[str, str] = field(default_factory=dict)  # the map a plan was built from (joint -> bone);
                                     # stored or, on a linked rig, detected now (never stored there)

    @property
    def retargeted(self) -> bool:
        return self.plan is not None

    def to_bones(self, quats: np.ndarray) -> np.ndarray:
        """SMPL-X body rotations (N, 21, 4) -> ``rotation_quaternion`` of :attr:`bones` (N, B, 4)."""
        if self.plan is None:
            return armature.smplx_to_bone_quats(self.obj, self.bones, quats)
        return self.plan.to_bones(quats)[:, ~np.array(self.plan.hand)]

    def to_smplx(self, bone_quats: np.ndarray) -> np.ndarray:
        """Keys of :attr:`bones` (N, B, 4) -> SMPL-X body rotations (N, 21, 4)."""
        if self.plan is None:
            return armature.bone_to_smplx_quats(self.obj, self.bones, bone_quats)
        _hand_names, hand_q = self.finger_keys()
        hand_q = hand_q[0, 0]  # (F, 4)
        n = bone_quats.shape[0]
        full = np.empty((n, len(self.plan.bones), 4))
        body = ~np.array(self.plan.hand)
        full[:, body] = bone_quats
        full[:, ~body] = hand_q[None]
        return self.plan.to_smplx(full)

    def finger_keys(self, offsets_aa: np.ndarray | None = None) -> tuple[list[str], np.ndarray]:
        """(finger bone names, their rotation_quaternion (K, N, F, 4)).

        On an SMPL-X armature: the engine's finger offsets ``offsets_aa`` (K, N, 30, 3) on the
        relaxed hand (None: the relaxed hand, (1, 1, F, 4)). On a retargeted rig: its relaxed hand,
        constant (1, 1, F, 4) (finger motion is not retargeted yet)."""
        if self.plan is None:
            return armature.finger_bone_quats(self.obj, offsets_aa)
        hand = np.array(self.plan.hand)
        if not hand.any():
            return [], np.zeros((1, 1, 0, 4))
        q = self.plan.to_bones(np.tile([1.0, 0.0, 0.0, 0.0], (1, 21, 1)))[0, hand]
        return [b for b, h in zip(self.plan.bones, hand) if h], q[None, None]

    def notes(self) -> list[str]:
        return self.plan.describe() if self.plan is not None else []

    def joint_of_bone(self) -> dict[str, str]:
        """SMPL-X joint played by each keyed bone (body and fingers); a filler bone plays the joint
        of the mapped bone it follows, else of its nearest keyed ancestor ('' when neither)."""
        if self.plan is None:
            out = dict(zip(self.bones, BODY_JOINT_NAMES))
            out.update({name: FINGER_JOINT_NAMES[i] for i, name in armature.finger_bones(self.obj)})
            return out
        plan = self.plan
        names = [SMPLX_JOINT_NAMES[j] if j >= 0 else "" for j in plan.joint_of]
        shared = dict(plan.shared)
        index = {b: i for i, b in enumerate(plan.bones)}
        out = {}
        for i, bone in enumerate(plan.bones):
            k = index.get(shared.get(bone, ""), i)
            while not names[k] and plan.parent[k] >= 0:
                k = plan.parent[k]
            out[bone] = names[k]
        return out

    def masked(self, names: list[str], joints: tuple[str, ...]) -> np.ndarray:
        """Indices into ``names`` (keyed bones) of the bones a mask of body ``joints`` keys: bones of
        those joints, fingers with their wrist; the pelvis and unplaced fillers only for a full mask."""
        joints = set(joints)
        full = joints >= set(BODY_JOINT_NAMES)
        left, right = hands_in(joints)
        of = self.joint_of_bone()

        def keyed(joint: str) -> bool:
            if joint in FINGER_JOINT_NAMES:
                return left if joint.startswith("left_") else right
            return joint in joints or (full and joint in ("", "pelvis"))
        return np.array([i for i, n in enumerate(names) if keyed(of.get(n, ""))], dtype=np.int64)


def rig_target(obj: Any, detect_missing: bool = True) -> RigTarget:
    """The converter for ``obj``: its stored map, else an SMPL-X armature as it is, else a map
    detected now and stored (so Generate needs no manual step). InputError when nothing fits."""
    armature.check_armature(obj)
    bones = stored_map(obj)
    scheme = map_settings(obj).scheme if bones is not None else ""
    if bones is None:
        found = armature.smplx_bones_or_none(obj)
        if found is not None:
            return RigTarget(obj, [found[j].name for j in BODY_JOINT_NAMES], None, SMPLX_SCHEME)
        if not linked.map_is_local(obj):
            # Linked bones and no map from their file: detected each time, never stored (linked.py).
            bones, scheme = detect(obj)
            err = missing_arms(obj, bones, f"Map the bones in the file {obj.name!r} is linked from; the map is "
                                            "saved with the armature there.")
            if err is not None:
                raise err
        elif not detect_missing:
            raise InputError(f"Armature {obj.name!r} has no bone map.", "Run Map Bones in the Gestures panel.")
        else:
            bones, scheme = map_bones(obj)
            log.info("Mapped %d joints of %s (%s)", len(bones), obj.name, scheme)
    if scheme == SMPLX_SCHEME and all(bones.get(j) == n for j, n in _smplx_names(obj).items()):
        return RigTarget(obj, [bones[j] for j in BODY_JOINT_NAMES], None, SMPLX_SCHEME)
    if scheme == "Rigify":
        use_rigify_fk(obj)
    plan = RetargetPlan.build(bones, target_skeleton(obj))
    body = [b for b, h in zip(plan.bones, plan.hand) if not h]
    return RigTarget(obj, body, plan, scheme or MANUAL_SCHEME, dict(bones))


def _smplx_names(obj: Any) -> dict[str, str]:
    found = armature.smplx_bones_or_none(obj)
    if found is None:
        return {"pelvis": "\0"}  # never equal: not an SMPL-X armature
    return {j: found[j].name for j in BODY_JOINT_NAMES}

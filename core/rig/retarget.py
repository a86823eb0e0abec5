"""Retargeting SMPL-X body motion onto any humanoid skeleton by world-space directions.

The target does the same gesture as the SMPL-X take: each mapped bone points the same way, in the
character's own body frame, as its SMPL-X segment, whatever the target's rest pose (T or A), bone
axes and rolls, object transform, unit scale or facing. Everything here is numpy on rest data the
Blender adapter reads once (``operators/rig/target.py``); whole takes convert in one call.

Frames and symbols:

- SMPL frame: the SMPL-X model frame (x = the body's left, y = up, z = forward), where the take's
  local rotations live; ``G_j(t)`` is joint j's world rotation there (identity in the rest pose).
- Target world: Blender world space. ``B`` (3x3) maps the SMPL frame to the character's body frame
  in the world: columns = left (from the right to the left upper-arm joint at rest, made
  perpendicular to world up), world up, forward = left x up.
- ``W_b`` the world rest orientation of target bone b (object transform included, scale removed).

Algorithm (:meth:`RetargetPlan.build` once, :meth:`RetargetPlan.to_bones` per take):

1. For each mapped joint j find its aim joint c: the nearest mapped joint down j's main chain
   (shoulder -> elbow -> wrist -> middle1, ...). A joint without a bone is *folded*: the segment of
   its mapped parent then spans both (its rotation ends up in the mapped joints around it).
2. Rest alignment ``A_j``: the smallest world rotation taking the target's rest aim direction
   (head of j's bone -> head of c's bone; joint positions, never bone tails, which importers invent)
   onto the SMPL-X rest direction ``B (p_c - p_j)``. A leaf joint (no aim) reuses its parent's.
3. Per frame: ``D_j(t) = S_j(t) B G_j(t) B^T A_j``, the world rotation applied to the bone's rest
   orientation (``W_b(t) = D_j(t) W_b``); ``S_j`` is the swing that makes the aim direction exact
   where a folded joint lies in between (identity otherwise).
4. Bones between mapped ones (a 5-bone spine, palms, MCH helpers) are keyed with the identity and so
   follow their parent rigidly; the pelvis is keyed with the identity (the model has no root motion).
   Local rotations follow from the world ones down the target's hierarchy:
   ``basis_b = L_b^T W_parent(t)^T W_b(t)`` with ``L_b = W_parent^T W_b`` at rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from ...errors import InputError
from ..motion.hand_pose import FINGER_JOINT_NAMES, RELAXED_HAND_AA
from ..motion.rotations import aa_to_matrix, matrix_to_quat, quat_to_matrix
from ..motion.skeleton import BODY_JOINT_NAMES, REST_JOINTS, SMPLX_JOINT_NAMES, SMPLX_PARENTS

_IDX = {n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}


def _main_child() -> dict[int, int]:
    """SMPL-X joint -> the child its segment points at (joints missing here are leaves)."""
    pairs = {"pelvis": "spine1", "spine1": "spine2", "spine2": "spine3", "spine3": "neck", "neck": "head"}
    for s in ("left", "right"):
        pairs.update({f"{s}_hip": f"{s}_knee", f"{s}_knee": f"{s}_ankle", f"{s}_ankle": f"{s}_foot",
                      f"{s}_collar": f"{s}_shoulder", f"{s}_shoulder": f"{s}_elbow", f"{s}_elbow": f"{s}_wrist",
                      f"{s}_wrist": f"{s}_middle1"})
        for f in ("index", "middle", "pinky", "ring", "thumb"):
            pairs.update({f"{s}_{f}1": f"{s}_{f}2", f"{s}_{f}2": f"{s}_{f}3"})
    return {_IDX[a]: _IDX[b] for a, b in pairs.items()}


MAIN_CHILD: dict[int, int] = _main_child()
_FINGER_SET = frozenset(_IDX[n] for n in FINGER_JOINT_NAMES)
_BODY_IDX = np.array([_IDX[n] for n in BODY_JOINT_NAMES])  # (21,) joints 1..21


# The joints every bone map must have: the upper arms and forearms carry the gestures, and the
# shoulders set the body frame the retarget aims in.
REQUIRED_JOINTS = ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow")


@dataclass(frozen=True)
class TargetSkeleton:
    """The target armature's rest pose in world space, as the adapter reads it once."""

    names: tuple[str, ...]   # every bone, parents before children not required
    parents: tuple[int, ...]  # index of each bone's parent in ``names``, -1 for roots
    rest_rot: np.ndarray     # (B, 3, 3) world rest orientation of each bone, orthonormal
    heads: np.ndarray        # (B, 3) world rest head (joint) positions
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))  # world up

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"The bone map names a bone {name!r} that the armature does not have.",
                             "Map the joint to one of the armature's bones (or run Map Bones again).") from None


def _unit(v: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), eps)


def swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) smallest rotation taking direction ``a`` (..., 3) onto ``b`` (..., 3)."""
    a, b = _unit(np.asarray(a, np.float64)), _unit(np.asarray(b, np.float64))
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(a * b, axis=-1)
    # Opposite directions: any axis perpendicular to a.
    helper = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    axis = np.where((s < 1e-9)[..., None] & (c < 0)[..., None], np.cross(a, helper), axis)
    angle = np.arctan2(s, c)
    return aa_to_matrix(_unit(axis) * angle[..., None])


def body_frame(left: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3, 3) SMPL frame -> world body frame: columns left (made perpendicular to up), up, left x up."""
    up = _unit(np.asarray(up, np.float64))
    left = np.asarray(left, np.float64)
    left = _unit(left - np.dot(left, up) * up)
    if not np.all(np.isfinite(left)) or np.linalg.norm(left) < 0.5:
        raise InputError("The character's left and right shoulders are one above the other.",
                         "Stand the character up (its up is the world's up) before mapping.")
    return np.stack([left, up, np.cross(left, up)], axis=1)


def smplx_world(local: np.ndarray, rest_joints: np.ndarray = REST_JOINTS) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (N, 55, 3, 3) and joint positions (N, 55, 3) from local matrices (N, 55, 3, 3)."""
    rest = np.asarray(rest_joints, np.float64)
    g = np.empty_like(local)
    p = np.empty(local.shape[:2] + (3,))
    g[:, 0] = local[:, 0]
    p[:, 0] = rest[0]
    for j in range(1, len(SMPLX_PARENTS)):
        par = SMPLX_PARENTS[j]
        g[:, j] = g[:, par] @ local[:, j]
        p[:, j] = p[:, par] + g[:, par] @ (rest[j] - rest[par])
    return g, p


def smplx_local(body_quats: np.ndarray) -> np.ndarray:
    """(N, 55, 3, 3) local rotations: the take's 21 body joints (N, 21, 4) wxyz, the relaxed hand
    (core/motion/hand_pose.py), identity for the pelvis, jaw and eyes."""
    q = np.asarray(body_quats, np.float64)
    n = q.shape[0]
    local = np.tile(np.eye(3), (n, len(SMPLX_JOINT_NAMES), 1, 1))
    local[:, _BODY_IDX] = quat_to_matrix(q)
    local[:, 25:55] = aa_to_matrix(np.asarray(RELAXED_HAND_AA, np.float64))[None]
    return local


@dataclass(frozen=True)
class RetargetPlan:
    """What :meth:`to_bones` needs, computed once from the bone map and both rest poses."""

    bones: tuple[str, ...]          # keyed bones: mapped ones and the fillers between them
    joint_of: tuple[int, ...]       # SMPL-X joint of each keyed bone, -1 for a filler (identity basis)
    aim_of: tuple[int, ...]         # aim joint of each mapped bone (-1: leaf or filler)
    parent: tuple[int, ...]         # index of the keyed parent among ``bones``, -1: a fixed (rest) parent
    rest_rot: np.ndarray            # (K, 3, 3) world rest orientation W_b
    rest_local: np.ndarray          # (K, 3, 3) L_b = W_parent^T W_b (parent = the real bone parent, at rest)
    fixed_parent: np.ndarray        # (K, 3, 3) world rest orientation of the parent of bones with parent -1
    align: np.ndarray               # (K, 3, 3) A_j of each keyed bone (identity for fillers)
    aim_rest: np.ndarray            # (K, 3) target rest aim direction (world), zeros where no aim
    frame: np.ndarray               # (3, 3) B, SMPL frame -> world body frame
    hand: tuple[bool, ...]          # keyed bone belongs to a hand (constant over a take)
    folded: tuple[str, ...]         # SMPL-X body joints without a bone (folded into their neighbours)
    shared: tuple[tuple[str, str], ...]  # (filler bone, mapped bone whose rotation it follows)
    rest_joints: np.ndarray = field(default_factory=lambda: np.asarray(REST_JOINTS, np.float64))

    # ---------------------------------------------------------------- building

    @classmethod
    def build(cls, bone_map: Mapping[str, str], target: TargetSkeleton,
              rest_joints: np.ndarray = REST_JOINTS) -> "RetargetPlan":
        """``bone_map`` SMPL-X joint name -> target bone name (unmapped joints absent or '')."""
        rest = np.asarray(rest_joints, np.float64)
        mapped = {}
        for joint, bone in bone_map.items():
            if not bone:
                continue
            if joint not in _IDX:
                raise InputError(f"The bone map names an unknown SMPL-X joint {joint!r}.",
                                 "Use SMPL-X joint names (left_shoulder, spine1, ...).")
            mapped[_IDX[joint]] = target.index(bone)
        used = {}
        for j, b in mapped.items():
            if b in used:
                raise InputError(f"Bone {target.names[b]!r} is mapped to both {SMPLX_JOINT_NAMES[used[b]]} and "
                                 f"{SMPLX_JOINT_NAMES[j]}.", "Map each joint to its own bone.")
            used[b] = j
        for need in REQUIRED_JOINTS:
            if _IDX[need] not in mapped:
                raise InputError(f"The bone map has no bone for {need}.",
                                 "Map at least the upper arms and forearms (Map Bones, or pick them in the panel).")
        heads = np.asarray(target.heads, np.float64)
        frame = body_frame(heads[mapped[_IDX["left_shoulder"]]] - heads[mapped[_IDX["right_shoulder"]]], target.up)
        w_rest = np.asarray(target.rest_rot, np.float64)

        # 1. aim joint of each mapped joint: the nearest mapped joint down its main chain.
        aim = {}
        for j in mapped:
            c = MAIN_CHILD.get(j)
            while c is not None and c not in mapped:
                c = MAIN_CHILD.get(c)
            aim[j] = c if c is not None else -1
        # 2. rest alignment, parents first (a leaf reuses its nearest mapped ancestor's).
        align_j: dict[int, np.ndarray] = {}
        aim_dir: dict[int, np.ndarray] = {}
        for j in sorted(mapped):
            c = aim[j]
            if c >= 0:
                d_t = heads[mapped[c]] - heads[mapped[j]]
                if np.linalg.norm(d_t) < 1e-9:
                    raise InputError(f"Bones {target.names[mapped[j]]!r} and {target.names[mapped[c]]!r} start at "
                                     "the same point.", f"Map {SMPLX_JOINT_NAMES[c]} to another bone.")
                align_j[j] = swing(d_t, frame @ (rest[c] - rest[j]))
                aim_dir[j] = _unit(d_t)
            else:
                a = SMPLX_PARENTS[j]
                while a >= 0 and a not in align_j:
                    a = SMPLX_PARENTS[a]
                align_j[j] = align_j[a] if a >= 0 else np.eye(3)
                aim_dir[j] = np.zeros(3)

        # 3. keyed bones: mapped + fillers on the path from each mapped bone up to the next mapped one.
        # The pelvis bone is keyed with the identity (joint -1): the model makes no root rotation.
        keyed: dict[int, int] = {b: (j if j != 0 else -1) for j, b in mapped.items()}
        shared = []
        for b in list(keyed):
            path, p = [], target.parents[b]
            while p >= 0 and p not in keyed:
                path.append(p)
                p = target.parents[p]
            if p >= 0:  # fillers between two mapped bones
                for f in path:
                    keyed[f] = -1
                    shared.append((target.names[f], target.names[p]))
        # order: parents before children within the keyed set
        order: list[int] = []
        seen = set()

        def visit(b: int) -> None:
            if b in seen:
                return
            p = target.parents[b]
            while p >= 0 and p not in keyed:
                p = target.parents[p]
            if p >= 0:
                visit(p)
            seen.add(b)
            order.append(b)

        for b in sorted(keyed):
            visit(b)
        pos = {b: i for i, b in enumerate(order)}
        parent, rest_local, fixed = [], [], []
        for b in order:
            real = target.parents[b]
            w_par = w_rest[real] if real >= 0 else np.eye(3)
            rest_local.append(w_par.T @ w_rest[b])
            p = real
            while p >= 0 and p not in keyed:
                p = target.parents[p]
            # A keyed parent only counts when it is the real parent (fillers make the chain contiguous).
            parent.append(pos[real] if real >= 0 and real in keyed else -1)
            fixed.append(w_par)

        def is_hand(b: int) -> bool:
            j = keyed[b]
            if j >= 0:
                return j in _FINGER_SET
            kids = [k for k in keyed if target.parents[k] == b]
            return bool(kids) and all(is_hand(k) for k in kids)

        folded = tuple(n for n in BODY_JOINT_NAMES if _IDX[n] not in mapped)
        return cls(bones=tuple(target.names[b] for b in order), joint_of=tuple(keyed[b] for b in order),
                   aim_of=tuple(aim.get(keyed[b], -1) if keyed[b] >= 0 else -1 for b in order),
                   parent=tuple(parent), rest_rot=w_rest[order], rest_local=np.array(rest_local),
                   fixed_parent=np.array(fixed),
                   align=np.array([align_j[keyed[b]] if keyed[b] >= 0 else np.eye(3) for b in order]),
                   aim_rest=np.array([aim_dir[keyed[b]] if keyed[b] >= 0 else np.zeros(3) for b in order]),
                   frame=frame, hand=tuple(is_hand(b) for b in order), folded=folded, shared=tuple(shared),
                   rest_joints=rest)

    # ---------------------------------------------------------------- converting

    def world_deltas(self, body_quats: np.ndarray) -> np.ndarray:
        """(N, K, 3, 3) world rotation D_b(t) applied to each keyed bone's rest orientation
        (fillers: NaN, they follow their parent)."""
        local = smplx_local(body_quats)
        g, p = smplx_world(local, self.rest_joints)  # (N, 55, 3, 3), (N, 55, 3)
        n, k = g.shape[0], len(self.bones)
        b, bt = self.frame, self.frame.T
        out = np.full((n, k, 3, 3), np.nan)
        for i, j in enumerate(self.joint_of):
            if j < 0:
                continue
            d = b @ g[:, j] @ bt @ self.align[i]  # (N, 3, 3)
            c = self.aim_of[i]
            if c >= 0 and c != MAIN_CHILD.get(j):  # folded joints in between: make the aim exact
                want = (p[:, c] - p[:, j]) @ bt  # (N, 3) world
                have = d @ self.aim_rest[i]  # (N, 3)
                d = swing(have, want) @ d
            out[:, i] = d
        return out

    def to_bones(self, body_quats: np.ndarray) -> np.ndarray:
        """The take's 21 SMPL-X body rotations (N, 21, 4) wxyz -> keyed bones' rotation_quaternion (N, K, 4)."""
        deltas = self.world_deltas(body_quats)
        n, k = deltas.shape[:2]
        world = np.empty((n, k, 3, 3))
        basis = np.empty((n, k, 3, 3))
        for i in range(k):
            p = self.parent[i]
            w_par = world[:, p] if p >= 0 else np.broadcast_to(self.fixed_parent[i], (n, 3, 3))
            if self.joint_of[i] < 0:
                basis[:, i] = np.eye(3)
                world[:, i] = w_par @ self.rest_local[i]
            else:
                world[:, i] = deltas[:, i] @ self.rest_rot[i]
                basis[:, i] = self.rest_local[i].T @ np.swapaxes(w_par, -1, -2) @ world[:, i]
        q = matrix_to_quat(basis)
        q *= np.where(q[..., :1] < 0, -1.0, 1.0)
        return _sign_continuous(q)

    def to_smplx(self, bone_quats: np.ndarray) -> np.ndarray:
        """Approximate inverse of :meth:`to_bones`: keyed bones' quaternions (N, K, 4) -> SMPL-X body
        rotations (N, 21, 4). Exact for joints mapped one to one with their aim child; a folded joint
        comes back as the identity (its rotation stays in its neighbours)."""
        bq = np.asarray(bone_quats, np.float64)
        n, k = bq.shape[:2]
        basis = quat_to_matrix(bq)
        world = np.empty((n, k, 3, 3))
        g = np.tile(np.eye(3), (n, len(SMPLX_JOINT_NAMES), 1, 1))
        have = np.zeros(len(SMPLX_JOINT_NAMES), bool)
        b, bt = self.frame, self.frame.T
        for i in range(k):
            p = self.parent[i]
            w_par = world[:, p] if p >= 0 else np.broadcast_to(self.fixed_parent[i], (n, 3, 3))
            world[:, i] = w_par @ self.rest_local[i] @ basis[:, i]
            j = self.joint_of[i]
            if j >= 0:
                d = world[:, i] @ self.rest_rot[i].T
                g[:, j] = bt @ d @ self.align[i].T @ b
                have[j] = True
        # Joints without a bone take their parent's world rotation (identity local).
        for j in range(1, len(SMPLX_JOINT_NAMES)):
            if not have[j]:
                g[:, j] = g[:, SMPLX_PARENTS[j]]
        local = np.empty((n, 21, 3, 3))
        for i, j in enumerate(_BODY_IDX):
            local[:, i] = np.swapaxes(g[:, SMPLX_PARENTS[j]], -1, -2) @ g[:, j]
        q = matrix_to_quat(local)
        q *= np.where(q[..., :1] < 0, -1.0, 1.0)
        return q

    def describe(self) -> list[str]:
        """Lines for the panel: what was folded and which bones follow which."""
        lines = []
        if self.folded:
            lines.append("No bone for " + ", ".join(self.folded) + ": folded into the mapped joints around them")
        if self.shared:
            by: dict[str, list[str]] = {}
            for f, m in self.shared:
                by.setdefault(m, []).append(f)
            lines.append("Follow rigidly: " + "; ".join(f"{', '.join(fs)} (after {m})" for m, fs in by.items()))
        return lines


def _sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternions (N, K, 4) so consecutive frames lie in the same hemisphere (clean curves)."""
    if len(q) < 2:
        return q
    dots = np.sum(q[1:] * q[:-1], axis=-1)  # (N-1, K)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)
    out = q.copy()
    out[1:] *= flips[..., None]
    return out


def pose_target(target: TargetSkeleton, bones: Sequence[str], quats: np.ndarray) -> np.ndarray:
    """World head positions (N, B, 3) of every target bone with ``bones`` posed by ``quats`` (N, K, 4)
    (their rotation_quaternion; all other bones at rest): plain forward kinematics, for checks."""
    quats = np.asarray(quats, np.float64)
    n = quats.shape[0]
    basis = np.tile(np.eye(3), (n, len(target.names), 1, 1))
    for k, name in enumerate(bones):
        basis[:, target.index(name)] = quat_to_matrix(quats[:, k])
    w_rest = np.asarray(target.rest_rot, np.float64)
    heads = np.asarray(target.heads, np.float64)
    world = np.empty((n, len(target.names), 3, 3))
    pos = np.empty((n, len(target.names), 3))
    done = np.zeros(len(target.names), bool)

    def solve(b: int) -> None:
        if done[b]:
            return
        p = target.parents[b]
        if p < 0:
            world[:, b] = w_rest[b] @ basis[:, b]
            pos[:, b] = heads[b]
        else:
            solve(p)
            world[:, b] = world[:, p] @ (w_rest[p].T @ w_rest[b]) @ basis[:, b]
            pos[:, b] = pos[:, p] + (world[:, p] @ w_rest[p].T) @ (heads[b] - heads[p])
        done[b] = True

    for b in range(len(target.names)):
        solve(b)
    return pos


# ==== direction measure (the quality check) =======================================================

MEASURED_SEGMENTS: dict[str, tuple[tuple[str, str], ...]] = {
    "upper_arm": (("left_shoulder", "left_elbow"), ("right_shoulder", "right_elbow")),
    "forearm": (("left_elbow", "left_wrist"), ("right_elbow", "right_wrist")),
    "spine": (("spine1", "neck"),),
    "head": (("neck", "head"),),
}


def smplx_segment_directions(body_quats: np.ndarray, rest_joints: np.ndarray = REST_JOINTS) -> dict[str, np.ndarray]:
    """Unit directions (N, S, 3) of :data:`MEASURED_SEGMENTS` of an SMPL-X take, in its body frame."""
    _, p = smplx_world(smplx_local(body_quats), rest_joints)
    return {k: _unit(np.stack([p[:, _IDX[b]] - p[:, _IDX[a]] for a, b in segs], axis=1))
            for k, segs in MEASURED_SEGMENTS.items()}


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (degrees) between unit vectors ``a`` and ``b`` (..., 3)."""
    return np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), axis=-1), -1.0, 1.0)))


def motion_range(directions: np.ndarray) -> float:
    """How far a segment swings (N, S, 3): mean angle to its mean direction, degrees."""
    mean = _unit(directions.mean(axis=0, keepdims=True))
    return float(angle_deg(directions, mean).mean())

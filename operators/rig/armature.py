"""SMPL-X armatures: build one, find the SMPL-X joints of any rig, convert rotations for it.

Convention (the official SMPL-X Blender add-on's): the armature *object* is rotated +90 degrees
about X, so armature space is the SMPL-X model frame (y up, facing +z) and the world is Blender's
z-up. Every bone's tail is ``head + (0, length, 0)`` in armature space with roll 0, hence every
bone's rest ``matrix_local`` has an identity rotation and an SMPL-X local axis-angle rotation is
*directly* the bone's ``rotation_quaternion``.

Other rigs (bones pointing elsewhere, rolled, or a z-up armature space) need a change of frame per
bone: with ``C_b`` the bone's rest orientation relative to the SMPL frame,
``bone_quat = C_b^-1 * q_smplx * C_b`` (:func:`rest_correction`, :func:`smplx_to_bone_quats`).
Only rotations are keyed, so an armature's unit scale (e.g. the add-on's centimetre option: object
scale 0.01, bones x100) changes nothing.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Sequence

import bpy
import numpy as np

from ...errors import InputError, SpeechGesturesError
from .linked import check_animatable
from ...core.motion.rotations import matrix_to_quat, quat_conjugate, quat_mul
from ...core.motion.hand_pose import FINGER_JOINT_NAMES, finger_quats
from ...core.motion.skeleton import BODY_JOINT_NAMES, REST_JOINTS, SMPLX_JOINT_NAMES, SMPLX_PARENTS

log = logging.getLogger(__name__)

ROOT_BONE = "root"
_SEPARATORS = "_-:.| "
_MIN_BONE_LENGTH = 0.01  # metres; leaf bones get their parent's half length, at least this


def _target_collection(context_or_collection: Any) -> tuple[Any, Any]:
    """(collection to link into, context for mode switches)."""
    if isinstance(context_or_collection, bpy.types.Collection):
        return context_or_collection, bpy.context
    ctx = context_or_collection if context_or_collection is not None else bpy.context
    return (ctx.collection or ctx.scene.collection), ctx


def _bone_lengths(rest: np.ndarray) -> np.ndarray:
    """(55,) display lengths: distance to the first child, or half the parent's for leaves."""
    lengths = np.zeros(len(SMPLX_PARENTS))
    for j in range(len(SMPLX_PARENTS)):
        children = [c for c, p in enumerate(SMPLX_PARENTS) if p == j]
        if children:
            lengths[j] = np.linalg.norm(rest[children[0]] - rest[j])
    for j, p in enumerate(SMPLX_PARENTS):
        if lengths[j] < _MIN_BONE_LENGTH:
            lengths[j] = max(0.5 * lengths[p] if p >= 0 else 0.1, _MIN_BONE_LENGTH)
    return lengths


def build_smplx_armature(context_or_collection: Any = None, name: str = "SMPLX", centimetres: bool = False,
                         mannequin: bool = True, rest_joints: np.ndarray | None = None) -> Any:
    """A new SMPL-X armature object (root + 55 bones) with an optional mannequin mesh.

    ``context_or_collection``: a bpy Context (links into its active collection) or a Collection.
    ``centimetres``: bones at 100x with object scale 0.01, like the official add-on's option.
    ``rest_joints`` (55, 3) SMPL frame metres; defaults to ``core.motion.skeleton.REST_JOINTS``.
    Leaves the object mode and selection as they were; returns the armature object.
    """
    collection, ctx = _target_collection(context_or_collection)
    unit = 100.0 if centimetres else 1.0
    rest = np.asarray(REST_JOINTS if rest_joints is None else rest_joints, dtype=np.float64) * unit  # (55, 3)
    lengths = _bone_lengths(rest)

    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    collection.objects.link(obj)
    obj.rotation_mode = "XYZ"
    obj.rotation_euler = (math.pi / 2, 0.0, 0.0)  # SMPL y-up -> Blender z-up
    if centimetres:
        obj.scale = (0.01, 0.01, 0.01)

    view_layer = ctx.view_layer
    prev_active = view_layer.objects.active
    prev_mode = prev_active.mode if prev_active is not None else "OBJECT"
    if prev_mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        root = arm.edit_bones.new(ROOT_BONE)
        root.head = (0.0, 0.0, 0.0)
        root.tail = (0.0, 0.1 * unit, 0.0)
        root.roll = 0.0
        edit = []
        for j, joint in enumerate(SMPLX_JOINT_NAMES):
            eb = arm.edit_bones.new(joint)
            eb.head = tuple(rest[j])
            eb.tail = (rest[j, 0], rest[j, 1] + lengths[j], rest[j, 2])  # +Y: identity rest rotation
            eb.roll = 0.0
            eb.use_connect = False
            eb.parent = root if SMPLX_PARENTS[j] < 0 else edit[SMPLX_PARENTS[j]]
            edit.append(eb)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    for pb in obj.pose.bones:
        pb.rotation_mode = "QUATERNION"
    # The rest hand is SMPL-X's flat one; pose it relaxed (core/motion/hand_pose.py), as every take keys it.
    for joint, q in zip(FINGER_JOINT_NAMES, finger_quats()[0]):
        obj.pose.bones[joint].rotation_quaternion = tuple(q)
    arm.display_type = "STICK"

    if mannequin:
        build_mannequin(obj, collection, rest)
    view_layer.objects.active = prev_active
    if prev_active is not None and prev_mode != "OBJECT":
        bpy.ops.object.mode_set(mode=prev_mode)
    return obj


def _box(a: np.ndarray, b: np.ndarray, w0: float, w1: float) -> np.ndarray:
    """(8, 3) corners of a tapered box from point a (half-width w0) to b (half-width w1)."""
    d = b - a
    d = d / max(np.linalg.norm(d), 1e-9)
    helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
    ends = [a + w * (square[:, :1] * u + square[:, 1:] * v) for a, w in ((a, w0), (b, w1))]
    return np.concatenate(ends)  # (8, 3): 4 at a, then 4 at b


_BOX_FACES = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])


def _mannequin_parts(rest: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray, float, float]]:
    """(bone index, start, end, half-width at start, at end) for each part, SMPL frame."""
    idx = {n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}
    scale = float(np.linalg.norm(rest[idx["head"]] - rest[idx["pelvis"]]))  # ~0.6 m, in the rig's unit
    parts = []
    skip_children = {idx["jaw"], idx["left_eye_smplhf"], idx["right_eye_smplhf"]}
    for c, p in enumerate(SMPLX_PARENTS):
        if p < 0 or c in skip_children:
            continue
        length = float(np.linalg.norm(rest[c] - rest[p]))
        is_finger = c >= 25 or (p >= 25)
        w = (0.012 if is_finger else 0.09) * scale
        w = min(w, 0.35 * length) if not is_finger else min(w, 0.3 * length)
        parts.append((p, rest[p], rest[c], w, 0.8 * w))
    up = np.array([0.0, 1.0, 0.0])
    fwd = np.array([0.0, 0.0, 1.0])
    head = rest[idx["head"]]
    parts.append((idx["head"], head, head + 0.35 * scale * up, 0.15 * scale, 0.13 * scale))
    for side in ("left", "right"):
        foot = rest[idx[f"{side}_foot"]]
        parts.append((idx[f"{side}_foot"], foot, foot + 0.12 * scale * fwd, 0.06 * scale, 0.05 * scale))
        for finger in ("index", "middle", "pinky", "ring", "thumb"):
            j3, j2 = idx[f"{side}_{finger}3"], idx[f"{side}_{finger}2"]
            tip = rest[j3] + 0.8 * (rest[j3] - rest[j2])
            parts.append((j3, rest[j3], tip, 0.009 * scale, 0.007 * scale))
    return parts


def build_mannequin(armature_obj: Any, collection: Any, rest: np.ndarray | None = None) -> Any:
    """A light box mannequin parented to ``armature_obj`` (one box per bone segment, 100% weights).

    ``rest`` (55, 3) joints in armature space (as the armature was built). Returns the mesh object.
    """
    if rest is None:
        rest = np.array([armature_obj.data.bones[n].head_local for n in SMPLX_JOINT_NAMES])
    parts = _mannequin_parts(np.asarray(rest, dtype=np.float64))
    verts = np.concatenate([_box(a, b, w0, w1) for _, a, b, w0, w1 in parts])  # (8P, 3)
    faces = np.concatenate([_BOX_FACES + 8 * k for k in range(len(parts))])  # (6P, 4)

    mesh = bpy.data.meshes.new(armature_obj.name + "_mannequin")
    mesh.from_pydata(verts.tolist(), [], faces.tolist())
    mesh.update()
    obj = bpy.data.objects.new(armature_obj.name + "_mannequin", mesh)
    collection.objects.link(obj)
    obj.parent = armature_obj  # identity parent inverse: mesh coords are armature space
    by_bone: dict[int, list[int]] = {}
    for k, (bone, *_rest) in enumerate(parts):
        by_bone.setdefault(bone, []).extend(range(8 * k, 8 * k + 8))
    for bone, indices in by_bone.items():
        obj.vertex_groups.new(name=SMPLX_JOINT_NAMES[bone]).add(indices, 1.0, "REPLACE")
    mod = obj.modifiers.new("Armature", "ARMATURE")
    mod.object = armature_obj
    return obj


def _aliases(joint: str) -> list[str]:
    """Accepted spellings of an SMPL-X joint name (lower case)."""
    names = [joint]
    if joint.endswith("_smplhf"):
        names.append(joint[: -len("_smplhf")])  # smplx's own rigs and exports say left_eye
    return names


def check_armature(obj: Any) -> None:
    """InputError unless ``obj`` is an armature object."""
    if obj is None or obj.type != "ARMATURE":
        raise InputError(f"{getattr(obj, 'name', None)!r} is not an armature.",
                         "Select the character's armature, or add one with 'Add SMPL-X Armature'.")


def find_smplx_bones(armature_obj: Any, required: Sequence[str] = BODY_JOINT_NAMES) -> dict[str, Any]:
    """Map SMPL-X joint name -> pose bone of ``armature_obj``.

    Accepts the exact names, ``left_eye``/``left_eye_smplhf`` variants, any case, and a prefix
    ending in a separator (``SMPLX-neutral_pelvis``, ``f_avg_pelvis``); exact matches win over
    prefixed ones. Logs the joints it could not find; raises InputError if any of ``required``
    (default: the model's 21 body joints) is missing, naming them.
    """
    check_armature(armature_obj)
    bones = list(armature_obj.pose.bones)
    lower = [pb.name.lower() for pb in bones]
    found: dict[str, Any] = {}
    for joint in SMPLX_JOINT_NAMES:
        aliases = _aliases(joint)
        exact = [pb for pb, n in zip(bones, lower) if n in aliases]
        prefixed = [pb for pb, n in zip(bones, lower)
                    if any(n.endswith(a) and len(n) > len(a) and n[-len(a) - 1] in _SEPARATORS for a in aliases)]
        if exact:
            found[joint] = exact[0]
        elif len(prefixed) == 1:
            found[joint] = prefixed[0]
        elif len(prefixed) > 1:
            log.warning("Joint %s matches several bones (%s); using %s", joint,
                        ", ".join(pb.name for pb in prefixed), prefixed[0].name)
            found[joint] = prefixed[0]
    missing = [j for j in SMPLX_JOINT_NAMES if j not in found]
    if missing:
        log.info("Armature %s lacks SMPL-X joints: %s", armature_obj.name, ", ".join(missing))
    missing_required = [j for j in required if j not in found]
    if missing_required:
        raise InputError(f"Armature {armature_obj.name!r} has no bones for SMPL-X joints: "
                         f"{', '.join(missing_required)}.",
                         "Use an SMPL-X armature (Add > SMPL-X Armature, or the official SMPL-X add-on), "
                         "or rename its bones to the SMPL-X joint names.")
    return found


def smplx_bones_or_none(armature_obj: Any) -> dict[str, Any] | None:
    """:func:`find_smplx_bones` for the body joints, or None (no error) when ``armature_obj`` is not
    an SMPL-X armature: the test every caller that also handles other rigs makes first."""
    try:
        return find_smplx_bones(armature_obj)
    except SpeechGesturesError:
        return None


def rest_correction(armature_obj: Any, bone_names: Sequence[str],
                    smpl_to_armature: np.ndarray | None = None) -> np.ndarray:
    """Per-bone quaternions C_b (B, 4) wxyz with ``bone_quat = C_b^-1 * q_smplx * C_b``.

    C_b = A^-1 * R_b: R_b is the bone's rest orientation in armature space (``bone.matrix_local``),
    A the rotation from the SMPL frame to armature space (``smpl_to_armature`` wxyz; identity
    when the armature space is the SMPL frame, as for rigs from the official add-on, whose object
    carries the y-up -> z-up rotation; for a z-up armature space pass Rx(+90)). Identity for
    SMPL-X-style rigs. A missing bone gets the identity.
    """
    out = np.zeros((len(bone_names), 4))
    out[:, 0] = 1.0
    for b, name in enumerate(bone_names):
        bone = armature_obj.data.bones.get(name)
        if bone is not None:
            rot = np.array(bone.matrix_local.to_3x3(), dtype=np.float64)
            rot /= np.linalg.norm(rot, axis=0, keepdims=True)  # drop any scale
            out[b] = matrix_to_quat(rot)
    if smpl_to_armature is not None:
        a = np.asarray(smpl_to_armature, dtype=np.float64)
        out = quat_mul(quat_conjugate(np.broadcast_to(a, out.shape)), out)
    # Canonical sign (w >= 0) so an identity correction is exactly (1, 0, 0, 0).
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    return out


def smplx_to_bone_quats(armature_obj: Any, bone_names: Sequence[str], quats: np.ndarray,
                        smpl_to_armature: np.ndarray | None = None) -> np.ndarray:
    """SMPL-X local rotations (N, B, 4) wxyz -> the bones' ``rotation_quaternion`` (N, B, 4)."""
    quats = np.asarray(quats, dtype=np.float64)
    corr = rest_correction(armature_obj, bone_names, smpl_to_armature)  # (B, 4)
    if np.allclose(corr, [1.0, 0.0, 0.0, 0.0], atol=1e-7):
        return quats.copy()
    corr = np.broadcast_to(corr, quats.shape)
    return quat_mul(quat_mul(quat_conjugate(corr), quats), corr)


def bone_to_smplx_quats(armature_obj: Any, bone_names: Sequence[str], quats: np.ndarray) -> np.ndarray:
    """Inverse of :func:`smplx_to_bone_quats`: bones' quaternions (N, B, 4) -> SMPL-X local (N, B, 4).

    ``bone = C^-1 q C`` there, so ``q = C bone C^-1`` with the same per-bone rest correction C.
    """
    quats = np.asarray(quats, dtype=np.float64)
    corr = rest_correction(armature_obj, bone_names)  # (B, 4)
    if np.allclose(corr, [1.0, 0.0, 0.0, 0.0], atol=1e-7):
        return quats.copy()
    corr = np.broadcast_to(corr, quats.shape)
    return quat_mul(quat_mul(corr, quats), quat_conjugate(corr))


def active_armature_or_error(context: bpy.types.Context) -> Any:
    """The active armature object, one that can get takes (local, or an editable library override:
    operators/rig/linked.py); InputError saying what is active instead."""
    obj = context.active_object
    if obj is None or obj.type != "ARMATURE":
        what = "Nothing is active" if obj is None else f"The active object {obj.name!r} is a {obj.type.lower()}"
        raise InputError(f"{what}; Speech Gestures animates an armature.",
                         "Select the character's armature, or add one with 'Add SMPL-X Armature'.")
    check_animatable(obj)
    return obj


def finger_bones(armature_obj: Any) -> list[tuple[int, str]]:
    """(index among SMPL-X joints 25-54, pose bone name) of the finger bones ``armature_obj`` has."""
    found = find_smplx_bones(armature_obj, required=())
    return [(i, found[j].name) for i, j in enumerate(FINGER_JOINT_NAMES) if j in found]


def finger_bone_quats(armature_obj: Any, offsets_aa: np.ndarray | None = None) -> tuple[list[str], np.ndarray]:
    """(finger bone names, their rotation_quaternion (K, N, B, 4)) for this rig's finger bones: the
    relaxed hand plus the engine's finger offsets ``offsets_aa`` (K, N, 30, 3) (core/motion/hand_pose.py); None
    gives the relaxed hand alone, (1, 1, B, 4). Empty names for rigs without fingers."""
    bones = finger_bones(armature_obj)
    if not bones:
        return [], np.zeros((1, 1, 0, 4))
    idx = [i for i, _ in bones]
    names = [name for _, name in bones]
    offsets = np.zeros((1, 1, 30, 3)) if offsets_aa is None else np.asarray(offsets_aa, np.float64)
    k, n = offsets.shape[:2]
    q = finger_quats(offsets.reshape(k * n, 30, 3))[:, idx]  # (K * N, B, 4) SMPL-X local
    return names, smplx_to_bone_quats(armature_obj, names, q).reshape(k, n, len(names), 4)

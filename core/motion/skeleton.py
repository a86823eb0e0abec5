"""The SMPL-X skeleton: joint names, kinematic tree, left/right mirror map, rest joints and FK.

Frame: the SMPL-X model frame, metres, y up, the body facing +z, its left side on +x.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ModelError
from .rotations import is_torch, float_array_and_ops, aa_to_matrix

log = logging.getLogger(__name__)

_FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # smplx order, not anatomical order

SMPLX_JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "jaw", "left_eye_smplhf", "right_eye_smplhf",
) + tuple(f"{side}_{finger}{k}" for side in ("left", "right") for finger in _FINGERS
        for k in (1, 2, 3))

BODY_JOINT_NAMES: tuple[str, ...] = SMPLX_JOINT_NAMES[1:22]  # the model's 21 joints (no pelvis)


def _hand_parents(wrist: int, first: int) -> list[int]:
    # each finger is a chain wrist -> 1 -> 2 -> 3
    return [p for f in range(5) for p in (wrist, first + 3 * f, first + 3 * f + 1)]


SMPLX_PARENTS: tuple[int, ...] = tuple(
    [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15]
    + _hand_parents(20, 25) + _hand_parents(21, 40)
)


def _mirror_index(name: str) -> int:
    for a, b in (("left_", "right_"), ("right_", "left_")):
        if name.startswith(a):
            return SMPLX_JOINT_NAMES.index(b + name[len(a):])
    return SMPLX_JOINT_NAMES.index(name)


MIRROR_JOINTS: tuple[int, ...] = tuple(_mirror_index(n) for n in SMPLX_JOINT_NAMES)


def _rest_joints() -> np.ndarray:
    """Approximate neutral SMPL-X rest joints (55, 3).

    These are hand-entered approximations of the neutral model with zero betas (body joints to
    about a millimetre, face and finger joints laid out plausibly), enough for previews, FK-based
    statistics and the mannequin rig. ``rest_joints_from_model(path)`` gives the exact joints of a
    user's own SMPL-X model file.
    """
    body = [
        (0.003, -0.351, 0.012), (0.061, -0.444, -0.014), (-0.060, -0.455, -0.009),
        (0.000, -0.242, -0.016), (0.116, -0.823, -0.002), (-0.104, -0.818, -0.005),
        (0.009, -0.110, -0.003), (0.072, -1.226, -0.041), (-0.089, -1.228, -0.035),
        (-0.002, -0.056, 0.025), (0.122, -1.284, 0.081), (-0.128, -1.284, 0.087),
        (-0.013, 0.108, -0.019), (0.045, 0.028, -0.002), (-0.050, 0.027, -0.008),
        (0.011, 0.268, -0.004), (0.164, 0.085, -0.016), (-0.152, 0.082, -0.019),
        (0.418, 0.013, -0.058), (-0.423, 0.044, -0.046), (0.670, 0.036, -0.061),
        (-0.672, 0.039, -0.060),
        (0.001, 0.228, 0.020),  # jaw: below and in front of the head joint
        (0.031, 0.305, 0.065), (-0.029, 0.305, 0.065),  # eyes
    ]
    # Left hand, relative to the left wrist: knuckle offset of each finger, then one step per
    # phalanx (~3 cm along +x; the thumb points forward, +z). Fingers in smplx order.
    knuckles = {"index": (0.090, -0.006, 0.025), "middle": (0.097, -0.006, 0.003),
                "pinky": (0.078, -0.012, -0.036), "ring": (0.091, -0.009, -0.018),
                "thumb": (0.028, -0.017, 0.028)}
    steps = {f: (0.030, 0.0, 0.0) for f in _FINGERS} | {"thumb": (0.018, -0.005, 0.024)}
    left = []
    for f in _FINGERS:
        p = np.array(knuckles[f])
        for _ in range(3):
            left.append(p.copy())
            p = p + steps[f]
    left = np.array(left)  # (15, 3) offsets
    lw, rw = np.array(body[20]), np.array(body[21])
    right = left * (-1.0, 1.0, 1.0)  # mirror image of the left hand across x = 0
    return np.concatenate([np.array(body), lw + left, rw + right]).astype(np.float32)


REST_JOINTS: np.ndarray = _rest_joints()
REST_JOINTS.setflags(write=False)


def rest_joints_from_model(path: str | Path) -> np.ndarray:
    """Exact rest joints (55, 3) float32 of an SMPL-X model file (neutral betas), via ``smplx``.

    ``path`` is a model file (``SMPLX_NEUTRAL.npz`` or ``.pkl``) or a folder holding ``smplx/``; the
    joints are ``J_regressor @ v_template``, the unposed skeleton ``smplx`` itself uses for FK.
    Imports torch (through smplx), so call it from the engine side, not from Blender's Python.
    """
    path = Path(path)
    if not path.exists():
        raise ModelError(f"SMPL-X model not found: {path}",
                         "Point to an SMPLX_*.npz file from https://smpl-x.is.tue.mpg.de.")
    try:
        import smplx
    except ImportError as err:
        raise ModelError("The smplx package is not installed.", "pip install smplx") from err
    try:
        ext = path.suffix.lstrip(".") if path.is_file() else "npz"  # smplx reads .pkl or .npz
        model = smplx.create(str(path), model_type="smplx", gender="neutral", use_pca=False,
                             ext=ext)
    except Exception as err:  # smplx raises assorted errors for bad files
        raise ModelError(f"Could not load the SMPL-X model {path}: {err}",
                         "Use an SMPL-X .npz/.pkl model file (not SMPL or SMPL-H).") from err
    joints = (model.J_regressor @ model.v_template).detach().cpu().numpy()  # (J, 3)
    return joints[:55].astype(np.float32)


def forward_kinematics(rot_mats: Any, rest_joints: Any = REST_JOINTS, trans: Any = None) -> Any:
    """World joint positions from local joint rotations.

    ``rot_mats`` (..., J, 3, 3) local rotations of the first J <= 55 joints (joint 0 = global
    orientation; parents precede children, so e.g. J = 22 is the body without face and hands),
    ``rest_joints`` (55, 3), ``trans`` (..., 3) or None. Returns (..., J, 3), same array type as
    ``rot_mats``.

    1. World rotation of a joint: ``G_j = G_parent @ R_j`` (``G_0 = R_0``).
    2. Its position: ``p_j = p_parent + G_parent @ (rest_j - rest_parent)``.
    3. The root sits at ``rest_0 + trans``.
    """
    rot_mats, ops = float_array_and_ops(rot_mats)

    def same_kind(x: Any) -> Any:  # np.array copies: torch warns on read-only arrays
        return ops.like(x if is_torch(x) else np.array(x), rot_mats)

    rest = same_kind(rest_joints)  # (55, 3)
    root = rest[0] if trans is None else rest[0] + same_kind(trans)  # (3,) or (..., 3)
    world_rot = [rot_mats[..., 0, :, :]]
    pos = [ops.broadcast_to(root, rot_mats.shape[:-3] + (3,))]
    for j in range(1, rot_mats.shape[-3]):
        p = SMPLX_PARENTS[j]
        g = world_rot[p]
        world_rot.append(g @ rot_mats[..., j, :, :])
        pos.append(pos[p] + (g @ (rest[j] - rest[p])[..., None])[..., 0])
    return ops.stack(pos, -2)


def joint_positions(poses_aa: Any, trans: Any = None, rest_joints: Any = REST_JOINTS) -> Any:
    """World joint positions (N, 55, 3) from axis-angle poses (N, 55, 3) and ``trans`` (N, 3).

    Poses are used as given: BEAT2/AMASS hand poses are offsets from the relaxed mean hand, which
    is not added here (only the body matters for this skeleton's uses).
    """
    return forward_kinematics(aa_to_matrix(poses_aa), rest_joints, trans)

"""Hands: the relaxed base pose of the fingers, and finger motion on top of it.

In BEAT2 / AMASS SMPL-X files the finger values (joints 25-54, ``poses[:, 75:165]``) are offsets
from the model's relaxed mean hand (``flat_hand_mean=False``): zero means relaxed, not flat. That
mean lives in the licensed SMPL-X model file, which is not shipped; on our own armature the zero
rotation is the flat, straight rest hand. So the Blender side keys the fingers with this module's
relaxed hand plus the take's offsets (zero while the model makes no finger motion), the way SMPL-X
adds ``hands_mean`` to the hand pose in axis-angle.

Frames: SMPL-X joint-local. In the rest pose the left fingers point +x and the right ones -x with
the palms down (-y), so curling a finger towards the palm is a rotation about -z on the left and
+z on the right.
"""

from __future__ import annotations

import numpy as np

from .rotations import aa_to_quat
from .skeleton import SMPLX_JOINT_NAMES

FINGER_JOINTS = tuple(range(25, 55))  # left index1 .. right thumb3, SMPL-X order
FINGER_JOINT_NAMES = SMPLX_JOINT_NAMES[25:55]

# Flexion (rad) of joints 1, 2, 3 of each finger in a relaxed hand: more curl towards the pinky, the
# middle joint most, a thumb that rests gently bent (measured by eye on photos of relaxed hands).
_CURL = {"index": (0.15, 0.25, 0.15), "middle": (0.2, 0.3, 0.2), "pinky": (0.3, 0.4, 0.25),
         "ring": (0.25, 0.35, 0.2), "thumb": (0.1, 0.15, 0.1)}


def _relaxed_hand() -> np.ndarray:
    aa = np.zeros((30, 3))
    for i, name in enumerate(FINGER_JOINT_NAMES):
        side, rest = name.split("_", 1)
        finger, k = rest[:-1], int(rest[-1])
        aa[i, 2] = (-1.0 if side == "left" else 1.0) * _CURL[finger][k - 1]
    return aa


RELAXED_HAND_AA: np.ndarray = _relaxed_hand()  # (30, 3) axis-angle of joints 25-54
RELAXED_HAND_AA.setflags(write=False)


def finger_quats(offsets_aa: np.ndarray | None = None, num_frames: int = 1) -> np.ndarray:
    """Finger rotations (N, 30, 4) wxyz for SMPL-X joints 25-54: the relaxed hand plus ``offsets_aa``
    (N, 30, 3) axis-angle as BEAT2 stores them (None: the relaxed hand on ``num_frames`` frames)."""
    if offsets_aa is None:
        offsets_aa = np.zeros((num_frames, 30, 3))
    return aa_to_quat(RELAXED_HAND_AA[None] + np.asarray(offsets_aa, np.float64))

"""Pelvis weight shifts derived from a take's body motion (no Blender, no torch).

The model generates the 21 body joints relative to the pelvis (``poses[:, 3:66]``); it has no
pelvis (global orient) output, so a take never moves the root. Standing speakers still shift their
weight: the hips turn and tilt slowly with the torso's larger movements. This module derives that
from what the model does make: the torso's rotation relative to the pelvis (spine1 * spine2 *
spine3, the chain from the pelvis to the chest), low-pass filtered so only its slow part remains
(gesture strokes and beats are removed), measured from the take's mean posture and scaled down to
a small rotation. The result is an
offset the caller puts on top of the artist's own root rotation; root location is never touched.

Rotations are (w, x, y, z) quaternions in the SMPL-X pelvis frame, as in core/motion/rotations.py.
"""

from __future__ import annotations

import numpy as np

from .clip import smooth_frames
from .rotations import aa_to_quat, quat_mul, quat_to_aa
from .skeleton import BODY_JOINT_NAMES

SCALE = 0.3          # the fraction of the torso's slow lean and turn that the pelvis takes
SMOOTH_SECONDS = 0.4  # Gaussian sigma of the low-pass: keeps shifts slower than about 1 s
TORSO = ("spine1", "spine2", "spine3")  # the chain from the pelvis to the chest


def slow_torso(body_quats: np.ndarray, fps: float, smooth_seconds: float = SMOOTH_SECONDS) -> np.ndarray:
    """The slow part of the torso's rotation relative to the pelvis, as rotation vectors (N, 3).

    1. spine1 * spine2 * spine3 of ``body_quats`` (N, 21, 4) (local rotations compose parent first).
    2. As a rotation vector (axis * angle): |angle| < pi for any torso pose, so no wrap-around in time.
    3. Gaussian low-pass along time with sigma ``smooth_seconds`` at ``fps`` (edges held): gesture
       strokes and beats go, the slow leaning and turning stays.
    """
    q = np.asarray(body_quats, dtype=np.float64)
    if q.ndim != 3 or q.shape[1:] != (len(BODY_JOINT_NAMES), 4):
        raise ValueError(f"Expected body rotations of shape (N, {len(BODY_JOINT_NAMES)}, 4), got {q.shape}.")
    idx = [BODY_JOINT_NAMES.index(j) for j in TORSO]
    torso = quat_mul(quat_mul(q[:, idx[0]], q[:, idx[1]]), q[:, idx[2]])  # (N, 4)
    aa = quat_to_aa(torso)  # (N, 3)
    sigma = max(float(smooth_seconds) * float(fps), 0.0)
    return smooth_frames(aa[None], sigma, half=max(1, int(np.ceil(3 * sigma))))[0]  # (N, 3)


def torso_center(body_quats: np.ndarray, fps: float) -> np.ndarray:
    """(3,) the take's mean slow torso rotation vector: the posture the shifts are measured from.

    A model's torso leans a little on average (the bundled one about 20 degrees); that lean is the
    model's posture, not a weight shift, so it never reaches the pelvis. Stored with the take, so a
    reroll, which sees only the frames it rewrites, measures its shifts from the same posture.
    """
    return slow_torso(body_quats, fps).mean(axis=0)


def pelvis_weight_shift(body_quats: np.ndarray, fps: float, center: np.ndarray, scale: float = SCALE) -> np.ndarray:
    """Weight-shift rotations (N, 4) of the pelvis for body rotations ``body_quats`` (N, 21, 4) at
    ``fps``: ``scale`` times the slow torso rotation (:func:`slow_torso`) away from ``center`` (3,)
    (:func:`torso_center` of the whole take), as small rotations in the pelvis frame."""
    return aa_to_quat(float(scale) * (slow_torso(body_quats, fps) - np.asarray(center, dtype=np.float64)))

"""core/motion/hand_pose.py: the relaxed hand the fingers are keyed on, and BEAT2's finger offsets on top."""

from __future__ import annotations

import numpy as np
import pytest

from speech_gestures.core.motion import skeleton as sk
from speech_gestures.core.motion.clip import load_motion
from speech_gestures.core.motion.hand_pose import FINGER_JOINTS, RELAXED_HAND_AA, finger_quats
from speech_gestures.core.motion.rotations import aa_to_quat

J = {name: i for i, name in enumerate(sk.SMPLX_JOINT_NAMES)}


def test_the_relaxed_hand_curls_both_hands_towards_the_palm_alike():
    """In the rest pose the palms face down (-y): each finger's last joint sinks, by the same on both
    sides (the left hand curls about -z, the right about +z)."""
    assert FINGER_JOINTS == tuple(range(25, 55)) and RELAXED_HAND_AA.shape == (30, 3)
    assert np.all(RELAXED_HAND_AA[:15, 2] < 0) and np.all(RELAXED_HAND_AA[15:, 2] > 0)
    np.testing.assert_array_equal(RELAXED_HAND_AA[:15], RELAXED_HAND_AA[15:] * (1, 1, -1))
    poses = np.zeros((2, 55, 3))
    poses[1, 25:55] = RELAXED_HAND_AA
    flat, relaxed = sk.joint_positions(poses)
    for side in ("left", "right"):
        for finger in ("index", "middle", "ring", "pinky"):
            tip = J[f"{side}_{finger}3"]
            assert relaxed[tip, 1] < flat[tip, 1] - 0.01, (side, finger)
    drop = flat[:, 1] - relaxed[:, 1]
    np.testing.assert_allclose(drop[J["left_middle3"]], drop[J["right_middle3"]], atol=1e-6)
    np.testing.assert_array_equal(relaxed[:25], flat[:25])  # the body does not move
    with pytest.raises(ValueError):
        RELAXED_HAND_AA[0, 0] = 1.0  # one relaxed hand for everyone: read-only


def test_finger_quats_are_the_relaxed_hand_plus_the_takes_offsets(shared_data):
    offsets = load_motion(shared_data / "beat2" / "2_scott_0_1_1.npz").poses[:200, 25:55]  # (200, 30, 3)
    assert np.abs(offsets).mean() > 0.05  # real finger motion
    q = finger_quats(offsets)
    assert q.shape == (200, 30, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-9)
    np.testing.assert_allclose(q, aa_to_quat(RELAXED_HAND_AA[None] + offsets), atol=1e-12)
    still = finger_quats(num_frames=3)  # no finger motion: the relaxed hand on every frame
    assert still.shape == (3, 30, 4)
    np.testing.assert_allclose(still, np.broadcast_to(aa_to_quat(RELAXED_HAND_AA), (3, 30, 4)), atol=1e-12)
    assert not np.allclose(still[0], q[0], atol=1e-3)

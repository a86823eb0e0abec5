"""Pelvis weight shifts (core/motion/weight_shift.py) on real BEAT2 motion: small, slow, from the torso only,
measured from the take's own posture."""

from __future__ import annotations

import numpy as np
import pytest

from speech_gestures.core.motion import weight_shift as ws
from speech_gestures.core.motion.clip import load_motion
from speech_gestures.core.motion.rotations import aa_to_quat, quat_to_aa
from speech_gestures.core.motion.skeleton import BODY_JOINT_NAMES


@pytest.fixture(scope="module")
def body(shared_data):
    """(N, 21, 4) body rotations of the BEAT2 take at 30 fps, and its rate."""
    m = load_motion(shared_data / "beat2" / "2_scott_0_1_1.npz")
    return aa_to_quat(m.poses[:, 1:22].astype(np.float64)), m.fps


def _deg(q: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(quat_to_aa(q), axis=-1))


def test_shift_is_small_slow_and_centred(body) -> None:
    q, fps = body
    center = ws.torso_center(q, fps)
    shift = ws.pelvis_weight_shift(q, fps, center)
    assert shift.shape == (len(q), 4)
    np.testing.assert_allclose(np.linalg.norm(shift, axis=1), 1.0, atol=1e-9)
    ang = _deg(shift)
    assert 0.5 < ang.max() < 5.0, ang.max()  # a weight shift, not a pose change
    # Centred on the take's posture: the mean torso lean (about 26 degrees in this take) is not shifted.
    assert np.degrees(np.linalg.norm(center)) > 10.0
    np.testing.assert_allclose(quat_to_aa(shift).mean(axis=0), 0.0, atol=1e-9)
    # Slow: the quick changes of the torso (beats, strokes) are gone. Its acceleration (second
    # difference) is a small fraction of the equally scaled raw torso's (measured here: 0.05).
    raw = ws.SCALE * (ws.slow_torso(q, fps, smooth_seconds=0.0) - center)
    raw_acc = np.linalg.norm(np.diff(raw, 2, axis=0), axis=1).mean()
    shift_acc = np.linalg.norm(np.diff(quat_to_aa(shift), 2, axis=0), axis=1).mean()
    assert shift_acc < 0.15 * raw_acc, (shift_acc, raw_acc)


def test_shift_comes_from_the_torso_only_and_scales(body) -> None:
    q, fps = body
    center = ws.torso_center(q, fps)
    moved = q.copy()
    others = [i for i, j in enumerate(BODY_JOINT_NAMES) if j not in ws.TORSO]
    moved[:, others] = q[::-1][:, others]  # every other joint from another moment of the take
    np.testing.assert_allclose(ws.pelvis_weight_shift(moved, fps, center), ws.pelvis_weight_shift(q, fps, center))
    np.testing.assert_allclose(ws.pelvis_weight_shift(q, fps, center, scale=0.0),
                               np.tile([1.0, 0, 0, 0], (len(q), 1)), atol=1e-12)
    a1 = _deg(ws.pelvis_weight_shift(q, fps, center, scale=0.1))
    a2 = _deg(ws.pelvis_weight_shift(q, fps, center, scale=0.2))
    np.testing.assert_allclose(a2, 2 * a1, rtol=1e-6, atol=1e-9)


def test_bad_shape_is_refused() -> None:
    with pytest.raises(ValueError, match=r"\(N, 21, 4\)"):
        ws.pelvis_weight_shift(np.zeros((10, 22, 4)), 30.0, np.zeros(3))

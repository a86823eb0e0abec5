"""core/motion/normalizer.py: the feature mean / std fitted on real BEAT2 motion, applied and stored."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from speech_gestures.core.motion.clip import body_features, load_motion, resample_motion
from speech_gestures.core.motion.normalizer import Normalizer


@dataclass
class _Clip:
    features: np.ndarray  # (N, 126)


def test_fitted_on_real_motion_it_standardises_and_inverts(shared_data):
    feat = body_features(resample_motion(load_motion(shared_data / "beat2" / "2_scott_0_1_1.npz"), 20.0).poses)
    clips = [_Clip(feat[:600]), _Clip(feat[600:])]  # two clips: the statistics are over all their frames
    norm = Normalizer.fit(clips)
    assert norm.mean.shape == norm.std.shape == (126,) and norm.mean.dtype == np.float32
    np.testing.assert_allclose(norm.mean, feat.mean(0), atol=1e-5)
    z = norm.normalize(feat)
    moving = feat.std(0) > 1e-2  # the others have the floored std
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-3)
    np.testing.assert_allclose(z.std(0)[moving], 1.0, atol=1e-3)
    np.testing.assert_allclose(norm.denormalize(z), feat, atol=1e-5)
    assert z.dtype == np.float32


def test_a_still_feature_gets_the_floor_not_a_division_by_zero():
    x = np.random.default_rng(0).normal(size=(50, 126))
    x[:, 7] = 0.5  # a joint that never moves
    norm = Normalizer.fit([_Clip(x)])
    assert norm.std[7] == np.float32(1e-2) and np.isfinite(norm.normalize(x)).all()
    stored = norm.to_json()
    assert set(stored) == {"mean", "std"} and len(stored["std"]) == 126
    back = Normalizer(np.array(stored["mean"], np.float32), np.array(stored["std"], np.float32))
    np.testing.assert_array_equal(back.normalize(x), norm.normalize(x))

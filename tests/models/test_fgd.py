"""models/fgd.py: the FGD feature autoencoder on real BEAT2 windows: shapes, the window checks, and
encode_windows (batched, eval mode) equal to encoding each window alone. Its training:
tests/training/test_fgd_trainer.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from speech_gestures.core.motion.clip import body_features, load_motion, resample_motion
from speech_gestures.errors import InputError, ModelError
from speech_gestures.models.config import FGDConfig
from speech_gestures.models.fgd import FGDAutoencoder, as_windows, encode_windows

CFG = FGDConfig(hidden=32, feature_dim=8)


@pytest.fixture(scope="module")
def windows(shared_data) -> np.ndarray:
    """(M, 64, 126) body-feature windows of the real BEAT2 clip at 20 fps, every 64 frames."""
    feat = body_features(resample_motion(load_motion(shared_data / "beat2" / "2_scott_0_1_1.npz"), 20.0).poses)
    return np.stack([feat[s:s + 64] for s in range(0, feat.shape[0] - 63, 64)]).astype(np.float32)


def test_encode_decode_shapes_and_the_loss_in_normalised_units(windows):
    torch.manual_seed(0)
    model = FGDAutoencoder(CFG)
    x = torch.from_numpy(windows[:4])
    with torch.no_grad():
        assert model.encode(x).shape == (4, 8) and model(x).shape == (4, 64, 126)
        loss = model.loss(x)
        # The feature statistics scale a feature out of the loss: the same loss on an input rescaled
        # by mean 1 / std 2 once the model's statistics say so.
        model.std.fill_(2.0)
        model.mean.fill_(1.0)
        scaled = model.loss(x * 2.0 + 1.0)
    assert torch.isfinite(loss) and float(loss) > 0
    torch.testing.assert_close(scaled, loss, rtol=1e-5, atol=1e-6)
    with pytest.raises(InputError, match=r"\(B, 64, 126\)"):
        model.encode(x[:, :32])
    with pytest.raises(ModelError, match="multiple of 8"):
        FGDAutoencoder(FGDConfig(window_frames=60))


def test_encode_windows_in_batches_equals_one_by_one_and_restores_training_mode(windows):
    torch.manual_seed(1)
    model = FGDAutoencoder(CFG).train()
    feats = encode_windows(model, windows, batch_size=3)
    assert feats.shape == (len(windows), 8) and feats.dtype == np.float64 and model.training
    with torch.no_grad():
        one = np.concatenate([model.eval().encode(torch.from_numpy(w[None])).double().numpy() for w in windows])
    np.testing.assert_allclose(feats, one, rtol=1e-5, atol=1e-6)
    assert not np.allclose(feats[0], feats[1])  # different motion, different features


def test_windows_of_the_wrong_shape_or_not_finite_are_refused(windows):
    assert as_windows(windows.astype(np.float64), CFG).dtype == np.float32
    with pytest.raises(InputError, match="must have shape"):
        as_windows(windows[..., :120], CFG, "generated")
    bad = windows.copy()
    bad[0, 3, 7] = np.nan
    with pytest.raises(InputError, match="NaN"):
        as_windows(bad, CFG)

"""core/training/fgd_trainer.py: the FGD feature autoencoder trained on real BEAT2 windows: the loss
drops, the features separate real from noisy motion, the seed decides everything."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from speech_gestures.core.motion.clip import body_features, load_motion, resample_motion
from speech_gestures.core.training.fgd_trainer import train_fgd_autoencoder, windows_of
from speech_gestures.errors import InputError
from speech_gestures.models.config import FGDConfig

log = logging.getLogger(__name__)


@pytest.fixture(scope="module")
def features20(shared_data) -> np.ndarray:
    """(N, 126) body features of the real BEAT2 clip at the model rate (20 fps)."""
    return body_features(resample_motion(load_motion(shared_data / "beat2" / "2_scott_0_1_1.npz"), 20.0).poses)


@pytest.fixture(scope="module")
def beat2_windows(features20):
    """(M, 64, 126) feature windows of the real clip at the model rate (20 fps), hop 32 frames."""
    feat = features20
    starts = range(0, feat.shape[0] - 64 + 1, 32)
    return np.stack([feat[s:s + 64] for s in starts]).astype(np.float32)


@pytest.fixture(scope="module")
def fgd_eval_windows(features20):
    """Two sets of (M, 64, 126) windows of the real clip at 20 fps, hop 16, offsets 0 and 8."""
    feat = features20
    return tuple(np.stack([feat[s:s + 64] for s in range(off, feat.shape[0] - 64 + 1, 16)])
                 for off in (0, 8))


def test_windows_of_cuts_every_step_and_a_short_clip_gives_none_and_is_refused(features20):
    w = windows_of(features20)
    assert w.shape == ((features20.shape[0] - 64) // 10 + 1, 64, 126)
    np.testing.assert_array_equal(w[3], features20[30:94])
    assert windows_of(features20[:63]).shape == (0, 64, 126)
    with pytest.raises(InputError, match="at least 2"):
        train_fgd_autoencoder(w[:1], epochs=1)


def test_two_epochs_standardise_with_the_windows_statistics_and_return_eval_mode(beat2_windows):
    losses: list[float] = []
    model = train_fgd_autoencoder(beat2_windows[:8], FGDConfig(hidden=16, feature_dim=4), epochs=2, batch_size=4,
                                  progress=lambda e, n, l: losses.append((e, n, l)))
    assert [(e, n) for e, n, _ in losses] == [(1, 2), (2, 2)] and all(np.isfinite(l) for *_, l in losses)
    flat = beat2_windows[:8].reshape(-1, 126)
    np.testing.assert_allclose(model.mean.numpy(), flat.mean(0), atol=1e-5)
    np.testing.assert_allclose(model.std.numpy(), np.maximum(flat.std(0, ddof=1), 1e-2), rtol=1e-4)
    assert not model.training


@pytest.mark.slow
def test_fgd_autoencoder_trains_and_separates_noise(beat2_windows, fgd_eval_windows):
    torch = pytest.importorskip("torch")
    from speech_gestures.core.evaluation.metrics import frechet_distance
    from speech_gestures.models.fgd import FGDAutoencoder, encode_windows

    w = beat2_windows
    assert 30 <= w.shape[0] <= 60 and w.shape[1:] == (64, 126)
    cfg = FGDConfig(hidden=64, feature_dim=16)
    losses: list[float] = []
    model = train_fgd_autoencoder(w, cfg, epochs=60, lr=2e-3, seed=0, batch_size=8,
                                  progress=lambda e, n, l: losses.append(l))
    log.info("FGD autoencoder loss %.4f -> %.4f over %d epochs", losses[0], losses[-1], len(losses))
    assert len(losses) == 60
    assert losses[-1] < 0.7 * losses[0]

    feats = encode_windows(model, w)
    assert feats.shape == (w.shape[0], 16) and np.all(np.isfinite(feats))
    with torch.no_grad():  # encode on a batch of one equals the batched result (no batch norm)
        one = model.encode(torch.from_numpy(w[:1])).numpy()
    np.testing.assert_allclose(one, feats[:1], rtol=1e-4, atol=1e-5)

    # two different samplings of the same real motion (windows starting at 0, 16, ... and at
    # 8, 24, ...) against the second one corrupted by noise. The conv encoder low-passes white
    # noise, so small noise (std 0.05 on 6D values) is barely visible to FGD; std 0.2 is.
    real_a, real_b = fgd_eval_windows
    rng = np.random.default_rng(0)
    noisy_b = (real_b + 0.2 * rng.standard_normal(real_b.shape)).astype(np.float32)

    def fgd(a, b):  # as core/evaluation/evaluate.py computes it: the distance of the encoded windows
        return frechet_distance(encode_windows(model, a), encode_windows(model, b))

    d_same = fgd(real_a, real_a)
    d_real = fgd(real_a, real_b)
    d_noisy = fgd(real_a, noisy_b)
    log.info("FGD same windows %.4f, real/real (offset windows) %.4f, real/noisy real %.4f",
             d_same, d_real, d_noisy)
    assert d_same == pytest.approx(0.0, abs=1e-6)
    assert d_noisy > 2.0 * d_real

    # deterministic with the seed; the caller's RNG is untouched
    state = torch.random.get_rng_state()
    again = train_fgd_autoencoder(w[:8], cfg, epochs=2, seed=3)
    assert torch.equal(state, torch.random.get_rng_state())
    again2 = train_fgd_autoencoder(w[:8], cfg, epochs=2, seed=3)
    for (k, p), q in zip(again.state_dict().items(), again2.state_dict().values()):
        assert torch.equal(p, q), k
    with pytest.raises(InputError):
        encode_windows(model, w[:, :32])
    assert isinstance(model, FGDAutoencoder) and not model.training

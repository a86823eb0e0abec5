"""The auxiliary energy-coupling objective (core/training/energy_coupling.py): code energies from
real BEAT2 windows and the bundled RQ-VAE, the loudness of each slot, and a correlation that is +1
when the expected motion energy rises with the speech, -1 when it falls, with a gradient."""

import numpy as np
import torch

from speech_gestures.core.generation.generator import DEFAULT_MODEL
from speech_gestures.core.generation.model_folder import load_vae
from speech_gestures.core.training.corpus import WindowSource, open_corpus
from speech_gestures.core.training.energy_coupling import code_energy, coupling, slot_activity


def test_code_energy_ranks_the_codes_of_fast_slots_above_those_of_still_ones(shared_data, tmp_path):
    vae, norm = load_vae(DEFAULT_MODEL)
    c = open_corpus(shared_data / "beat2", tmp_path / "cache", progress=False)
    rows = c.windows("train", 64, 10, 0.85, mirror=False)
    feats = WindowSource(c, norm, 64).batch(rows)["features"]                      # (B, 64, 126)
    energy = code_energy(vae, [feats[:50], feats[50:]], norm.mean, norm.std, torch.device("cpu"))  # (N,)
    codes = vae.encode(torch.from_numpy(feats))[..., 0]                             # (B, 16)
    seen = torch.unique(codes)
    assert energy.shape == (vae.cfg.codebook_size,) and torch.isfinite(energy).all()
    assert abs(float(energy[seen].mean())) < 1e-4 and float(energy[seen].std()) > 0.9
    unseen = torch.ones(len(energy), dtype=torch.bool)
    unseen[seen] = False
    assert bool((energy[unseen] == 0).all())
    # Slots with high-energy codes do move faster in the real motion than slots with low-energy ones.
    raw = feats * norm.std + norm.mean
    speed = np.linalg.norm(np.diff(raw, axis=1), axis=-1)                         # (B, 63)
    slot_speed = np.concatenate([speed[:, :1], speed], 1).reshape(len(feats), 16, 4).mean(-1)
    e = energy[codes].numpy()
    assert slot_speed[e > 0.5].mean() > 1.5 * slot_speed[e < -0.5].mean()


def test_coupling_is_plus_one_when_energy_follows_loudness_and_has_a_gradient():
    n, t = 8, 16
    energy = torch.linspace(-1.5, 1.5, n)
    loud = torch.cat((torch.full((1, t // 2), 0.01), torch.full((1, t // 2), 0.5)), 1)  # quiet then loud slots
    wav = (loud.repeat_interleave(100, dim=1) * torch.randn(1, t * 100).sign())         # (1, S)
    activity = slot_activity(wav, t)
    assert activity.shape == (1, t) and bool((activity[:, t // 2:] > activity[:, : t // 2]).all())
    logits = torch.zeros(1, t, 2, n, requires_grad=True)
    with torch.no_grad():
        logits[0, : t // 2, 0, 0] = 5.0   # quiet slots: the stillest code
        logits[0, t // 2:, 0, -1] = 5.0   # loud slots: the liveliest
    follows = coupling(logits, energy, activity)
    assert follows.item() > 0.95
    assert coupling(logits.flip(1), energy, activity).item() < -0.95
    # From random logits, a step along the gradient raises the correlation; only depth 0 counts.
    raw = torch.randn(1, t, 2, n, generator=torch.Generator().manual_seed(0)).requires_grad_()
    before = coupling(raw, energy, activity)
    before.backward()
    assert raw.grad[:, :, 1].abs().sum() == 0 and raw.grad[:, :, 0].abs().sum() > 0
    with torch.no_grad():
        assert coupling(raw + 0.5 * raw.grad / raw.grad.norm(), energy, activity) > before


def test_a_smoothed_loudness_target_is_the_moving_average_and_penalises_jitter():
    t = 16
    rng = np.random.default_rng(0)
    wav = torch.from_numpy((rng.standard_normal(t * 100) * np.repeat(rng.uniform(0.01, 1.0, t), 100))[None])
    raw, smooth = slot_activity(wav, t), slot_activity(wav, t, smooth=5)
    padded = torch.nn.functional.pad(raw[:, None], (2, 2), mode="replicate")[:, 0]
    torch.testing.assert_close(smooth[0, 5], padded[0, 5:10].mean())
    assert smooth.std() < raw.std()
    # Against the smooth target, an energy that jitters on top of it correlates less than one that does not.
    energy = torch.linspace(-2.0, 2.0, 64)
    def logits_for(levels):  # each slot's distribution peaked on the code whose energy is levels[t]
        idx = torch.bucketize(levels.clamp(-2, 2), energy).clamp(max=63)
        out = torch.full((1, t, 1, 64), -10.0)
        out[0, torch.arange(t), 0, idx[0]] = 10.0
        return out
    target = (smooth - smooth.mean()) / smooth.std()
    jitter = target + torch.tensor([1.5, -1.5] * (t // 2))[None]
    assert coupling(logits_for(target), energy, smooth) > coupling(logits_for(jitter), energy, smooth) + 0.1


def test_any_smoothing_count_gives_one_loudness_per_slot():
    wav = torch.from_numpy(np.random.default_rng(1).standard_normal((2, 16 * 100)))
    for smooth in range(1, 16):  # the config's range, even counts included
        level = slot_activity(wav, 16, smooth)
        assert level.shape == (2, 16) and torch.isfinite(level).all(), smooth
    # An even count averages the slot, two before it and one after (edges repeated).
    raw, four = slot_activity(wav, 16), slot_activity(wav, 16, 4)
    torch.testing.assert_close(four[:, 8], raw[:, 6:10].mean(1))

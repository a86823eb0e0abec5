"""An auxiliary objective that makes the prior's motion follow the speech's loudness by itself.

Trained on one speaker's minute, the prior's samples time their motion no closer to their own
speech than to another recording's (issue 18): the likelihood is met by remembering the clip. This
objective adds, per training window, the correlation over its slots between

- the motion energy the prior expects at slot t: sum over the coarsest codes c of p_t(c) e(c),
  where e(c) is the mean speed of the training slots the frozen RQ-VAE gives code c (z-scored), and
- the speech's activity at slot t: the log RMS of its audio (0.2 s),

and the loss subtracts ``weight`` times that correlation. It is differentiable through p_t (teacher
forced, like the token loss); sampling draws from the same distributions, so the sampled motion gets
livelier where the speech is louder, on any speech, with the speech-activity gain at 0.

Shapes: B windows, F frames, T = F / s slots, D depths, N codes, S audio samples.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np
import torch

EPS = 1e-6


@torch.no_grad()
def code_energy(vae, batches: Iterable[np.ndarray], mean: np.ndarray, std: np.ndarray,
                device: torch.device) -> torch.Tensor:
    """(N,) z-scored mean motion speed of the slots whose depth-0 code is c, from batches of
    normalised training windows (each (b, F, P); batches, so a large corpus is never in memory at
    once) and the normaliser's ``mean`` / ``std`` (P,). A code no training slot has gets the mean
    (0): the objective neither pushes towards it nor away."""
    n = vae.cfg.codebook_size
    sums, counts = torch.zeros(n, dtype=torch.float64), torch.zeros(n, dtype=torch.float64)
    for features in batches:
        x = torch.from_numpy(np.asarray(features, np.float32)).to(device)                # (b, F, P)
        codes = vae.encode(x)[..., 0].cpu()                                              # (b, T)
        raw = x.cpu().double() * torch.from_numpy(np.asarray(std, np.float64)) + torch.from_numpy(
            np.asarray(mean, np.float64))                                                # (b, F, P) 6D rotations
        speed = (raw[:, 1:] - raw[:, :-1]).norm(dim=-1)                                  # (b, F - 1)
        speed = torch.cat((speed[:, :1], speed), dim=1)                                  # (b, F)
        per_slot = speed.view(len(x), codes.shape[1], -1).mean(-1)                      # (b, T)
        sums.index_add_(0, codes.reshape(-1), per_slot.reshape(-1))
        counts.index_add_(0, codes.reshape(-1), torch.ones(codes.numel(), dtype=torch.float64))
    seen = counts > 0
    energy = torch.zeros(n, dtype=torch.float64)
    energy[seen] = sums[seen] / counts[seen]
    mu, sd = energy[seen].mean(), energy[seen].std().clamp_min(EPS)
    energy = torch.where(seen, (energy - mu) / sd, torch.zeros_like(energy))
    return energy.float().to(device)


def slot_activity(wav: torch.Tensor, slots: int, smooth: int = 1) -> torch.Tensor:
    """wav (B, S) -> (B, T) log RMS of each slot's samples, averaged over ``smooth`` slots centred
    on it (an even count reaches one slot further back than ahead; edges repeated). Loudness moves at the syllable rate (4-5 per second); a motion
    energy made to follow it slot by slot jitters, while against a smoothed target the correlation
    itself penalises jitter (it adds variance the target does not explain)."""
    b, s = wav.shape
    per = s // slots
    chunks = wav[:, : per * slots].reshape(b, slots, per)
    level = torch.log(chunks.pow(2).mean(-1) + 1e-8)                                     # (B, T)
    if smooth > 1:
        pads = (smooth // 2, (smooth - 1) // 2)  # (back, ahead): T outputs for any count
        level = torch.nn.functional.avg_pool1d(
            torch.nn.functional.pad(level.unsqueeze(1), pads, mode="replicate"), smooth, stride=1).squeeze(1)
    return level


def coupling(logits: torch.Tensor, energy: torch.Tensor, activity: torch.Tensor) -> torch.Tensor:
    """Mean over windows of the correlation over slots between the expected depth-0 code energy
    (from ``logits`` (B, T, D, N)) and ``activity`` (B, T); in [-1, 1]."""
    expected = torch.softmax(logits[:, :, 0].float(), dim=-1) @ energy                  # (B, T)
    e = expected - expected.mean(1, keepdim=True)
    a = activity - activity.mean(1, keepdim=True)
    return ((e * a).sum(1) / (e.norm(dim=1) * a.norm(dim=1) + EPS)).mean()

"""Training of the FGD feature extractor (the autoencoder of models/fgd.py) on a data folder.

It lives with the other training (core/training/trainer.py): models/ holds the network, core/ the loops that
feed it data. ``train_fgd`` is the ``speech-gestures train-fgd`` command: like train-vae and
train-prior it reads the streaming corpus (core/training/corpus.py), so only one batch of windows is in
memory whatever the corpus size, and its feature statistics come from the corpus' streaming pass.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ...errors import InputError
from ...models.checkpoint import save_module
from ...models.config import FGDConfig
from ...models.fgd import FGDAutoencoder, as_windows
from .corpus import Corpus, WindowSource, open_corpus
from ..motion.normalizer import Normalizer
from .trainer import check_epochs

FGD_WINDOW_STEP = 10  # frames between training windows (0.5 s), as the evaluation's windows

# (indices into the training windows) -> those windows (B, F, P) float32, raw features
Batches = Callable[[np.ndarray], torch.Tensor]

log = logging.getLogger(__name__)


def windows_of(features: np.ndarray, frames: int = 64, step: int = FGD_WINDOW_STEP) -> np.ndarray:
    """(N, C) -> (M, frames, C) windows every ``step`` frames."""
    starts = range(0, features.shape[0] - frames + 1, step)
    return np.stack([features[a:a + frames] for a in starts]) if len(starts) else np.zeros((0, frames, features.shape[1]))


def train_fgd(data: str | Path, out: str | Path, epochs: int = 300, seed: int = 0,
              train_fraction: float = 0.85, cache: str | Path | None = None, progress: bool = True) -> Path:
    """Train the FGD feature autoencoder on the training part of ``data`` (mirrored too), read
    from its preprocessed corpus (``cache``: as train-vae's ``--cache``)."""
    check_epochs(epochs)
    return train_fgd_corpus(open_corpus(data, cache, progress=progress), out, epochs, seed, train_fraction)


def train_fgd_corpus(corpus: Corpus, out: str | Path, epochs: int = 300, seed: int = 0,
                     train_fraction: float = 0.85) -> Path:
    """:func:`train_fgd` on an open corpus: windows every FGD_WINDOW_STEP frames of the training
    part (and its mirror image) streamed from the memory maps, one batch at a time."""
    check_epochs(epochs)
    cfg = FGDConfig()
    rows = corpus.windows("train", cfg.window_frames, FGD_WINDOW_STEP, train_fraction, mirror=True)  # (M, 3)
    _check_count(len(rows))
    stats = corpus.normalizer(train_fraction, mirror=True)  # per-feature mean / std of the training frames
    # The autoencoder standardises inside (its mean / std buffers): the windows travel as raw features.
    raw = WindowSource(corpus, Normalizer(np.zeros_like(stats.mean), np.ones_like(stats.std)), cfg.window_frames)

    def batches(idx: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(raw.batch(rows[idx])["features"])  # (B, F, P)

    model = _with_threads(1, lambda: _train(batches, len(rows), torch.from_numpy(stats.mean),
                                            torch.from_numpy(stats.std), cfg, epochs, 1e-3, seed, 32, None))
    save_module(out, "fgd", model, cfg, {"windows": int(len(rows)), "epochs": epochs, "seed": seed})
    return Path(out)


def _check_count(count: int) -> None:
    if count < 2:
        raise InputError(f"Got {count} window(s); the FGD autoencoder needs at least 2.",
                         "Use more or longer motion clips.")


def _with_threads(num_threads: int | None, fn: Callable[[], FGDAutoencoder]) -> FGDAutoencoder:
    """``fn()`` with torch's intra-op threads set to ``num_threads`` (None: as they are), restored after."""
    prev_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        return fn()
    finally:
        torch.set_num_threads(prev_threads)


def train_fgd_autoencoder(windows: np.ndarray, cfg: FGDConfig = FGDConfig(), epochs: int = 50,
                          lr: float = 1e-3, seed: int = 0, batch_size: int = 32,
                          progress: Callable[[int, int, float], None] | None = None,
                          num_threads: int | None = 1) -> FGDAutoencoder:
    """Train the FGD feature extractor as an autoencoder on real motion windows (CPU).

    Deterministic for a given seed: initialisation and shuffling draw from seeded generators inside
    ``torch.random.fork_rng`` (the caller's global RNG state is left as it was).

    Args:
        windows: (M, F, P) float32 real feature windows (F = cfg.window_frames, P = cfg.pose_dim).
        cfg: model configuration.
        epochs: passes over the windows.
        lr: Adam learning rate.
        seed: seed of initialisation and batch order.
        batch_size: windows per step.
        progress: optional ``progress(epoch, epochs, mean_loss)`` called after each epoch (1-based).
        num_threads: torch intra-op threads while training (restored afterwards); None keeps the
            current setting. Default 1: the model is so small that thread start-up and, on a busy
            machine, oversubscription cost far more than they give (docs/performance.md, "Threads").
    Returns:
        the trained model in eval mode.
    """
    w = as_windows(windows, cfg)
    _check_count(w.shape[0])
    x = torch.from_numpy(w)
    flat = x.reshape(-1, cfg.pose_dim)
    return _with_threads(num_threads, lambda: _train(lambda idx: x[idx], x.shape[0], flat.mean(0), flat.std(0), cfg,
                                                     epochs, lr, seed, batch_size, progress))


def _train(batches: Batches, count: int, mean: torch.Tensor, std: torch.Tensor, cfg: FGDConfig, epochs: int,
           lr: float, seed: int, batch_size: int, progress: Callable[[int, int, float], None] | None) -> FGDAutoencoder:
    """The training loop of ``count`` windows, ``batches(indices)`` -> (B, F, P); mean / std (P,)
    the features' statistics the model standardises with."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = FGDAutoencoder(cfg)
        # Standardise per feature; a floor on std keeps near-constant features (e.g. a joint that
        # barely rotates) from being blown up to noise.
        model.mean.copy_(mean)
        model.std.copy_(std.clamp_min(1e-2))
        opt = torch.optim.Adam(model.parameters(), lr=lr)
        gen = torch.Generator().manual_seed(seed)
        model.train()
        for epoch in range(1, epochs + 1):
            order = torch.randperm(count, generator=gen).numpy()
            total, seen = 0.0, 0
            for i in range(0, count, batch_size):
                batch = batches(order[i:i + batch_size])
                loss = model.loss(batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += loss.item() * batch.shape[0]
                seen += batch.shape[0]
            mean_loss = total / seen
            log.debug("FGD autoencoder epoch %d/%d loss %.4f", epoch, epochs, mean_loss)
            if progress is not None:
                progress(epoch, epochs, mean_loss)
    model.eval()
    return model

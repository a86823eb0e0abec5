"""Training of the FGD feature extractor (the autoencoder of models/fgd.py) on a data folder.

It lives with the other training (core/train.py): models/ holds the network, core/ the loops that
feed it data. ``train_fgd`` is the ``speech-gestures train-fgd`` command.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..errors import InputError
from ..models.checkpoint import save_module
from ..models.config import FGDConfig
from ..models.fgd import FGDAutoencoder, as_windows
from .dataset import load_split
from .train import check_epochs

log = logging.getLogger(__name__)


def windows_of(features: np.ndarray, frames: int = 64, step: int = 10) -> np.ndarray:
    """(N, C) -> (M, frames, C) windows every ``step`` frames."""
    starts = range(0, features.shape[0] - frames + 1, step)
    return np.stack([features[a:a + frames] for a in starts]) if len(starts) else np.zeros((0, frames, features.shape[1]))


def train_fgd(data: str | Path, out: str | Path, epochs: int = 300, seed: int = 0,
              train_fraction: float = 0.85) -> Path:
    """Train the FGD feature autoencoder on the training part of ``data`` (mirrored too)."""
    check_epochs(epochs)
    train, _ = load_split(data, train_fraction, mirror=True)
    cfg = FGDConfig()
    windows = np.concatenate([windows_of(c.features, cfg.window_frames) for c in train]).astype(np.float32)
    model = train_fgd_autoencoder(windows, cfg, epochs=epochs, seed=seed)
    save_module(out, "fgd", model, cfg, {"windows": int(len(windows)), "epochs": epochs, "seed": seed})
    return Path(out)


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
            machine, oversubscription cost far more than they give (measured: 8 ms per step with
            one thread, 1 s with two on a loaded 2-core machine).
    Returns:
        the trained model in eval mode.
    """
    w = as_windows(windows, cfg)
    if w.shape[0] < 2:
        raise InputError(f"Got {w.shape[0]} window(s); the FGD autoencoder needs at least 2.",
                         "Use more or longer motion clips.")
    x = torch.from_numpy(w)
    prev_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        model = _train(x, cfg, epochs, lr, seed, batch_size, progress)
    finally:
        torch.set_num_threads(prev_threads)
    return model


def _train(x: torch.Tensor, cfg: FGDConfig, epochs: int, lr: float, seed: int, batch_size: int,
           progress: Callable[[int, int, float], None] | None) -> FGDAutoencoder:
    """The training loop of ``train_fgd_autoencoder``; x (M, F, P)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = FGDAutoencoder(cfg)
        # Standardise per feature; a floor on std keeps near-constant features (e.g. a joint that
        # barely rotates) from being blown up to noise.
        flat = x.reshape(-1, cfg.pose_dim)
        model.mean.copy_(flat.mean(0))
        model.std.copy_(flat.std(0).clamp_min(1e-2))
        opt = torch.optim.Adam(model.parameters(), lr=lr)
        gen = torch.Generator().manual_seed(seed)
        model.train()
        for epoch in range(1, epochs + 1):
            order = torch.randperm(x.shape[0], generator=gen)
            total, count = 0.0, 0
            for i in range(0, x.shape[0], batch_size):
                batch = x[order[i:i + batch_size]]
                loss = model.loss(batch)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += loss.item() * batch.shape[0]
                count += batch.shape[0]
            mean_loss = total / count
            log.debug("FGD autoencoder epoch %d/%d loss %.4f", epoch, epochs, mean_loss)
            if progress is not None:
                progress(epoch, epochs, mean_loss)
    model.eval()
    return model

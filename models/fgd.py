"""Frechet Gesture Distance (FGD): a motion autoencoder whose bottleneck is the feature space.

Yoon et al. 2020 (Trimodal) train a conv autoencoder on pose windows and compute the Frechet
distance between Gaussians fitted to encoder outputs of real and generated windows. This is a
simplified version of their embedding net for our representation: windows of F = 64 frames of
126 features (21 body joints as 6D rotations, 20 fps).

    encoder: (B, F, 126) -> conv k3 -> 3 x [conv k4 stride 2] -> flatten -> linear -> (B, feature_dim)
    decoder: (B, feature_dim) -> linear -> 3 x [transposed conv k4 stride 2] -> conv k3 -> (B, F, 126)

Inputs are standardised with per-feature mean/std of the training windows (stored as buffers, so a
saved model normalises the same way). No batch norm: the encoder must give the same features in
train and eval mode and for a batch of one.

An FGD number is only comparable between runs that use the same trained feature extractor.
"""

from __future__ import annotations

import logging
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..errors import InputError, ModelError
from .config import FGDConfig

log = logging.getLogger(__name__)

__all__ = ["FGDAutoencoder", "as_windows", "encode_windows"]

_DOWNSAMPLINGS = 3  # stride-2 levels: 64 frames -> 8 time steps at the bottleneck


class FGDAutoencoder(nn.Module):
    """Conv autoencoder over (B, F, P) windows; ``encode`` gives the FGD features (B, feature_dim)."""

    def __init__(self, cfg: FGDConfig) -> None:
        super().__init__()
        step = 2 ** _DOWNSAMPLINGS
        if cfg.window_frames % step != 0 or cfg.window_frames < step:
            raise ModelError(f"FGDConfig.window_frames={cfg.window_frames} is not a multiple of {step}.",
                             "Use a window length divisible by 8 (e.g. 64).")
        self.cfg = cfg
        h = cfg.hidden
        self.bottleneck_frames = cfg.window_frames // step
        self.register_buffer("mean", torch.zeros(cfg.pose_dim))
        self.register_buffer("std", torch.ones(cfg.pose_dim))

        enc = [nn.Conv1d(cfg.pose_dim, h, 3, padding=1), nn.LeakyReLU(0.2)]
        for _ in range(_DOWNSAMPLINGS):
            enc += [nn.Conv1d(h, h, 4, stride=2, padding=1), nn.LeakyReLU(0.2)]  # halves time
        self.enc_conv = nn.Sequential(*enc)
        self.enc_fc = nn.Linear(h * self.bottleneck_frames, cfg.feature_dim)

        self.dec_fc = nn.Linear(cfg.feature_dim, h * self.bottleneck_frames)
        dec: list[nn.Module] = []
        for _ in range(_DOWNSAMPLINGS):
            dec += [nn.LeakyReLU(0.2), nn.ConvTranspose1d(h, h, 4, stride=2, padding=1)]  # doubles time
        dec += [nn.LeakyReLU(0.2), nn.Conv1d(h, cfg.pose_dim, 3, padding=1)]
        self.dec_conv = nn.Sequential(*dec)

    def _check(self, x: torch.Tensor) -> None:
        want = (self.cfg.window_frames, self.cfg.pose_dim)
        if x.ndim != 3 or tuple(x.shape[1:]) != want:
            raise InputError(f"FGD input must have shape (B, {want[0]}, {want[1]}), got {tuple(x.shape)}.",
                             "Cut motion into windows of the FGD model's length.")

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """(B, F, P) raw features -> (B, feature_dim) FGD features."""
        self._check(x)
        z = ((x - self.mean) / self.std).transpose(1, 2)  # (B, P, F)
        z = self.enc_conv(z)                              # (B, h, F/8)
        return self.enc_fc(z.flatten(1))                  # (B, feature_dim)

    def decode(self, feat: torch.Tensor) -> torch.Tensor:
        """(B, feature_dim) -> (B, F, P) reconstruction in raw (unnormalised) feature units."""
        z = self.dec_fc(feat).view(feat.shape[0], self.cfg.hidden, self.bottleneck_frames)  # (B, h, F/8)
        z = self.dec_conv(z).transpose(1, 2)                                                # (B, F, P)
        return z * self.std + self.mean

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, F, P) -> (B, F, P) reconstruction."""
        return self.decode(self.encode(x))

    def loss(self, x: torch.Tensor) -> torch.Tensor:
        """L1 reconstruction loss in normalised units, so every feature weighs the same."""
        recon = self.forward(x)
        return F.l1_loss((recon - self.mean) / self.std, (x - self.mean) / self.std)


def as_windows(windows: np.ndarray, cfg: FGDConfig, name: str = "windows") -> np.ndarray:
    w = np.asarray(windows, dtype=np.float32)
    if w.ndim != 3 or w.shape[1:] != (cfg.window_frames, cfg.pose_dim):
        raise InputError(f"{name} must have shape (M, {cfg.window_frames}, {cfg.pose_dim}), got {w.shape}.",
                         "Cut 20 fps body features (core.motion.clip.body_features) into windows.")
    if not np.all(np.isfinite(w)):
        raise InputError(f"{name} contains NaN or infinite values.", "Check the motion data.")
    return w


@torch.no_grad()
def encode_windows(model: FGDAutoencoder, windows: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """(M, F, P) feature windows -> (M, feature_dim) float64 FGD features."""
    w = as_windows(windows, model.cfg)
    was_training = model.training
    model.eval()
    out = [model.encode(torch.from_numpy(w[i:i + batch_size])).double().numpy()
           for i in range(0, w.shape[0], batch_size)]
    model.train(was_training)
    return np.concatenate(out, axis=0)

"""1D convolutional building blocks of the RQ-VAE (paper supplementary table "Block Components").

All blocks work on channel-first sequences ``(B, C, L)`` as ``nn.Conv1d`` expects. They follow the
paper's table (GroupNorm with eps 1e-6, 3-tap convolutions, SiLU/Swish), which is the
taming-transformers VQGAN layout reduced from 2D images to 1D motion.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def num_groups(channels: int, max_groups: int = 32) -> int:
    """The largest group count <= ``max_groups`` that divides ``channels``.

    The paper uses GroupNorm(32, C); tiny test widths (e.g. 8 or 12 channels) need fewer groups.
    """
    for g in range(min(max_groups, channels), 0, -1):
        if channels % g == 0:
            return g
    return 1


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm as in the paper's tables: up to 32 groups, eps 1e-6, affine."""
    return nn.GroupNorm(num_groups(channels), channels, eps=1e-6, affine=True)


class ResnetBlock(nn.Module):
    """Pre-activation residual block: norm -> SiLU -> conv -> norm -> SiLU -> dropout -> conv, + skip.

    ``(B, C_in, L) -> (B, C_out, L)``. When the width changes, the skip path gets a 1x1 conv so the
    residual sum is well defined (the paper's table shows only the equal-width case).
    """

    def __init__(self, in_channels: int, out_channels: int | None = None, dropout: float = 0.0) -> None:
        super().__init__()
        out_channels = in_channels if out_channels is None else out_channels
        self.norm1 = group_norm(in_channels)
        self.conv1 = nn.Conv1d(in_channels, out_channels, kernel_size=3, stride=1, padding=1)
        self.norm2 = group_norm(out_channels)
        self.dropout = nn.Dropout(dropout)
        self.conv2 = nn.Conv1d(out_channels, out_channels, kernel_size=3, stride=1, padding=1)
        self.nin_shortcut = (
            nn.Conv1d(in_channels, out_channels, kernel_size=1) if in_channels != out_channels else nn.Identity()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C_in, L) -> (B, C_out, L)."""
        h = self.conv1(F.silu(self.norm1(x)))
        h = self.conv2(self.dropout(F.silu(self.norm2(h))))
        return self.nin_shortcut(x) + h


class ConvAttnBlock(nn.Module):
    """Single-head self-attention over time with 1x1 convolutions for q, k, v and the output.

    ``(B, C, L) -> (B, C, L)``, residual. Every time step attends to every other one (no mask): the
    RQ-VAE sees the whole window.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = group_norm(channels)
        self.q = nn.Conv1d(channels, channels, kernel_size=1)
        self.k = nn.Conv1d(channels, channels, kernel_size=1)
        self.v = nn.Conv1d(channels, channels, kernel_size=1)
        self.proj_out = nn.Conv1d(channels, channels, kernel_size=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, L) -> (B, C, L)."""
        h = self.norm(x)
        # (B, C, L) -> (B, 1, L, C): one head, time as the sequence axis
        q = self.q(h).transpose(1, 2).unsqueeze(1)
        k = self.k(h).transpose(1, 2).unsqueeze(1)
        v = self.v(h).transpose(1, 2).unsqueeze(1)
        a = F.scaled_dot_product_attention(q, k, v)  # (B, 1, L, C), softmax(q k^T / sqrt(C)) v
        a = a.squeeze(1).transpose(1, 2)  # (B, C, L)
        return x + self.proj_out(a)


class Downsample(nn.Module):
    """Halve the time axis with a stride-2, 3-tap convolution: ``(B, C, L) -> (B, C, ceil(L / 2))``.

    Padding 1 keeps it exact for even L (64 -> 32 -> 16), so every F divisible by 4 gives T = F / 4.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(channels, channels, kernel_size=3, stride=2, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, L) -> (B, C, ceil(L / 2))."""
        return self.conv(x)


class Upsample(nn.Module):
    """Double the time axis: nearest-neighbour repeat, then a 3-tap convolution.

    ``(B, C, L) -> (B, C, 2L)``. Nearest + conv (the paper's table lists a Conv1d inside Upsample)
    avoids the checkerboard artefacts of a transposed convolution.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(channels, channels, kernel_size=3, stride=1, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, L) -> (B, C, 2L)."""
        return self.conv(F.interpolate(x, scale_factor=2.0, mode="nearest"))

"""Speech condition encoders: raw waveform -> (B, F, 32) and per-frame word ids -> (B, F, 32).

Both follow the supplementary "Transformer Architecture" table. Their outputs are concatenated by
``RQTransformer.condition`` into the (B, F, 64) condition of one window.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import InputError, ModelError
from .config import PriorConfig


class AudioEncoder(nn.Module):
    """Raw 16 kHz waveform -> per-frame audio features.

    With the paper's numbers 51200 samples (3.2 s) give exactly 64 frames (strides 4*5*6*7 = 840
    samples per frame, the 1600-sample padding of the first conv makes up the kernel overhang). For
    another window length the conv output is linearly interpolated to ``cfg.frames``.
    """

    def __init__(self, cfg: PriorConfig) -> None:
        super().__init__()
        self.frames = cfg.frames
        out = cfg.audio_features
        self.feat_extractor = nn.Sequential(
            nn.Conv1d(1, 16, 15, stride=4, padding=1600),
            nn.BatchNorm1d(16),
            nn.LeakyReLU(0.3),
            nn.Conv1d(16, 32, 15, stride=5),
            nn.BatchNorm1d(32),
            nn.LeakyReLU(0.3),
            nn.Conv1d(32, 64, 15, stride=6, padding=2),
            nn.BatchNorm1d(64),
            nn.LeakyReLU(0.3),
            nn.Conv1d(64, out, 15, stride=7, padding=2),
        )

    def forward(self, wav: Tensor) -> Tensor:
        """wav (B, S) float -> (B, F, audio_features)."""
        if wav.dim() != 2:
            raise InputError(f"audio batch must be (B, S), got shape {tuple(wav.shape)}",
                             "pass one mono waveform per row")
        x = self.feat_extractor(wav.unsqueeze(1))  # (B, 32, F')
        if x.shape[-1] != self.frames:
            x = F.interpolate(x, size=self.frames, mode="linear", align_corners=False)
        return x.transpose(1, 2)  # (B, F, 32)


class CausalConv1d(nn.Conv1d):
    """A dilated conv whose output at step i sees inputs <= i only: ``(B, C_in, L) -> (B, C_out, L)``.

    Bai et al. pad both sides and drop ("chomp") the last outputs; padding on the left alone gives
    the same values without computing the dropped ones, and taps that reach back past the start of
    the sequence (only padding there) are left out.
    """

    def __init__(self, n_in: int, n_out: int, kernel: int, dilation: int) -> None:
        super().__init__(n_in, n_out, kernel, dilation=dilation)

    def forward(self, x: Tensor) -> Tensor:
        k, d, length = self.kernel_size[0], self.dilation[0], x.shape[-1]
        first = max(0, k - 1 - (length - 1) // d)  # tap i looks (k - 1 - i) * d steps back
        pad = (k - 1 - first) * d
        return F.conv1d(F.pad(x, (pad, 0)), self.weight[..., first:], self.bias, dilation=d)


class TemporalBlock(nn.Module):
    """Bai et al. (2018) TCN block: two causal dilated convs with ReLU and dropout, plus a residual."""

    def __init__(self, n_in: int, n_out: int, kernel: int, dilation: int, dropout: float) -> None:
        super().__init__()
        # Identity at 1 and 5 (once Bai's Chomp1d) keeps the parameter names of saved checkpoints.
        self.net = nn.Sequential(
            CausalConv1d(n_in, n_out, kernel, dilation),
            nn.Identity(),
            nn.ReLU(),
            nn.Dropout(dropout),
            CausalConv1d(n_out, n_out, kernel, dilation),
            nn.Identity(),
            nn.ReLU(),
            nn.Dropout(dropout),
        )
        # 1x1 conv only where the residual has to change width.
        self.downsample = nn.Conv1d(n_in, n_out, 1) if n_in != n_out else None
        self.relu = nn.ReLU()

    def forward(self, x: Tensor) -> Tensor:
        """x (B, C_in, F) -> (B, C_out, F)."""
        res = x if self.downsample is None else self.downsample(x)
        return self.relu(self.net(x) + res)


class TextEncoder(nn.Module):
    """Per-frame word ids -> word vectors (FastText, fine-tuned) -> TCN -> per-frame text features."""

    def __init__(self, cfg: PriorConfig) -> None:
        super().__init__()
        # Index 0 is the padding word (silence); it stays a zero vector and gets no gradient.
        self.embedding = nn.Embedding(cfg.vocab_size, cfg.word_dim, padding_idx=0)
        blocks = []
        self.word_starts = cfg.word_starts
        for i in range(cfg.tcn_blocks):
            n_in = (cfg.word_dim + int(cfg.word_starts)) if i == 0 else cfg.tcn_channels
            blocks.append(TemporalBlock(n_in, cfg.tcn_channels, cfg.tcn_kernel, 2 ** i, cfg.dropout))
        self.tcn = nn.Sequential(*blocks)
        self.decoder = nn.Linear(cfg.tcn_channels, cfg.text_features)
        self.drop = nn.Dropout(cfg.dropout)

    @torch.no_grad()
    def set_word_vectors(self, matrix: np.ndarray | Tensor) -> None:
        """Initialise the embedding from a (V, word_dim) matrix (row i = vocabulary index i)."""
        m = torch.as_tensor(np.asarray(matrix), dtype=self.embedding.weight.dtype)
        if tuple(m.shape) != tuple(self.embedding.weight.shape):
            raise ModelError(
                f"word vector matrix has shape {tuple(m.shape)}, the text encoder expects "
                f"{tuple(self.embedding.weight.shape)}",
                "build the model with vocab_size = len(vocabulary) and word_dim = the vector size")
        self.embedding.weight.copy_(m)
        self.embedding.weight[0].zero_()  # keep silence a zero vector whatever row 0 held

    def forward(self, word_ids: Tensor, starts: Tensor | None = None) -> Tensor:
        """word_ids (B, F) long, starts (B, F) 0/1 where a word starts (with ``cfg.word_starts``,
        else None) -> (B, F, text_features)."""
        x = self.embedding(word_ids).transpose(1, 2)  # (B, word_dim, F)
        if self.word_starts:
            x = torch.cat((x, starts.to(x.dtype).unsqueeze(1)), dim=1)  # (B, word_dim + 1, F)
        x = self.tcn(x).transpose(1, 2)  # (B, F, tcn_channels)
        return self.drop(self.decoder(x))  # (B, F, text_features)

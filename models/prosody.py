"""Prosody features per condition frame, beside the raw-waveform encoder (beyond the paper).

The raw-waveform conv encoder learns from 3.2 s windows of one minute of speech; it barely tells
speech from silence. EMAGE feeds onset strength and amplitude explicitly; so do we, computed from
the same waveform inside the model (so every caller, training or the engine, gets them alike):

- ``rms``: log RMS energy of each frame's samples (speech activity and loudness);
- ``onset``: onset strength, the positive spectral flux of a log-mel spectrogram (syllable and
  word onsets, where beat gestures land).

Each is a (B, F) track at the condition rate (20 fps, 800 samples a frame), standardised with fixed
constants (not per window: silence must stay silent), then a small conv over time projects the
tracks to ``cfg.prosody_features`` channels. ``cfg.prosody = ()`` (the paper's model) builds none.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import ModelError
from .config import PriorConfig

PROSODY_TRACKS = ("rms", "onset")
_N_FFT, _N_MELS = 512, 40
# Fixed standardisation (measured on BEAT2 speech, 16 kHz float in [-1, 1]): log RMS of speech is
# about -3.5 +- 1.5, of silence below -7; log1p onset flux about 1 +- 1.
_RMS_MEAN, _RMS_STD = -4.5, 2.0
_ONSET_MEAN, _ONSET_STD = 1.0, 1.0


def _mel_matrix(sample_rate: int) -> np.ndarray:
    """(n_mels, n_fft / 2 + 1) triangular mel filterbank (HTK mel scale)."""
    def hz_to_mel(f):
        return 2595.0 * np.log10(1.0 + f / 700.0)

    def mel_to_hz(m):
        return 700.0 * (10.0 ** (m / 2595.0) - 1.0)

    freqs = np.linspace(0, sample_rate / 2, _N_FFT // 2 + 1)
    edges = mel_to_hz(np.linspace(hz_to_mel(60.0), hz_to_mel(sample_rate / 2 * 0.95), _N_MELS + 2))
    lower, centre, upper = edges[:-2, None], edges[1:-1, None], edges[2:, None]
    up = (freqs[None] - lower) / (centre - lower)
    down = (upper - freqs[None]) / (upper - centre)
    return np.maximum(0.0, np.minimum(up, down)).astype(np.float32)


class ProsodyFeatures(nn.Module):
    """wav (B, S) -> (B, F, prosody_features): the tracks of ``cfg.prosody``, projected."""

    def __init__(self, cfg: PriorConfig) -> None:
        super().__init__()
        unknown = [t for t in cfg.prosody if t not in PROSODY_TRACKS]
        if unknown or not cfg.prosody:
            raise ModelError(f"Unknown or no prosody tracks {list(cfg.prosody)}; known: {list(PROSODY_TRACKS)}.",
                             "Set the prior config's prosody to a subset of those, or () for none.")
        self.tracks = tuple(cfg.prosody)
        self.frames = cfg.frames
        self.register_buffer("mel", torch.from_numpy(_mel_matrix(cfg.sample_rate)), persistent=False)
        self.register_buffer("window", torch.hann_window(_N_FFT), persistent=False)
        # A conv over time (kernel 5 = 0.25 s) so a frame sees the onsets around it.
        self.proj = nn.Sequential(nn.Conv1d(len(self.tracks), cfg.prosody_features, 5, padding=2), nn.LeakyReLU(0.2),
                                  nn.Conv1d(cfg.prosody_features, cfg.prosody_features, 5, padding=2))

    def tracks_of(self, wav: Tensor) -> Tensor:
        """wav (B, S) -> (B, len(tracks), F) standardised tracks."""
        b, s = wav.shape
        hop = s // self.frames  # samples per condition frame (800 for 3.2 s at 16 kHz)
        frames = wav[:, : hop * self.frames].reshape(b, self.frames, hop)  # (B, F, hop)
        out = []
        for name in self.tracks:
            if name == "rms":
                rms = frames.pow(2).mean(-1).add(1e-8).sqrt()  # (B, F)
                out.append((rms.log() - _RMS_MEAN) / _RMS_STD)
            else:  # onset: positive flux of log-mel between STFT frames, pooled per condition frame
                spec = torch.stft(wav, _N_FFT, hop_length=hop // 2, window=self.window, center=True,
                                  return_complex=True).abs().pow(2)  # (B, n_fft/2+1, T')
                logmel = torch.log1p(100.0 * torch.matmul(self.mel, spec))  # (B, n_mels, T')
                flux = F.relu(logmel[:, :, 1:] - logmel[:, :, :-1]).mean(1)  # (B, T' - 1)
                flux = F.adaptive_max_pool1d(flux.unsqueeze(1), self.frames).squeeze(1)  # (B, F)
                out.append((torch.log1p(10.0 * flux) - _ONSET_MEAN) / _ONSET_STD)
        return torch.stack(out, 1)  # (B, P, F)

    def forward(self, wav: Tensor) -> Tensor:
        """wav (B, S) float -> (B, F, prosody_features)."""
        return self.proj(self.tracks_of(wav)).transpose(1, 2)


"""A tiny RQ-Transformer prior and its inputs for the tests of models/ (tests/models/conftest.py has
the fixtures built from it): the config, a seeded model, a seeded batch, random locked tokens."""

from __future__ import annotations

import torch

from speech_gestures.models.config import PriorConfig
from speech_gestures.models.rq_transformer import RQTransformer

# 16 frames = 0.8 s at 20 fps -> 12800 samples at 16 kHz; the audio conv output is interpolated.
TINY = PriorConfig(codebook_size=16, depth=3, slots=4, frames=16, audio_features=8, vocab_size=20,
                   word_dim=12, tcn_channels=16, tcn_blocks=2, text_features=8, width=32, heads=2,
                   temporal_layers=2, depth_layers=1, dropout=0.1)
SAMPLES = 12800

# The sizes of a small prior on the paper's 64-frame windows: PriorConfig(**SMALL, ...).
SMALL = dict(width=64, heads=4, temporal_layers=1, depth_layers=1, tcn_blocks=2, tcn_channels=32)


def tiny_model(seed: int = 0) -> RQTransformer:
    torch.manual_seed(seed)
    return RQTransformer(TINY).eval()


def tiny_batch(b: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    wav = torch.randn(b, SAMPLES, generator=g) * 0.1
    ids = torch.randint(0, TINY.vocab_size, (b, TINY.frames), generator=g)
    codes = torch.randint(0, TINY.codebook_size, (b, TINY.slots, TINY.depth), generator=g)
    return wav, ids, codes


def random_locked(b: int, seed: int, fraction: float = 0.3) -> torch.Tensor:
    g = torch.Generator().manual_seed(100 + seed)
    codes = torch.randint(0, TINY.codebook_size, (b, TINY.slots, TINY.depth), generator=g)
    keep = torch.rand(codes.shape, generator=g) < fraction
    return torch.where(keep, codes, torch.full_like(codes, -1))

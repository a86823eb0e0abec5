"""Feature normalisation: per-feature mean / std of the training frames (the RQ-VAE works on
normalised 6D body features); fitted by training, stored in a model folder, used by generation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np


@dataclass
class Normalizer:
    """Per-feature mean / std of the training frames; the RQ-VAE works on normalised features."""

    mean: np.ndarray  # (126,)
    std: np.ndarray   # (126,)

    @classmethod
    def fit(cls, clips: Iterable) -> "Normalizer":
        """From training clips (anything with ``.features`` (N, 126))."""
        x = np.concatenate([c.features for c in clips]).astype(np.float64)
        # Floor the std: some 6D components of near-static joints barely move.
        return cls(x.mean(0).astype(np.float32), np.maximum(x.std(0), 1e-2).astype(np.float32))

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)

    def denormalize(self, x: np.ndarray) -> np.ndarray:
        return (x * self.std + self.mean).astype(np.float32)

    def to_json(self) -> dict:
        """JSON-able form; read back, validated, by core.generation.model_folder.load_normalizer."""
        return {"mean": self.mean.tolist(), "std": self.std.tolist()}

"""Reading the parts of a model folder into ready-to-use objects (the core side of models/checkpoint.py).

A model folder holds ``rqvae.*``, ``prior.*`` (safetensors weights + JSON config each),
``vocab.json`` and ``normalization.json`` (models/checkpoint.py writes and reads the files). This
module pairs them with the core types that are not networks (the feature normaliser, the
vocabulary), so generation, training and evaluation load a folder the same way.
"""

from __future__ import annotations

from pathlib import Path

from ..models.checkpoint import load_json, load_module
from ..models.rqvae import RQVAE
from .dataset import Normalizer


def load_vae(folder: str | Path) -> tuple[RQVAE, Normalizer]:
    """The folder's RQ-VAE (eval mode) and the feature normalisation it was trained with."""
    model, _ = load_module(folder, "rqvae", RQVAE)
    model.eval()
    return model, Normalizer.from_json(load_json(folder, "normalization.json"))

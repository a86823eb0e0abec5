"""Reading the parts of a model folder into ready-to-use objects (the core side of models/checkpoint.py).

A model folder holds ``rqvae.*``, ``prior.*`` (safetensors weights + JSON config each),
``vocab.json`` and ``normalization.json`` (models/checkpoint.py writes and reads the files). This
module pairs them with the core types that are not networks (the feature normaliser, the
vocabulary), so generation, training and evaluation load a folder the same way, and checks that the
parts fit together: statistics finite and of the VAE's width, a vocabulary the prior can embed, a
prior whose codes are the VAE's, and a prior trained on this very VAE (:func:`vae_fingerprint`).
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import numpy as np

from ...errors import InputError, ModelError
from ...models.checkpoint import REINSTALL, load_module, read_json
from ...models.rq_transformer import RQTransformer
from ...models.rqvae import RQVAE
from ..motion.normalizer import Normalizer
from ..speech.vocab import Vocabulary

log = logging.getLogger(__name__)

RETRAIN_PRIOR = ("Train the prior again on this RQ-VAE (speech-gestures train-prior --model FOLDER), "
                 "or reinstall / re-download the model folder.")


def load_normalizer(folder: str | Path, pose_dim: int) -> Normalizer:
    """``normalization.json``: finite mean and positive finite std, ``pose_dim`` values each."""
    path = Path(folder) / "normalization.json"
    d = read_json(path)
    if not isinstance(d, dict):
        raise ModelError(f"{path} is damaged: it is not an object with 'mean' and 'std'.", REINSTALL)
    stats = {}
    for key in ("mean", "std"):
        try:
            v = np.asarray(d.get(key), dtype=np.float64)
        except (TypeError, ValueError):
            v = np.zeros(0)
        if v.ndim != 1 or len(v) != pose_dim:
            raise ModelError(f"{path} is damaged: '{key}' has {v.size if v.ndim else 0} values, "
                             f"the RQ-VAE needs {pose_dim}.", REINSTALL)
        bad = ~np.isfinite(v) if key == "mean" else ~(np.isfinite(v) & (v > 0))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ModelError(f"{path} is damaged: '{key}' holds {int(bad.sum())} unusable value(s) "
                             f"(feature {i} is {v[i]!r}; {'finite' if key == 'mean' else 'finite and > 0'} needed).",
                             REINSTALL)
        stats[key] = v.astype(np.float32)
    return Normalizer(stats["mean"], stats["std"])


def load_vae(folder: str | Path) -> tuple[RQVAE, Normalizer]:
    """The folder's RQ-VAE (eval mode) and the feature normalisation it was trained with."""
    model, _ = load_module(folder, "rqvae", RQVAE)
    model.eval()
    return model, load_normalizer(folder, model.cfg.pose_dim)


def vae_fingerprint(folder: str | Path) -> str:
    """SHA-256 of what decides the RQ-VAE's tokens: its weights file, its config and the feature
    normalisation. A prior records it at training; a different one means retrained VAE."""
    folder = Path(folder)
    h = hashlib.sha256()
    h.update((folder / "rqvae.safetensors").read_bytes())
    for name, key in (("rqvae.json", "config"), ("normalization.json", None)):
        d = read_json(folder / name)
        h.update(json.dumps(d[key] if key else d, sort_keys=True).encode())
    return h.hexdigest()


def check_prior_vae(folder: str | Path, recorded: str | None) -> None:
    """The prior of ``folder`` (whose JSON recorded ``recorded``) was trained on the folder's RQ-VAE."""
    if recorded is None:  # written before the fingerprint was recorded: nothing to compare
        log.debug("prior.json in %s records no RQ-VAE fingerprint; not checked", folder)
        return
    if recorded != vae_fingerprint(folder):
        raise ModelError(f"The prior in {folder} (prior.json, prior.safetensors) was trained on another RQ-VAE "
                         "than rqvae.safetensors / normalization.json: the VAE was retrained after the prior.",
                         RETRAIN_PRIOR)


def load_vocab(folder: str | Path) -> Vocabulary:
    path = Path(folder) / "vocab.json"
    try:
        vocab = Vocabulary.from_json(read_json(path))
    except InputError as e:
        raise ModelError(f"{path} is damaged: {e.message}", REINSTALL) from None
    if not all(isinstance(w, str) for w in vocab.words):
        raise ModelError(f"{path} is damaged: its words are not all strings.", REINSTALL)
    return vocab


def load_prior(folder: str | Path, vae: RQVAE) -> tuple[RQTransformer, Vocabulary]:
    """The folder's RQ-Transformer (eval mode) and vocabulary, checked against ``vae``."""
    folder = Path(folder)
    prior, meta = load_module(folder, "prior", RQTransformer)
    prior.eval()
    p, v = prior.cfg, vae.cfg
    want = {"codebook_size": v.codebook_size, "depth": v.depth, "slots": v.window_frames // v.downsample,
            "frames": v.window_frames}
    wrong = [f"{k}={getattr(p, k)} (RQ-VAE: {n})" for k, n in want.items() if getattr(p, k) != n]
    if wrong:
        raise ModelError(f"prior.json in {folder} does not fit its RQ-VAE: {', '.join(wrong)}.", RETRAIN_PRIOR)
    check_prior_vae(folder, meta.get("vae"))
    vocab = load_vocab(folder)
    if len(vocab) != p.vocab_size:
        raise ModelError(f"{folder / 'vocab.json'} has {len(vocab)} words, but the prior embeds {p.vocab_size}: "
                         "they come from different trainings.", REINSTALL)
    return prior, vocab

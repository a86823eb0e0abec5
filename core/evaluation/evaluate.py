"""``speech-gestures evaluate`` / ``train-fgd``: objective metrics on the validation part of a data folder.

Two groups, as the paper's ablation table:
- VAE reconstruction: the RQ-VAE encodes and decodes the real validation windows (L1 on normalised
  features, FGD, codebook usage per depth).
- Transformer inference: the full model generates K takes for the validation speech (FGD against the
  real windows, diversity, beat consistency, wrist speed relative to the real motion).

FGD uses a feature autoencoder trained here on the data at hand (``train-fgd``), so its values are
NOT comparable with published FGD numbers, which use extractors trained on TED / Trinity.

The data is read from its streaming corpus (core/training/corpus.py, as training reads it, the same
validation part: BEAT2's split file when there is one, else the end of each take): one validation
clip is in memory at a time, and of the windows only their FGD features are kept.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

from ...models.checkpoint import load_module
from ...models.fgd import FGDAutoencoder, encode_windows
from ..training.corpus import open_corpus
from ...errors import DataError
from ...sampling_settings import SamplingSettings
from ..generation.generator import Generator
from .metrics import (frechet_distance, beat_consistency, codebook_usage, diversity, reconstruction_l1, wrist_speed_ratio)
from ..motion.clip import features_to_poses
from ..motion.rotations import matrix_to_6d, quat_to_matrix
from ..motion.skeleton import joint_positions
from ..training.fgd_trainer import train_fgd_corpus, windows_of
from ..motion.windows import MODEL_FPS

log = logging.getLogger(__name__)

FGD_NOTE = ("FGD uses a feature autoencoder trained on this data folder; it is not comparable with "
            "published FGD values.")
DIVERSITY_SEGMENT = 32  # frames (1.6 s at 20 fps): validation parts are short, 64-frame segments give too few pairs


def _joints(features: np.ndarray) -> np.ndarray:
    """(N, 126) 6D body features -> (N, 55, 3) joint positions (root fixed at rest)."""
    return joint_positions(features_to_poses(features))


def evaluate(model_dir: str | Path, data: str | Path, settings: SamplingSettings = SamplingSettings(candidates=5),
             fgd_dir: str | Path | None = None, train_fraction: float = 0.85,
             cache: str | Path | None = None) -> dict:
    gen = Generator(model_dir)
    candidates, seed = settings.candidates, settings.seed
    corpus = open_corpus(data, cache, progress=False)
    val = [r for r in corpus.ranges("val", train_fraction) if r[2] - r[1] >= 64]  # (take, first, end)
    if not val:  # checked before an FGD model is trained for nothing
        raise DataError(f"No validation part in {data} is 3.2 s (64 frames) long, so there is nothing to evaluate.",
                        "Lower --train-fraction (the last part of each take validates; with a split file, its "
                        "val takes) or use longer takes.")
    fgd_dir = Path(fgd_dir) if fgd_dir else Path(model_dir) / "fgd"
    if not (fgd_dir / "fgd.json").is_file():
        log.info("no FGD autoencoder in %s: training one on %s", fgd_dir, data)
        train_fgd_corpus(corpus, fgd_dir, seed=seed, train_fraction=train_fraction)
    fgd_model, _ = load_module(fgd_dir, "fgd", FGDAutoencoder)
    fgd_model.eval()

    # FGD features (M, feature_dim) of the real, reconstructed and generated windows, per clip.
    real_z, recon_z, gen_z = [], [], []
    l1s, codes_all, bc_gen, bc_real, div_gen, div_between, speed = [], [], [], [], [], [], []
    for take, first, end in val:
        clip = corpus.clip(take, first, end)
        real_w = windows_of(clip.features)
        real_z.append(encode_windows(fgd_model, real_w))
        # -- VAE reconstruction of the real windows (normalised features, as the training loss)
        xn = torch.from_numpy(gen.norm.normalize(real_w))
        with torch.no_grad():
            out = gen.vae(xn)
        l1s.append(reconstruction_l1(out.recon.numpy(), xn.numpy()))
        codes_all.append(out.codes.reshape(-1, out.codes.shape[-1]).numpy())
        recon_z.append(encode_windows(fgd_model, gen.norm.denormalize(out.recon.numpy())))
        # -- Transformer inference on the validation speech
        takes = gen.generate(clip.wav, clip.words, settings, fps=MODEL_FPS, num_frames=clip.num_frames)
        real_joints = _joints(clip.features)
        bc_real.append(beat_consistency(real_joints, clip.wav, MODEL_FPS))
        feats = []
        for k in range(candidates):
            f = matrix_to_6d(quat_to_matrix(takes.quats[k].astype(np.float64))).reshape(-1, 126).astype(np.float32)
            feats.append(f)
            gen_z.append(encode_windows(fgd_model, windows_of(f)))
            joints = _joints(f)
            bc_gen.append(beat_consistency(joints, clip.wav, MODEL_FPS))
            div_gen.append(diversity(joints.reshape(len(joints), -1), DIVERSITY_SEGMENT))
            speed.append(wrist_speed_ratio(joints, real_joints, MODEL_FPS))
        # Mean L1 between the joint positions of different takes for the same speech.
        jj = [_joints(f).reshape(len(f), -1) for f in feats]
        div_between += [float(np.abs(jj[a] - jj[b]).mean()) for a in range(candidates) for b in range(a + 1, candidates)]

    real, recon, gen_all = (np.concatenate(z) for z in (real_z, recon_z, gen_z))
    usage, perplexity = codebook_usage(np.concatenate(codes_all), gen.vae.cfg.codebook_size)
    result = {
        "model": gen.id, "data": str(data), "validation_windows": int(len(real)), "candidates": candidates,
        "top_k": settings.top_k, "temperature": settings.temperature, "seed": seed, "note": FGD_NOTE,
        "vae": {"l1": float(np.mean(l1s)), "fgd": frechet_distance(real, recon),
                "codebook_usage": usage.tolist(), "codebook_perplexity": perplexity.tolist()},
        "inference": {"fgd": frechet_distance(real, gen_all), "diversity": float(np.mean(div_gen)),
                      "diversity_between_takes": float(np.mean(div_between)) if div_between else 0.0,
                      "beat_consistency": float(np.mean(bc_gen)), "beat_consistency_real": float(np.mean(bc_real)),
                      "wrist_speed_ratio": float(np.mean(speed))},
    }
    return result


def format_table(r: dict) -> str:
    v, i = r["vae"], r["inference"]
    usage = " / ".join(f"{u:.2f}" for u in v["codebook_usage"])
    lines = [
        f"model {r['model']}  ({r['validation_windows']} validation windows, {r['candidates']} takes, top-k {r['top_k']})",
        "| VAE FGD | VAE L1 | codebook usage per depth | Inf. FGD | Diversity | Div. between takes | Beat (real) | Wrist speed / real |",
        "|---|---|---|---|---|---|---|---|",
        f"| {v['fgd']:.3f} | {v['l1']:.3f} | {usage} | {i['fgd']:.3f} | {i['diversity']:.3f} | "
        f"{i['diversity_between_takes']:.3f} | {i['beat_consistency']:.3f} ({i['beat_consistency_real']:.3f}) | "
        f"{i['wrist_speed_ratio']:.2f} |",
        r["note"],
    ]
    return "\n".join(lines)


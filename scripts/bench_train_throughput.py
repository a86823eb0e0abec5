"""Benchmark (not a test): training throughput in windows per second of one process, paper sizes.

    PYTHONPATH=... .venv/bin/python scripts/bench_train_throughput.py [--threads 1] [--batch 32] [--steps 5]

Real windows of the BEAT2 clip read from the streaming corpus (cache in a temporary folder); the
RQ-VAE and the RQ-Transformer at their default (paper) sizes; one warm-up step, then ``--steps``
timed optimizer steps each. Prints windows / s per stage and the time one epoch of BEAT2
(about 60 h, window step 10 frames, mirrored: ~864k windows) would take in one such process.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from speech_gestures.core.training.corpus import WindowSource, open_corpus
from speech_gestures.core.speech.vocab import build_vocabulary
from speech_gestures.models.config import PriorConfig, RQVAEConfig
from speech_gestures.models.rq_transformer import RQTransformer
from speech_gestures.models.rqvae import RQVAE

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "beat2"
BEAT2_WINDOWS = int(60 * 3600 * 20 / 10 * 2)  # 60 h at 20 fps, a window every 10 frames, mirrored


def _rate(step, batches: list, warmup: int = 1) -> float:
    for b in batches[:warmup]:
        step(*b)
    t0 = time.perf_counter()
    for b in batches[warmup:]:
        step(*b)
    return sum(len(b[0]) for b in batches[warmup:]) / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=5)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        corpus = open_corpus(SHARED, Path(tmp) / "cache", progress=False)
        rows = corpus.windows("train", 64, 10, 0.85, mirror=True)
        vocab = build_vocabulary(corpus.sentences(0.85, False))
        src = WindowSource(corpus, corpus.normalizer(0.85, True), 64, audio=True, vocab=vocab)
        rng = np.random.default_rng(0)
        picks = [rows[rng.choice(len(rows), a.batch)] for _ in range(a.steps + 1)]
        batches = [src.batch(p) for p in picks]
    vae = RQVAE(RQVAEConfig())
    opt = torch.optim.AdamW(vae.parameters(), lr=5e-4)

    def vae_step(x):
        opt.zero_grad()
        vae(x).loss.backward()
        opt.step()

    vae_rate = _rate(vae_step, [(torch.from_numpy(b["features"]),) for b in batches])
    vae.eval()
    with torch.no_grad():
        codes = [vae.encode(torch.from_numpy(b["features"])) for b in batches]
    prior = RQTransformer(PriorConfig(vocab_size=len(vocab)))
    popt = torch.optim.AdamW(prior.parameters(), lr=5e-4)

    def prior_step(wav, ids, c):
        popt.zero_grad()
        prior.loss(prior.condition(wav, ids), c).backward()
        popt.step()

    prior_rate = _rate(prior_step, [(torch.from_numpy(b["wav"]), torch.from_numpy(b["ids"]), c)
                                    for b, c in zip(batches, codes)])
    for name, rate in (("RQ-VAE", vae_rate), ("RQ-Transformer", prior_rate)):
        print(f"{name:15s} {rate:7.1f} windows/s (1 process, {a.threads} thread(s), batch {a.batch}); "
              f"one BEAT2 epoch (~{BEAT2_WINDOWS / 1e3:.0f}k windows) {BEAT2_WINDOWS / rate / 3600:6.1f} h")


if __name__ == "__main__":
    main()

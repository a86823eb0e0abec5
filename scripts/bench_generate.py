"""Benchmark: generation and reroll times, each against a matmul baseline measured in the same run.

This machine is shared and noisy, so every figure is a median of interleaved runs and is printed as a
ratio to a baseline timed in the same run:

- matmul baseline: 100 GFLOP of one-thread float32 1024 x 1024 matmuls (the machine's compute speed);
- FLOP limit of a generation: its FLOP count (torch.utils.flop_counter: matmuls, convolutions,
  attention) done at the baseline's speed, i.e. what it would take with no overhead at all;
- the bundled default model, 60 s x 5 takes warm, with the KV cache and without (the uncached
  reference gives the same tokens, by the tests);
- the paper-size model (PriorConfig defaults, random init, saved into a temporary folder beside the
  bundled RQ-VAE, vocabulary and normalisation), 60 s x 5 takes warm;
- a one-slot reroll through the engine protocol (a real child process), for slots across the clip.

    .venv/bin/python scripts/bench_generate.py [--repeats 3] [--reroll-repeats 2] [--no-reroll]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode, register_flop_formula, sdpa_flop_count

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.engine.client import EngineClient
from speech_gestures.core.generation.generator import DEFAULT_MODEL, Generator
from speech_gestures.core.generation.model_folder import load_vocab
from speech_gestures.sampling_settings import SamplingSettings
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.models.checkpoint import save_module
from speech_gestures.models.config import PriorConfig
from speech_gestures.models.rq_transformer import RQTransformer

ROOT = Path(__file__).resolve().parents[1]
SPEECH = ROOT.parent / "shared" / "data" / "beat2" / "2_scott_0_2_2"
MATMUL_N = 1024
MATMUL_GFLOP = 100.0


@register_flop_formula(torch.ops.aten._scaled_dot_product_flash_attention_for_cpu)
def _cpu_sdpa_flops(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    # The flop counter knows the CUDA attention kernels only; count the CPU one the same way.
    return sdpa_flop_count(query_shape, key_shape, value_shape)


def matmul_seconds(gflop: float = MATMUL_GFLOP, n: int = MATMUL_N) -> float:
    """Seconds for ``gflop`` GFLOP of (n x n) @ (n x n) float32 matmuls on the current torch threads."""
    a, b, out = torch.randn(n, n), torch.randn(n, n), torch.empty(n, n)
    count = max(1, round(gflop * 1e9 / (2 * n ** 3)))
    torch.mm(a, b, out=out)  # warm-up
    t = time.perf_counter()
    for _ in range(count):
        torch.mm(a, b, out=out)
    return (time.perf_counter() - t) * gflop * 1e9 / (count * 2 * n ** 3)


def paper_size_folder(tmp: Path) -> Path:
    """A model folder with a random-init paper-size prior beside the bundled RQ-VAE and vocabulary."""
    folder = tmp / "paper_size"
    folder.mkdir()
    for name in ("rqvae.json", "rqvae.safetensors", "vocab.json", "normalization.json"):
        shutil.copy(DEFAULT_MODEL / name, folder / name)
    # The paper's sizes, with as many word rows as the bundled vocabulary (a model folder's prior
    # must embed its vocab.json; the rows are a lookup, no FLOPs).
    cfg = PriorConfig(vocab_size=len(load_vocab(DEFAULT_MODEL)))
    torch.manual_seed(0)
    save_module(folder, "prior", RQTransformer(cfg), cfg)
    return folder


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--candidates", type=int, default=5)
    p.add_argument("--beat-choices", type=int, default=SamplingSettings.beat_choices,
                   help="beat search samples per window (default: the product's default; 1 = off)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--reroll-repeats", type=int, default=2, help="rounds over the reroll slots")
    p.add_argument("--no-reroll", action="store_true")
    p.add_argument("--no-uncached", action="store_true", help="skip the bundled model's uncached runs")
    a = p.parse_args()
    torch.set_num_threads(1)
    wav = load_audio(SPEECH.with_suffix(".wav"))[: int(a.seconds * 16000)]
    words = [w for w in load_transcript(SPEECH.with_suffix(".TextGrid")) if w.start < a.seconds]
    seconds = len(wav) / 16000
    tmp = Path(tempfile.mkdtemp(prefix="bench_generate_"))
    try:
        paper_dir = paper_size_folder(tmp)
        t0 = time.perf_counter()
        gens = {"bundled": Generator(None)}
        load = time.perf_counter() - t0
        gens["paper"] = Generator(paper_dir)
        if not a.no_uncached:
            gens["bundled uncached"] = Generator(None, use_cache=False)

        def run(gen: Generator) -> tuple[float, np.ndarray]:
            t = time.perf_counter()
            takes = gen.generate(wav, words, SamplingSettings(candidates=a.candidates, seed=0, beat_choices=a.beat_choices), fps=30.0)
            return time.perf_counter() - t, takes.tokens

        flops = {}
        for name in ("bundled", "paper"):
            with FlopCounterMode(display=False) as counter:
                run(gens[name])  # also the warm-up (the first call allocates)
            flops[name] = counter.get_total_flops()
        times: dict[str, list[float]] = {name: [] for name in ("matmul", *gens)}
        tokens = {}
        for _ in range(a.repeats):  # interleaved, so all see the same machine load
            times["matmul"].append(matmul_seconds())
            for name, gen in gens.items():
                dt, tokens[name] = run(gen)
                times[name].append(dt)
        if "bundled uncached" in tokens:
            assert np.array_equal(tokens["bundled"], tokens["bundled uncached"]), \
                "cached and uncached sampling disagree"
        med = {name: statistics.median(ts) for name, ts in times.items()}
        mm = med["matmul"]
        gflops = mm and MATMUL_GFLOP / mm

        print(f"one thread, median of {a.repeats}; {seconds:.1f} s of speech, {a.candidates} candidates, "
              f"beat search {a.beat_choices}, 30 fps")
        print(f"matmul baseline   {mm:6.3f} s for {MATMUL_GFLOP:.0f} GFLOP ({MATMUL_N}^2 float32), "
              f"{gflops:.0f} GFLOP/s")
        for name, label in (("bundled", f"bundled {gens['bundled'].id} (load {load:.2f} s)"),
                            ("paper", "paper-size prior (PriorConfig defaults, random init)")):
            limit = flops[name] / 1e9 / gflops
            t = med[name]
            print(f"{label}:")
            print(f"  {t:6.3f} s   {flops[name] / 1e9:6.1f} GFLOP, FLOP limit {limit:.3f} s -> "
                  f"{t / limit:5.2f}x the FLOP limit, {t / mm:5.2f}x the 100-GFLOP matmul time, "
                  f"real-time factor {seconds / t:5.1f}x")
        if "bundled uncached" in med:
            u = med["bundled uncached"]
            print(f"bundled without KV cache {u:6.3f} s: cache speed-up {u / med['bundled']:5.2f}x "
                  f"(identical tokens)")
        if not a.no_reroll:
            reroll_ms, mm2 = bench_reroll(wav, words, tmp, a.reroll_repeats, a.beat_choices)
            mm_all = statistics.median(times["matmul"] + mm2)
            print(f"reroll of one slot through the engine (bundled, 60 s clip), median of "
                  f"{len(reroll_ms)}: {statistics.median(reroll_ms):6.1f} ms -> "
                  f"{statistics.median(reroll_ms) / 1000 / mm_all:5.3f}x the 100-GFLOP matmul time "
                  f"(issue 18: <= 0.05x)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench_reroll(wav: np.ndarray, words: list, tmp: Path, rounds: int,
                 beat_choices: int) -> tuple[list[float], list[float]]:
    """Warm one-slot rerolls through the engine protocol: (times in ms, matmul baselines in s)."""
    end = len(wav) / 16000
    args = dict(audio=str(SPEECH.with_suffix(".wav")), start=0.0, end=end, words=[[w.text, w.start, w.end] for w in words],
                top_k=10, temperature=1.0, fps=30.0, beat_choices=beat_choices)
    client = EngineClient(env={"OMP_NUM_THREADS": "1"})
    try:
        first = client.request("generate", timeout=600, candidates=1, seed=0, out=str(tmp / "g.npz"), **args)
        tokens = np.load(first["npz"])["tokens"][0].tolist()
        n, frames = first["num_slots"], first["num_frames"]

        def span(slot: int) -> list[int]:  # the slot and the Blender side's 0.3 s cross-fade, at 30 fps
            return [max(0, 6 * slot - 9), min(frames, 6 * slot + 15)]
        slots = [int(s) for s in np.linspace(3, n - 4, 5)]
        client.request("reroll", timeout=600, tokens=tokens, slots=[slots[0]], seed=1, frames=span(slots[0]),
                       out=str(tmp / "r.npz"), **args)  # warm-up
        ms, mm = [], []
        for r in range(rounds):
            mm.append(matmul_seconds())  # the child is idle meanwhile
            for s in slots:
                t = time.perf_counter()
                client.request("reroll", timeout=600, tokens=tokens, slots=[s], seed=10 + r, frames=span(s),
                               out=str(tmp / "r.npz"), **args)
                ms.append((time.perf_counter() - t) * 1000)
        return ms, mm
    finally:
        client.stop()


if __name__ == "__main__":
    main()

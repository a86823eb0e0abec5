"""Benchmark: generation time for 60 s of speech with 5 candidates, against baselines in the same run.

Prints absolute times (this machine is shared and noisy) and the ratios that matter:
- real-time factor: seconds of speech per second of compute;
- KV cache: sampling with the cache vs the uncached reference (same tokens, by the tests).

    .venv/bin/python scripts/bench_generate.py [--model DIR] [--repeats 3]
"""

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from speech_gestures.core.audio import load_audio
from speech_gestures.core.generate import Generator
from speech_gestures.core.transcript import load_transcript

ROOT = Path(__file__).resolve().parents[1]
SPEECH = ROOT.parent / "shared" / "data" / "beat2" / "2_scott_0_2_2"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--model", default=None)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--candidates", type=int, default=5)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args()
    wav = load_audio(SPEECH.with_suffix(".wav"))[: int(a.seconds * 16000)]
    words = [w for w in load_transcript(SPEECH.with_suffix(".TextGrid")) if w.start < a.seconds]
    t0 = time.perf_counter()
    cached = Generator(a.model)
    load = time.perf_counter() - t0
    uncached = Generator(a.model, use_cache=False)

    def run(gen: Generator) -> tuple[float, np.ndarray]:
        t = time.perf_counter()
        takes = gen.generate(wav, words, candidates=a.candidates, seed=0, fps=30.0)
        return time.perf_counter() - t, takes.tokens

    run(cached)  # warm-up (first call allocates)
    times_c, times_u = [], []
    for _ in range(a.repeats):  # interleaved, so both see the same machine load
        tc, tok_c = run(cached)
        tu, tok_u = run(uncached)
        times_c.append(tc)
        times_u.append(tu)
    assert np.array_equal(tok_c, tok_u), "cached and uncached sampling disagree"
    c, u = statistics.median(times_c), statistics.median(times_u)
    print(f"model {cached.id}: load {load:.2f} s")
    print(f"{len(wav) / 16000:.1f} s of speech, {a.candidates} candidates, 30 fps, median of {a.repeats}:")
    print(f"  with KV cache    {c:6.2f} s   real-time factor {len(wav) / 16000 / c:6.1f}x")
    print(f"  without cache    {u:6.2f} s   real-time factor {len(wav) / 16000 / u:6.1f}x")
    print(f"  cache speed-up   {u / c:6.2f}x (identical tokens)")


if __name__ == "__main__":
    main()

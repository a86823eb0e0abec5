"""Benchmark: forced alignment of plain text (core/speech/alignment.py) on the real recordings.

For every recording of the real data folder beside the repository (shared/data) with word times (the BEAT2 clips, the MFA corpus clip and
mfa_michael), the text is the reference's words (or the .lab beside it), aligned to the audio and
compared with the forced-aligned TextGrid, next to today's estimate (core/speech/word_timing.py).
Printed: a markdown table of word-start errors (median / 90th percentile ms, within 50 / 100 ms)
and the alignment time as a fraction of the audio's duration, also divided by a same-run baseline
(the seconds of a fixed 1024^3 float64 numpy matmul on one thread, the median of 5), so runs on a
loaded or a different machine compare. ``--memory-minutes`` also aligns that many minutes of
tiled BEAT2 speech in a child process each and prints its peak RSS next to the audio's size.

    OMP_NUM_THREADS=1 .venv/bin/python scripts/bench_align.py [--memory-minutes 1 20]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "support"))  # a script, not the add-on: common.py makes the long speech

import numpy as np  # noqa: E402

import common  # noqa: E402
from speech_gestures.core.evaluation.word_accuracy import start_errors, summary  # noqa: E402
from speech_gestures.core.speech.alignment import align_words  # noqa: E402
from speech_gestures.core.speech.audio import load_audio  # noqa: E402
from speech_gestures.core.speech.sphinx import decoder  # noqa: E402
from speech_gestures.core.speech.transcript import load_transcript  # noqa: E402
from speech_gestures.core.speech.word_timing import estimate_word_times  # noqa: E402
from speech_gestures.core.speech.words import split_words  # noqa: E402

DATA = common.SHARED_DATA
RECORDINGS = ([(f"beat2/2_scott_0_{k}.wav", f"beat2/2_scott_0_{k}.TextGrid", None)
               for k in ("1_1", "2_2", "3_3", "4_4")]
              + [("speech/acoustic_corpus.wav", "speech/acoustic_corpus.TextGrid", "speech/acoustic_corpus.lab"),
                 ("speech/mfa_michael.flac", "speech/mfa_michael.TextGrid", None)])


def baseline_s() -> float:
    """Seconds of a fixed float64 1024^3 matmul (median of 5): the machine's speed in this run."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((1024, 1024)), rng.standard_normal((1024, 1024))
    times = []
    for _ in range(5):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _fmt(s: dict[str, float]) -> str:
    return f"{s['median_ms']:.0f} / {s['p90_ms']:.0f} ms | {s['within_50'] * 100:.0f} % / {s['within_100'] * 100:.0f} %"


def error_table(base: float) -> None:
    """Print the per-recording table of the aligner against the estimate."""
    print("| recording | s | words | estimate: median / p90 | within 50 / 100 ms | aligned: median / p90 "
          "| within 50 / 100 ms | align time / audio | / baseline |")
    print("|---|---|---|---|---|---|---|---|---|")
    for audio, grid, text in RECORDINGS:
        wav = load_audio(DATA / audio)
        ref = load_transcript(DATA / grid)
        tokens = split_words((DATA / text).read_text()) if text else [w.text for w in ref]
        decoder("align")  # built once per process (0.2 s), not counted per recording
        t = time.perf_counter()
        words = align_words(tokens, wav, warnings=[])
        spent = time.perf_counter() - t
        dur = len(wav) / 16000
        est = summary(start_errors(estimate_word_times(tokens, wav), ref))
        got = summary(start_errors(words, ref))
        print(f"| {Path(audio).stem} | {dur:.1f} | {len(ref)} | {_fmt(est)} | {_fmt(got)} | "
              f"{spent / dur:.3f} | {spent / dur / base:.1f} |", flush=True)


def memory(minutes: list[float]) -> None:
    """Peak RSS of aligning ``minutes`` of tiled speech, each in a child process."""
    with tempfile.TemporaryDirectory() as tmp:
        for m in minutes:
            wav_path, grid = common.long_speech(Path(tmp), m)
            code = ("import resource, sys, time\n"
                    "from speech_gestures.core.speech.alignment import align_words\n"
                    "from speech_gestures.core.speech.audio import load_audio\n"
                    "from speech_gestures.core.speech.transcript import load_transcript\n"
                    "from speech_gestures.core.evaluation.word_accuracy import start_errors, summary\n"
                    f"wav = load_audio({str(wav_path)!r}); ref = load_transcript({str(grid)!r})\n"
                    "t = time.perf_counter(); warn = []; out = align_words([w.text for w in ref], wav, warnings=warn)\n"
                    "print(len(out), time.perf_counter() - t, len(wav) * 4 / 2**20, "
                    "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, len(warn), "
                    "summary(start_errors(out, ref))['within_100'])\n")
            res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
            n, spent, audio_mb, peak_mb, warned, within = res.stdout.split()
            print(f"{m:g} min: {n} words in {float(spent):.0f} s ({float(spent) / (m * 60):.3f} x audio), "
                  f"{float(within) * 100:.0f} % within 100 ms, peak RSS {float(peak_mb):.0f} MB, "
                  f"audio {float(audio_mb):.0f} MB, {warned} warnings", flush=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--memory-minutes", type=float, nargs="*", default=[],
                   help="also align this many minutes of tiled speech, each in a child process")
    a = p.parse_args()
    if not DATA.is_dir():
        print(f"real data folder not found: {DATA}", file=sys.stderr)
        return 1
    base = baseline_s()
    print(f"baseline (1024^3 float64 matmul, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}): "
          f"{base * 1000:.1f} ms")
    error_table(base)
    if a.memory_minutes:
        memory(a.memory_minutes)
    return 0


if __name__ == "__main__":
    sys.exit(main())

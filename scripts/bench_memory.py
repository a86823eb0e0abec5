"""Benchmark: peak memory of ``speech-gestures generate`` on 1 and 20 minutes of speech.

Each run is a child process; its peak resident set size comes from ``os.wait4`` (the kernel's
accounting for that child alone). The speech is a real BEAT2 recording repeated end to end
(tests/support/common.py ``long_speech``). Issue 10 asks for memory flat in clip length apart from the
output itself, at most 1.3x from 1 to 20 minutes. The output is counted as the arrays that
``Generator.generate`` returns and the CLI holds while writing the takes: the quaternions
(K, N, 21, 4) and, for a model with a finger model (hands.json), the finger offsets (K, N, 30, 3),
float32, N output frames (from the run's tokens.json). Printed per length: the median peak over
``--repeats`` runs, the output, the peak less the output, the input audio (16 kHz float32, part of
the peak, not subtracted); then the 20 / 1 minute ratios with and without the output.

    .venv/bin/python scripts/bench_memory.py [--model DIR] [--candidates 5] [--minutes 1 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # a script, not the add-on: tests/support/common.py makes the speech

import common  # noqa: E402

MB = 2 ** 20


def peak_rss_mb(cmd: list[str], log: Path) -> tuple[int, float, float]:
    """(exit status, peak RSS in MB, seconds) of ``cmd`` run as a child, output to ``log``."""
    t = time.monotonic()
    with log.open("w") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
    return proc.returncode, usage.ru_maxrss / 1024, time.monotonic() - t


def output_mb(out: Path, model: Path) -> float:
    """MB of the returned takes: K x N x (21 x 4 [+ 30 x 3 with a finger model]) float32."""
    meta = json.loads((out / "tokens.json").read_text())
    per_frame = 21 * 4 + (30 * 3 if (model / "hands.json").is_file() else 0)
    return meta["candidates"] * meta["num_frames"] * per_frame * 4 / MB


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="", help="model folder (default: the bundled model)")
    p.add_argument("--candidates", type=int, default=5)
    p.add_argument("--minutes", type=float, nargs="+", default=[1, 20])
    p.add_argument("--repeats", type=int, default=3, help="runs per length (interleaved); medians are printed")
    p.add_argument("--work", help="folder for the speech and outputs (default: a temporary one)")
    a = p.parse_args()
    work = Path(a.work or tempfile.mkdtemp(prefix="sg_bench_memory_"))
    model = Path(a.model) if a.model else ROOT / "models" / "pretrained" / "default"
    peaks: dict[float, list[float]] = {m: [] for m in a.minutes}
    outputs: dict[float, float] = {}
    for r in range(a.repeats):  # interleaved, so every length sees the same machine
        for minutes in a.minutes:
            wav, tg = common.long_speech(work, minutes)
            out = work / f"out_{minutes:g}"
            cmd = [sys.executable, "-m", "speech_gestures", "generate", "--audio", str(wav), "--transcript", str(tg),
                   "--candidates", str(a.candidates), "--out", str(out), "--quiet"]
            if a.model:
                cmd += ["--model", a.model]
            rc, peak, secs = peak_rss_mb(cmd, work / f"log_{minutes:g}.txt")
            print(f"  run {r + 1}: {minutes:g} min x {a.candidates} takes: exit {rc}, peak RSS {peak:.0f} MB, {secs:.1f} s")
            if rc:
                print((work / f"log_{minutes:g}.txt").read_text()[-2000:])
                return 1
            peaks[minutes].append(peak)
            outputs[minutes] = output_mb(out, model)
    print(f"median of {a.repeats}; output = the returned quaternions (+ finger offsets), float32")
    rest = {}
    for minutes in a.minutes:
        peak, o = statistics.median(peaks[minutes]), outputs[minutes]
        rest[minutes] = peak - o
        audio = minutes * 60 * 16000 * 4 / MB
        print(f"{minutes:g} min x {a.candidates} takes: peak RSS {peak:.0f} MB, output {o:.0f} MB, "
              f"peak less output {peak - o:.0f} MB (of which input audio {audio:.0f} MB)")
    if len(a.minutes) > 1:
        lo, hi = a.minutes[0], a.minutes[-1]
        print(f"ratio {hi:g} / {lo:g} min: {statistics.median(peaks[hi]) / statistics.median(peaks[lo]):.2f} "
              f"with the output, {rest[hi] / rest[lo]:.2f} apart from the output (issue 10: <= 1.3)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

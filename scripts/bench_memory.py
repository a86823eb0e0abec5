"""Benchmark: peak memory of ``speech-gestures generate`` on 1 and 20 minutes of speech.

Each run is a child process; its peak resident set size comes from ``os.wait4`` (the kernel's
accounting for that child alone). The speech is a real BEAT2 recording repeated end to end
(tests/common.py ``long_speech``). Prints each peak and the 20 / 1 minute ratio (issue 10: at most
1.3x, since only the output itself may grow with the clip).

    .venv/bin/python scripts/bench_memory.py [--model DIR] [--candidates 5] [--minutes 1 20]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # a script, not the add-on: tests/common.py makes the speech

import common  # noqa: E402


def peak_rss_mb(cmd: list[str], log: Path) -> tuple[int, float, float]:
    """(exit status, peak RSS in MB, seconds) of ``cmd`` run as a child, output to ``log``."""
    t = time.monotonic()
    with log.open("w") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, not by Popen
    return proc.returncode, usage.ru_maxrss / 1024, time.monotonic() - t


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="", help="model folder (default: the bundled model)")
    p.add_argument("--candidates", type=int, default=5)
    p.add_argument("--minutes", type=float, nargs="+", default=[1, 20])
    p.add_argument("--work", help="folder for the speech and outputs (default: a temporary one)")
    a = p.parse_args()
    work = Path(a.work or tempfile.mkdtemp(prefix="sg_bench_memory_"))
    peaks = []
    for minutes in a.minutes:
        wav, tg = common.long_speech(work, minutes)
        cmd = [sys.executable, "-m", "speech_gestures", "generate", "--audio", str(wav), "--transcript", str(tg),
               "--candidates", str(a.candidates), "--out", str(work / f"out_{minutes:g}")]
        if a.model:
            cmd += ["--model", a.model]
        rc, peak, secs = peak_rss_mb(cmd, work / f"log_{minutes:g}.txt")
        print(f"{minutes:g} min x {a.candidates} takes: exit {rc}, peak RSS {peak:.0f} MB, {secs:.1f} s")
        if rc:
            print((work / f"log_{minutes:g}.txt").read_text()[-2000:])
            return 1
        peaks.append(peak)
    if len(peaks) > 1:
        print(f"ratio {a.minutes[-1]:g} / {a.minutes[0]:g} min: {peaks[-1] / peaks[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

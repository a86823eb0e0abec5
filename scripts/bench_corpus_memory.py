"""Benchmark (not a test): peak memory of training on 2 vs 20 takes of a BEAT2-layout corpus.

    PYTHONPATH=... .venv/bin/python scripts/bench_corpus_memory.py [--nproc 2] [--takes 2 20]

Builds the corpora in a temporary folder from the real clip (tests/support/synthetic_beat2.py), preprocesses
them (not measured), then runs ``train-vae`` and ``train-prior`` (tiny sizes, one epoch) in a child
process, or under torchrun with ``--nproc N``, sampling the resident memory of the whole process
tree every 50 ms. For contrast it also measures the in-memory path of core/training/dataset.py (every window
held in RAM) on the same corpora. Prints peak MiB per run and the 20 / 2 ratios measured in this run.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from synthetic_beat2 import build_corpus

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "beat2"
TINY_VAE = ["--set", "hidden=32,32,32", "--set", "attn_blocks=1", "--set", "res_blocks=1"]
TINY_PRIOR = ["--set", "width=64", "--set", "temporal_layers=2", "--set", "depth_layers=1",
              "--set", "tcn_blocks=2", "--set", "tcn_channels=64"]


def _tree_rss(pid: int) -> int:
    """Resident bytes of ``pid`` and all its descendants (from /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{d}/statm") as f:
                rss[int(d)] = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
            children.setdefault(ppid, []).append(int(d))
        except (OSError, ValueError, IndexError):
            continue
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo += children.get(p, [])
    return total


def peak_rss(cmd: list[str], env: dict) -> tuple[float, float]:
    """(peak MiB of the process tree, seconds) of running ``cmd``."""
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, _tree_rss(proc.pid))
        time.sleep(0.05)
    err = proc.stderr.read().decode()
    if proc.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{err[-3000:]}")
    return peak / 2**20, time.monotonic() - t0


IN_MEMORY = ("import sys; from speech_gestures.core.motion.normalizer import Normalizer; from speech_gestures.core.training.dataset import load_split, make_windows; "
             "tr, va = load_split(sys.argv[1]); w = make_windows(tr, Normalizer.fit(tr)); print(len(w))")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--takes", type=int, nargs=2, default=(2, 20))
    ap.add_argument("--nproc", type=int, default=1, help="torchrun processes (1: a plain child process)")
    ap.add_argument("--seconds", type=float, default=16.0, help="length of each take")
    a = ap.parse_args()
    py = sys.executable
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    launch = [py, "-m", "speech_gestures"] if a.nproc == 1 else \
        [py, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={a.nproc}", "-m", "speech_gestures"]
    results = {}
    with tempfile.TemporaryDirectory(prefix="sg-bench-corpus-") as tmp:
        for n in a.takes:
            data, model = Path(tmp) / f"c{n}", Path(tmp) / f"m{n}"
            build_corpus(data, SHARED, n, a.seconds, split=None)
            # preprocessing once, outside the measurement
            subprocess.run([py, "-c", f"from speech_gestures.core.training.corpus import open_corpus; open_corpus({str(data)!r}, progress=False)"],
                           env=env, check=True)
            common = ["--data", str(data), "--epochs", "1", "--quiet", "--batch-size", "32"]
            vae = peak_rss([*launch, "train-vae", *common, "--out", str(model), *TINY_VAE], env)
            prior = peak_rss([*launch, "train-prior", *common, "--model", str(model), *TINY_PRIOR], env)
            mem = peak_rss([py, "-c", IN_MEMORY, str(data)], env)
            results[n] = (vae, prior, mem)
            print(f"{n:3d} takes ({n * a.seconds:.0f} s): train-vae {vae[0]:7.1f} MiB ({vae[1]:5.1f} s)  "
                  f"train-prior {prior[0]:7.1f} MiB ({prior[1]:5.1f} s)  in-memory windows {mem[0]:7.1f} MiB", flush=True)
    lo, hi = a.takes
    for k, name in enumerate(("train-vae", "train-prior", "in-memory windows (before)")):
        print(f"{name}: peak {hi} / {lo} takes = {results[hi][k][0] / results[lo][k][0]:.2f}x  (nproc {a.nproc})")


if __name__ == "__main__":
    main()

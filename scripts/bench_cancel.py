"""Benchmark: how soon a cancel frees the engine on a long clip (issue 10: within 0.5 s).

A real engine child process generates takes for a long clip (a BEAT2 recording repeated,
tests/support/common.py ``long_speech``); once sampling has run for ``--after`` seconds a cancel is sent,
then a ping. Prints the time from the cancel to the CancelledError event and to the ping's answer,
for several cancel points, with the full generation time for scale (measured in the same run).

    .venv/bin/python scripts/bench_cancel.py [--model DIR] [--minutes 20] [--candidates 5]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # a script, not the add-on: tests/support/common.py makes the speech

import common  # noqa: E402
from speech_gestures.core.engine.client import EngineClient  # noqa: E402


def wait_done(client: EngineClient, rid: int) -> dict:
    while True:
        for ev in client.poll(rid):
            if ev["event"] in ("result", "error"):
                return ev
        time.sleep(0.005)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="")
    p.add_argument("--minutes", type=float, default=20)
    p.add_argument("--candidates", type=int, default=5)
    p.add_argument("--after", type=float, nargs="+", default=[0.5, 2.0, 5.0])
    a = p.parse_args()
    work = Path(tempfile.mkdtemp(prefix="sg_bench_cancel_"))
    wav, tg = common.long_speech(work, a.minutes)
    req = dict(model=a.model, audio=str(wav), transcript=str(tg), candidates=a.candidates, out=str(work / "r.npz"))
    client = EngineClient(env={"OMP_NUM_THREADS": "1"})
    try:
        client.request("generate", timeout=600, **dict(req, end=5.0))  # warm: model and audio loaded
        t = time.monotonic()
        client.request("generate", timeout=1200, **req)
        print(f"full generation of {a.minutes:g} min x {a.candidates}: {time.monotonic() - t:.1f} s")
        for after in a.after:
            rid = client.submit("generate", **req)
            while not any("sampling" in e.get("message", "") for e in client.poll(rid)):
                time.sleep(0.005)
            time.sleep(after)
            t = time.monotonic()
            client.cancel(rid)
            ev = wait_done(client, rid)
            t_err = time.monotonic() - t
            client.request("ping", timeout=60)
            t_ping = time.monotonic() - t
            print(f"cancel {after:g} s into sampling: {ev['error']['type'] if ev['event'] == 'error' else 'result'} "
                  f"after {t_err * 1000:.0f} ms, next request answered after {t_ping * 1000:.0f} ms")
    finally:
        client.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())

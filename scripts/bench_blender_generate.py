"""Generate in real Blender: the default against beat search 8 on a 25 s strip, 2 takes, in one run.

    .venv/bin/python scripts/bench_blender_generate.py [--python .venv-bpy42/bin/python]

Runs tests/blender/bench_generate.py (which prints the times and their ratio) inside the Blender
of ``--python`` (default this interpreter, bpy 5.0.1 in .venv) against the light extension zip
installed into a throw-away user folder, as the Blender tests do (tests/blender/conftest.py: a
Blender without torch runs the engine in .venv's Python).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--python", default=sys.executable, help="a Python with bpy and pytest (default: this one)")
    a = p.parse_args(argv)
    cmd = [a.python, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", "tests/blender/bench_generate.py"]
    return subprocess.run(cmd, cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main())

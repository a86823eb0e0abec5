"""What the packaging tests (tier 3) need of the project's Blender venvs: which exist, building the
extension zip, and running part of the Blender suite (tests/blender) in one of them as a child
process, for what needs its own process: a zip with wheels in its own throw-away user folder.

Blender versions are the project's bpy venvs: ``.venv`` (bpy 5.0.1) and ``.venv-bpy42`` (bpy 4.2);
a version whose venv is missing is skipped with the reason, not failed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BUILD_SCRIPT = REPO / "scripts" / "build_extension.py"
BLENDER_TESTS = REPO / "tests" / "blender"

# Blender version label -> venv holding that bpy wheel.
BLENDER_VENVS: dict[str, Path] = {
    "5.0": REPO / ".venv",
    "4.2": REPO / ".venv-bpy42",
}


def venv_python(venv: Path) -> Path:
    return venv / "bin" / "python"


def has_bpy(python: Path) -> bool:
    """Whether ``python`` can import bpy (checked without starting Blender)."""
    if not python.exists():
        return False
    proc = subprocess.run(
        [str(python), "-c", "import importlib.util, sys; sys.exit(importlib.util.find_spec('bpy') is None)"],
        capture_output=True,
    )
    return proc.returncode == 0


def blender_params() -> list:
    """``pytest.param(python, id=version)`` for each Blender version, skipped when its venv is missing."""
    params = []
    for label, venv in BLENDER_VENVS.items():
        python = venv_python(venv)
        marks = []
        if not has_bpy(python):
            marks.append(pytest.mark.skip(reason=f"Blender {label}: no bpy venv at {venv}"))
        params.append(pytest.param(python, id=f"blender-{label}", marks=marks))
    return params


def build_extension_zip(
    output_dir: Path,
    *,
    with_wheels: bool = False,
    python: Path | None = None,
    stage_dir: Path | None = None,
    timeout: float = 900,
) -> dict:
    """Validate and build the extension zip with ``scripts/build_extension.py``; return its summary.

    The summary has ``zip`` (path), ``size_bytes``, ``wheels``, ``timings`` and the builder's output.
    ``python`` must have the bpy wheel (it runs Blender's builder); default: the one running pytest.
    Wheels are downloaded into the repository's gitignored ``wheels/`` cache.
    """
    cmd = [str(python or sys.executable), str(BUILD_SCRIPT), "--json", "--output-dir", str(output_dir)]
    if with_wheels:
        cmd.append("--with-wheels")
    if stage_dir is not None:
        cmd += ["--stage-dir", str(stage_dir)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    if proc.returncode != 0:
        pytest.fail(f"building the extension failed (exit {proc.returncode}):\n{proc.stderr}{proc.stdout}",
                    pytrace=False)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_blender_tests(python: Path, *args: str, report: Path, env: dict[str, str] | None = None,
                      timeout: float = 900) -> dict[str, dict]:
    """Run ``python -m pytest <args>`` on the Blender suite (a child process with its own throw-away
    user folder, tests/blender/conftest.py) and return its JUnit report as
    ``{test name: {"outcome": "passed" | "failed" | "error" | "skipped", "message", properties...}}``.

    ``args`` are paths inside tests/blender and pytest options; ``report`` is where the JUnit XML goes.
    Fails the calling test with the run's output if the child crashed or wrote no report.
    """
    cmd = [str(python), "-m", "pytest", "-p", "no:cacheprovider", "-q", "-rA", f"--junitxml={report}", *args]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=REPO,
                              env={**os.environ, **(env or {})})
    except subprocess.TimeoutExpired as err:
        pytest.fail(f"{' '.join(cmd)} timed out after {timeout} s\n{err.stdout}\n{err.stderr}", pytrace=False)
    if not report.is_file():
        pytest.fail(f"{' '.join(cmd)} exited {proc.returncode} without a report\n{proc.stdout[-6000:]}\n"
                    f"{proc.stderr[-6000:]}", pytrace=False)
    tests: dict[str, dict] = {}
    for case in ET.parse(report).getroot().iter("testcase"):
        outcome, message = "passed", ""
        for kind in ("failure", "error", "skipped"):
            node = case.find(kind)
            if node is not None:
                outcome = "failed" if kind == "failure" else kind
                message = f"{node.get('message', '')}\n{node.text or ''}".strip()
        props = {p.get("name"): p.get("value") for p in case.iter("property")}
        tests[case.get("name")] = {"outcome": outcome, "message": message, **props}
    tests_failed = [n for n, t in tests.items() if t["outcome"] in ("failed", "error")]
    if proc.returncode != 0 and not tests_failed:
        pytest.fail(f"{' '.join(cmd)} exited {proc.returncode}\n{proc.stdout[-6000:]}\n{proc.stderr[-6000:]}",
                    pytrace=False)
    return tests

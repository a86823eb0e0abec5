"""Helpers for tests that drive real Blender (the ``bpy`` module) in a subprocess.

Each check runs as its own process (``<bpy venv python> tests/blender_scripts/<check>.py ...``) so that
the Blender version is chosen per test, every run starts from an empty throw-away user folder
(``BLENDER_USER_RESOURCES``), and a crash in Blender fails one test instead of the pytest session.
A check script prints one line ``SPEECH_GESTURES_RESULT {json}`` and exits non-zero on failure.

Blender versions are the project's bpy venvs: ``.venv`` (bpy 5.0.1) and ``.venv-bpy42`` (bpy 4.2);
a version whose venv is missing is skipped with the reason, not failed.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = Path(__file__).resolve().parent / "blender_scripts"
BUILD_SCRIPT = REPO / "scripts" / "build_extension.py"
RESULT_PREFIX = "SPEECH_GESTURES_RESULT "

# Blender version label -> venv holding that bpy wheel.
BLENDER_VENVS: dict[str, Path] = {
    "5.0": REPO / ".venv",
    "4.2": REPO / ".venv-bpy42",
}

# Variables that would point part of Blender's user folder somewhere else than the throw-away one.
_USER_PATH_VARS = (
    "BLENDER_USER_CONFIG", "BLENDER_USER_SCRIPTS", "BLENDER_USER_DATAFILES", "BLENDER_USER_EXTENSIONS",
)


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


def run_blender_script(
    script: str | Path,
    *args: str,
    python: Path,
    user_resources: Path | None = None,
    env: dict[str, str] | None = None,
    timeout: float = 600,
    keep_user_resources: bool = False,
) -> dict:
    """Run a Blender check script with ``python`` and a fresh user folder; return its JSON summary.

    ``script`` is a path or a file name in ``tests/blender_scripts``. ``user_resources`` must be an
    empty (or not yet existing) folder; by default a temporary one is made and deleted afterwards
    (installed wheels take ~200 MB). Fails the test with the script's stderr on a non-zero exit,
    a timeout, or a missing result line.
    """
    script = Path(script)
    if not script.is_absolute():
        script = SCRIPTS / script
    own_dir = user_resources is None
    if own_dir:
        user_resources = Path(tempfile.mkdtemp(prefix="sg_blender_user_"))
    user_resources.mkdir(parents=True, exist_ok=True)
    if any(user_resources.iterdir()):
        raise ValueError(f"user_resources must be empty: {user_resources}")

    run_env = {k: v for k, v in os.environ.items() if k not in _USER_PATH_VARS}
    run_env.update(env or {})
    run_env["BLENDER_USER_RESOURCES"] = str(user_resources)
    # The user's ~/.local site-packages must not leak into the Blender under test.
    run_env["PYTHONNOUSERSITE"] = "1"
    cmd = [str(python), str(script), *args]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=run_env, cwd=REPO)
    except subprocess.TimeoutExpired as err:
        pytest.fail(f"{script.name} timed out after {timeout} s\nstdout:\n{err.stdout}\nstderr:\n{err.stderr}",
                    pytrace=False)
    finally:
        if own_dir and not keep_user_resources:
            shutil.rmtree(user_resources, ignore_errors=True)

    result = None
    for line in proc.stdout.splitlines():
        if line.startswith(RESULT_PREFIX):
            result = json.loads(line[len(RESULT_PREFIX):])
    if proc.returncode != 0 or result is None:
        pytest.fail(
            f"{script.name} with {python} exited {proc.returncode}"
            f"{'' if result is not None else ' without a result line'}\n"
            f"stderr:\n{proc.stderr[-8000:]}\nstdout:\n{proc.stdout[-4000:]}",
            pytrace=False,
        )
    return result

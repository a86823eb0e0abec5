"""Tier 2: the Blender adapters (sound strips, actions, rigs) in real Blender, 5.0.1 and 4.2.

bpy can be imported once per process and each Blender version lives in its own venv, so the checks
are a plain script (tests/blender_scripts/adapters_check.py) run as a subprocess per venv. The
package is made importable as ``speech_gestures`` through a temporary folder holding a symlink to
the repository root (no install needed in the bpy venvs).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "tests" / "blender_scripts" / "adapters_check.py"
RESULT_PREFIX = "SPEECH_GESTURES_RESULT "
VENVS = {
    "5.0": REPO / ".venv" / "bin" / "python",
    "4.2": REPO / ".venv-bpy42" / "bin" / "python",
}
# What every Blender build must pass; the sound-strip ones need a build with audio (Audaspace).
ALWAYS = ("sequencer_api", "actions", "rig", "find_bones")
AUDIO = ("strip_range_24fps", "strip_range_25fps", "find_sound_strip")

pytestmark = pytest.mark.blender


def _has_bpy(python: Path) -> bool:
    if not python.exists():
        return False
    probe = subprocess.run([str(python), "-c", "import importlib.util as u; print(bool(u.find_spec('bpy')))"],
                           capture_output=True, text=True, timeout=60)
    return probe.stdout.strip() == "True"


def _run(python: Path, wav: Path, tmp_path: Path) -> dict:
    (tmp_path / "speech_gestures").symlink_to(REPO, target_is_directory=True)
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    proc = subprocess.run([str(python), str(SCRIPT), str(wav)], capture_output=True, text=True, timeout=600,
                          env=env, cwd=tmp_path)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(RESULT_PREFIX)]
    assert lines, f"no result line (rc {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    result = json.loads(lines[-1][len(RESULT_PREFIX):])
    failed = {k: v for k, v in result["checks"].items() if v["status"] == "failed"}
    assert not failed, "\n\n".join(f"{k}:\n{v['error']}" for k, v in failed.items())
    assert proc.returncode == 0, proc.stderr[-3000:]
    return result


@pytest.mark.parametrize("version", sorted(VENVS))
def test_adapters_in_blender(version: str, shared_data: Path, tmp_path: Path) -> None:
    python = VENVS[version]
    if not _has_bpy(python):
        pytest.skip(f"no bpy {version} venv at {python.parent.parent} "
                    f"(create it: python3 -m venv {python.parent.parent} && "
                    f"{python.parent}/pip install 'bpy=={version}.*' 'numpy<2' pytest)")
    wav = shared_data / "beat2" / "2_scott_0_1_1.wav"
    result = _run(python, wav, tmp_path)
    checks = result["checks"]
    assert result["facts"]["blender"].startswith(version)
    for name in ALWAYS:
        assert checks[name]["status"] == "ok", (name, checks[name])
    for name in AUDIO:
        status = checks[name]["status"]
        # The PyPI 4.2 wheel is built without Audaspace: sound strips cannot be created there.
        assert status == "ok" or ("no audio" in status and version != "5.0"), (name, status)
    if checks["strip_range_25fps"]["status"] == "ok":
        r = checks["strip_range_25fps"]
        assert (r["frame_start"], r["sound_start"]) == (47, 0.4)
    slotted = checks["actions"]["slotted"]
    assert slotted == (version != "4.2") and checks["actions"]["legacy_fcurves_attr"] == (not slotted)

"""Tier 2: export (FBX / BVH / NPZ), the batch command and the sidebar, in real Blender 5.0.1 and 4.2.

The light zip is installed into a throw-away user folder (tests/blender_harness.py) and
tests/blender_scripts/export_cli_check.py runs the checks there: every export format is written
and read back (FBX and BVH with Blender's importers, NPZ with core.motion.load_motion, compared with
the take's SMPL-X rotations on a rig that needs a rest correction), ``run_cli`` generates with a tiny
trained model and exports, bad arguments fail with a message, and the sidebar's classes register,
filter their lists and unregister.

The PyPI bpy 4.2 wheel is built without Audaspace (no sound strips), so there the generating
command is skipped; everything else must pass on both versions.
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from blender_harness import REPO, blender_params, run_blender_script

log = logging.getLogger(__name__)

pytestmark = pytest.mark.blender

WAV = REPO / "examples" / "example_speech.wav"
TEXTGRID = REPO / "examples" / "example_speech.TextGrid"
ALWAYS = ("registration", "export_formats", "export_errors", "panel_lists", "panel_draw", "cli_bad_args", "cli_errors",
          "unregister")
AUDIO = ("cli_generate",)


@pytest.mark.parametrize("python", blender_params())
def test_export_and_cli_in_blender(python: Path, extension_build: dict, tiny_model: Path, tmp_path: Path) -> None:
    result = run_blender_script("export_cli_check.py", extension_build["zip"], str(tiny_model), str(WAV),
                                str(TEXTGRID), str(tmp_path / "work"), python=python, timeout=600)
    checks = result["checks"]
    version = result["facts"]["blender"]
    for name in ALWAYS:
        assert checks[name]["status"] == "ok", (name, checks[name])
    for name in AUDIO:
        status = checks[name]["status"]
        # Only a build without audio may skip; 5.0.1 from PyPI has Audaspace.
        assert status == "ok" or ("no audio" in status and not version.startswith("5.")), (name, status)
        if status != "ok":
            log.warning("Blender %s: %s %s", version, name, status)

    fmt = checks["export_formats"]
    assert fmt["npz_max_err_vs_keys"] < 1e-4 and fmt["npz_max_err_vs_source"] < 1e-4
    assert fmt["fbx_bones"][0] == fmt["fbx_bones"][1] == 56  # root + 55 SMPL-X joints, no leaf bones
    assert fmt["fbx_frame_range"] == [float(f) for f in fmt["take_frames"]]
    assert fmt["bvh_frames"] == fmt["take_frames"][1] - fmt["take_frames"][0] + 1
    assert checks["cli_bad_args"]["missing_blend"][0] != 0
    if checks["cli_generate"]["status"] == "ok":
        assert checks["cli_generate"]["files"] == ["SMPLX_take_1.npz", "SMPLX_take_2.npz"]
    log.info("Blender %s: %s", version, {k: (v["status"], v["seconds"]) for k, v in checks.items()})

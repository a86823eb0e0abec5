"""Tier 2: export (FBX / BVH / NPZ), the batch command and the sidebar, in real Blender 5.0.1 and 4.2.

The light zip is installed into a throw-away user folder (tests/blender_harness.py) and
tests/blender_scripts/export_cli_check.py runs the checks there: every export format is written
and read back (FBX and BVH with Blender's importers, NPZ with core.motion.load_motion, compared with
the take's SMPL-X rotations on a rig that needs a rest correction), ``run_cli`` generates with a tiny
trained model and exports, bad arguments fail with a message, and the sidebar's classes register,
filter their lists and unregister.

The generating command runs on the sound strip of tests/fixtures/speech_strips_42.blend on both
versions (``cli_generate[fixture]``) and on a strip made with ``new_sound`` (``cli_generate[created]``),
which the PyPI bpy 4.2 wheel cannot do (no Audaspace): there, and only there, that one is skipped.
The engine runs in the 5.0 venv's Python (torch), set as the Engine Python preference where
Blender's own Python has no torch (the 4.2 venv).
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from blender_harness import REPO, blender_params, run_blender_script

log = logging.getLogger(__name__)

pytestmark = [pytest.mark.blender, pytest.mark.skip(reason=(
    "KNOWN GAP (issue 9): this script drives extension internals renamed by the restructuring "
    "(engine_client split, TakeTags); its port to plain pytest is on branch wt-tests, not yet merged"))]

TEXTGRID = REPO / "examples" / "example_speech.TextGrid"
ALWAYS = ("registration", "export_formats", "export_errors", "panel_lists", "panel_draw", "cli_bad_args", "cli_errors",
          "unregister")
SOURCES = ("fixture", "created")
# First visible frame of each source's strip (start 37, trimmed by 12 / 10 frames) at 25 fps.
FIRST_FRAME = {"fixture": 49, "created": 47}


@pytest.mark.parametrize("python", blender_params())
def test_export_and_cli_in_blender(python: Path, extension_build: dict, tiny_model: Path, tmp_path: Path) -> None:
    env = {"OMP_NUM_THREADS": "1"}  # one torch thread in the engine child (shared two-core machine)
    engine_python = REPO / ".venv" / "bin" / "python"
    if engine_python.exists():
        env["SG_ENGINE_PYTHON"] = str(engine_python)
    result = run_blender_script("export_cli_check.py", extension_build["zip"], str(tiny_model), str(TEXTGRID),
                                str(tmp_path / "work"), python=python, env=env, timeout=600)
    checks = result["checks"]
    version = result["facts"]["blender"]
    for name in ALWAYS:
        assert checks[name]["status"] == "ok", (name, checks[name])
    assert set(checks) == set(ALWAYS) | {f"cli_generate[{src}]" for src in SOURCES}
    assert checks["cli_generate[fixture]"]["status"] == "ok", checks["cli_generate[fixture]"]
    status = checks["cli_generate[created]"]["status"]
    # Only a build that cannot create sound strips may skip; 5.0.1 from PyPI has Audaspace.
    assert status == "ok" or (not version.startswith("5.") and status.startswith("skipped:")
                              and "cannot create sound strips" in status and "Audaspace" in status), status
    if status != "ok":
        log.warning("Blender %s: cli_generate[created] %s", version, status)

    fmt = checks["export_formats"]
    assert fmt["npz_max_err_vs_keys"] < 1e-4 and fmt["npz_max_err_vs_source"] < 1e-4
    assert fmt["fbx_bones"][0] == fmt["fbx_bones"][1] == 56  # root + 55 SMPL-X joints, no leaf bones
    assert fmt["fbx_frame_range"] == [float(f) for f in fmt["take_frames"]]
    assert fmt["bvh_frames"] == fmt["take_frames"][1] - fmt["take_frames"][0] + 1
    assert checks["cli_bad_args"]["missing_blend"][0] != 0
    for src in SOURCES:
        gen = checks[f"cli_generate[{src}]"]
        if gen["status"] == "ok":
            assert gen["files"] == ["SMPLX_take_1.npz", "SMPLX_take_2.npz"]
            assert gen["frames"][0] == FIRST_FRAME[src] and gen["takes_in_file"] == 3
    assert checks["cli_generate[fixture]"]["frames"] == [49, 489]  # the fixture's 25 fps strip
    log.info("Blender %s: %s", version, {k: (v["status"], v["seconds"]) for k, v in checks.items()})

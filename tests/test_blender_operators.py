"""Tier 2: the operators (generate, takes, reroll, save/reload) in real Blender, 5.0.1 and 4.2.

The light extension zip is built once per session, installed into a throw-away user folder and
enabled, and tests/blender_scripts/operators_check.py drives the operators headless with bpy.ops
(one subprocess per Blender version; bpy can be imported once per process). The engine runs as
the extension runs it: a child process of Blender's Python (here the venv's, which has torch),
loading the model folder set in the preferences: the session's tiny trained model, or the bundled
default when one exists.

The PyPI bpy 4.2 wheel has no Audaspace, so sound strips cannot be made there: on 4.2 the checks
that need a strip (everything that generates) are skipped by the script with that reason, and
this test asserts that they are skipped for that reason only.
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from blender_harness import REPO, blender_params, run_blender_script

log = logging.getLogger(__name__)

pytestmark = pytest.mark.blender

DEFAULT_MODEL = REPO / "models" / "pretrained" / "default"
# What every Blender build must pass, and what needs a sound strip (a build with audio).
ALWAYS = ("registration", "add_armature", "takes_helpers", "errors_without_sound", "engine_python_preference",
          "stop_on_disable")
AUDIO = ("generate_24fps_file", "generate_25fps_text", "reroll_and_reload", "errors_with_sound", "engine_crash",
         "modal_cancel", "timings")


@pytest.mark.parametrize("python", blender_params())
def test_operators_in_blender(python: Path, extension_build: dict, request: pytest.FixtureRequest,
                              tmp_path: Path) -> None:
    version = python.parent.parent.name  # .venv (5.0) or .venv-bpy42
    is_42 = version.endswith("bpy42")
    if (DEFAULT_MODEL / "prior.json").is_file():
        model = ""  # the bundled default ships in the zip
    elif is_42:
        model = ""  # nothing generates on 4.2 (no audio): no need to train
    else:
        model = str(request.getfixturevalue("tiny_model"))
    engine_python = REPO / ".venv" / "bin" / "python"
    # One torch thread in the engine child (inherited env), as conftest does for the test process:
    # on a shared two-core machine two OpenMP pools thrash and single requests stalled for ~20 s.
    env = {"OMP_NUM_THREADS": "1"}
    if engine_python.exists():
        env["SG_ENGINE_PYTHON"] = str(engine_python)  # an engine Python with torch, for the 4.2 venv too
    result = run_blender_script("operators_check.py", extension_build["zip"], str(tmp_path / "work"), model,
                                python=python, env=env, timeout=900)
    checks = result["checks"]
    assert set(checks) == set(ALWAYS) | set(AUDIO)
    for name in ALWAYS:
        assert checks[name]["status"] == "ok", (name, checks[name])
    for name in AUDIO:
        status = checks[name]["status"]
        assert status == "ok" or (is_42 and "no audio support" in status), (name, status)
    assert result["facts"]["torch_imported_in_blender"] is False
    assert result["facts"]["torch_imported_in_blender_at_end"] is False

    if checks["generate_24fps_file"]["status"] == "ok":
        for name, fps in (("generate_24fps_file", 24), ("generate_25fps_text", 25)):
            g = checks[name]
            # Strip at frame 37 trimmed by 10 / 20 frames: keys on exactly the visible frames.
            assert g["frames"][0] == 47 and g["num_frames"] == g["frames"][1] - 47 + 1
            assert g["key_err"] < 1e-6 and g["fk_err"] < 1e-3
            assert g["words"] > 0
        r = checks["reroll_and_reload"]
        assert r["changed_slots"] in ([], [r["slot"]]) and r["changed_keys_inside"] > 0 and r["splice_err"] < 1e-5
        t = checks["timings"]
        log.info("Blender %s timings (%s): %s", result["facts"]["blender"], t["scene"],
                 {k: v for k, v in t.items() if k.endswith("_s")})
    else:
        log.info("Blender %s: generate/reroll checks skipped: %s", result["facts"]["blender"],
                 checks["generate_24fps_file"]["status"])

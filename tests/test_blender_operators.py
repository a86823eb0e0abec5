"""Tier 2: the operators (generate, takes, reroll, save/reload) in real Blender, 5.0.1 and 4.2.

The light extension zip is built once per session, installed into a throw-away user folder and
enabled, and tests/blender_scripts/operators_check.py drives the operators headless with bpy.ops
(one subprocess per Blender version; bpy can be imported once per process). The engine runs as
the extension runs it: a child process of Blender's Python (here the venv's, which has torch),
loading the model folder set in the preferences: the session's tiny trained model, or the bundled
default when one exists.

Checks that need a sound strip run once per strip source, named ``name[source]``: ``[fixture]``
on the strips of tests/fixtures/speech_strips_42.blend (both versions; the PyPI bpy 4.2 wheel has no
Audaspace but reads sound strips from a file) and ``[created]`` on a strip the check makes with
``new_sound``, which 4.2 cannot do: there, and only there, ``[created]`` is skipped with that reason.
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

DEFAULT_MODEL = REPO / "models" / "pretrained" / "default"
# What runs without a sound strip, and what runs once per strip source (see the module docstring).
ALWAYS = ("registration", "add_armature", "takes_helpers", "errors_without_sound", "engine_python_preference",
          "stop_on_disable")
SOUND = ("generate_24fps_file", "generate_25fps_text", "reroll_and_reload", "errors_with_sound", "engine_crash",
         "modal_cancel", "timings")
SOURCES = ("fixture", "created")
# First visible frame of each source's strip: starts at 37, trimmed by 12 (fixture) / 10 (created) frames.
FIRST_FRAME = {"fixture": 49, "created": 47}
# The fixture's strips end at frames 470 (24 fps) and 490 (25 fps), exclusive (checked when it was made).
FIXTURE_FRAMES = {"generate_24fps_file": [49, 469], "generate_25fps_text": [49, 489]}


@pytest.mark.parametrize("python", blender_params())
def test_operators_in_blender(python: Path, extension_build: dict, request: pytest.FixtureRequest,
                              tmp_path: Path) -> None:
    version = python.parent.parent.name  # .venv (5.0) or .venv-bpy42
    is_42 = version.endswith("bpy42")
    if (DEFAULT_MODEL / "prior.json").is_file():
        model = ""  # the bundled default ships in the zip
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
    sound = [f"{name}[{src}]" for src in SOURCES for name in SOUND]
    assert set(checks) == set(ALWAYS) | set(sound)
    for name in ALWAYS + tuple(n for n in sound if n.endswith("[fixture]")):
        assert checks[name]["status"] == "ok", (name, checks[name])
    for name in (n for n in sound if n.endswith("[created]")):
        status = checks[name]["status"]
        # Only the 4.2 wheel may skip, and only because new_sound cannot make a strip there.
        assert status == "ok" or (is_42 and status.startswith("skipped:") and "cannot create sound strips" in status
                                  and "Audaspace" in status), (name, status)
    assert result["facts"]["torch_imported_in_blender"] is False
    assert result["facts"]["torch_imported_in_blender_at_end"] is False

    for src in SOURCES:
        if checks[f"generate_24fps_file[{src}]"]["status"] != "ok":
            log.info("Blender %s: [%s] checks skipped: %s", result["facts"]["blender"], src,
                     checks[f"generate_24fps_file[{src}]"]["status"])
            continue
        for name, fps in (("generate_24fps_file", 24), ("generate_25fps_text", 25)):
            g = checks[f"{name}[{src}]"]
            # Strip at frame 37 with both ends trimmed: keys on exactly the visible frames.
            first = FIRST_FRAME[src]
            assert g["fps"] == fps and g["frames"][0] == first and g["num_frames"] == g["frames"][1] - first + 1
            if src == "fixture":
                assert g["frames"] == FIXTURE_FRAMES[name], g["frames"]
            assert g["key_err"] < 1e-6 and g["fk_err"] < 1e-3
            assert g["words"] > 0
        r = checks[f"reroll_and_reload[{src}]"]
        assert r["changed_slots"] in ([], [r["slot"]]) and r["changed_keys_inside"] > 0 and r["splice_err"] < 1e-5
        t = checks[f"timings[{src}]"]
        assert t["redraw_tags_last"] == t["modal_polls_last"] + 1
        log.info("Blender %s [%s] timings (%s): %s", result["facts"]["blender"], src, t["scene"],
                 {k: v for k, v in t.items() if k.endswith("_s")})

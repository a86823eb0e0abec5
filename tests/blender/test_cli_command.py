"""The batch command (``blender -b --command speech_gestures ...``), through the function Blender
calls, ``run_cli(argv)``, in this Blender: bad arguments and bad files fail with a message; on a
real sound strip it generates with the tiny trained model, exports, saves, and a second run on the
saved file exports only the new generation's takes.

The generating test runs on the sound strip of tests/fixtures/speech_strips_42.blend
(``[fixture]``, both versions) and on a strip made with ``new_sound`` (``[created]``), which
Blender 4.2's PyPI wheel cannot do (no Audaspace): there, and only there, that one is skipped.
"""

from __future__ import annotations

import contextlib
import io
import json
import time
from pathlib import Path

import bpy
import numpy as np
import pytest

from blender_support import PER_SOURCE, TEXTGRID, StripSource, clear_scene, strip_collection

FPS = 25


def run_cli(ext, argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = ext.batch_command.run_cli(argv)
    return rc, out.getvalue(), err.getvalue()


def scene_blend(work: Path, name: str, src: StripSource | None) -> Path:
    """A .blend in ``work`` with a transcript Text and an SMPL-X armature; with the sound strip of
    ``src`` at FPS (audio copied into ``work``), or without a sound strip when ``src`` is None."""
    work.mkdir(parents=True, exist_ok=True)
    if src is None:
        scene = clear_scene(FPS)
    else:
        scene, _strip = src.open(FPS, work)
    text = bpy.data.texts.new("words.TextGrid")
    text.from_string(TEXTGRID.read_text(encoding="utf-8"))
    scene.speech_gestures.transcript = text.name
    bpy.ops.speech_gestures.add_armature()
    path = work / name
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_bad_arguments(ext, tmp_path: Path) -> None:
    rc, _out, err = run_cli(ext, ["--blend", str(tmp_path / "missing.blend"), "--out", str(tmp_path / "o")])
    assert rc == 1 and "Blend file not found" in err and "missing.blend" in err, (rc, err)
    rc, _out, err = run_cli(ext, ["--blend", str(tmp_path / "missing.blend")])
    assert rc == 2 and "--out" in err and "required" in err, (rc, err)
    rc, _out, err = run_cli(ext, ["--blend", "x.blend", "--out", "o", "--format", "obj"])
    assert rc == 2 and "invalid choice" in err, err
    rc, out, _err = run_cli(ext, ["--help"])
    assert rc == 0 and all(flag in out for flag in ("--candidates", "--speech-gain", "--beat-choices", "--no-asr"))


def test_errors_from_the_file(ext, tmp_path: Path) -> None:
    """Errors from the file itself: no sound strip, unknown armature, out-of-range options."""
    blend = scene_blend(tmp_path, "nosound.blend", None)
    out = str(tmp_path / "o1")
    rc, _out, err = run_cli(ext, ["--blend", str(blend), "--out", out])
    assert rc == 1 and "no sound strip" in err, (rc, err)
    rc, _out, err = run_cli(ext, ["--blend", str(blend), "--out", out, "--armature", "Nobody"])
    assert rc == 1 and "No object named 'Nobody'" in err, err
    rc, _out, err = run_cli(ext, ["--blend", str(blend), "--out", out, "--candidates", "99"])
    assert rc == 1 and "--candidates 99 is out of range" in err, err
    rc, _out, err = run_cli(ext, ["--blend", str(blend), "--out", out, "--speech-gain", "2"])
    assert rc == 1 and "--speech-gain 2.0 is out of range [0, 1]" in err, err
    rc, _out, err = run_cli(ext, ["--blend", str(blend), "--out", out, "--transcript", "missing.TextGrid"])
    assert rc == 1 and "Transcript file not found" in err, err
    assert not (tmp_path / "o1").exists() or not any((tmp_path / "o1").iterdir())
    # An --out that is a file is refused before generating (this scene has no sound: the --out
    # message, not "no sound strip", proves the order).
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    rc, _out, err = run_cli(ext, ["--blend", str(blend), "--out", str(a_file / "takes")])
    assert rc == 1 and "--out" in err and "is a file" in err, err


@pytest.mark.parametrize("src", **PER_SOURCE)
def test_generate(ext, tiny_model: Path, src: StripSource, tmp_path: Path, record_property) -> None:
    model = str(tiny_model)
    # --model must not change the preferences: start from none (the bundled default).
    ext.prefs.model_dir = ""
    blend = scene_blend(tmp_path, "talk.blend", src)
    scene_name = bpy.context.scene.name  # the file's active scene: the command's default
    out = tmp_path / "cli_out"
    saved = tmp_path / "talk_takes.blend"
    t = time.perf_counter()
    rc, stdout, err = run_cli(ext, ["--blend", str(blend), "--out", str(out), "--candidates", "2", "--seed", "3",
                                    "--format", "npz", "--model", model, "--save", str(saved)])
    record_property("first_run_s", round(time.perf_counter() - t, 2))
    assert rc == 0, f"rc {rc}\n{err}\n{stdout}"
    summary = json.loads(next(ln for ln in stdout.splitlines() if ln.startswith("SPEECH_GESTURES_CLI "))
                         .split(" ", 1)[1])
    files = sorted(p.name for p in out.iterdir() if p.name != ".speech_gestures-files.json")  # our record
    assert files == ["SMPLX_take_1.npz", "SMPLX_take_2.npz"], files
    assert summary["scene"] == scene_name == bpy.context.scene.name, (summary["scene"], scene_name)
    sounds = [st for st in strip_collection(bpy.context.scene) if st.type == "SOUND"]
    assert len(sounds) == 1 and sounds[0].frame_final_start == src.first_frame, sounds
    # First visible frame: start 37, trimmed by 12 (fixture) / 10 (created) frames; the fixture's
    # 25 fps strip ends at frame 489.
    assert sounds[0].frame_final_start == {"fixture": 49, "created": 47}[src.label]
    if src.label == "fixture":
        assert [sounds[0].frame_final_start, sounds[0].frame_final_end - 1] == [49, 489]
    n = sounds[0].frame_final_duration
    for f in files:
        m = ext.clip.load_motion(out / f)
        assert m.poses.shape == (n, 55, 3) and m.fps == FPS, (f, m.poses.shape, m.fps)
        assert np.abs(m.poses[:, 1:22]).max() > 0  # the model moved the body
    assert saved.is_file() and summary["saved"] == str(saved)
    assert ext.prefs.model_dir == "", "--model changed the preferences"
    # The saved file has the takes; a second run on it exports only the new generation's takes.
    out2 = tmp_path / "cli_out2"
    t = time.perf_counter()
    rc, stdout, err = run_cli(ext, ["--blend", str(saved), "--out", str(out2), "--candidates", "1",
                                    "--armature", "SMPLX", "--format", "bvh", "--model", model])
    record_property("second_run_s", round(time.perf_counter() - t, 2))
    assert rc == 0, f"rc {rc}\n{err}\n{stdout}"
    files2 = sorted(p.name for p in out2.iterdir() if p.name != ".speech_gestures-files.json")
    assert len(files2) == 1 and files2[0].endswith(".bvh"), files2
    new = ext.store.generation_takes(bpy.data.objects["SMPLX"])
    assert len(new) == 1 and files2[0] == bpy.path.clean_name(new[0].name) + ".bvh", (files2, new)
    # Both takes of the first run survived the save (the unassigned one too), plus the new one.
    takes_in_file = len(ext.store.list_takes(bpy.data.objects["SMPLX"]))
    assert takes_in_file == 3, takes_in_file
    # --speaker reaches the engine, which names the model's speakers for an unknown one.
    rc, stdout, err = run_cli(ext, ["--blend", str(saved), "--out", str(tmp_path / "o_speaker"), "--candidates", "1",
                                    "--armature", "SMPLX", "--model", model, "--speaker", "nobody"])
    assert rc == 1 and "names no speaker of this model" in err and "2_scott" in err, f"rc {rc}\n{err}\n{stdout}"
    # A third run into the first run's folder replaces its takes as a set: no stale SMPLX_take_2.
    rc, stdout, err = run_cli(ext, ["--blend", str(saved), "--out", str(out), "--candidates", "1",
                                    "--armature", "SMPLX", "--format", "npz", "--model", model])
    assert rc == 0, f"rc {rc}\n{err}\n{stdout}"
    files3 = sorted(p.name for p in out.iterdir() if p.name != ".speech_gestures-files.json")
    assert len(files3) == 1 and files3[0].endswith(".npz") and files3[0] not in files, (files, files3)

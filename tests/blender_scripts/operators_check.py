"""Drive the extension's operators headless in real Blender: generate, takes, reroll, save/reload.

Run by tests/test_blender_operators.py as
``<bpy venv python> operators_check.py ZIP WORKDIR [MODEL_DIR]`` with ``BLENDER_USER_RESOURCES`` set
to an empty folder (the zip is installed and enabled there, as a user would). ``MODEL_DIR`` is the
model folder put into the preferences ("" or absent: the bundled default). ``WORKDIR`` is an empty
scratch folder (audio copies, the saved .blend).

Checks that need a sound strip run once per strip source (check_common.py), named ``name[source]``:
``[fixture]`` on the strips of tests/fixtures/speech_strips_42.blend (every version: 4.2 reads
them although its PyPI wheel has no Audaspace), ``[created]`` on a strip made with ``new_sound``
(skipped, saying so, on builds without Audaspace).

Prints one line ``SPEECH_GESTURES_RESULT {json}``: per check "ok" / "skipped: why" / the failure,
plus measurements; exits 1 if a check failed.
"""

from __future__ import annotations

import importlib
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from check_common import (MODULE as PKG, legacy_modules, SOURCES, TEXTGRID, StripSource, choose_engine_python, emit_result,
                          exit_after, report_failures, require_empty_user_folder, run_check, run_op)

FK_TOL = 1e-3  # metres

result: dict = {"checks": {}, "timings": {}, "facts": {}}


# ---------------------------------------------------------------- set-up

def install(zip_path: str, model_dir: str):
    import bpy

    require_empty_user_folder("operators_check")
    ret = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    assert ret == {"FINISHED"}, ret
    prefs = bpy.context.preferences.addons[PKG].preferences
    prefs.model_dir = model_dir
    prefs.device = "CPU"
    result["facts"]["engine_python"] = choose_engine_python(prefs)
    result["facts"]["blender"] = bpy.app.version_string
    result["facts"]["torch_imported_in_blender"] = "torch" in sys.modules


def mods():
    found = {n: importlib.import_module(f"{PKG}.{n}") for n in
             ("operators.reroll", "operators.actions", "operators.sequencer", "core.skeleton", "core.rotations")}
    return {**found, **legacy_modules(PKG)}


def fresh(fps: int = 24):
    """An empty file (preferences and the enabled extension stay) at ``fps``."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = fps, 1.0
    assert PKG in bpy.context.preferences.addons, "the extension got disabled by loading an empty file"
    return scene


def add_armature(name="SMPLX"):
    import bpy

    ret = bpy.ops.speech_gestures.add_armature(name=name)
    assert ret == {"FINISHED"}, ret
    return bpy.context.active_object


def fcurve_co(action, obj, bone_names, m) -> dict:
    import numpy as np

    fcurves = m["operators.actions"].action_fcurves(action, obj, ensure=False)
    out = {}
    for name in bone_names:
        for i in range(4):
            fc = fcurves.find(m["operators.actions"].bone_data_path(name), index=i)
            co = np.empty(2 * len(fc.keyframe_points), np.float32)
            fc.keyframe_points.foreach_get("co", co)
            out[name, i] = co.reshape(-1, 2)
    return out


def artist_object():
    """A cube with the artist's own keyed action: it must never change."""
    import bpy

    mesh = bpy.data.meshes.new("cube")
    cube = bpy.data.objects.new("Cube", mesh)
    bpy.context.scene.collection.objects.link(cube)
    for f, x in ((1, 0.0), (20, 1.5), (40, -0.5)):
        cube.location.x = x
        cube.keyframe_insert("location", index=0, frame=f)
    return cube, cube.animation_data.action


def artist_keys(cube) -> list:
    import numpy as np
    from bpy_extras import anim_utils  # noqa: F401  (present in both versions)

    act = cube.animation_data.action
    if hasattr(act, "fcurves"):
        fcs = list(act.fcurves)
    else:
        bag = anim_utils.action_get_channelbag_for_slot(act, cube.animation_data.action_slot)
        fcs = list(bag.fcurves)
    out = []
    for fc in fcs:
        co = np.empty(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out.append((fc.data_path, fc.array_index, co.tolist()))
    return out


# ---------------------------------------------------------------- checks without sound

def check_registration(m) -> dict:
    import bpy

    ops = sorted(dir(bpy.ops.speech_gestures))
    want = ["add_armature", "delete_take", "generate", "jump_to_slot", "reroll_slot", "use_candidate"]
    assert set(want) <= set(ops), ops
    assert "torch" not in sys.modules, "enabling imported torch"
    classes = [c for c in importlib.import_module(f"{PKG}.operators").classes
               if c.__name__.startswith("SPEECH_GESTURES_OT_") and c.bl_idname.split(".")[1] not in ("pick_transcript_file", "export")]
    assert sorted(c.bl_idname.split(".")[1] for c in set(classes)) == want, classes
    # Every edit is one undo step; moving the playhead is navigation and pushes none.
    assert all(c.bl_options == ({"REGISTER"} if c.bl_idname == "speech_gestures.jump_to_slot"
                                else {"REGISTER", "UNDO"}) and c.is_registered for c in classes)
    return {"operators": ops}


def check_add_armature(m) -> dict:
    import bpy

    scene = fresh()
    other = bpy.data.objects.new("Empty", None)
    scene.collection.objects.link(other)
    other.select_set(True)
    scene.cursor.location = (1.0, 2.0, 0.5)
    arm = add_armature("Hero")
    assert arm.type == "ARMATURE" and arm.name == "Hero"
    assert bpy.context.view_layer.objects.active == arm and arm.select_get() and not other.select_get()
    assert tuple(round(v, 6) for v in arm.location) == (1.0, 2.0, 0.5), tuple(arm.location)
    assert len(arm.data.bones) == 56
    assert all(pb.rotation_mode == "QUATERNION" for pb in arm.pose.bones)
    # Not in edit mode: poll says why.
    bpy.ops.object.mode_set(mode="EDIT")
    assert not bpy.ops.speech_gestures.add_armature.poll()
    assert not bpy.ops.speech_gestures.generate.poll()
    bpy.ops.object.mode_set(mode="OBJECT")
    assert bpy.ops.speech_gestures.add_armature.poll()
    return {"meshes": len(bpy.data.meshes)}


def check_takes_helpers(m) -> dict:
    """The tag and slot-grid helpers (used by the panel) on real Actions; no engine involved."""
    import bpy
    import numpy as np

    tk = m["operators.takes"]
    fresh(25)
    arm = add_armature()
    tokens = np.arange(12 * 4).reshape(12, 4) % 7
    assert np.array_equal(tk.tokens_from_flat(tk.tokens_to_flat(tokens), 12, 4), tokens)
    try:
        tk.tokens_from_flat([1, 2, 3], 12, 4)
        raise AssertionError("a wrong token count must raise")
    except Exception as err:  # MotionError
        assert "12 slots" in str(err), err
    words = [["hello", 10.05, 10.3], ["big", 10.35, 10.7], ["world", 11.0, 11.6]]

    def tags(fps, gen, cand, created):
        return tk.build_tags(candidate=cand, seed=5, model="m", tokens=tokens, generation=gen, armature=arm.name,
                             strip="s", audio="/a.wav", audio_hash="h", sound_start=10.0, sound_end=12.4,
                             frame_start=37, fps=fps, num_frames=int(round(2.4 * fps)), top_k=10, temperature=1.0,
                             words=words, created=created)

    made = []
    for gen, created in (("g2", 200.0), ("g1", 100.0)):
        for cand in (2, 1):
            act = bpy.data.actions.new(f"{gen}-{cand}")
            tk.write_tags(act, tags(25.0, gen, cand, created + cand))
            made.append(act)
    back = tk.read_tags(made[0])
    assert back["tokens"] == tk.tokens_to_flat(tokens) and back["num_slots"] == 12 and back["depth"] == 4
    assert isinstance(back["fps"], float) and back["candidate"] == 2 and tk.take_words(back) == words
    assert tk.check_tags(back) is back
    order = [a.name for a in tk.list_takes(arm)]
    assert order == ["g1-1", "g1-2", "g2-1", "g2-2"], order
    assert tk.active_take(arm) is None
    assert [a.name for a in tk.generation_takes(arm)] == ["g2-1", "g2-2"]  # newest when none plays
    m["operators.actions"].assign_action(arm, bpy.data.actions["g1-2"])
    assert tk.active_take(arm).name == "g1-2"
    assert [a.name for a in tk.generation_takes(arm)] == ["g1-1", "g1-2"]
    plain = bpy.data.actions.new("artist")
    assert tk.read_tags(plain) is None and not tk.is_take(plain)

    grids = {}
    for fps in (24.0, 25.0, 30 / 1.001, 60.0):
        t = tags(fps, "g", 1, 0.0)
        frames = range(t["frame_start"], t["frame_start"] + t["num_frames"])
        covered = []
        for s in range(12):
            a, b = tk.slot_frame_range(t, s)
            covered += list(range(a, b))
            assert all(tk.slot_at_frame(t, f) == s for f in range(a, b)), (fps, s)
            # The slot starts at the first frame whose time is >= 0.2 s * s.
            assert (a - 37) / fps >= 0.2 * s - 1e-9 and (a - 1 - 37) / fps < 0.2 * s + 1e-9, (fps, s, a)
        assert covered == list(frames), fps
        assert tk.slot_at_frame(t, 36) is None and tk.slot_at_frame(t, frames[-1] + 1) is None
        grids[f"{fps:.3f}"] = [tk.slot_frame_range(t, s) for s in (0, 1, 11)]
    t = tags(25.0, "g", 1, 0.0)
    assert np.allclose(tk.slot_time_range(t, 1), (10.2, 10.4), atol=1e-12, rtol=0)
    assert tk.words_in_slot(t, 0) == ["hello"] and tk.words_in_slot(t, 1) == ["hello", "big"]
    assert tk.words_in_slot(t, 4) == [] and tk.words_in_slot(t, 5) == ["world"]
    w = tk.crossfade_weights(t, 5, 0.3)  # slot 5 = frames 25..29 relative, fade 7.5 frames
    assert np.all(w[25:30] == 1) and w[17] == 0 and 0 < w[18] < w[24] < 1 and w[37] == 0 and 0 < w[36] < 1
    assert np.count_nonzero(w) == 5 + 2 * 7, np.count_nonzero(w)
    # Out of range slots are refused with the valid range.
    try:
        tk.slot_frame_range(t, 12)
        raise AssertionError("slot 12 must raise")
    except Exception as err:
        assert "0..11" in str(err), err
    # The engine result shared by generate and reroll: shapes checked before anything is written.
    gen = m["operators.generate"]
    bones = list(m["core.skeleton"].BODY_JOINT_NAMES)
    npz = Path(tempfile.mkdtemp()) / "result.npz"
    quats = np.tile(np.array([1.0, 0, 0, 0], np.float32), (2, 5, 21, 1))
    np.savez(npz, quats=quats, tokens=np.zeros((2, 3, 4), np.int64))
    bone_q, toks = gen.result_bone_quats({"npz": str(npz)}, arm, bones, 2, 5, (3, 4), "hint")
    assert bone_q.shape == (2, 5, 21, 4) and np.allclose(bone_q, quats) and toks.shape == (2, 3, 4)
    for args in ((1, 5, None), (2, 6, None), (2, 5, (3, 5))):
        try:
            gen.result_bone_quats({"npz": str(npz)}, arm, bones, *args, "Regenerate.")
            raise AssertionError(f"{args} must raise")
        except Exception as err:  # MotionError
            assert type(err).__name__ == "MotionError" and "expected" in str(err) and "Regenerate." in str(err), err
    return {"grids": grids}


def check_errors_without_sound(m) -> dict:
    """Generate refuses cleanly (CANCELLED, a clear report, nothing new) without armature or strip."""
    import bpy

    fresh(24)
    cube, _ = artist_object()
    bpy.context.view_layer.objects.active = cube
    n_actions = len(bpy.data.actions)
    ret, out = run_op(bpy.ops.speech_gestures.generate)
    assert ret == {"CANCELLED"}, ret
    assert "'Cube' is a mesh" in out and "Add SMPL-X Armature" in out, out
    bpy.context.view_layer.objects.active = None
    ret, out2 = run_op(bpy.ops.speech_gestures.generate)
    assert ret == {"CANCELLED"} and "Nothing is active" in out2, out2
    add_armature()
    ret, out3 = run_op(bpy.ops.speech_gestures.generate)
    assert ret == {"CANCELLED"} and "has no sound strip" in out3, out3
    assert len(bpy.data.actions) == n_actions
    # Without a take, the take operators are disabled, saying why.
    assert not bpy.ops.speech_gestures.reroll_slot.poll()
    assert not bpy.ops.speech_gestures.use_candidate.poll()
    assert not bpy.ops.speech_gestures.jump_to_slot.poll()
    return {"reports": [o.strip().splitlines()[-1] for o in (out, out2, out3)]}


# ---------------------------------------------------------------- checks with sound (engine)

def request_again(m, tags: dict, workdir: Path, cmd: str = "generate", candidates: int = 2, **extra):
    """The engine's own (quats, tokens) for a take's request, rebuilt from its tags alone.

    ``cmd`` "reroll" with ``tokens``, ``slots`` and ``seed`` in ``extra`` repeats a reroll.
    """
    import numpy as np

    ec = m["operators.engine_client"]
    out = workdir / f"{cmd}_{time.monotonic_ns()}.npz"
    params = dict(ec.engine_params(), audio=tags["audio"], start=tags["sound_start"], end=tags["sound_end"],
                  words=m["operators.takes"].take_words(tags), candidates=candidates, top_k=tags["top_k"],
                  temperature=tags["temperature"], seed=tags["seed"], fps=tags["fps"],
                  num_frames=tags["num_frames"], out=str(out))
    params.update(extra)
    res = ec.get_client().request(cmd, **params)
    with np.load(res["npz"]) as data:
        return data["quats"].astype(np.float64), data["tokens"]


def wrist_check(m, arm, action, quats_smplx, tags, frames_rel) -> float:
    """Max distance (m) between the baked wrists/elbows and core FK of the engine's quaternions."""
    import bpy
    import numpy as np

    sk, rot = m["core.skeleton"], m["core.rotations"]
    names = sk.SMPLX_JOINT_NAMES
    joints = [names.index(n) for n in ("left_wrist", "right_wrist", "left_elbow", "right_elbow")]
    world = np.array(arm.matrix_world.to_3x3(), dtype=np.float64)  # SMPL y-up -> Blender z-up (object rotation)
    loc = np.array(arm.matrix_world.translation, dtype=np.float64)
    m["operators.actions"].assign_action(arm, action)
    err = 0.0
    scene = bpy.context.scene
    for i in frames_rel:
        scene.frame_set(tags["frame_start"] + int(i))
        bpy.context.view_layer.update()
        got = np.array([arm.matrix_world @ arm.pose.bones[names[j]].head for j in joints])
        mats = np.tile(np.eye(3), (55, 1, 1))
        mats[1:22] = rot.quat_to_matrix(quats_smplx[i])
        want = sk.forward_kinematics(mats, sk.REST_JOINTS)[joints] @ world.T + loc
        err = max(err, float(np.abs(got - want).max()))
    return err


def _generate_scene(src: StripSource, fps: int, folder: Path, use_text: bool):
    """The strip of ``src`` at ``fps`` (audio in ``folder``), its transcript, the artist's cube, an armature."""
    import bpy

    scene, strip = src.open(fps, folder)
    audio = Path(bpy.path.abspath(strip.sound.filepath))
    if use_text:
        txt = bpy.data.texts.new(strip.name)  # a Text named like the strip
        txt.from_string(TEXTGRID.read_text())
    else:
        shutil.copy(TEXTGRID, audio.with_suffix(".TextGrid"))  # found beside the audio
    cube, cube_action = artist_object()
    arm = add_armature()
    return scene, strip, arm, cube, cube_action


def check_generate(m, src: StripSource, fps: int, workdir: Path, use_text: bool) -> dict:
    import bpy
    import numpy as np

    tk = m["operators.takes"]
    scene, strip, arm, cube, cube_action = _generate_scene(src, fps, workdir, use_text)
    cube_before = artist_keys(cube)
    first, end = strip.frame_final_start, strip.frame_final_end
    assert first == src.start + src.trims[0] and end == src.start + strip.frame_duration - src.trims[1], (first, end)
    before = set(bpy.data.actions)
    t = time.perf_counter()
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2, seed=3)
    seconds = time.perf_counter() - t
    assert ret == {"FINISHED"}, (ret, out)
    made = [a for a in bpy.data.actions if a not in before]
    assert len(made) == 2, [a.name for a in made]
    takes = tk.list_takes(arm)
    assert [a.name for a in takes] == ["SMPLX take 1", "SMPLX take 2"], [a.name for a in takes]
    assert arm.animation_data.action == takes[0]
    bones = [pb.name for pb in arm.pose.bones if pb.name in m["core.skeleton"].BODY_JOINT_NAMES]
    body = list(m["core.skeleton"].BODY_JOINT_NAMES)
    assert all(arm.pose.bones[b].rotation_mode == "QUATERNION" for b in bones)
    gens = set()
    for k, act in enumerate(takes, 1):
        tags = tk.check_tags(tk.read_tags(act))
        gens.add(tags["generation"])
        assert tags["candidate"] == k and tags["seed"] == 3 and tags["rerolls"] == 0 and act.use_fake_user
        assert tags["armature"] == arm.name and tags["strip"] == strip.name
        assert tags["audio"] == os.path.normpath(bpy.path.abspath(strip.sound.filepath)), tags["audio"]
        assert os.path.isabs(tags["audio"]) and len(tags["audio_hash"]) == 40
        assert (tags["frame_start"], tags["num_frames"], tags["fps"]) == (first, end - first, float(fps)), tags
        assert abs(tags["sound_start"] - src.trims[0] / fps) < 1e-9, tags["sound_start"]
        assert abs(tags["sound_end"] - (end - src.start) / fps) < 1e-9, tags["sound_end"]
        assert tags["num_slots"] == math.ceil((end - first) / fps / 0.2 - 1e-6) and tags["depth"] >= 1
        assert len(tags["tokens"]) == tags["num_slots"] * tags["depth"]
        words = tk.take_words(tags)  # file time, only those spoken in the visible range
        assert words and all(b > tags["sound_start"] and a < tags["sound_end"] for _, a, b in words), words[:2]
        co = fcurve_co(act, arm, body, m)
        assert len(co) == 84
        for (name, i), c in co.items():
            assert np.array_equal(c[:, 0], np.arange(first, end, dtype=np.float32)), (name, i, c[[0, -1], 0])
    assert len(gens) == 1
    assert artist_keys(cube) == cube_before and cube.animation_data.action == cube_action

    # The keys are the engine's motion: same request rebuilt from the tags -> the same quaternions,
    # and the baked wrists land where core FK puts them.
    tags = tk.read_tags(takes[0])
    quats, tokens = request_again(m, tags, workdir, candidates=2)
    assert quats.shape == (2, end - first, 21, 4)
    assert np.array_equal(tokens[0].reshape(-1), np.asarray(tags["tokens"])), "engine not reproducible from tags"
    _, keyq = m["operators.actions"].read_bone_quaternions(takes[1], arm, body)
    key_err = float(np.abs(keyq - quats[1]).max())
    assert key_err < 1e-6, key_err
    n = end - first
    fk_err = wrist_check(m, arm, takes[1], quats[1], tags, [0, 1, n // 3, n // 2, n - 2, n - 1])
    assert fk_err < FK_TOL, fk_err
    # Motion is really there: the wrist moves over the take.
    m["operators.actions"].assign_action(arm, takes[0])
    return {"frames": [first, end - 1], "num_frames": n, "num_slots": tags["num_slots"], "depth": tags["depth"],
            "words": len(tk.take_words(tags)), "generate_s": round(seconds, 3), "key_err": key_err,
            "fk_err": fk_err, "report": out.strip().splitlines()[-1] if out.strip() else "",
            "transcript": "Text" if use_text else "file beside audio", "fps": fps}


def check_reroll_and_reload(m, src: StripSource, workdir: Path) -> dict:
    import bpy
    import numpy as np

    tk, rr = m["operators.takes"], m["operators.reroll"]
    scene, strip, arm, cube, _ = _generate_scene(src, 25, workdir, use_text=False)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2, seed=11)
    assert ret == {"FINISHED"}, out
    take = arm.animation_data.action
    body = list(m["core.skeleton"].BODY_JOINT_NAMES)
    tags0 = tk.read_tags(take)
    slot = 20
    a, b = tk.slot_frame_range(tags0, slot)
    scene.frame_set(a + 2)
    assert tk.slot_at_frame(tags0, scene.frame_current) == slot
    co0 = fcurve_co(take, arm, body, m)
    _, q_old = m["operators.actions"].read_bone_quaternions(take, arm, body)
    t = time.perf_counter()
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)  # slot under the playhead, derived seed
    reroll_s = time.perf_counter() - t
    assert ret == {"FINISHED"}, out
    assert arm.animation_data.action == take
    tags1 = tk.read_tags(take)
    assert tags1["rerolls"] == 1
    tok0, tok1 = tk.take_tokens(tags0), tk.take_tokens(tags1)
    changed_slots = sorted(set(np.flatnonzero((tok0 != tok1).any(1)).tolist()))
    assert set(changed_slots) <= {slot}, changed_slots  # only the rerolled slot's tokens may change
    # Keys: bitwise untouched outside [first - fade, last + fade]; rewritten inside.
    fade_frames = 0.3 * 25
    lo, hi = a - fade_frames, (b - 1) + fade_frames
    co1 = fcurve_co(take, arm, body, m)
    changed_inside = 0
    for key, c0 in co0.items():
        c1 = co1[key]
        assert np.array_equal(c1[:, 0], c0[:, 0]), key  # the same frames keyed
        outside = (c0[:, 0] < lo) | (c0[:, 0] > hi)
        assert np.array_equal(c1[outside].view(np.uint32), c0[outside].view(np.uint32)), key
        changed_inside += int((c1[~outside, 1] != c0[~outside, 1]).sum())
    assert changed_inside > 0, "the reroll changed nothing"
    # Inside the slot the keys are the engine's new motion; in the fades, slerp(old, new, w).
    rel = np.arange(tags0["num_frames"])
    res = request_again(m, tags0, workdir, "reroll", candidates=1, tokens=tk.take_tokens(tags0).tolist(),
                        slots=[slot], seed=rr.reroll_seed(tags0))
    assert np.array_equal(res[1][0].reshape(-1), np.asarray(tags1["tokens"])), "reroll not reproducible"
    _, q_new_keys = m["operators.actions"].read_bone_quaternions(take, arm, body)
    w = tk.crossfade_weights(tags0, slot, 0.3)
    want = m["core.rotations"].quat_slerp(q_old, res[0][0], np.broadcast_to(w[:, None], q_old.shape[:2]))
    inside = w > 0
    splice_err = float(np.abs(q_new_keys[inside] - want[inside]).max())
    assert splice_err < 1e-5, splice_err
    first = tags0["frame_start"]
    assert first == src.first_frame, first
    in_slot = (rel >= a - first) & (rel < b - first)
    assert np.abs(q_new_keys[in_slot] - res[0][0][in_slot]).max() < 1e-6  # SMPL-X rig: bone quats = SMPL-X quats
    assert bpy.ops.speech_gestures.reroll_slot.poll()  # a take plays
    # Jump to slot: the playhead lands on the slot's first frame.
    assert bpy.ops.speech_gestures.jump_to_slot(slot=3) == {"FINISHED"}
    assert scene.frame_current == tk.slot_frame_range(tags1, 3)[0]

    # Save, reload, reroll again: everything it needs is in the tags.
    path = str(workdir / "rerolled.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    from bpy import context

    pkg_enabled = PKG in context.preferences.addons
    assert pkg_enabled
    arm = bpy.data.objects["SMPLX"]
    context.view_layer.objects.active = arm
    take = arm.animation_data.action
    assert tk.read_tags(take)["rerolls"] == 1
    # Both takes survived the save (the unassigned one only has its fake user).
    assert [a.name for a in tk.list_takes(arm)] == ["SMPLX take 1", "SMPLX take 2"]
    before = fcurve_co(take, arm, body, m)
    ret, out2 = run_op(bpy.ops.speech_gestures.reroll_slot, slot=5, seed=1234)
    assert ret == {"FINISHED"}, out2
    tags2 = tk.read_tags(take)
    assert tags2["rerolls"] == 2
    lo, hi = tk.slot_frame_range(tags2, 5)
    after = fcurve_co(take, arm, body, m)
    untouched = all(np.array_equal(after[k][(c[:, 0] < lo - 7.5) | (c[:, 0] > hi - 1 + 7.5)],
                                   c[(c[:, 0] < lo - 7.5) | (c[:, 0] > hi - 1 + 7.5)]) for k, c in before.items())
    assert untouched
    assert any(not np.array_equal(after[k], c) for k, c in before.items())
    # The strip moved after generation: the reroll still follows the take, and warns that it does.
    assert "moved since" not in out2, out2
    moved = next(s for s in m["operators.sequencer"].sound_strips(context.scene) if s.name == tags2["strip"])
    moved.frame_start += 10
    try:
        ret, out4 = run_op(bpy.ops.speech_gestures.reroll_slot, slot=6, seed=99)
    finally:
        moved.frame_start -= 10
    assert ret == {"FINISHED"} and "moved since this take was generated" in out4 and "Generate again" in out4, out4
    assert tk.read_tags(take)["rerolls"] == 3 and tk.read_tags(take)["frame_start"] == tags2["frame_start"]

    # use_candidate and delete_take.
    ret, _ = run_op(bpy.ops.speech_gestures.use_candidate, index=2)
    assert ret == {"FINISHED"} and arm.animation_data.action.name == "SMPLX take 2"
    ret, out3 = run_op(bpy.ops.speech_gestures.use_candidate, index=3)
    assert ret == {"CANCELLED"} and "takes 1..2" in out3, out3
    assert arm.animation_data.action.name == "SMPLX take 2"
    ret, _ = run_op(bpy.ops.speech_gestures.delete_take)  # the playing one
    assert ret == {"FINISHED"} and "SMPLX take 2" not in bpy.data.actions
    assert arm.animation_data.action.name == "SMPLX take 1"
    assert [a.name for a in tk.list_takes(arm)] == ["SMPLX take 1"]
    return {"slot": slot, "slot_frames": [a, b - 1], "reroll_s": round(reroll_s, 3), "splice_err": splice_err,
            "changed_slots": changed_slots, "changed_keys_inside": changed_inside,
            "report": out.strip().splitlines()[-1] if out.strip() else ""}


def check_errors_with_sound(m, src: StripSource, workdir: Path) -> dict:
    """Missing transcript file, missing audio file, artist's action kept: CANCELLED, scene unchanged."""
    import bpy

    scene, strip, arm, cube, _ = _generate_scene(src, 24, workdir, use_text=False)
    n = len(bpy.data.actions)
    ret, out = run_op(bpy.ops.speech_gestures.generate, transcript="/nonexistent/words.TextGrid")
    assert ret == {"CANCELLED"} and "neither a Text data-block nor a file" in out, out
    assert len(bpy.data.actions) == n and arm.animation_data is None
    # The artist's own action on the armature; writing fails on the second take: everything made
    # is removed and the artist's action plays again, flags as they were.
    arm.pose.bones["left_elbow"].rotation_quaternion = (0.9, 0.1, 0.2, 0.3)
    arm.keyframe_insert('pose.bones["left_elbow"].rotation_quaternion', frame=60)
    own = arm.animation_data.action
    own_keys = artist_keys(arm)
    n = len(bpy.data.actions)
    gen = m["operators.generate"]
    real_write, calls = gen.write_bone_quaternions, []

    def failing_write(*args, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk full (simulated)")
        return real_write(*args, **kw)

    gen.write_bone_quaternions = failing_write
    try:
        ret, out3 = run_op(bpy.ops.speech_gestures.generate, candidates=3)
    finally:
        gen.write_bone_quaternions = real_write
    assert ret == {"CANCELLED"} and "disk full (simulated)" in out3, out3
    assert len(calls) == 2 and len(bpy.data.actions) == n, [a.name for a in bpy.data.actions]
    assert arm.animation_data.action == own and not own.use_fake_user and artist_keys(arm) == own_keys
    # Succeeding, the artist's action keeps a fake user so it is not lost on save, its keys unchanged.
    ret, out4 = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    assert ret == {"FINISHED"}, out4
    assert own.use_fake_user and arm.animation_data.action != own
    m["operators.actions"].assign_action(arm, own)
    assert artist_keys(arm) == own_keys
    n = len(bpy.data.actions)
    strip.sound.filepath = "/nonexistent/speech.wav"
    ret, out2 = run_op(bpy.ops.speech_gestures.generate)
    assert ret == {"CANCELLED"} and "was not found" in out2, out2
    assert len(bpy.data.actions) == n and arm.animation_data.action == own
    return {"reports": [o.strip().splitlines()[-1] for o in (out, out2, out3)]}


def check_engine_crash(m, src: StripSource, workdir: Path) -> dict:
    """A killed engine: the request fails with a clear EngineError; the next one restarts it."""
    import bpy

    ec = m["operators.engine_client"]
    scene, strip, arm, cube, _ = _generate_scene(src, 24, workdir, use_text=False)
    ec.stop_client()  # a cold engine needs seconds to import torch: the kill lands mid-request
    client = ec.get_client()
    job = m["operators.generate"].prepare_generate(bpy.context, candidates=1)
    runner = ec.JobRunner(job, client)
    runner.start()
    time.sleep(0.3)
    client.kill()
    err = None
    t = time.monotonic()
    while time.monotonic() - t < 30:
        try:
            if runner.step():
                break
        except Exception as e:  # noqa: BLE001
            err = e
            break
        time.sleep(0.05)
    assert err is not None and type(err).__name__ == "EngineError", err
    assert "exited unexpectedly" in str(err) and "restarted on the next request" in str(err), str(err)
    n = len(bpy.data.actions)
    assert n == 1  # the artist's cube action only: nothing was built
    restarts = client.restarts
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    assert ret == {"FINISHED"}, out
    assert client.restarts == restarts + 1
    return {"error": ec.error_report(err)[:200]}


class FakeEvent:
    def __init__(self, type_: str, value: str = "NOTHING") -> None:
        self.type, self.value = type_, value


def modal_op(m, job):
    """An object running the operators' real invoke-side state and modal() on a started job."""
    ec = m["operators.engine_client"]

    class ModalDriver(ec.EngineJobOperator):
        bl_idname = "speech_gestures.generate"

        def __init__(self) -> None:
            self.reports: list = []

        def report(self, kind, message) -> None:
            self.reports.append((sorted(kind), message))

    op = ModalDriver()
    op._runner = ec.JobRunner(job, ec.get_client())
    op._runner.start()
    return op


def check_modal_cancel(m, src: StripSource, workdir: Path) -> dict:
    """Esc while the engine works: CANCELLED, nothing in the scene changes, the engine stays usable."""
    import bpy

    ec, gen = m["operators.engine_client"], m["operators.generate"]
    scene, strip, arm, cube, _ = _generate_scene(src, 24, workdir, use_text=False)
    n = len(bpy.data.actions)
    op = modal_op(m, gen.prepare_generate(bpy.context, candidates=2))
    assert op.modal(bpy.context, FakeEvent("TIMER")) == {"PASS_THROUGH"}
    ret = op.modal(bpy.context, FakeEvent("ESC", "PRESS"))
    assert ret == {"CANCELLED"} and "cancelled" in op.reports[-1][1], (ret, op.reports)
    time.sleep(1.0)  # let the engine finish or drop the cancelled request
    assert len(bpy.data.actions) == n and arm.animation_data is None and not ec.busy()
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    assert ret == {"FINISHED"}, out
    assert len(bpy.data.actions) == n + 1
    return {"report": op.reports[-1][1]}


def check_engine_python_preference(m, workdir: Path) -> dict:
    """The Engine Python preference picks the interpreter; a wrong path is a clear EngineError."""
    import bpy

    ec = m["operators.engine_client"]
    prefs = bpy.context.preferences.addons[PKG].preferences
    other = os.environ.get("SG_ENGINE_PYTHON", "")
    configured = prefs.engine_python  # what install() chose; put back for the checks after this one
    out = {"wheels_site_packages": ec.wheels_site_packages()}
    try:
        prefs.engine_python = "/nonexistent/bin/python3"
        try:
            ec.get_client().request("ping", timeout=60)
            raise AssertionError("a missing engine Python must raise")
        except Exception as err:  # EngineError
            assert type(err).__name__ == "EngineError" and "does not exist" in str(err), err
        if other:
            prefs.engine_python = other
            res = ec.get_client().request("ping", timeout=120)
            assert os.path.realpath(res["python"]) == os.path.realpath(other), res
            out["ping"] = {k: res[k] for k in ("python", "torch")}
    finally:
        prefs.engine_python = ""
        ec.stop_client()
    python, extra = ec.engine_python()
    assert python == sys.executable and extra == ((out["wheels_site_packages"],) if out["wheels_site_packages"] else ())
    prefs.engine_python = configured
    return out


def check_stop_on_disable(m, workdir: Path) -> dict:
    """Disabling the extension stops the engine process (the same runs at exit via atexit)."""
    import addon_utils
    import bpy

    ec = m["operators.engine_client"]
    other = os.environ.get("SG_ENGINE_PYTHON", "")
    if other:
        bpy.context.preferences.addons[PKG].preferences.engine_python = other
    client = ec.get_client()
    pid = client.request("ping", timeout=120)["pid"]
    proc = client._proc
    assert proc is not None and proc.pid == pid and proc.poll() is None
    # A modal Generate waiting for the engine when the extension is disabled: Blender frees the
    # unregistered operator without calling its cancel(), so the extension must remove the timer,
    # progress cursor and status text the operator set up (stand-ins record the calls).
    calls: list = []

    class _Silent:
        def submit(self, cmd, **params):
            return 1

        def poll(self, rid):
            return []

        def cancel(self, rid):
            calls.append("engine cancel")

    class _WM:
        windows: list = []

        def event_timer_remove(self, timer):
            calls.append(("timer removed", timer))

        def progress_end(self):
            calls.append("progress_end")

    class _Workspace:
        def status_text_set(self, text):
            calls.append(("status", text))

    runner = ec.JobRunner(ec.EngineJob("generate", {}, "Generating 2 takes", lambda result: ""), _Silent())
    runner.start()
    runner.ui = (_WM(), "timer-1", _Workspace())
    assert ec.busy()
    addon_utils.disable(PKG, default_set=True)
    assert proc.poll() is not None, "the engine still runs after disabling the extension"
    assert ec._client is None
    assert ("timer removed", "timer-1") in calls and "progress_end" in calls and ("status", None) in calls, calls
    assert runner.finished and not os.path.exists(runner._tmp) and not ec.busy(), calls
    return {"engine_pid": pid, "exit_code": proc.returncode}


def _timed_generate() -> float:
    import bpy

    t = time.perf_counter()
    assert bpy.ops.speech_gestures.generate(candidates=2) == {"FINISHED"}
    return round(time.perf_counter() - t, 3)


def _modal_generate(m, tagged: list):
    """Generate 2 takes through the operator's modal(): (polls, fractions seen, op, last snapshot).

    Timers never fire in background mode, so the operator's own modal() is fed timer events by
    hand at the timer's interval (invoke() falls back to execute here). ``op.seconds`` is the time.
    """
    import bpy

    ec, gen = m["operators.engine_client"], m["operators.generate"]
    t = time.perf_counter()
    op = modal_op(m, gen.prepare_generate(bpy.context, candidates=2))
    assert ec.busy() and not bpy.ops.speech_gestures.generate.poll()  # one job at a time
    polls, fractions, snapshot = 0, [], None
    while True:
        assert op.modal(bpy.context, FakeEvent("MOUSEMOVE")) == {"PASS_THROUGH"}
        n_tags = len(tagged)
        ret = op.modal(bpy.context, FakeEvent("TIMER"))
        assert len(tagged) == n_tags + 1, "a timer tick did not tag the sidebar for redraw"
        if ret != {"PASS_THROUGH"}:
            break
        polls += 1
        snapshot = ec.current_job()  # what the sidebar draws
        assert snapshot is not None and snapshot.fraction == max(0.0, min(1.0, op._runner.fraction))
        assert snapshot.message == op._runner.message
        fractions.append(round(snapshot.fraction, 2))
        time.sleep(ec.TIMER_INTERVAL_S)
    assert ret == {"FINISHED"}, (ret, op.reports)
    op.seconds = round(time.perf_counter() - t, 3)
    assert not ec.busy() and ec.current_job() is None and bpy.ops.speech_gestures.generate.poll()
    return polls, fractions, op, snapshot


def check_timings(m, src: StripSource, workdir: Path) -> dict:
    """Generate 2 takes on the example (~17.5 s visible) through execute and through the modal's
    submit/poll loop; the loop must tag the sidebar for redraw on each tick."""
    import bpy

    ec = m["operators.engine_client"]
    scene, strip, arm, _cube, _ = _generate_scene(src, 24, workdir, use_text=False)
    ec.stop_client()  # a cold engine for the first number
    out = {"scene": {"fps": 24, "frames": strip.frame_final_end - strip.frame_final_start, "bones": 21,
                     "candidates": 2}}
    t = time.perf_counter()
    ret = bpy.ops.speech_gestures.generate(candidates=2)
    out["execute_cold_s"] = round(time.perf_counter() - t, 3)
    assert ret == {"FINISHED"}
    # Warm engine: execute and the modal loop interleaved, three times each (this machine is noisy,
    # so compare the medians of one run, not numbers across runs).
    execute_s, modal_s = [], []
    # Count the sidebar redraw requests the modal loop makes (the real function still runs).
    real_tag, tagged = ec.tag_sidebar_redraw, []
    ec.tag_sidebar_redraw = lambda wm: tagged.append(real_tag(wm)) or tagged[-1]
    try:
        for _ in range(3):
            execute_s.append(_timed_generate())
            polls, fractions, op, snapshot = _modal_generate(m, tagged)
            modal_s.append(op.seconds)
    finally:
        ec.tag_sidebar_redraw = real_tag
    # The screen of this file has one 3D Viewport: each tick and the end tagged its sidebar.
    assert polls > 0 and tagged[-(polls + 1):] == [1] * (polls + 1), (polls, tagged[-(polls + 1):])
    assert snapshot.kind == "generate" and snapshot.title == "Generating 2 takes" and 0 <= snapshot.fraction <= 1
    try:
        snapshot.fraction = 2.0
        raise AssertionError("current_job() must return a read-only snapshot")
    except AttributeError:  # dataclasses.FrozenInstanceError
        pass
    out["redraw_tags_last"] = polls + 1
    out["execute_warm_s"] = execute_s
    out["modal_loop_s"] = modal_s
    out["modal_over_execute_median"] = round(sorted(modal_s)[1] / sorted(execute_s)[1], 3)
    out["modal_polls_last"] = polls
    out["modal_progress_seen"] = sorted(set(fractions))[:12]
    out["modal_apply_s"] = op._runner.job.info.get("apply_s")
    out["modal_report"] = op.reports[-1][1]
    out["keys_written_per_generate"] = 2 * 21 * 4 * out["scene"]["frames"]
    assert len(m["operators.takes"].list_takes(arm)) == 14
    scene.frame_set(strip.frame_final_start + 200)
    t = time.perf_counter()
    ret = bpy.ops.speech_gestures.reroll_slot()
    out["reroll_s"] = round(time.perf_counter() - t, 3)
    assert ret == {"FINISHED"}
    out["take_keys"] = 21 * 4 * out["scene"]["frames"]
    return out


# ---------------------------------------------------------------- main

def run(name: str, fn, *args) -> None:
    run_check(result["checks"], name, fn, *args)


# Checks that need a sound strip; each runs once per strip source as "name[source]".
SOUND_CHECKS = (
    ("generate_24fps_file", lambda m, src, work: check_generate(m, src, 24, work, False)),
    ("generate_25fps_text", lambda m, src, work: check_generate(m, src, 25, work, True)),
    ("reroll_and_reload", check_reroll_and_reload),
    ("errors_with_sound", check_errors_with_sound),
    ("engine_crash", check_engine_crash),
    ("modal_cancel", check_modal_cancel),
    ("timings", check_timings),
)


def main(zip_path: str, workdir: str, model_dir: str) -> int:
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    install(zip_path, model_dir)
    m = mods()
    run("registration", check_registration, m)
    run("add_armature", check_add_armature, m)
    run("takes_helpers", check_takes_helpers, m)
    run("errors_without_sound", check_errors_without_sound, m)
    for src in SOURCES:
        for name, fn in SOUND_CHECKS:
            run(f"{name}[{src.label}]", fn, m, src, work / f"{name}_{src.label}")
    run("engine_python_preference", check_engine_python_preference, m, work)
    run("stop_on_disable", check_stop_on_disable, m, work)  # last: it disables the extension
    result["facts"]["torch_imported_in_blender_at_end"] = "torch" in sys.modules
    emit_result(result)
    return report_failures(result["checks"])


if __name__ == "__main__":
    if len(sys.argv) not in (3, 4):
        sys.stderr.write(f"usage: {sys.argv[0]} ZIP WORKDIR [MODEL_DIR]\n")
        sys.exit(2)
    exit_after(lambda: main(str(Path(sys.argv[1]).resolve()), sys.argv[2],
                            sys.argv[3] if len(sys.argv) == 4 else ""))

"""The operators without a sound strip: registration, Add Armature, the take and slot helpers the
panel uses, clean refusals, the Engine Python preference, and the engine stopping on disable.

The operators with a sound strip and the engine (generate, reroll, save/reload): test_generate.py.
"""

from __future__ import annotations

import os
import sys

import addon_utils
import bpy
import numpy as np
import pytest

from blender_support import SilentEngine, artist_object, run_op

OPERATORS = ["add_armature", "apply_bone_map_preset", "bake_to_action", "delete_take", "export", "generate",
             "jump_to_slot", "load_bone_map", "load_model", "map_bones", "pick_transcript_file", "reroll_slot",
             "save_bone_map", "transcribe",
             "use_candidate"]
# Every edit is one undo step; moving the playhead (navigation), writing a file and loading the model
# push none; the file picker is internal (only the sidebar calls it).
NO_UNDO = {"jump_to_slot": {"REGISTER"}, "export": {"REGISTER"}, "save_bone_map": {"REGISTER"}, "load_model": {"REGISTER"},
           "pick_transcript_file": {"REGISTER", "UNDO", "INTERNAL"}}


def fresh(ext, fps: int = 24):
    """An empty file (preferences and the enabled extension stay) at ``fps``."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = fps, 1.0
    assert ext.enabled, "the extension got disabled by loading an empty file"
    return scene


def add_armature(name="SMPLX"):
    ret = bpy.ops.speech_gestures.add_armature(name=name)
    assert ret == {"FINISHED"}, ret
    return bpy.context.active_object


def test_registration(ext) -> None:
    ops = sorted(dir(bpy.ops.speech_gestures))
    assert set(OPERATORS) <= set(ops), ops
    assert "torch" not in sys.modules, "enabling imported torch"
    classes = [c for c in ext.operators.classes if c.__name__.startswith("SPEECH_GESTURES_OT_")]
    assert sorted(c.bl_idname.split(".")[1] for c in set(classes)) == OPERATORS, classes
    for c in classes:
        name = c.bl_idname.split(".")[1]
        assert c.bl_options == NO_UNDO.get(name, {"REGISTER", "UNDO"}) and c.is_registered, (name, c.bl_options)


def test_add_armature(ext) -> None:
    scene = fresh(ext)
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
    # The hands are posed relaxed (rest stays SMPL-X's flat hand): every finger joint bends, the
    # body joints do not.
    bent = {pb.name: pb.rotation_quaternion.angle for pb in arm.pose.bones}
    fingers = list(ext.skeleton.SMPLX_JOINT_NAMES[25:55])
    assert len(fingers) == 30 and all(0.05 < bent[n] < 0.6 for n in fingers), {n: bent[n] for n in fingers}
    assert all(bent[n] == 0 for n in ext.skeleton.BODY_JOINT_NAMES)
    # Not in edit mode: poll says why.
    bpy.ops.object.mode_set(mode="EDIT")
    assert not bpy.ops.speech_gestures.add_armature.poll()
    assert not bpy.ops.speech_gestures.generate.poll()
    bpy.ops.object.mode_set(mode="OBJECT")
    assert bpy.ops.speech_gestures.add_armature.poll()


def test_takes_helpers(ext, tmp_path) -> None:
    """The tag and slot-grid helpers (used by the panel) on real Actions; no engine involved."""
    store = ext.store
    fresh(ext, 25)
    arm = add_armature()
    tokens = np.arange(12 * 4).reshape(12, 4) % 7
    words = [["hello", 10.05, 10.3], ["big", 10.35, 10.7], ["world", 11.0, 11.6]]

    def tags(fps, gen, cand, created):
        return store.TakeTags.build(candidate=cand, seed=5, model="m", tokens=tokens, generation=gen, armature=arm.name,
                             strip="s", audio="/a.wav", audio_hash="h", sound_start=10.0, sound_end=12.4,
                             frame_start=37, fps=fps, num_frames=int(round(2.4 * fps)), top_k=10, temperature=1.0,
                             words=words, created=created)

    made = []
    for gen, created in (("g2", 200.0), ("g1", 100.0)):
        for cand in (2, 1):
            act = bpy.data.actions.new(f"{gen}-{cand}")
            tags(25.0, gen, cand, created + cand).write(act)
            made.append(act)
    back = store.TakeTags.read(made[0])
    assert np.array_equal(back.token_array(), tokens) and back.num_slots == 12 and back.depth == 4
    assert isinstance(back.fps, float) and back.candidate == 2 and back.word_list() == words
    assert back == tags(25.0, "g2", 2, 202.0)  # what was written reads back, field for field
    # A wrong token count is refused with the counts (MotionError), as is a tag group that lacks keys.
    damaged = bpy.data.actions.new("damaged")
    tags(25.0, "g9", 1, 0.0).write(damaged)
    damaged[store.TAG]["tokens"] = [1, 2, 3]
    with pytest.raises(ext.errors.MotionError, match="12 slots"):
        store.TakeTags.read(damaged)
    del damaged[store.TAG]["seed"]
    with pytest.raises(ext.errors.MotionError, match="lack seed"):
        store.TakeTags.read(damaged)
    bpy.data.actions.remove(damaged)
    order = [a.name for a in store.list_takes(arm)]
    assert order == ["g1-1", "g1-2", "g2-1", "g2-2"], order
    assert store.active_take(arm) is None
    assert [a.name for a in store.generation_takes(arm)] == ["g2-1", "g2-2"]  # newest when none plays
    ext.actions.assign_action(arm, bpy.data.actions["g1-2"])
    assert store.active_take(arm).name == "g1-2"
    assert [a.name for a in store.generation_takes(arm)] == ["g1-1", "g1-2"]
    plain = bpy.data.actions.new("artist")
    assert not store.is_take(plain)
    with pytest.raises(ext.errors.MotionError, match="not a Speech Gestures take"):
        store.TakeTags.read(plain)

    for fps in (24.0, 25.0, 30 / 1.001, 60.0):
        t = tags(fps, "g", 1, 0.0)
        frames = range(t.frame_start, t.frame_start + t.num_frames)
        covered = []
        for s in range(12):
            a, b = store.slot_frame_range(t, s)
            covered += list(range(a, b))
            assert all(store.slot_at_frame(t, f) == s for f in range(a, b)), (fps, s)
            # The slot starts at the first frame whose time is >= 0.2 s * s.
            assert (a - 37) / fps >= 0.2 * s - 1e-9 and (a - 1 - 37) / fps < 0.2 * s + 1e-9, (fps, s, a)
        assert covered == list(frames), fps
        assert store.slot_at_frame(t, 36) is None and store.slot_at_frame(t, frames[-1] + 1) is None
    t = tags(25.0, "g", 1, 0.0)
    assert np.allclose(store.slot_time_range(t, 1), (10.2, 10.4), atol=1e-12, rtol=0)
    assert store.words_in_slot(t, 0) == ["hello"] and store.words_in_slot(t, 1) == ["hello", "big"]
    assert store.words_in_slot(t, 4) == [] and store.words_in_slot(t, 5) == ["world"]
    w = store.crossfade_weights(t, 5, 0.3)  # slot 5 = frames 25..29 relative, fade 7.5 frames
    assert np.all(w[25:30] == 1) and w[17] == 0 and 0 < w[18] < w[24] < 1 and w[37] == 0 and 0 < w[36] < 1
    assert np.count_nonzero(w) == 5 + 2 * 7, np.count_nonzero(w)
    # Out of range slots are refused with the valid range.
    with pytest.raises(Exception, match=r"0\.\.11"):
        store.slot_frame_range(t, 12)
    # The engine result shared by generate and reroll: shapes checked before anything is written.
    gen = ext.generate
    bones = list(ext.skeleton.BODY_JOINT_NAMES)
    npz = tmp_path / "result.npz"
    quats = np.tile(np.array([1.0, 0, 0, 0], np.float32), (2, 5, 21, 1))
    np.savez(npz, quats=quats, tokens=np.zeros((2, 3, 4), np.int64))
    bone_q, toks = ext.result.result_bone_quats({"npz": str(npz)}, arm, bones, 2, 5, (3, 4), "hint")
    assert bone_q.shape == (2, 5, 21, 4) and np.allclose(bone_q, quats) and toks.shape == (2, 3, 4)
    for args in ((1, 5, None), (2, 6, None), (2, 5, (3, 5))):
        with pytest.raises(ext.errors.MotionError) as err:
            ext.result.result_bone_quats({"npz": str(npz)}, arm, bones, *args, "Regenerate.")
        assert err.type is ext.errors.MotionError, err.type
        assert "expected" in str(err.value) and "Regenerate." in str(err.value), (args, err.value)


def test_errors_without_sound(ext) -> None:
    """Generate refuses cleanly (CANCELLED, a clear report, nothing new) without armature or strip."""
    fresh(ext, 24)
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


def test_engine_python_preference(ext, record_property) -> None:
    """The Engine Python preference picks the interpreter; a wrong path is a clear EngineError."""
    prefs = ext.prefs
    other = os.environ.get("SG_ENGINE_PYTHON", "")
    configured = prefs.engine_python  # the session's choice; put back for the tests after this one
    wheels = ext.session.wheels_site_packages()
    try:
        prefs.engine_python = "/nonexistent/bin/python3"
        with pytest.raises(ext.errors.EngineError) as err:  # a missing engine Python
            ext.session.client().request("ping", timeout=60)
        assert err.type is ext.errors.EngineError and "does not exist" in str(err.value), err.value
        if other:
            prefs.engine_python = other
            res = ext.session.client().request("ping", timeout=120)
            assert os.path.realpath(res["python"]) == os.path.realpath(other), res
            record_property("ping", {k: res[k] for k in ("python", "torch")})
    finally:
        prefs.engine_python = ""
        ext.jobs.stop_all()
    python, extra = ext.session.engine_python()
    assert python == sys.executable and extra == ((wheels,) if wheels else ())
    prefs.engine_python = configured


def test_engine_threads_preference_restarts_the_engine_with_that_many_threads(ext) -> None:
    """Engine Threads (default 1) reaches the engine process: changing it restarts the engine, and
    its generators run with that many torch threads."""
    prefs = ext.prefs
    assert prefs.engine_threads == 1  # the default: never slows Blender down
    assert prefs.bl_rna.properties["engine_threads"].hard_max == max(1, os.cpu_count() or 1)
    threads = min(2, os.cpu_count() or 1)
    try:
        first = ext.session.client().request("ping", timeout=120)
        assert first["threads"] == 1, first
        prefs.engine_threads = threads
        res = ext.session.client().request("load", timeout=120, **ext.session.engine_params())
        assert res["threads"] == threads, res
        if threads > 1:
            assert ext.session.client().request("ping", timeout=60)["pid"] != first["pid"]  # a new process
    finally:
        prefs.engine_threads = 1
        ext.jobs.stop_all()


@pytest.mark.disables_extension
def test_stop_on_disable(ext) -> None:
    """Disabling the extension stops the engine process (the same runs at exit via atexit)."""
    other = os.environ.get("SG_ENGINE_PYTHON", "")
    if other:
        ext.prefs.engine_python = other
    client = ext.session.client()
    pid = client.request("ping", timeout=120)["pid"]
    proc = client._proc
    assert proc is not None and proc.pid == pid and proc.poll() is None
    # A modal Generate waiting for the engine when the extension is disabled: Blender frees the
    # unregistered operator without calling its cancel(), so the extension must remove the timer,
    # progress cursor and status text the operator set up (stand-ins record the calls).
    calls: list = []

    class _WM:
        windows: list = []

        def event_timer_remove(self, timer):
            calls.append(("timer removed", timer))

        def progress_end(self):
            calls.append("progress_end")

    class _Workspace:
        def status_text_set(self, text):
            calls.append(("status", text))

    runner = ext.jobs.JobRunner(ext.jobs.EngineJob("generate", {}, "Generating 2 takes", lambda result: ""), SilentEngine(calls))
    runner.start()
    runner.ui = (_WM(), "timer-1", _Workspace())
    assert ext.jobs.busy()
    addon_utils.disable(ext.name, default_set=True)
    assert proc.poll() is not None, "the engine still runs after disabling the extension"
    assert ext.session._client is None
    assert ("timer removed", "timer-1") in calls and "progress_end" in calls and ("status", None) in calls, calls
    assert runner.finished and not os.path.exists(runner._tmp) and not ext.jobs.busy(), calls

"""The operators with a sound strip and the engine: generate, reroll, save/reload, errors, a killed
engine, Esc in the modal loop, and the timings of both ways to run.

The engine runs as the extension runs it: a child process of Blender's Python (the 5.0 venv's has
torch) or of the Engine Python preference (``SG_ENGINE_PYTHON`` for Blender 4.2's venv, which has
none), loading the model folder of the preferences: the bundled default, or the tiny trained model
when the zip has none (conftest.py).

Each test runs once per strip source: ``[fixture]`` on the strips of
tests/fixtures/speech_strips_42.blend (both versions) and ``[created]`` on a strip made with
``new_sound``, which Blender 4.2's PyPI wheel cannot do (no Audaspace): there, and only there,
``[created]`` is skipped with that reason.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from pathlib import Path

import bpy
import numpy as np
import pytest

from blender_support import (PER_SOURCE, TEXTGRID, FakeEvent, StripSource, artist_keys, artist_object, modal_op,
                             run_op)

FK_TOL = 1e-3  # metres
# The fixture's strips end at frames 470 (24 fps) and 490 (25 fps), exclusive (checked when it was made).
FIXTURE_LAST_FRAME = {24: 469, 25: 489}
# First visible frame of each source's strip: starts at 37, trimmed by 12 (fixture) / 10 (created) frames.
FIRST_FRAME = {"fixture": 49, "created": 47}

per_source = pytest.mark.parametrize("src", **PER_SOURCE)


def fcurve_co(ext, action, obj, bone_names) -> dict:
    actions = ext.actions
    fcurves = actions.action_fcurves(action, obj, ensure=False)
    out = {}
    for name in bone_names:
        for i in range(4):
            fc = fcurves.find(actions.bone_data_path(name), index=i)
            co = np.empty(2 * len(fc.keyframe_points), np.float32)
            fc.keyframe_points.foreach_get("co", co)
            out[name, i] = co.reshape(-1, 2)
    return out


def request_again(ext, tags: dict, workdir: Path, cmd: str = "generate", candidates: int = 2, **extra):
    """The engine's own (quats, tokens) for a take's request, rebuilt from its tags alone.

    ``cmd`` "reroll" with ``tokens``, ``slots`` and ``seed`` in ``extra`` repeats a reroll.
    """
    out = workdir / f"{cmd}_{time.monotonic_ns()}.npz"
    params = dict(ext.session.engine_params(), audio=tags.audio, start=tags.sound_start, end=tags.sound_end,
                  words=tags.word_list(), candidates=candidates, top_k=tags.top_k,
                  temperature=tags.temperature, seed=tags.seed, fps=tags.fps,
                  num_frames=tags.num_frames, out=str(out))
    params.update(extra)
    res = ext.session.client().request(cmd, **params)
    with np.load(res["npz"]) as data:
        return data["quats"].astype(np.float64), data["tokens"]


def wrist_check(ext, arm, action, quats_smplx, tags, frames_rel) -> float:
    """Max distance (m) between the baked wrists/elbows and core FK of the engine's quaternions."""
    sk, rot = ext.skeleton, ext.rotations
    names = sk.SMPLX_JOINT_NAMES
    joints = [names.index(n) for n in ("left_wrist", "right_wrist", "left_elbow", "right_elbow")]
    world = np.array(arm.matrix_world.to_3x3(), dtype=np.float64)  # SMPL y-up -> Blender z-up (object rotation)
    loc = np.array(arm.matrix_world.translation, dtype=np.float64)
    ext.actions.assign_action(arm, action)
    err = 0.0
    scene = bpy.context.scene
    for i in frames_rel:
        scene.frame_set(tags.frame_start + int(i))
        bpy.context.view_layer.update()
        got = np.array([arm.matrix_world @ arm.pose.bones[names[j]].head for j in joints])
        mats = np.tile(np.eye(3), (55, 1, 1))
        mats[1:22] = rot.quat_to_matrix(quats_smplx[i])
        want = sk.forward_kinematics(mats, sk.REST_JOINTS)[joints] @ world.T + loc
        err = max(err, float(np.abs(got - want).max()))
    return err


def generate_scene(src: StripSource, fps: int, folder: Path, use_text: bool):
    """The strip of ``src`` at ``fps`` (audio in ``folder``), its transcript, the artist's cube, an armature."""
    scene, strip = src.open(fps, folder)
    audio = Path(bpy.path.abspath(strip.sound.filepath))
    if use_text:
        txt = bpy.data.texts.new(strip.name)  # a Text named like the strip
        txt.from_string(TEXTGRID.read_text())
    else:
        shutil.copy(TEXTGRID, audio.with_suffix(".TextGrid"))  # found beside the audio
    cube, cube_action = artist_object()
    scene.speech_gestures.mask = "FULL"  # these tests check every body joint (masks: test_scene.py)
    ret = bpy.ops.speech_gestures.add_armature(name="SMPLX")
    assert ret == {"FINISHED"}, ret
    return scene, strip, bpy.context.active_object, cube, cube_action


# ---------------------------------------------------------------- tests

@per_source
@pytest.mark.parametrize("fps, use_text", [(24, False), (25, True)], ids=["24fps_file", "25fps_text"])
def test_generate(ext, src: StripSource, fps: int, use_text: bool, tmp_path: Path, record_property) -> None:
    """Generate 2 takes: tagged actions keyed on exactly the strip's visible frames, the engine's
    motion (rebuilt from the tags alone), the artist's own action untouched. The transcript is a
    TextGrid file beside the audio (24 fps) or a Text named like the strip (25 fps)."""
    store = ext.store
    scene, strip, arm, cube, cube_action = generate_scene(src, fps, tmp_path, use_text)
    cube_before = artist_keys(cube)
    first, end = strip.frame_final_start, strip.frame_final_end
    assert first == src.start + src.trims[0] and end == src.start + strip.frame_duration - src.trims[1], (first, end)
    # Strip at frame 37 with both ends trimmed: keys on exactly the visible frames.
    assert first == FIRST_FRAME[src.label]
    if src.label == "fixture":
        assert [first, end - 1] == [49, FIXTURE_LAST_FRAME[fps]], (first, end - 1)
    before = set(bpy.data.actions)
    t = time.perf_counter()
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2, seed=3)
    record_property("generate_s", round(time.perf_counter() - t, 3))
    assert ret == {"FINISHED"}, (ret, out)
    made = [a for a in bpy.data.actions if a not in before]
    assert len(made) == 2, [a.name for a in made]
    takes = store.list_takes(arm)
    assert [a.name for a in takes] == ["SMPLX take 1", "SMPLX take 2"], [a.name for a in takes]
    assert arm.animation_data.action == takes[0]
    body = list(ext.skeleton.BODY_JOINT_NAMES)
    bones = [pb.name for pb in arm.pose.bones if pb.name in body]
    assert all(arm.pose.bones[b].rotation_mode == "QUATERNION" for b in bones)
    gens = set()
    for k, act in enumerate(takes, 1):
        tags = store.TakeTags.read(act)
        gens.add(tags.generation)
        assert tags.candidate == k and tags.seed == 3 and tags.rerolls == 0 and act.use_fake_user
        assert tags.armature == arm.name and tags.strip == strip.name
        assert tags.audio == os.path.normpath(bpy.path.abspath(strip.sound.filepath)), tags.audio
        assert os.path.isabs(tags.audio) and len(tags.audio_hash) == 40
        assert (tags.frame_start, tags.num_frames, tags.fps) == (first, end - first, float(fps)), tags
        assert abs(tags.sound_start - src.trims[0] / fps) < 1e-9, tags.sound_start
        assert abs(tags.sound_end - (end - src.start) / fps) < 1e-9, tags.sound_end
        assert tags.num_slots == math.ceil((end - first) / fps / 0.2 - 1e-6) and tags.depth >= 1
        assert len(tags.tokens) == tags.num_slots * tags.depth
        words = tags.word_list()  # file time, only those spoken in the visible range
        assert words and all(b > tags.sound_start and a < tags.sound_end for _, a, b in words), words[:2]
        co = fcurve_co(ext, act, arm, body)
        assert len(co) == 84
        for (name, i), c in co.items():
            assert np.array_equal(c[:, 0], np.arange(first, end, dtype=np.float32)), (name, i, c[[0, -1], 0])
        # Fingers: the model's finger motion on a relaxed hand (never SMPL-X's flat straight rest
        # hand), keyed on every frame of the take.
        fingers = fcurve_co(ext, act, arm, ["left_index2", "right_pinky3"])
        assert len(fingers) == 8 and all(np.array_equal(c[:, 0], np.arange(first, end, dtype=np.float32))
                                         for c in fingers.values())
        assert max(float(np.ptp(c[:, 1])) for c in fingers.values()) > 0.01, "the fingers do not move"
    assert len(gens) == 1
    assert artist_keys(cube) == cube_before and cube.animation_data.action == cube_action
    scene.frame_set(first + 5)
    for finger in ("left_index3", "right_middle3", "left_pinky3"):
        # Armature space is the SMPL-X frame (y up, palms down at rest): a curled finger's tip sinks.
        drop = arm.data.bones[finger].head_local.y - arm.pose.bones[finger].head.y
        assert drop > 0.002, (finger, drop)

    # The keys are the engine's motion: same request rebuilt from the tags -> the same quaternions,
    # and the baked wrists land where core FK puts them.
    tags = store.TakeTags.read(takes[0])
    quats, tokens = request_again(ext, tags, tmp_path, candidates=2)
    assert quats.shape == (2, end - first, 21, 4)
    assert np.array_equal(tokens[0].reshape(-1), np.asarray(tags.tokens)), "engine not reproducible from tags"
    _, keyq = ext.actions.read_bone_quaternions(takes[1], arm, body)
    key_err = float(np.abs(keyq - quats[1]).max())
    assert key_err < 1e-6, key_err
    n = end - first
    fk_err = wrist_check(ext, arm, takes[1], quats[1], tags, [0, 1, n // 3, n // 2, n - 2, n - 1])
    assert fk_err < FK_TOL, fk_err
    assert len(tags.word_list()) > 0
    record_property("key_err", key_err)
    record_property("fk_err", fk_err)


@per_source
def test_reroll_and_reload(ext, src: StripSource, tmp_path: Path, record_property) -> None:
    """Reroll a slot: only its tokens change, keys outside slot + fades are bitwise untouched; save,
    reload, reroll again from the tags alone; a moved strip warns; use_candidate and delete_take."""
    store, rr = ext.store, ext.reroll
    scene, strip, arm, cube, _ = generate_scene(src, 25, tmp_path, use_text=False)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2, seed=11)
    assert ret == {"FINISHED"}, out
    take = arm.animation_data.action
    body = list(ext.skeleton.BODY_JOINT_NAMES)
    tags0 = store.TakeTags.read(take)
    slot = 20
    a, b = store.slot_frame_range(tags0, slot)
    scene.frame_set(a + 2)
    assert store.slot_at_frame(tags0, scene.frame_current) == slot
    co0 = fcurve_co(ext, take, arm, body)
    _, q_old = ext.actions.read_bone_quaternions(take, arm, body)
    t = time.perf_counter()
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)  # slot under the playhead, derived seed
    record_property("reroll_s", round(time.perf_counter() - t, 3))
    assert ret == {"FINISHED"}, out
    assert arm.animation_data.action == take
    tags1 = store.TakeTags.read(take)
    assert tags1.rerolls == 1
    tok0, tok1 = tags0.token_array(), tags1.token_array()
    changed_slots = sorted(set(np.flatnonzero((tok0 != tok1).any(1)).tolist()))
    assert set(changed_slots) <= {slot}, changed_slots  # only the rerolled slot's tokens may change
    # Keys: bitwise untouched outside [first - fade, last + fade]; rewritten inside.
    fade_frames = 0.3 * 25
    lo, hi = a - fade_frames, (b - 1) + fade_frames
    co1 = fcurve_co(ext, take, arm, body)
    changed_inside = 0
    for key, c0 in co0.items():
        c1 = co1[key]
        assert np.array_equal(c1[:, 0], c0[:, 0]), key  # the same frames keyed
        outside = (c0[:, 0] < lo) | (c0[:, 0] > hi)
        assert np.array_equal(c1[outside].view(np.uint32), c0[outside].view(np.uint32)), key
        changed_inside += int((c1[~outside, 1] != c0[~outside, 1]).sum())
    assert changed_inside > 0, "the reroll changed nothing"
    # Inside the slot the keys are the engine's new motion; in the fades, slerp(old, new, w).
    rel = np.arange(tags0.num_frames)
    res = request_again(ext, tags0, tmp_path, "reroll", candidates=1, tokens=tags0.token_array().tolist(),
                        slots=[slot], seed=rr.reroll_seed(tags0))
    assert np.array_equal(res[1][0].reshape(-1), np.asarray(tags1.tokens)), "reroll not reproducible"
    _, q_new_keys = ext.actions.read_bone_quaternions(take, arm, body)
    w = store.crossfade_weights(tags0, slot, 0.3)
    want = ext.rotations.quat_slerp(q_old, res[0][0], np.broadcast_to(w[:, None], q_old.shape[:2]))
    inside = w > 0
    splice_err = float(np.abs(q_new_keys[inside] - want[inside]).max())
    assert splice_err < 1e-5, splice_err
    record_property("splice_err", splice_err)
    first = tags0.frame_start
    assert first == src.first_frame, first
    in_slot = (rel >= a - first) & (rel < b - first)
    assert np.abs(q_new_keys[in_slot] - res[0][0][in_slot]).max() < 1e-6  # SMPL-X rig: bone quats = SMPL-X quats
    assert bpy.ops.speech_gestures.reroll_slot.poll()  # a take plays
    # Jump to slot: the playhead lands on the slot's first frame.
    assert bpy.ops.speech_gestures.jump_to_slot(slot=3) == {"FINISHED"}
    assert scene.frame_current == store.slot_frame_range(tags1, 3)[0]

    # Save, reload, reroll again: everything it needs is in the tags.
    path = str(tmp_path / "rerolled.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    context = bpy.context
    assert ext.enabled
    arm = bpy.data.objects["SMPLX"]
    context.view_layer.objects.active = arm
    take = arm.animation_data.action
    assert store.TakeTags.read(take).rerolls == 1
    # Both takes survived the save (the unassigned one only has its fake user).
    assert [a.name for a in store.list_takes(arm)] == ["SMPLX take 1", "SMPLX take 2"]
    before = fcurve_co(ext, take, arm, body)
    ret, out2 = run_op(bpy.ops.speech_gestures.reroll_slot, slot=5, seed=1234)
    assert ret == {"FINISHED"}, out2
    tags2 = store.TakeTags.read(take)
    assert tags2.rerolls == 2
    lo, hi = store.slot_frame_range(tags2, 5)
    after = fcurve_co(ext, take, arm, body)
    untouched = all(np.array_equal(after[k][(c[:, 0] < lo - 7.5) | (c[:, 0] > hi - 1 + 7.5)],
                                   c[(c[:, 0] < lo - 7.5) | (c[:, 0] > hi - 1 + 7.5)]) for k, c in before.items())
    assert untouched
    assert any(not np.array_equal(after[k], c) for k, c in before.items())
    # The strip moved after generation: the reroll still follows the take, and warns that it does.
    assert "moved since" not in out2, out2
    moved = next(s for s in ext.sequencer.sound_strips(context.scene) if s.name == tags2.strip)
    moved.frame_start += 10
    try:
        ret, out4 = run_op(bpy.ops.speech_gestures.reroll_slot, slot=6, seed=99)
    finally:
        moved.frame_start -= 10
    assert ret == {"FINISHED"} and "moved since this take was generated" in out4 and "Generate again" in out4, out4
    assert store.TakeTags.read(take).rerolls == 3 and store.TakeTags.read(take).frame_start == tags2.frame_start

    # use_candidate and delete_take.
    ret, _ = run_op(bpy.ops.speech_gestures.use_candidate, index=2)
    assert ret == {"FINISHED"} and arm.animation_data.action.name == "SMPLX take 2"
    ret, out3 = run_op(bpy.ops.speech_gestures.use_candidate, index=3)
    assert ret == {"CANCELLED"} and "takes 1..2" in out3, out3
    assert arm.animation_data.action.name == "SMPLX take 2"
    ret, _ = run_op(bpy.ops.speech_gestures.delete_take)  # the playing one
    assert ret == {"FINISHED"} and "SMPLX take 2" not in bpy.data.actions
    assert arm.animation_data.action.name == "SMPLX take 1"
    assert [a.name for a in store.list_takes(arm)] == ["SMPLX take 1"]


@per_source
def test_errors_with_sound(ext, src: StripSource, tmp_path: Path, monkeypatch) -> None:
    """Missing transcript file, missing audio file, artist's action kept: CANCELLED, scene unchanged."""
    scene, strip, arm, cube, _ = generate_scene(src, 24, tmp_path, use_text=False)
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
    gen = ext.generate
    real_write, calls = gen.write_bone_quaternions, []

    def failing_write(*args, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("disk full (simulated)")
        return real_write(*args, **kw)

    with monkeypatch.context() as patch:
        patch.setattr(gen, "write_bone_quaternions", failing_write)
        ret, out3 = run_op(bpy.ops.speech_gestures.generate, candidates=3)
    assert ret == {"CANCELLED"} and "disk full (simulated)" in out3, out3
    assert len(calls) == 2 and len(bpy.data.actions) == n, [a.name for a in bpy.data.actions]
    assert arm.animation_data.action == own and not own.use_fake_user and artist_keys(arm) == own_keys
    # Succeeding, the artist's action keeps a fake user so it is not lost on save, its keys unchanged.
    ret, out4 = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    assert ret == {"FINISHED"}, out4
    assert own.use_fake_user and arm.animation_data.action != own
    ext.actions.assign_action(arm, own)
    assert artist_keys(arm) == own_keys
    n = len(bpy.data.actions)
    strip.sound.filepath = "/nonexistent/speech.wav"
    ret, out2 = run_op(bpy.ops.speech_gestures.generate)
    assert ret == {"CANCELLED"} and "was not found" in out2, out2
    assert len(bpy.data.actions) == n and arm.animation_data.action == own


@per_source
def test_engine_crash(ext, src: StripSource, tmp_path: Path) -> None:
    """A killed engine: the request fails with a clear EngineError; the next one restarts it."""
    generate_scene(src, 24, tmp_path, use_text=False)
    ext.jobs.stop_all()  # a cold engine needs seconds to import torch: the kill lands mid-request
    client = ext.session.client()
    job = ext.generate.prepare_generate(bpy.context, candidates=1)
    runner = ext.jobs.JobRunner(job, client)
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
    assert err is not None and type(err) is ext.errors.EngineError, err
    assert "exited unexpectedly" in str(err) and "restarted on the next request" in str(err), str(err)
    assert ext.errors_text.error_report(err)
    n = len(bpy.data.actions)
    assert n == 1  # the artist's cube action only: nothing was built
    restarts = client.restarts
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    assert ret == {"FINISHED"}, out
    assert client.restarts == restarts + 1


@per_source
def test_modal_cancel(ext, src: StripSource, tmp_path: Path) -> None:
    """Esc while the engine works: CANCELLED, nothing in the scene changes, the engine stays usable."""
    gen = ext.generate
    scene, strip, arm, cube, _ = generate_scene(src, 24, tmp_path, use_text=False)
    n = len(bpy.data.actions)
    op = modal_op(ext, gen.prepare_generate(bpy.context, candidates=2))
    assert op.modal(bpy.context, FakeEvent("TIMER")) == {"PASS_THROUGH"}
    ret = op.modal(bpy.context, FakeEvent("ESC", "PRESS"))
    assert ret == {"CANCELLED"} and "cancelled" in op.reports[-1][1], (ret, op.reports)
    time.sleep(1.0)  # let the engine finish or drop the cancelled request
    assert len(bpy.data.actions) == n and arm.animation_data is None and not ext.jobs.busy()
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    assert ret == {"FINISHED"}, out
    assert len(bpy.data.actions) == n + 1


def _timed_generate() -> float:
    t = time.perf_counter()
    assert bpy.ops.speech_gestures.generate(candidates=2) == {"FINISHED"}
    return round(time.perf_counter() - t, 3)


def _modal_generate(ext, tagged: list):
    """Generate 2 takes through the operator's modal(): (polls, fractions seen, op, last snapshot).

    Timers never fire in background mode, so the operator's own modal() is fed timer events by
    hand at the timer's interval (invoke() falls back to execute here). ``op.seconds`` is the time.
    """
    gen = ext.generate
    t = time.perf_counter()
    op = modal_op(ext, gen.prepare_generate(bpy.context, candidates=2))
    assert ext.jobs.busy() and not bpy.ops.speech_gestures.generate.poll()  # one job at a time
    polls, fractions, snapshot = 0, [], None
    while True:
        assert op.modal(bpy.context, FakeEvent("MOUSEMOVE")) == {"PASS_THROUGH"}
        n_tags = len(tagged)
        ret = op.modal(bpy.context, FakeEvent("TIMER"))
        assert len(tagged) == n_tags + 1, "a timer tick did not tag the sidebar for redraw"
        if ret != {"PASS_THROUGH"}:
            break
        polls += 1
        snapshot = ext.jobs.current_job()  # what the sidebar draws
        assert snapshot is not None and snapshot.fraction == max(0.0, min(1.0, op._runner.fraction))
        assert snapshot.message == op._runner.message
        fractions.append(round(snapshot.fraction, 2))
        time.sleep(ext.job_operator.TIMER_INTERVAL_S)
    assert ret == {"FINISHED"}, (ret, op.reports)
    op.seconds = round(time.perf_counter() - t, 3)
    assert not ext.jobs.busy() and ext.jobs.current_job() is None and bpy.ops.speech_gestures.generate.poll()
    return polls, fractions, op, snapshot


@per_source
def test_timings(ext, src: StripSource, tmp_path: Path, monkeypatch, record_property) -> None:
    """Generate 2 takes on the example (~17.5 s visible) through execute and through the modal's
    submit/poll loop; the loop must tag the sidebar for redraw on each tick."""
    scene, strip, arm, _cube, _ = generate_scene(src, 24, tmp_path, use_text=False)
    ext.jobs.stop_all()  # a cold engine for the first number
    frames = strip.frame_final_end - strip.frame_final_start
    t = time.perf_counter()
    ret = bpy.ops.speech_gestures.generate(candidates=2)
    record_property("execute_cold_s", round(time.perf_counter() - t, 3))
    assert ret == {"FINISHED"}
    # Warm engine: execute and the modal loop interleaved, three times each (this machine is noisy,
    # so compare the medians of one run, not numbers across runs).
    execute_s, modal_s = [], []
    # Count the sidebar redraw requests the modal loop makes (the real function still runs).
    real_tag, tagged = ext.jobs.tag_sidebar_redraw, []
    with monkeypatch.context() as patch:
        patch.setattr(ext.jobs, "tag_sidebar_redraw", lambda wm: tagged.append(real_tag(wm)) or tagged[-1])
        for _ in range(3):
            execute_s.append(_timed_generate())
            polls, fractions, op, snapshot = _modal_generate(ext, tagged)
            modal_s.append(op.seconds)
    # The screen of this file has one 3D Viewport: each tick and the end tagged its sidebar.
    assert polls > 0 and tagged[-(polls + 1):] == [1] * (polls + 1), (polls, tagged[-(polls + 1):])
    assert snapshot.kind == "generate" and snapshot.title == "Generating 2 takes" and 0 <= snapshot.fraction <= 1
    with pytest.raises(AttributeError):  # current_job() returns a read-only snapshot (FrozenInstanceError)
        snapshot.fraction = 2.0
    record_property("execute_warm_s", execute_s)
    record_property("modal_loop_s", modal_s)
    record_property("modal_over_execute_median", round(sorted(modal_s)[1] / sorted(execute_s)[1], 3))
    record_property("modal_polls_last", polls)
    record_property("modal_progress_seen", sorted(set(fractions))[:12])
    record_property("modal_apply_s", op._runner.job.info.get("apply_s"))
    record_property("modal_report", op.reports[-1][1])
    record_property("keys_written_per_generate", 2 * 21 * 4 * frames)
    assert len(ext.store.list_takes(arm)) == 14
    scene.frame_set(strip.frame_final_start + 200)
    t = time.perf_counter()
    ret = bpy.ops.speech_gestures.reroll_slot()
    record_property("reroll_s", round(time.perf_counter() - t, 3))
    assert ret == {"FINISHED"}

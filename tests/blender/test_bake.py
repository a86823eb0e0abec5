"""Issue 11, the rest of "fit the animator's scene": Bake to Action, pelvis weight shifts, and the
NPZ export of a masked take over the artist's action. Real Blender, the tiny model through the
engine, the artist's walk of test_scene.py; every merged value is checked against Blender's own
evaluated pose (frame_set, pose bones)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import bpy
import numpy as np

from blender_support import artist_keys, run_op
from test_scene import ARMS, LEGS, evaluated, walking_rig

TRUNK = ("spine1", "spine3", "neck")  # keyed by the UPPER take, not by the walk: blended from the identity


def _all_channels(arm, frames) -> dict[str, np.ndarray]:
    """Evaluated rotation (F, B, 4) and location (F, B, 3) of every pose bone at ``frames``."""
    names = [pb.name for pb in arm.pose.bones]
    return {"rot": evaluated(arm, frames, names), "loc": evaluated(arm, frames, names, "location")}


def _curves(ext, action, arm) -> dict:
    """(data path, index) -> key coordinates (K, 2) of ``action``'s F-curves for ``arm``."""
    slot = None
    if ext.actions.SLOTTED:
        slot = next(s for s in action.slots)
    out = {}
    for key, fc in ext.actions.fcurve_channels(action, slot if slot is not None else arm).items():
        co = np.empty(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[key] = co.reshape(-1, 2)
    return out


def _sway_pelvis(arm) -> None:
    """The walk also turns the pelvis (a slow yaw): root rotation of the artist's own."""
    pb = arm.pose.bones["pelvis"]
    pb.rotation_mode = "QUATERNION"
    for f in range(1, 501, 20):
        a = 0.15 * math.sin(f / 60.0 * math.pi)
        pb.rotation_quaternion = (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))
        pb.keyframe_insert("rotation_quaternion", frame=f)


def test_bake_to_action_merges_the_stack(ext, tmp_path: Path, record_property) -> None:
    """The baked action alone plays exactly what the stack played (every bone, every frame), in one
    new action; the walk and the take are unchanged and picking the take brings the stack back."""
    store, layers, acts = ext.store, ext.layers, ext.actions
    scene, strip, arm, walk = walking_rig(tmp_path)
    walk_keys = artist_keys(arm)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=5)  # UPPER over the walk
    assert ret == {"FINISHED"}, out
    take = arm.animation_data.action
    take_curves = _curves(ext, take, arm)
    arm.animation_data.action_influence = 0.6  # the arms mix the walk's held pose with the take
    track = layers.base_track(arm)
    lo = int(min(track.strips[0].frame_start, take.frame_range[0]))
    hi = int(max(track.strips[0].frame_end, take.frame_range[1]))
    frames = np.arange(lo, hi + 1)
    live = _all_channels(arm, frames)
    # The stack really mixes: arms are neither the walk's pose nor the take; the trunk is the take at 0.6 from rest.
    arm_i = [arm.pose.bones.find(n) for n in ARMS]
    assert np.abs(live["rot"][:, arm_i] - np.array([0.9, 0.3, 0.1, 0.0])).max() > 0.02
    # The merge computed from the F-curves equals Blender's evaluated pose on every channel, every frame.
    merged = ext.bake.evaluate_stack(arm, frames)
    worst = 0.0
    for (path, i), v in merged.items():
        bone = path.split('"')[1]
        kind = "rot" if path.endswith("rotation_quaternion") else "loc" if path.endswith("location") else None
        if kind is not None:
            worst = max(worst, float(np.abs(v - live[kind][:, arm.pose.bones.find(bone), i]).max()))
    assert worst < 1e-5, worst
    record_property("merge_vs_blender_max_abs", worst)

    t = time.perf_counter()
    ret, out = run_op(bpy.ops.speech_gestures.bake_to_action)
    record_property("bake_s", round(time.perf_counter() - t, 3))
    record_property("bake_frames", len(frames))
    assert ret == {"FINISHED"}, out
    baked = arm.animation_data.action
    assert baked not in (take, walk) and not store.is_take(baked), baked.name
    assert baked.use_fake_user, "going back to a take must not lose the bake on save"
    assert layers.base_track(arm) == track and track.mute, "our base track is kept, muted"
    assert arm.animation_data.action_influence == 1.0 and arm.animation_data.action_blend_type == "REPLACE"
    # The rig plays the baked action alone, exactly as the stack: every bone, every frame.
    now = _all_channels(arm, frames)
    err_rot = float(np.abs(now["rot"] - live["rot"]).max())
    err_loc = float(np.abs(now["loc"] - live["loc"]).max())
    record_property("bake_vs_stack_max_abs", max(err_rot, err_loc))
    assert err_rot < 1e-5 and err_loc < 1e-5, (err_rot, err_loc)
    # One action: the take's channels keyed on every frame (bulk), the walk's own channels copied key for key.
    baked_curves = _curves(ext, baked, arm)
    knee = (acts.bone_data_path("left_knee"), 1)
    shoulder = (acts.bone_data_path("left_shoulder"), 0)
    assert np.array_equal(baked_curves[knee][:, 0], np.arange(1, 501, 20)), baked_curves[knee][:, 0]
    assert np.array_equal(baked_curves[shoulder][:, 0], frames.astype(np.float32))
    assert set(baked_curves) >= set(take_curves), "every channel of the take is in the bake"
    # Nothing of the artist's or the take's changed.
    assert _curves(ext, take, arm).keys() == take_curves.keys()
    assert all(np.array_equal(_curves(ext, take, arm)[k], v) for k, v in take_curves.items())
    acts.assign_action(arm, walk)
    assert artist_keys(arm) == walk_keys
    acts.assign_action(arm, baked)
    assert store.list_takes(arm) == [take]

    # Going back: picking the take plays the stack again, at the influence it was baked at.
    ret, out = run_op(bpy.ops.speech_gestures.use_candidate, index=1)
    assert ret == {"FINISHED"}, out
    assert not track.mute and abs(arm.animation_data.action_influence - 0.6) < 1e-6
    sample = frames[::11]
    np.testing.assert_allclose(_all_channels(arm, sample)["rot"], live["rot"][::11], atol=1e-5)

    # Baking again (the stack is the walk and the take again) gives the same motion.
    ret, out = run_op(bpy.ops.speech_gestures.bake_to_action)
    assert ret == {"FINISHED"}, out
    np.testing.assert_allclose(_all_channels(arm, sample)["rot"], live["rot"][::11], atol=1e-5)


def test_bake_without_a_stack_and_without_a_take(ext, tmp_path: Path) -> None:
    """No artist's action: the take alone at its influence over the rest pose. No take: a clear message."""
    scene, strip, arm, walk = walking_rig(tmp_path)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, layer=False, mask="ARMS")
    assert ret == {"FINISHED"}, out
    assert ext.layers.base_track(arm) is None
    arm.animation_data.action_influence = 0.5
    frames = np.arange(int(strip.frame_final_start), int(strip.frame_final_end), 3)
    live = _all_channels(arm, frames)
    ret, out = run_op(bpy.ops.speech_gestures.bake_to_action)
    assert ret == {"FINISHED"}, out
    np.testing.assert_allclose(_all_channels(arm, frames)["rot"], live["rot"], atol=1e-5)

    # The armature now plays the baked action, no take: the operator says what to do.
    assert not bpy.ops.speech_gestures.bake_to_action.poll()
    try:
        ext.bake.bake_stack(arm)
    except ext.errors.InputError as err:
        assert "plays no Speech Gestures take" in str(err) and "Generate" in str(err), str(err)
    else:
        raise AssertionError("bake_stack without a take should raise InputError")


def test_pelvis_weight_shifts(ext, tmp_path: Path, record_property) -> None:
    """Off by default: the pelvis is the artist's. On: a small, slow rotation on top of the artist's
    pelvis rotation, location untouched; stored in the tags, kept by a reroll; the bake keeps it."""
    store, rot = ext.store, ext.rotations
    scene, strip, arm, walk = walking_rig(tmp_path)
    _sway_pelvis(arm)
    frames = np.arange(int(strip.frame_final_start), int(strip.frame_final_end))
    pelvis_rot = evaluated(arm, frames, ["pelvis"])[:, 0]
    pelvis_loc = evaluated(arm, frames, ["pelvis"], "location")[:, 0]

    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    assert ret == {"FINISHED"}, out
    assert store.TakeTags.read(arm.animation_data.action).weight_shift is False
    np.testing.assert_allclose(evaluated(arm, frames, ["pelvis"])[:, 0], pelvis_rot, atol=1e-6)

    scene.speech_gestures.weight_shift = True  # the panel's setting
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=1)
    assert ret == {"FINISHED"}, out
    take = arm.animation_data.action
    assert store.TakeTags.read(take).weight_shift is True
    assert ext.layers.base_action(arm) == walk
    np.testing.assert_allclose(evaluated(arm, frames, ["pelvis"], "location")[:, 0], pelvis_loc, atol=1e-6)

    def shift_angles() -> np.ndarray:
        """Angle (F,) of the weight shift: the artist's pelvis rotation undone from the evaluated one."""
        got = rot.quat_normalize(evaluated(arm, frames, ["pelvis"])[:, 0])
        delta = rot.quat_mul(rot.quat_conjugate(pelvis_rot), got)
        return 2.0 * np.degrees(np.arccos(np.clip(np.abs(delta[:, 0]), 0.0, 1.0)))

    ang = shift_angles()
    record_property("weight_shift_max_deg", float(ang.max()))
    assert 0.05 < ang.max() < 8.0, ang.max()  # there, and small
    # Slow: low-pass filtered, it changes far less from frame to frame than the torso motion it comes
    # from (scaled the same way), whose beats and strokes it leaves out.
    spine = evaluated(arm, frames, ext.weight_shift.TORSO)  # (F, 3, 4) the take's torso, local rotations
    torso = rot.quat_mul(rot.quat_mul(spine[:, 0], spine[:, 1]), spine[:, 2])
    torso_step = ext.weight_shift.SCALE * np.degrees(np.linalg.norm(np.diff(rot.quat_to_aa(torso), axis=0), axis=1))
    shift_step = np.abs(np.diff(ang))
    record_property("weight_shift_step_vs_torso", float(shift_step.mean() / torso_step.mean()))
    assert shift_step.mean() < 0.5 * torso_step.mean(), (shift_step.mean(), torso_step.mean())

    # A reroll keeps the option: the pelvis is still the walk's rotation times a small shift, rewritten
    # over the rerolled frames only.
    tags = store.TakeTags.read(take)
    assert len(tags.weight_shift_center) == 3
    pelvis_before = evaluated(arm, frames, ["pelvis"])[:, 0]
    scene.frame_set(store.slot_frame_range(tags, 8)[0])
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)
    assert ret == {"FINISHED"}, out
    assert store.TakeTags.read(take).weight_shift is True
    ang2 = shift_angles()
    assert 0.05 < ang2.max() < 8.0, ang2.max()
    first, end = ext.reroll.splice_span(tags, 8, ext.reroll.DEFAULT_FADE_S)
    outside = np.ones(len(frames), bool)
    outside[first:end] = False
    pelvis_after = evaluated(arm, frames, ["pelvis"])[:, 0]
    np.testing.assert_allclose(pelvis_after[outside], pelvis_before[outside], atol=1e-6)
    assert np.abs(pelvis_after[~outside] - pelvis_before[~outside]).max() > 1e-6, "the span's shift was recomputed"
    np.testing.assert_allclose(evaluated(arm, frames, ["pelvis"], "location")[:, 0], pelvis_loc, atol=1e-6)


def test_cli_weight_shift_and_mask_aware_export(ext, tiny_model: Path, tmp_path: Path) -> None:
    """The batch command's --weight-shift reaches the takes; its NPZ export of an UPPER take over the
    walk writes the walk's legs (the rig's evaluated pose), not identity rotations."""
    from test_cli_command import run_cli

    rot, names = ext.rotations, ext.skeleton.SMPLX_JOINT_NAMES
    scene, strip, arm, walk = walking_rig(tmp_path)
    blend = tmp_path / "walk.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    out = tmp_path / "takes"
    rc, stdout, err = run_cli(ext, ["--blend", str(blend), "--out", str(out), "--candidates", "1", "--armature",
                                    "SMPLX", "--format", "npz", "--weight-shift", "--model", str(tiny_model)])
    assert rc == 0, f"rc {rc}\n{err}\n{stdout}"
    arm = bpy.data.objects["SMPLX"]
    take = arm.animation_data.action
    tags = ext.store.TakeTags.read(take)
    assert tags.weight_shift is True and tags.mask == "UPPER", tags
    assert ext.layers.base_action(arm).name == "Walk"
    motion = ext.clip.load_motion(next(out.glob("*.npz")))
    frames = np.arange(tags.frame_start, tags.last_frame + 1)
    assert motion.poses.shape[0] == len(frames)
    for group in (LEGS, ARMS):
        idx = [names.index(j) for j in group]
        got = rot.quat_to_matrix(rot.aa_to_quat(motion.poses[:, idx].astype(np.float64)))
        want = rot.quat_to_matrix(rot.quat_normalize(evaluated(arm, frames, list(group))))
        assert float(np.abs(got - want).max()) < 1e-4, (group, float(np.abs(got - want).max()))
    # The legs really are the walk's swing, about 3.6 degrees at its keys (the former export wrote the
    # identity for them).
    legs = motion.poses[:, [names.index(j) for j in LEGS]]
    assert np.linalg.norm(legs, axis=-1).max() > 0.05


def _world_pelvis_turn(arm, bone: str, frames) -> np.ndarray:
    """(F, 3, 3) the pelvis bone's world rotation at each frame relative to its world rest orientation."""
    world = np.array(arm.matrix_world.to_3x3().normalized())
    rest = world @ np.array(arm.data.bones[bone].matrix_local.to_3x3().normalized())
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        pose = world @ np.array(arm.pose.bones[bone].matrix.to_3x3().normalized())
        out.append(pose @ rest.T)
    return np.array(out)


def test_weight_shifts_on_a_retargeted_rig(ext, tmp_path: Path, record_property) -> None:
    """A Mixamo-named rig (cm, Y-up armature space, bones along +Y, a rolled hip bone) gets the same
    weight shift in world space as the SMPL-X armature from the same engine output."""
    from test_rigs import make_active, mixamo_armature, scene_with_strip

    scene, strip = scene_with_strip(tmp_path)
    scene.speech_gestures.weight_shift = True
    frames = np.arange(int(strip.frame_final_start), int(strip.frame_final_end), 4)
    turns = {}
    assert bpy.ops.speech_gestures.add_armature(name="SMPLX") == {"FINISHED"}
    mixamo, _measure = mixamo_armature(ext)
    make_active(mixamo)
    bpy.ops.object.mode_set(mode="EDIT")
    mixamo.data.edit_bones["mixamorig:Hips"].roll = 0.8  # the hips' own axes are not the body's
    bpy.ops.object.mode_set(mode="OBJECT")
    for arm, bone in ((bpy.data.objects["SMPLX"], "pelvis"), (mixamo, "mixamorig:Hips")):
        make_active(arm)
        ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=7)
        assert ret == {"FINISHED"}, out
        assert ext.store.TakeTags.read(arm.animation_data.action).weight_shift
        turns[arm.name] = _world_pelvis_turn(arm, bone, frames)
    smplx, mix = turns["SMPLX"], turns[mixamo.name]
    angle = np.degrees(np.arccos(np.clip((np.trace(smplx, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert 0.05 < angle.max() < 8.0, angle.max()
    err = float(np.abs(smplx - mix).max())
    record_property("retargeted_shift_vs_smplx_max_abs", err)
    assert err < 1e-3, err


def test_takes_made_before_weight_shifts_read_as_off(ext) -> None:
    """A take's tags without the weight-shift fields (an older version's) read as off, and survive a
    write / read round trip when on."""
    store = ext.store
    act = bpy.data.actions.new("old take")
    tags = store.TakeTags.build(tokens=np.zeros((2, 4), int), words=[["hi", 0.0, 0.2]], candidate=1, seed=0, model="m",
                             generation="g", armature="A", strip="S", audio="a.wav", audio_hash="h", sound_start=0.0,
                             sound_end=0.4, frame_start=1, fps=25.0, num_frames=10, top_k=10, temperature=1.0,
                             weight_shift=True, weight_shift_center=(0.1, -0.2, 0.3))
    tags.write(act)
    again = store.TakeTags.read(act)
    assert again.weight_shift is True and np.allclose(again.weight_shift_center, (0.1, -0.2, 0.3)), again
    del act[store.TAG]["weight_shift"], act[store.TAG]["weight_shift_center"]
    old = store.TakeTags.read(act)
    assert old.weight_shift is False and old.weight_shift_center == ()
    bpy.data.actions.remove(act)

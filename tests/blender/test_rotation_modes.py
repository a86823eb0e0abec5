"""Takes key quaternions, so they switch the bones they key to QUATERNION; deleting the rig's takes
puts every bone back as it was (operators/takes/rotation_modes.py, issue 11 "never touch the user's rig
data"). The rig: an SMPL-X armature whose arms are Euler (XYZ), with the artist's own action keying
``rotation_euler`` on an arm and a leg, a few bones posed without keys in other modes; the takes
come from the tiny model through the engine."""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import numpy as np

from blender_support import artist_keys, fixture_with_armature, pose_rotations, rig_snapshot, run_op

EULER_ARMS = tuple(f"{side}_{part}" for side in ("left", "right") for part in ("collar", "shoulder", "elbow", "wrist"))
KEYED = ("left_shoulder", "left_knee")  # the artist keys rotation_euler on an arm and a leg
POSED = {  # bones the artist posed without keys, in other modes: (mode, property, value)
    "right_elbow": ("XYZ", "rotation_euler", (0.3, -0.2, 0.1)),
    "spine2": ("YZX", "rotation_euler", (0.1, 0.2, -0.1)),
    "head": ("AXIS_ANGLE", "rotation_axis_angle", (0.4, 0.0, 0.0, 1.0)),
}


def euler_rig(tmp_path: Path):
    """The fixture's 25 fps strip, its transcript, and an SMPL-X armature with Euler arms playing the
    artist's Euler action."""
    scene, strip, arm = fixture_with_armature(tmp_path, name="Euler")
    pose = arm.pose.bones
    for name in EULER_ARMS + ("left_knee",):
        pose[name].rotation_mode = "XYZ"
    for name, (mode, prop, value) in POSED.items():
        pose[name].rotation_mode = mode
        setattr(pose[name], prop, value)
    for f in range(1, 501, 20):
        s = math.sin(f / 20.0 * math.pi)
        pose["left_shoulder"].rotation_euler = (0.3 * s, 0.1, -0.4 * s)
        pose["left_shoulder"].keyframe_insert("rotation_euler", frame=f)
        pose["left_knee"].rotation_euler = (0.5 + 0.4 * s, 0.0, 0.0)
        pose["left_knee"].keyframe_insert("rotation_euler", frame=f)
    action = arm.animation_data.action
    action.name = "Euler walk"
    return scene, strip, arm, action


def pose_at(arm, frames) -> list:
    """At each of ``frames``: every pose bone's rotation mode, rotation values and evaluated local
    matrix (``matrix_basis``: what the pose shows, in whatever mode the bone is)."""
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        rot = pose_rotations(arm)
        out.append({pb.name: (rot[pb.name][0], np.array([*rot[pb.name][1], *rot[pb.name][2], *rot[pb.name][3]]),
                              np.array(pb.matrix_basis)) for pb in arm.pose.bones})
    return out


def assert_same_pose(now: list, before: list) -> None:
    for got, want in zip(now, before, strict=True):
        assert {b: v[0] for b, v in got.items()} == {b: v[0] for b, v in want.items()}
        for bone, (_mode, values, matrix) in want.items():
            np.testing.assert_allclose(got[bone][1], values, atol=1e-6, err_msg=bone)
            np.testing.assert_allclose(got[bone][2], matrix, atol=1e-6, err_msg=bone)


def _recorded(ext, take) -> dict:
    return {b: m for b, m, *_ in ext.store.TakeTags.read(take).bone_rotations}


def _sample(strip) -> np.ndarray:
    return np.array([1, int(strip.frame_final_start) + 3, int(strip.frame_final_start) + 40, 260])


def test_deleting_the_takes_puts_the_rotation_modes_back(ext, tmp_path: Path) -> None:
    """UPPER over the Euler action, a reroll, delete the playing take until none is left: every bone's
    mode and rotation values are back and the evaluated pose is the artist's action again."""
    store = ext.store
    scene, strip, arm, action = euler_rig(tmp_path)
    frames = _sample(strip)
    before, rig, keys = pose_at(arm, frames), rig_snapshot(arm), artist_keys(arm)
    scene.frame_set(int(strip.frame_final_start) + 10)

    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2, seed=3)  # UPPER, layered
    assert ret == {"FINISHED"} and "over 'Euler walk'" in out, out
    take = arm.animation_data.action
    # The take's bones play its quaternion keys; the record holds what they were.
    assert all(arm.pose.bones[n].rotation_mode == "QUATERNION" for n in EULER_ARMS + tuple(POSED))
    recorded = _recorded(ext, take)
    assert {n: recorded[n] for n in EULER_ARMS} == dict.fromkeys(EULER_ARMS, "XYZ")
    assert {n: recorded[n] for n in POSED} == {n: m for n, (m, _p, _v) in POSED.items()}
    assert "left_knee" not in recorded and arm.pose.bones["left_knee"].rotation_mode == "XYZ"  # outside UPPER
    assert all(_recorded(ext, t) == recorded for t in store.list_takes(arm))
    # The leg outside the mask plays the artist's Euler keys under the take.
    knee = [p["left_knee"][2] for p in pose_at(arm, frames)]
    np.testing.assert_allclose(knee, [p["left_knee"][2] for p in before], atol=1e-6)

    scene.frame_set(store.slot_frame_range(store.TakeTags.read(take), 10)[0])
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)
    assert ret == {"FINISHED"}, out
    assert _recorded(ext, take) == recorded  # a reroll keeps the original modes

    ret, out = run_op(bpy.ops.speech_gestures.delete_take)
    assert ret == {"FINISHED"}, out
    # One take left, still playing quaternions: the bones stay switched for it.
    assert store.active_take(arm) is not None
    assert all(arm.pose.bones[n].rotation_mode == "QUATERNION" for n in EULER_ARMS)
    ret, out = run_op(bpy.ops.speech_gestures.delete_take)
    assert ret == {"FINISHED"}, out
    assert not store.list_takes(arm) and arm.animation_data.action == action
    assert_same_pose(pose_at(arm, frames), before)
    assert rig_snapshot(arm) == rig and artist_keys(arm) == keys


def test_deleting_takes_one_by_one_across_generations(ext, tmp_path: Path) -> None:
    """An UPPER generation, then a FULL one (it switches the leg too, and inherits the arms' original
    modes, not QUATERNION); deleting the newest take first, then the others by name: the bones stay
    switched while any take is left, and all of them, the leg too, are back after the last."""
    store = ext.store
    scene, strip, arm, action = euler_rig(tmp_path)
    frames = _sample(strip)
    before, rig = pose_at(arm, frames), rig_snapshot(arm)
    scene.frame_set(int(strip.frame_final_start))
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2, seed=1)
    assert ret == {"FINISHED"}, out
    first = store.list_takes(arm)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=2, mask="FULL")
    assert ret == {"FINISHED"}, out
    full = arm.animation_data.action
    assert full not in first and arm.pose.bones["left_knee"].rotation_mode == "QUATERNION"
    recorded = _recorded(ext, full)
    assert recorded["left_knee"] == "XYZ" and recorded["left_shoulder"] == "XYZ"  # the originals, inherited
    assert "left_knee" not in _recorded(ext, first[0])

    ret, out = run_op(bpy.ops.speech_gestures.delete_take, action=full.name)
    assert ret == {"FINISHED"}, out
    # The older takes carry the whole record on, the leg's too; nothing is put back yet.
    assert all(_recorded(ext, t) == recorded for t in first)
    assert arm.pose.bones["left_knee"].rotation_mode == "QUATERNION"
    names = [t.name for t in first]
    ret, out = run_op(bpy.ops.speech_gestures.delete_take, action=names[1])
    assert ret == {"FINISHED"}, out
    assert all(arm.pose.bones[n].rotation_mode == "QUATERNION" for n in EULER_ARMS)
    ret, out = run_op(bpy.ops.speech_gestures.delete_take, action=names[0])
    assert ret == {"FINISHED"}, out
    assert not store.list_takes(arm) and arm.animation_data.action == action
    assert_same_pose(pose_at(arm, frames), before)
    assert rig_snapshot(arm) == rig


def test_a_baked_action_keeps_the_quaternions(ext, tmp_path: Path) -> None:
    """After Bake to Action the rig plays the bake's quaternion keys: deleting the takes leaves the
    modes as they are, so the bake keeps playing exactly as before the deletion."""
    scene, strip, arm, action = euler_rig(tmp_path)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=4)
    assert ret == {"FINISHED"}, out
    ret, out = run_op(bpy.ops.speech_gestures.bake_to_action)
    assert ret == {"FINISHED"}, out
    baked = arm.animation_data.action
    frames = _sample(strip)
    playing = pose_at(arm, frames)
    ret, out = run_op(bpy.ops.speech_gestures.delete_take, index=1)
    assert ret == {"FINISHED"}, out
    assert not ext.store.list_takes(arm) and arm.animation_data.action == baked
    assert arm.pose.bones["left_shoulder"].rotation_mode == "QUATERNION"
    assert_same_pose(pose_at(arm, frames), playing)


def test_weight_shifts_over_an_euler_pelvis(ext, tmp_path: Path) -> None:
    """Pelvis weight shifts over the artist's Euler pelvis turn: every take (not only the first, which
    is made while the bone is still Euler) and a reroll put the shift on the artist's Euler rotation,
    read in the pelvis' own mode; deleting the takes gives the pelvis its Euler mode back."""
    from mathutils import Euler

    rot = ext.rotations
    scene, strip, arm, action = euler_rig(tmp_path)
    pb = arm.pose.bones["pelvis"]
    pb.rotation_mode = "ZXY"
    for f in range(1, 501, 20):
        pb.rotation_euler = (0.1, 0.0, 0.5 * math.sin(f / 60.0 * math.pi))  # a wide, slow turn
        pb.keyframe_insert("rotation_euler", frame=f)
    frames = np.arange(int(strip.frame_final_start), int(strip.frame_final_end), 4)
    turn = []
    for f in frames:
        scene.frame_set(int(f))
        turn.append(tuple(Euler(tuple(pb.rotation_euler), "ZXY").to_quaternion()))
    turn = np.array(turn)  # (F, 4) the artist's pelvis rotation

    def shift_deg() -> np.ndarray:
        """(F,) angle between the pelvis the rig plays and the artist's turn."""
        got = []
        for f in frames:
            scene.frame_set(int(f))
            got.append(tuple(arm.pose.bones["pelvis"].matrix_basis.to_quaternion()))
        delta = rot.quat_mul(rot.quat_conjugate(turn), rot.quat_normalize(np.array(got)))
        return 2.0 * np.degrees(np.arccos(np.clip(np.abs(delta[:, 0]), 0.0, 1.0)))

    assert np.degrees(np.ptp(2 * np.arccos(np.clip(turn[:, 0], -1, 1)))) > 20  # the turn is wide
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2, seed=6, weight_shift=True)
    assert ret == {"FINISHED"}, out
    assert pb.rotation_mode == "QUATERNION"
    for index in (1, 2):
        ret, out = run_op(bpy.ops.speech_gestures.use_candidate, index=index)
        assert ret == {"FINISHED"}, out
        assert 0.05 < shift_deg().max() < 8.0, (index, shift_deg().max())  # the turn, plus a small shift
    take = arm.animation_data.action
    scene.frame_set(ext.store.slot_frame_range(ext.store.TakeTags.read(take), 6)[0])
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)
    assert ret == {"FINISHED"}, out
    assert 0.05 < shift_deg().max() < 8.0, shift_deg().max()
    for _ in range(2):
        assert run_op(bpy.ops.speech_gestures.delete_take)[0] == {"FINISHED"}
    assert pb.rotation_mode == "ZXY" and shift_deg().max() < 0.1  # (arccos of float32 near 1)


def test_a_failed_generate_puts_the_modes_back(ext, tmp_path: Path, monkeypatch) -> None:
    """Writing the takes fails half way: the takes are removed and the bones the first one switched
    are as they were (modes and values)."""
    scene, strip, arm, action = euler_rig(tmp_path)
    frames = _sample(strip)
    before = pose_at(arm, frames)
    gen, calls = ext.generate, []
    real_write = gen.write_bone_quaternions

    def failing_write(*args, **kw):
        calls.append(1)
        if len(calls) == 3:  # the second take's body bones, after the first take's body and fingers
            raise RuntimeError("disk full (simulated)")
        return real_write(*args, **kw)

    monkeypatch.setattr(gen, "write_bone_quaternions", failing_write)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2)
    assert ret == {"CANCELLED"} and "disk full (simulated)" in out, out
    assert len(calls) == 3 and not ext.store.list_takes(arm) and arm.animation_data.action == action
    assert_same_pose(pose_at(arm, frames), before)

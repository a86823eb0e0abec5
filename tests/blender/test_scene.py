"""The animator's scene (issue 11): body masks and layering over the artist's animation.

An SMPL-X armature whose own action keys a walk-like motion on the legs and pelvis and a pose on
the arms; Generate layers the take over it through the NLA (operators/takes/layers.py).
"""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import numpy as np
import pytest

from blender_support import artist_keys, fixture_with_armature, rig_snapshot, run_op

LEGS = ("left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle")
ARMS = ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow")


def walking_rig(tmp_path: Path):
    """The fixture's 25 fps strip, its transcript, and an SMPL-X armature playing the artist's walk."""
    scene, strip, arm = fixture_with_armature(tmp_path)
    pose = arm.pose.bones
    for f in range(1, 501, 20):  # a walk: legs swing, the pelvis bobs and moves on; the arms hold a pose
        s = math.sin(f / 20.0 * math.pi)
        for name, sign in (("left_hip", 1), ("right_hip", -1), ("left_knee", 1), ("right_knee", -1)):
            pb = pose[name]
            pb.rotation_mode = "QUATERNION"
            pb.rotation_quaternion = (math.cos(0.2 * s), sign * math.sin(0.2 * s), 0.0, 0.0)
            pb.keyframe_insert("rotation_quaternion", frame=f)
        pose["pelvis"].location = (0.0, 0.02 * s, 0.01 * f)
        pose["pelvis"].keyframe_insert("location", frame=f)
    for name in ARMS:
        pose[name].rotation_mode = "QUATERNION"
        pose[name].rotation_quaternion = (0.9, 0.3, 0.1, 0.0)
        pose[name].keyframe_insert("rotation_quaternion", frame=1)
    walk = arm.animation_data.action
    walk.name = "Walk"
    return scene, strip, arm, walk


def evaluated(arm, frames, names, path="rotation_quaternion") -> np.ndarray:
    """(F, B, k) evaluated pose-bone channel at scene ``frames``."""
    scene = bpy.context.scene
    out = []
    for f in frames:
        scene.frame_set(int(f))
        out.append([list(getattr(arm.pose.bones[n], path)) for n in names])
    return np.array(out, dtype=np.float64)


def action_values(ext, action, arm, frames, names) -> np.ndarray:
    """(F, B, 4) the action's own rotation curves of ``names`` evaluated at ``frames`` (identity where unkeyed)."""
    acts = ext.actions
    slot = acts._slot_for(action, arm, create=False) if acts.SLOTTED else None
    fcurves = action.fcurves if not acts.SLOTTED else acts.action_fcurves(action, slot, ensure=False)
    out = np.zeros((len(frames), len(names), 4))
    out[..., 0] = 1.0
    for b, n in enumerate(names):
        for i in range(4):
            fc = fcurves.find(acts.bone_data_path(n), index=i)
            if fc is not None:
                out[:, b, i] = [fc.evaluate(f) for f in frames]
    return out


def test_upper_mask_layers_over_the_walk(ext, tmp_path: Path) -> None:
    """UPPER: legs and pelvis are the artist's walk at every frame, arms the take's; the walk's keys
    are unchanged; use take / reroll keep the stack; deleting the takes restores the scene."""
    store, layers = ext.store, ext.layers
    scene, strip, arm, walk = walking_rig(tmp_path)
    arm.pose.bones["head"].constraints.new("LIMIT_ROTATION")  # the artist's (no limit ticked: no effect)
    rig = rig_snapshot(arm)  # rest pose, rolls, constraints, the mannequin's modifiers: never ours to change
    walk_keys = artist_keys(arm)
    frames = np.arange(int(strip.frame_final_start), int(strip.frame_final_end))
    legs_before = evaluated(arm, frames, LEGS)
    pelvis_before = evaluated(arm, frames, ["pelvis"], "location")

    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2, seed=3)  # default mask: UPPER
    assert ret == {"FINISHED"}, out
    assert "over 'Walk'" in out, out
    take = arm.animation_data.action
    tags = store.TakeTags.read(take)
    assert tags.mask == "UPPER" and set(tags.joints) == set(ext.body_mask.MASKS["UPPER"])
    track = layers.base_track(arm)
    assert track is not None and layers.base_action(arm) == walk
    if ext.actions.SLOTTED:
        assert track.strips[0].action_slot is not None
    # The take keys no leg or pelvis bone; the legs and pelvis evaluate as the walk did, every frame.
    assert ext.actions.action_fcurves(take, arm, ensure=False).find(ext.actions.bone_data_path("left_hip"), index=0) \
        is None
    np.testing.assert_allclose(evaluated(arm, frames, LEGS), legs_before, atol=1e-6)
    np.testing.assert_allclose(evaluated(arm, frames, ["pelvis"], "location"), pelvis_before, atol=1e-6)
    # The arms move as the take does (not the artist's held pose).
    sample = frames[::7]
    arms_now = evaluated(arm, sample, ARMS)
    np.testing.assert_allclose(arms_now, action_values(ext, take, arm, sample, ARMS), atol=1e-5)
    assert np.abs(arms_now - np.array([0.9, 0.3, 0.1, 0.0])).max() > 0.05
    # The influence slider mixes the take with the walk's arm pose under it.
    arm.animation_data.action_influence = 0.0
    np.testing.assert_allclose(evaluated(arm, sample[:3], ARMS),
                               np.broadcast_to([0.9, 0.3, 0.1, 0.0], (3, len(ARMS), 4)), atol=1e-5)
    arm.animation_data.action_influence = 1.0
    # The artist's action is unchanged, key by key.
    ext.actions.assign_action(arm, walk)
    assert artist_keys(arm) == walk_keys
    ext.actions.assign_action(arm, take)

    # Another take and a reroll keep the stack.
    ret, out = run_op(bpy.ops.speech_gestures.use_candidate, index=2)
    assert ret == {"FINISHED"}, out
    assert layers.base_track(arm) == track and layers.base_action(arm) == walk
    scene.frame_set(store.slot_frame_range(store.TakeTags.read(arm.animation_data.action), 10)[0])
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)
    assert ret == {"FINISHED"}, out
    assert layers.base_action(arm) == walk and len(arm.animation_data.nla_tracks) == 1
    assert ext.actions.action_fcurves(arm.animation_data.action, arm, ensure=False).find(
        ext.actions.bone_data_path("left_knee"), index=0) is None  # the reroll honours the mask
    np.testing.assert_allclose(evaluated(arm, frames[::5], LEGS), legs_before[::5], atol=1e-6)

    # Deleting every take puts the walk back as the playing action; nothing of ours is left.
    for _ in range(2):
        ret, out = run_op(bpy.ops.speech_gestures.delete_take)
        assert ret == {"FINISHED"}, out
    assert arm.animation_data.action == walk and len(arm.animation_data.nla_tracks) == 0
    assert arm.animation_data.action_influence == 1.0
    assert artist_keys(arm) == walk_keys
    np.testing.assert_allclose(evaluated(arm, frames[::5], LEGS), legs_before[::5], atol=1e-6)
    assert rig_snapshot(arm) == rig


@pytest.mark.parametrize("mask", ["FULL", "ARMS"])
def test_other_masks(ext, tmp_path: Path, mask: str) -> None:
    """FULL: the legs follow the take; ARMS: the spine and head stay the artist's (rest here)."""
    scene, strip, arm, walk = walking_rig(tmp_path)
    frames = np.arange(int(strip.frame_final_start), int(strip.frame_final_end), 9)
    legs_before = evaluated(arm, frames, LEGS)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, mask=mask)
    assert ret == {"FINISHED"}, out
    take = arm.animation_data.action
    assert ext.store.TakeTags.read(take).mask == mask
    keyed = ext.actions.action_fcurves(take, arm, ensure=False)
    has = {n: keyed.find(ext.actions.bone_data_path(n), index=0) is not None
           for n in ext.skeleton.BODY_JOINT_NAMES}
    if mask == "FULL":
        assert all(has.values()), has
        legs = evaluated(arm, frames, LEGS)
        np.testing.assert_allclose(legs, action_values(ext, take, arm, frames, LEGS), atol=1e-5)
        assert np.abs(legs - legs_before).max() > 1e-3
    else:
        assert {n for n, v in has.items() if v} == set(ext.body_mask.MASKS["ARMS"]), has
        assert keyed.find(ext.actions.bone_data_path("left_index1"), index=0) is not None  # hands follow
        np.testing.assert_allclose(evaluated(arm, frames, LEGS), legs_before, atol=1e-6)


def test_custom_mask_and_no_layer(ext, tmp_path: Path) -> None:
    """A custom mask from the scene's ticked joints; layer=False replaces the action as before."""
    scene, strip, arm, walk = walking_rig(tmp_path)
    settings = scene.speech_gestures
    settings.mask = "CUSTOM"
    settings.custom_joints = [j in ("neck", "head") for j in ext.skeleton.BODY_JOINT_NAMES]
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, layer=False)
    assert ret == {"FINISHED"}, out
    tags = ext.store.TakeTags.read(arm.animation_data.action)
    assert tags.mask == "CUSTOM" and tags.joints == ("neck", "head")
    assert len(arm.animation_data.nla_tracks) == 0
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, mask="CUSTOM", mask_joints="")
    assert ret == {"CANCELLED"} and "no joint" in out, out

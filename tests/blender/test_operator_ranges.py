"""Numbers outside an operator's range are refused, not clamped (issue 19): Blender clamps a value
outside a hard ``min`` / ``max``, so ``delete_take(index=-5)`` would delete the playing take and
``reroll_slot(slot=-7)`` reroll the slot under the playhead. Tags edited to an impossible length are
refused before a reroll sizes anything from them."""

from __future__ import annotations

import bpy
import pytest

from blender_support import clear_scene, synthetic_take


@pytest.fixture()
def two_takes(ext):
    clear_scene()
    assert bpy.ops.speech_gestures.add_armature(name="SMPLX") == {"FINISHED"}
    arm = bpy.context.active_object
    first, _ = synthetic_take(ext, arm, 1, 50)
    second, _ = synthetic_take(ext, arm, 1, 50, seed=1)
    return arm, first, second


@pytest.mark.parametrize("call,match", [
    (lambda: bpy.ops.speech_gestures.delete_take(index=-5), "Take -5 does not exist"),
    (lambda: bpy.ops.speech_gestures.delete_take(index=65), "Take 65 does not exist"),
    (lambda: bpy.ops.speech_gestures.use_candidate(index=-5), "Take -5 does not exist"),
    (lambda: bpy.ops.speech_gestures.reroll_slot(slot=-7), "no slot -7; only -1"),
    (lambda: bpy.ops.speech_gestures.reroll_slot(slot=2, seed=-9), "no seed -9; only -1"),
    (lambda: bpy.ops.speech_gestures.jump_to_slot(slot=-3), "slot"),
])
def test_out_of_range_numbers_are_refused_and_nothing_changes(two_takes, call, match):
    arm, first, second = two_takes
    playing = arm.animation_data.action
    frame = bpy.context.scene.frame_current
    with pytest.raises(RuntimeError, match=match):
        call()
    assert arm.animation_data.action == playing and {first.name, second.name} <= set(bpy.data.actions.keys())
    assert bpy.context.scene.frame_current == frame


@pytest.mark.parametrize("key,value", [("num_frames", 2 ** 31 - 1), ("fps", 0.0), ("num_slots", 10 ** 6),
                                       ("fps", float("nan"))])
def test_tags_of_an_impossible_extent_are_refused_before_a_reroll(ext, two_takes, key, value):
    arm, _first, _second = two_takes
    take = arm.animation_data.action
    take[ext.store.TAG][key] = value
    with pytest.raises(ext.errors.MotionError, match="impossible extent|tokens"):
        ext.store.TakeTags.read(take)
    with pytest.raises(RuntimeError, match="impossible extent|tokens"):
        bpy.ops.speech_gestures.reroll_slot(slot=2)

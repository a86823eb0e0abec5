""""Calm in Pauses" (the speech-activity gain as a sampling setting) in Blender: the Sampling panel
shows it, its value reaches the engine (same seed, same tokens, other motion: the gain only shapes
decoding), each take records it, and its rerolls decode with the take's own value after the panel
moved on; a take from before the setting rerolls with the full calming it was made with."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from blender_support import fixture_with_armature, run_op


def _quats(arm, bone: str, frames: range) -> np.ndarray:
    """(len(frames), 4) evaluated rotation of ``bone`` at each frame."""
    out = []
    for f in frames:
        bpy.context.scene.frame_set(f)
        out.append(tuple(arm.pose.bones[bone].rotation_quaternion))
    return np.asarray(out)


def test_calm_in_pauses_reaches_the_engine_and_the_takes_rerolls(ext, tmp_path: Path) -> None:
    store, rr = ext.store, ext.reroll
    scene, strip, arm = fixture_with_armature(tmp_path)
    settings = scene.speech_gestures
    assert settings.beat_choices == 1 and abs(settings.speech_gain - 0.6) < 1e-6  # the defaults: fast, some calm
    frames = range(strip.frame_final_start, strip.frame_final_end, 3)
    takes, motion = {}, {}
    for gain in (1.0, 0.0):
        settings.speech_gain = gain
        ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=5)
        assert ret == {"FINISHED"}, out
        takes[gain] = arm.animation_data.action
        tags = store.TakeTags.read(takes[gain])
        assert tags.speech_gain == gain, tags.speech_gain
        motion[gain] = _quats(arm, "right_elbow", frames)
    np.testing.assert_array_equal(store.TakeTags.read(takes[0.0]).token_array(), store.TakeTags.read(takes[1.0]).token_array())
    assert np.abs(motion[0.0] - motion[1.0]).max() > 1e-3, "the panel's Calm in Pauses did not reach the engine"

    take = takes[0.0]
    settings.speech_gain = 0.7  # the panel moves on; the take's reroll keeps its own
    assert rr.prepare_reroll(bpy.context, slot=6, seed=9).params["speech_gain"] == 0.0
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot, slot=6, seed=9)
    assert ret == {"FINISHED"}, out
    assert store.TakeTags.read(take).speech_gain == 0.0
    del take[store.TAG]["speech_gain"]  # a take from before the setting had the full calming
    assert rr.prepare_reroll(bpy.context, slot=6, seed=9).params["speech_gain"] == 1.0


def test_calm_in_pauses_is_a_factor_slider_and_generate_has_the_panels_sampling_options(ext) -> None:
    scene_props = bpy.types.Scene.bl_rna.properties["speech_gestures"].fixed_type.properties
    prop = scene_props["speech_gain"]
    assert (prop.name, prop.hard_min, prop.hard_max, prop.subtype) == ("Calm in Pauses", 0.0, 1.0, "FACTOR")
    op_props = bpy.ops.speech_gestures.generate.get_rna_type().properties
    fields = ["candidates", "top_k", "temperature", "seed", "guidance", "beat_choices", "speech_gain"]
    assert [p.identifier for p in op_props if p.identifier in fields] == fields  # in this order, as the panel's
    for name in fields:
        a, b = scene_props[name], op_props[name]
        assert (a.name, a.default, a.hard_min, a.hard_max) == (b.name, b.default, b.hard_min, b.hard_max), name

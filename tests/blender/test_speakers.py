"""Speaker (style) conditioning in Blender: the Sampling panel's choice reaches the engine, each take
records its speaker, and its rerolls use that speaker even after the menu changed (and a take from
before speakers rerolls with the model's default). A tiny model of three speakers (conftest.py)."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from blender_support import fixture_with_armature, run_op


def _scene(tmp_path: Path):
    scene, _strip, arm = fixture_with_armature(tmp_path)
    scene.speech_gestures.mask = "FULL"
    return scene, arm


def test_take_records_its_speaker_and_rerolls_with_it(ext, speaker_model, tmp_path: Path) -> None:
    store, rr, mi = ext.store, ext.reroll, ext.model_info
    ext.prefs.model_dir = str(speaker_model)
    scene, arm = _scene(tmp_path)
    settings = scene.speech_gestures
    assert bpy.ops.speech_gestures.load_model() == {"FINISHED"}
    tokens = {}
    for name in ("4_lawrence", "6_carla"):
        settings.speaker_menu = name
        ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=11)
        assert ret == {"FINISHED"}, out
        tags = store.TakeTags.read(arm.animation_data.action)
        assert tags.speaker == name, tags.speaker  # what the engine sampled, stored with the take
        tokens[name] = tags.token_array()
    assert not np.array_equal(tokens["4_lawrence"], tokens["6_carla"]), "the menu's speaker did not reach the model"
    take = arm.animation_data.action  # the 6_carla take
    # The menu moves on; the take's reroll still asks for the take's speaker.
    settings.speaker_menu = "2_scott"
    tags = store.TakeTags.read(take)
    slot = 9
    job = rr.prepare_reroll(bpy.context, slot=slot, seed=77)
    assert job.params["speaker"] == "6_carla", job.params
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot, slot=slot, seed=77)
    assert ret == {"FINISHED"}, out
    after = store.TakeTags.read(take)
    assert after.speaker == "6_carla" and after.rerolls == 1
    # The same reroll asked of the engine directly as speaker 6_carla gives the take's new tokens.
    params = dict(job.params, out=str(tmp_path / "again.npz"))
    res = ext.session.client().request("reroll", **params)
    assert res["speaker"] == "6_carla"
    with np.load(res["npz"]) as data:
        np.testing.assert_array_equal(data["tokens"][0], after.token_array())
    # A take from before speakers (no speaker in its tags) reads as the default and rerolls as it.
    raw = take[store.TAG]
    del raw["speaker"]
    old = store.TakeTags.read(take)
    assert old.speaker == "" and old.tokens == after.tokens
    assert rr.prepare_reroll(bpy.context, slot=slot, seed=78).params["speaker"] is None
    # A speaker the model does not know (a script's typo): the engine's message lists the known ones.
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=11, speaker="9_nobody")
    assert ret == {"CANCELLED"} and "2_scott, 4_lawrence, 6_carla" in out, out
    assert mi.known_speakers(bpy.context) == ["2_scott", "4_lawrence", "6_carla"]

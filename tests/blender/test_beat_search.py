"""Beat search in Blender: the Sampling panel's "Beat Search" reaches the engine, each take records
it, and its rerolls use it again even after the panel changed; a take from before it rerolls with 1
(sampling once, as it was made)."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from blender_support import fixture_with_armature, run_op


def test_take_records_its_beat_search_and_rerolls_with_it(ext, tmp_path: Path) -> None:
    store, rr = ext.store, ext.reroll
    scene, _strip, arm = fixture_with_armature(tmp_path)
    settings = scene.speech_gestures
    tokens = {}
    for n in (1, 3):
        settings.beat_choices = n
        ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=5)
        assert ret == {"FINISHED"}, out
        tags = store.TakeTags.read(arm.animation_data.action)
        assert tags.beat_choices == n, tags.beat_choices
        tokens[n] = tags.token_array()
    # Choosing among 3 samples per window gives other tokens than sampling once, same seed.
    assert not np.array_equal(tokens[1], tokens[3]), "the panel's beat search did not reach the engine"
    take = arm.animation_data.action  # the beat-search-3 take
    settings.beat_choices = 1  # the panel moves on; the take's reroll keeps its own
    assert rr.prepare_reroll(bpy.context, slot=6, seed=9).params["beat_choices"] == 3
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot, slot=6, seed=9)
    assert ret == {"FINISHED"}, out
    assert store.TakeTags.read(take).beat_choices == 3
    # A take from before beat search reads as 1 and rerolls sampling once.
    del take[store.TAG]["beat_choices"]
    assert rr.prepare_reroll(bpy.context, slot=6, seed=9).params["beat_choices"] == 1

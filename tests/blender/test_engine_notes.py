"""What the engine notices about a request's inputs (its ``warnings``: words past the audio's end,
words the model does not know, stretches the aligner could not place) reaches the artist in
Generate's report, as it reaches a command line user in the log."""

from __future__ import annotations

import json
from pathlib import Path

import bpy

from blender_support import fixture_with_armature, run_op


def test_generate_reports_the_engines_notes_about_the_words(ext, tmp_path: Path) -> None:
    scene, strip, arm = fixture_with_armature(tmp_path)
    text = bpy.data.texts.new("late words")
    text.write(json.dumps([{"word": "hello", "start": 0.5, "end": 0.9}, {"word": "world", "start": 1.0, "end": 1.4},
                           {"word": "later", "start": 900.0, "end": 900.5}]))
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=2, transcript=text.name)
    assert ret == {"FINISHED"}, out
    assert "1 of 3 words start after the audio ends" in out, out
    take = arm.animation_data.action
    assert ext.store.TakeTags.read(take).word_source == "textgrid"  # timed words, used as they are

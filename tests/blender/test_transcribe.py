"""The Transcribe button (operators/transcribe.py) with a sound strip and the engine: the words heard
go into a Text named like the strip, chosen as the transcript; Generate then aligns the text as the
artist corrected it, and each take's tags say where its word times came from.

Runs per strip source, as test_generate.py does ([fixture] on the strips of
tests/fixtures/speech_strips_42.blend, [created] on a strip made with ``new_sound``, skipped on
Blender 4.2's wheel); the speech is examples/example_speech.wav (espeak-ng, exact TextGrid times).
"""

from __future__ import annotations

import time
from pathlib import Path

import bpy
import pytest

from blender_support import EXAMPLES, PER_SOURCE, TEXTGRID, FakeEvent, StripSource, modal_op, run_op

per_source = pytest.mark.parametrize("src", **PER_SOURCE)
SCRIPT = EXAMPLES / "example_speech.txt"  # what was said, as an artist would correct the transcription to


def _generate(ext) -> "object":
    """Generate one take with the scene's settings; the take's tags."""
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    assert ret == {"FINISHED"}, out
    arm = bpy.context.active_object
    return ext.store.TakeTags.read(arm.animation_data.action), out


@per_source
def test_transcribe_then_generate_aligns_the_corrected_text(ext, src: StripSource, tmp_path: Path) -> None:
    scene, strip = src.open(25, tmp_path)
    scene.speech_gestures.mask = "FULL"
    assert bpy.ops.speech_gestures.add_armature(name="SMPLX") == {"FINISHED"}
    assert strip.name not in bpy.data.texts and not scene.speech_gestures.transcript
    ret, out = run_op(bpy.ops.speech_gestures.transcribe)
    assert ret == {"FINISHED"} and "Transcribed" in out, out
    text = bpy.data.texts[strip.name]
    assert scene.speech_gestures.transcript == text.name
    heard = ext.words.split_words(text.as_string())
    assert len(heard) >= 20, heard  # about 40 words are spoken; espeak's voice is not a CMU speaker's

    # Generate with the transcription as it is: the recognised words and times (nothing aligned).
    tags, out = _generate(ext)
    assert tags.word_source == "recognised" and "words recognised from the audio" in out, out
    in_range = [w for w, a, b in tags.words]
    assert in_range and in_range == heard[heard.index(in_range[0]):][:len(in_range)]

    # The artist corrects the text: Generate aligns it to the audio, close to the exact times.
    text.from_string(SCRIPT.read_text())
    tags, out = _generate(ext)
    assert tags.word_source == "aligned" and "words aligned to the audio" in out, out
    words = [ext.words.Word(t, a, b) for t, a, b in tags.words]  # file seconds
    said = ext.words.split_words(SCRIPT.read_text())
    assert [w.text for w in words] == said[said.index(words[0].text):][:len(words)]
    ref = ext.transcript.load_transcript(TEXTGRID)  # the example's exact times
    acc = ext.word_accuracy
    got = acc.summary(acc.start_errors(words, ref))
    assert got["median_ms"] <= 40, got

    # Transcribing again never overwrites the corrected Text: a new one becomes the transcript.
    corrected = text.as_string()
    ret, out = run_op(bpy.ops.speech_gestures.transcribe)
    assert ret == {"FINISHED"} and "is unchanged" in out, out
    assert bpy.data.texts[strip.name].as_string() == corrected
    assert scene.speech_gestures.transcript == f"{strip.name}.001" in bpy.data.texts


@per_source
def test_transcribe_runs_modal_and_esc_changes_nothing(ext, src: StripSource, tmp_path: Path) -> None:
    """Non-blocking like Generate: a modal job with progress; Esc leaves no Text; without a strip a
    clear refusal."""
    scene, strip = src.open(24, tmp_path)
    tr = ext.transcribe
    op = modal_op(ext, tr.prepare_transcribe(bpy.context))
    assert ext.jobs.busy() and not bpy.ops.speech_gestures.transcribe.poll()  # one job at a time
    ret = op.modal(bpy.context, FakeEvent("ESC", "PRESS"))
    assert ret == {"CANCELLED"} and "cancelled" in op.reports[-1][1], op.reports
    time.sleep(0.5)
    assert strip.name not in bpy.data.texts and not ext.jobs.busy()

    op = modal_op(ext, tr.prepare_transcribe(bpy.context))
    deadline = time.monotonic() + 120
    while (ret := op.modal(bpy.context, FakeEvent("TIMER"))) == {"PASS_THROUGH"} and time.monotonic() < deadline:
        assert ext.jobs.current_job().title == f"Transcribing {strip.name!r}"  # what the sidebar draws
        time.sleep(ext.job_operator.TIMER_INTERVAL_S)
    assert ret == {"FINISHED"}, (ret, op.reports)
    assert scene.speech_gestures.transcript == strip.name and bpy.data.texts[strip.name].as_string().strip()

    scene.sequence_editor_clear()
    ret, out = run_op(bpy.ops.speech_gestures.transcribe)
    assert ret == {"CANCELLED"} and "sound strip" in out, out


@per_source
def test_generate_without_a_transcript_recognises_the_words_unless_told_not_to(ext, src: StripSource,
                                                                               tmp_path: Path) -> None:
    scene, strip = src.open(25, tmp_path)
    assert bpy.ops.speech_gestures.add_armature(name="SMPLX") == {"FINISHED"}
    assert not scene.speech_gestures.transcript and scene.speech_gestures.recognise_words
    tags, out = _generate(ext)
    assert tags.word_source == "recognised" and len(tags.words) >= 10, (tags.word_source, out)
    scene.speech_gestures.recognise_words = False  # "Recognise Words" off: the audio alone
    tags, out = _generate(ext)
    assert not tags.words and tags.word_source in ("none", ""), (tags.word_source, out)
    assert "no recognition" in out, out

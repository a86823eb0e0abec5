"""The request steps the command line and the engine share (core/generation/take_request.py): a range of
the audio and its words, checked before the model is used; the words checked against the model on
all of them, the generator given those in the range."""

from __future__ import annotations

import numpy as np
import pytest

from speech_gestures.core.generation.generator import Generator
from speech_gestures.core.generation.take_request import Reroll, read_speech, sample_takes
from speech_gestures.core.speech.audio import SAMPLE_RATE
from speech_gestures.core.speech.words import Word
from speech_gestures.errors import InputError, TranscriptError
from speech_gestures.sampling_settings import SamplingSettings

SETTINGS = SamplingSettings(candidates=1, beat_choices=1)


def _wav(seconds: float) -> np.ndarray:
    """(S,) a quiet 220 Hz tone at 16 kHz."""
    t = np.arange(int(seconds * SAMPLE_RATE)) / SAMPLE_RATE
    return (0.1 * np.sin(2 * np.pi * 220 * t)).astype(np.float32)


def test_a_range_is_cut_out_and_its_words_shifted_to_it():
    wav = _wav(4.0)
    words = [Word("one", 0.5, 0.9), Word("two", 1.5, 1.9), Word("three", 3.5, 3.9)]
    speech = read_speech(wav, SETTINGS, 30.0, start=1.0, end=3.0, words=words)
    assert speech.start == 1.0 and speech.duration == 2.0
    np.testing.assert_array_equal(speech.wav, wav[SAMPLE_RATE:3 * SAMPLE_RATE])
    # Every word is kept (in range time) for the checks; only "two" is heard in the range.
    assert [(w.text, w.start) for w in speech.words] == [("one", -0.5), ("two", 0.5), ("three", 2.5)]
    assert [w.text for w in speech.words_in_range()] == ["two"]
    # A range before the file's start is silence there (a delayed sound).
    early = read_speech(wav, SETTINGS, 30.0, start=-1.0, end=1.0)
    assert len(early.wav) == 2 * SAMPLE_RATE and not early.wav[:SAMPLE_RATE].any() and early.wav[SAMPLE_RATE:].any()


def test_inputs_are_refused_before_the_model_with_their_messages(tmp_path):
    wav = _wav(2.0)
    with pytest.raises(InputError, match=r"The audio range 1.50-1.50 s is empty"):
        read_speech(wav, SETTINGS, 30.0, start=1.5, end=1.5)
    with pytest.raises(InputError, match="num_frames must be a whole number from 1 to"):
        read_speech(wav, SETTINGS, 30.0, num_frames=10_000)
    with pytest.raises(TranscriptError, match="Transcript file not found"):
        read_speech(wav, SETTINGS, 30.0, transcript=str(tmp_path / "missing.TextGrid"))


def test_transcript_text_is_timed_on_the_whole_file_and_its_notes_collected():
    notes: list[str] = []
    speech = read_speech(_wav(3.0), SETTINGS, 30.0, start=1.0, transcript_text="hello there world", notes=notes)
    assert [w.text for w in speech.words] == ["hello", "there", "world"]
    assert speech.words[0].start < 0  # timed over the file from its start, then shifted into the range
    assert notes == []  # nothing dropped or repaired in plain text


def test_words_past_the_range_are_warned_about_and_not_heard(tiny_model):
    gen = Generator(tiny_model)
    wav = _wav(3.0)
    words = [Word("hello", 0.2, 0.6), Word("later", 5.0, 5.5)]
    speech = read_speech(wav, SETTINGS, 25.0, words=words)
    assert any("start after the audio ends" in w for w in speech.warnings(gen))
    takes = sample_takes(gen, speech, SETTINGS, 25.0)
    assert [w.text for w in takes.words] == ["hello"] and takes.quats.shape[:2] == (1, 75)
    # The command line gives the generator every word, as it always has.
    assert [w.text for w in sample_takes(gen, speech, SETTINGS, 25.0, all_words=True).words] == ["hello", "later"]
    # A reroll through the same steps keeps every slot but the one asked for.
    again = sample_takes(gen, speech, SETTINGS.replace(seed=5), 25.0, reroll=Reroll(takes.tokens[0], [3], None))
    keep = np.arange(takes.tokens.shape[1]) != 3
    np.testing.assert_array_equal(again.tokens[0][keep], takes.tokens[0][keep])

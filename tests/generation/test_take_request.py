"""The request steps the command line and the engine share (core/generation/take_request.py): a range of
the audio and its words, checked before the model is used; the words checked against the model on
all of them, the generator given those in the range."""

from __future__ import annotations

import numpy as np
import pytest

from speech_gestures.core.generation.generator import Generator
from speech_gestures.core.engine.cache import LRUCache
from speech_gestures.core.generation.take_request import (ALIGNING, Reroll, read_speech, remember_text, sample_takes,
                                                          timed_words)
from speech_gestures.core.speech.audio import SAMPLE_RATE, load_audio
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


def test_transcript_text_is_aligned_on_the_whole_file_and_its_notes_collected(shared_data):
    wav = load_audio(shared_data / "speech" / "mfa_michael.flac")  # 1.4 s: "montreal forced aligner"
    notes: list[str] = []
    speech = read_speech(wav, SETTINGS, 30.0, start=0.5, transcript_text="Montreal forced aligner", notes=notes)
    assert [w.text for w in speech.words] == ["Montreal", "forced", "aligner"] and speech.word_source == "aligned"
    assert speech.words[0].start < 0  # timed over the file from its start, then shifted into the range
    assert len(notes) == 1 and "'aligner'" in notes[0]  # not in the dictionary: a guessed pronunciation


def test_timed_words_are_kept_per_recording_and_transcript_content(shared_data):
    """What the engine keeps between requests (its LRUCache): a second reading of the same text, re-wrapped, is
    not aligned again and tells its notes again; another recording is another entry; a transcription's text is
    its recognised words."""
    wav = load_audio(shared_data / "speech" / "mfa_michael.flac")
    cache = LRUCache(max_items=8)
    calls: list[tuple[float, str]] = []
    first_notes: list[str] = []
    first = timed_words(wav, transcript_text="montreal forced aligner", cache=cache, audio_hash="a",
                        notes=first_notes, progress=lambda f, m: calls.append((f, m)))
    assert first.source == "aligned" and calls and calls[-1] == (1.0, ALIGNING) and len(first_notes) == 1
    calls.clear()
    again_notes: list[str] = []
    again = timed_words(wav, transcript_text="montreal\n  forced aligner\n", cache=cache, audio_hash="a",
                        notes=again_notes, progress=lambda f, m: calls.append((f, m)))
    assert again is first and calls == [] and again_notes == first_notes
    timed_words(wav, transcript_text="montreal forced aligner", cache=cache, audio_hash="b",
                progress=lambda f, m: calls.append((f, m)), notes=[])
    assert calls and len(cache) == 2  # another recording: aligned again
    heard = timed_words(wav, recognise=True, cache=cache, audio_hash="a", notes=[])
    assert heard.source == "recognised" and heard
    remember_text(cache, "a", "Montreal, forced aligner.", heard)
    assert timed_words(wav, transcript_text="Montreal, forced aligner.", cache=cache, audio_hash="a") is heard
    assert timed_words(wav).source == "none" and timed_words(wav, words=[]).source == "none"
    assert timed_words(wav, words=[Word("hi", 0.1, 0.2)]).source == "textgrid"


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

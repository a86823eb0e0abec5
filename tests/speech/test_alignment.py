"""core/speech/alignment.py: plain text aligned to real speech vs forced-aligned TextGrids."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from speech_gestures.core.evaluation.word_accuracy import start_errors, summary
from speech_gestures.core.speech.alignment import align_words
from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.core.speech.word_timing import estimate_word_times
from speech_gestures.core.speech.words import split_words

# (audio, reference TextGrid, plain text or None for the TextGrid's own words)
RECORDINGS = [(f"beat2/2_scott_0_{k}.wav", f"beat2/2_scott_0_{k}.TextGrid", None)
              for k in ("1_1", "2_2", "3_3", "4_4")]
RECORDINGS.append(("speech/acoustic_corpus.wav", "speech/acoustic_corpus.TextGrid", "speech/acoustic_corpus.lab"))


def _case(shared_data: Path, audio: str, grid: str, text: str | None):
    """(waveform, reference words, plain-text tokens) of one recording."""
    wav = load_audio(shared_data / audio)
    ref = load_transcript(shared_data / grid)
    tokens = split_words((shared_data / text).read_text()) if text else [w.text for w in ref]
    return wav, ref, tokens


@pytest.mark.slow
@pytest.mark.parametrize("audio,grid,text", RECORDINGS, ids=[r[0].split("/")[1] for r in RECORDINGS])
def test_alignment_matches_textgrid(shared_data: Path, audio: str, grid: str, text: str | None) -> None:
    wav, ref, tokens = _case(shared_data, audio, grid, text)
    warnings: list[str] = []
    words = align_words(tokens, wav, warnings=warnings)
    assert [w.text for w in words] == tokens  # every word kept, in order, as written
    assert all(0 <= w.start <= w.end <= len(wav) / 16000 + 0.01 for w in words)
    assert not any("could not be aligned" in m for m in warnings), warnings
    got = summary(start_errors(words, ref))
    est = summary(start_errors(estimate_word_times(tokens, wav), ref))
    print(f"{audio}: aligned {got}, estimate {est}")
    assert got["median_ms"] <= 40 and got["within_100"] >= 0.8, got
    assert got["median_ms"] < est["median_ms"] and got["within_100"] > est["within_100"]


def test_short_clip_and_unknown_word(shared_data: Path) -> None:
    """mfa_michael (1.4 s): 'aligner' is not in CMUdict; it is aligned with a guessed pronunciation."""
    wav = load_audio(shared_data / "speech/mfa_michael.flac")
    ref = load_transcript(shared_data / "speech/mfa_michael.TextGrid")
    warnings: list[str] = []
    words = align_words([w.text for w in ref], wav, warnings=warnings)
    assert [w.text for w in words] == [w.text for w in ref]
    assert np.max(start_errors(words, ref)) <= 0.05
    assert len(warnings) == 1 and "1 of 3 words" in warnings[0] and "'aligner'" in warnings[0]


def test_text_that_cannot_fit_falls_back_to_the_estimate(shared_data: Path) -> None:
    """Far more words than 1.4 s can hold: the chunk fails, gets the estimate and a warning with its
    time range, and every word still gets a time."""
    wav = load_audio(shared_data / "speech/mfa_michael.flac")
    tokens = "montreal forced aligner".split() * 40
    warnings: list[str] = []
    words = align_words(tokens, wav, warnings=warnings)
    assert [w.text for w in words] == tokens
    assert words == estimate_word_times(tokens, wav)
    assert any("from 0.00 s to 1.36 s could not be aligned; its 120 words" in m for m in warnings), warnings


def test_non_english_text_gets_the_estimate(shared_data: Path) -> None:
    wav = load_audio(shared_data / "speech/mfa_michael.flac")
    tokens = ["蒙特利尔", "强制", "对齐器"]
    warnings: list[str] = []
    assert align_words(tokens, wav, warnings=warnings) == estimate_word_times(tokens, wav)
    assert "3 of 3 words are not English words" in warnings[0]


def test_unsayable_words_are_timed_between_neighbours(shared_data: Path) -> None:
    wav = load_audio(shared_data / "speech/mfa_michael.flac")
    warnings: list[str] = []
    words = align_words(["montreal", "強制", "forced", "aligner"], wav, warnings=warnings)
    assert [w.text for w in words] == ["montreal", "強制", "forced", "aligner"]
    assert words[0].start <= words[1].start <= words[1].end <= words[2].start + 1e-9
    assert "1 timed between their neighbours" in warnings[0]


@pytest.mark.slow
def test_words_that_were_not_said_are_skipped(shared_data: Path) -> None:
    """A sentence in the text that the speaker never said does not pull the words after it off."""
    wav, ref, tokens = _case(shared_data, *RECORDINGS[0])
    unsaid = "and then we went to the market to buy some bread and milk".split()
    warnings: list[str] = []
    words = align_words(tokens[:100] + unsaid + tokens[100:], wav, warnings=warnings)
    assert len(words) == len(tokens) + len(unsaid)
    got = summary(start_errors(words[:100] + words[100 + len(unsaid):], ref))
    assert got["median_ms"] <= 40 and got["within_100"] >= 0.8, got
    assert any("were not found in the speech" in m for m in warnings), warnings


def test_no_words_or_no_audio_raise_as_the_estimate_does() -> None:
    from speech_gestures.errors import TranscriptError

    for tokens, wav in (([], np.zeros(16000, np.float32)), (["hi"], None), (["hi"], np.zeros(0, np.float32))):
        with pytest.raises(TranscriptError):
            align_words(tokens, wav)


def test_a_recording_aligns_the_same_after_other_recordings(shared_data: Path) -> None:
    """The shared decoder starts each recording afresh (sphinx.restart): the times of the command
    line's align are those of a Generate in a process that decoded other speech first."""
    wav, ref, tokens = _case(shared_data, *RECORDINGS[1])
    piece, words = wav[: int(13.8 * 16000)], [w.text for w in ref if w.end <= 13.8]  # cut in a pause
    first = align_words(words, piece, warnings=[])
    other = load_audio(shared_data / "speech/mfa_michael.flac")
    align_words(["montreal", "forced", "aligner"], other, warnings=[])
    assert align_words(words, piece, warnings=[]) == first and first.source == "aligned"

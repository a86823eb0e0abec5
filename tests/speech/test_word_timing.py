"""core/speech/word_timing.py: word times estimated from the audio's levels (the aligner's fallback)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.core.speech.word_timing import estimate_word_times
from word_errors import midpoint_errors


def test_plain_text_estimation_real_speech(shared_data: Path, caplog) -> None:
    """The estimate (the aligner's fallback) on its own."""
    base = shared_data / "speech" / "acoustic_corpus"
    wav = load_audio(base.with_suffix(".wav"))
    lab = base.with_suffix(".lab").read_text().split()
    with caplog.at_level(logging.INFO):
        est = estimate_word_times(lab, wav)
    assert any("ESTIMATED" in r.message for r in caplog.records)
    ref = load_transcript(base.with_suffix(".TextGrid"))
    assert [w.text for w in est] == lab
    starts = np.array([w.start for w in est])
    assert np.all(np.diff(starts) > 0) and est[-1].end <= len(wav) / 16000
    errs = midpoint_errors(est, ref)
    assert len(errs) >= 55  # the .lab has one extra "uh" and "words" for "word"
    # Measured 2025: mean 0.55 s, median 0.55 s, 84 % within 1 s, max 1.9 s. A uniform spread
    # over the whole clip gives mean 2.2 s; over voiced time only, 1.6 s.
    assert errs.mean() < 0.8
    assert np.mean(errs < 1.0) > 0.75
    # No word straddles the long pause 17.2-18.35 s (silence in the reference).
    assert not any(w.start < 17.4 and w.end > 18.2 for w in est)


def test_word_times_from_audio_are_analysed_in_blocks_exactly_as_in_one_pass(shared_data: Path, monkeypatch) -> None:
    import speech_gestures.core.speech.word_timing as word_timing

    wav = load_audio(shared_data / "speech" / "acoustic_corpus.wav")
    words = (shared_data / "speech" / "acoustic_corpus.lab").read_text().split()
    whole = estimate_word_times(words, wav, 16000)
    monkeypatch.setattr(word_timing, "_BLOCK_ROWS", 100)  # 27 s: hundreds of blocks of frames
    assert [(w.start, w.end) for w in estimate_word_times(words, wav, 16000)] == [(w.start, w.end) for w in whole]

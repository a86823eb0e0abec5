"""core/evaluation/word_accuracy.py: word-start errors against a reference, their summary, and the
word error rate."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from speech_gestures.core.evaluation.word_accuracy import start_errors, summary, word_error_rate
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.core.speech.words import Word


def test_start_errors_match_the_shared_words_in_order(shared_data: Path) -> None:
    ref = load_transcript(shared_data / "speech/mfa_michael.TextGrid")  # montreal forced aligner
    assert start_errors(ref, ref).tolist() == [0.0, 0.0, 0.0]
    # Case and punctuation are not errors; a word missing from one side is skipped, not matched.
    words = [Word("Montreal,", ref[0].start + 0.03, ref[0].end), Word("ALIGNER.", ref[2].start - 0.1, ref[2].end)]
    np.testing.assert_allclose(start_errors(words, ref), [0.03, 0.1], atol=1e-9)
    assert start_errors([Word("elsewhere", 0.0, 0.1)], ref).shape == (0,)


def test_summary_in_milliseconds_and_shares_within_50_and_100_ms() -> None:
    s = summary(np.array([0.01, 0.02, 0.06, 0.2]))
    assert s["median_ms"] == pytest.approx(40.0) and s["within_50"] == 0.5 and s["within_100"] == 0.75
    assert s["p90_ms"] == pytest.approx(np.percentile([10, 20, 60, 200], 90))
    empty = summary(np.zeros(0))
    assert math.isnan(empty["median_ms"]) and empty["within_100"] == 0.0


def test_word_error_rate() -> None:
    assert word_error_rate("the cat sat".split(), "the cat sat".split()) == 0.0
    assert word_error_rate("the cat".split(), "the cat sat".split()) == pytest.approx(1 / 3)  # deletion
    assert word_error_rate("a the cat sat".split(), "the cat sat".split()) == pytest.approx(1 / 3)  # insertion
    assert word_error_rate("The bat sat.".split(), "the cat sat".split()) == pytest.approx(1 / 3)  # substitution
    assert word_error_rate([], "the cat".split()) == 1.0

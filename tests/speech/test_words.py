"""Timed words (core/speech/words.py): the word at each model frame and where each word starts."""

from pathlib import Path

import numpy as np

from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.core.speech.words import Word, normalize_word, split_words, word_start_frames, words_to_frames

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "example_speech"


def test_word_start_frames_marks_each_words_first_frame():
    words = [Word("um", 0.0, 0.32), Word("zorblat", 0.32, 0.61), Word("quux", 0.61, 0.9), Word("x", 2.0, 2.01)]
    got = word_start_frames(words, 20, fps=20.0)
    assert np.flatnonzero(got).tolist() == [0, 7, 13]  # "x" covers no frame time; 0.32 s -> frame 7 (0.35 s)
    frames = words_to_frames(words, 20, 20.0)
    assert all(frames[i] is not None and (i == 0 or frames[i - 1] != frames[i]) for i in np.flatnonzero(got))
    # A window starting inside a word: its first frame is a start, as the model's id-change rule has it.
    assert np.flatnonzero(word_start_frames(words, 10, fps=20.0, start=0.4)).tolist() == [0, 5]


def test_normalize_and_split() -> None:
    assert normalize_word("Don't!") == "don't"
    assert normalize_word("'quoted'") == "quoted"
    assert normalize_word("I\u2019m") == "i'm"
    assert normalize_word("--") == ""
    assert normalize_word("HELLO,") == "hello"
    assert split_words("well-known -- fact, isn't it?") == ["well", "known", "fact,", "isn't", "it?"]


def test_words_to_frames_on_example() -> None:
    words = load_transcript(EXAMPLE.with_suffix(".TextGrid"))
    fps = 20.0
    frames = words_to_frames(words, 40, fps=fps)
    assert len(frames) == 40
    for i, f in enumerate(frames):
        t = i / fps
        inside = [w for w in words if w.start <= t < w.end]
        assert f == (normalize_word(inside[0].text) if inside else None)
    assert frames[0] is None  # lead-in silence
    assert "hi" in frames and "there" in frames
    # Offset start: frame 0 at words[3]'s midpoint is that word.
    mid = (words[3].start + words[3].end) / 2
    assert words_to_frames(words, 1, fps=fps, start=mid) == [normalize_word(words[3].text)]
    # Past the end: all silence.
    assert words_to_frames(words, 5, start=words[-1].end + 0.01) == [None] * 5


def test_words_to_frames_boundaries() -> None:
    words = [Word("A", 0.0, 0.1), Word("b.", 0.1, 0.3), Word("?", 0.3, 0.5)]
    assert words_to_frames(words, 8, fps=20.0) == ["a", "a", "b", "b", "b", "b", None, None]

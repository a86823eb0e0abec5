"""Words with times, and the word spoken at each model frame (numpy only; Blender-side code uses it).

Every transcript format (core/speech/transcript.py) and the audio-based timing (core/speech/word_timing.py) ends
as a list of :class:`Word` in seconds; the model consumes one normalised word per 20 fps frame
(:func:`words_to_frames`).
"""

from __future__ import annotations

import math
import re
import unicodedata
from dataclasses import dataclass
from typing import Iterable

import numpy as np


@dataclass(frozen=True)
class Word:
    """One spoken word. ``text`` is as written in the transcript; times are seconds."""

    text: str
    start: float
    end: float


WORD_SOURCES = ("textgrid", "aligned", "recognised", "estimated", "none")
"""Where a transcript's word times came from: ``textgrid`` any timed transcript (TextGrid, SRT,
WebVTT, timed JSON, or words given with times), ``aligned`` plain text forced-aligned to the audio
(core/speech/alignment.py; a chunk that could not be aligned has estimated times and a warning),
``recognised`` words and times heard in the audio (core/speech/recognition.py), ``estimated``
plain text timed from the audio's levels alone (core/speech/word_timing.py), ``none`` no words."""


class TimedWords(list):
    """A transcript's words (a list of :class:`Word`) and ``source``, where their times came from
    (one of :data:`WORD_SOURCES`). A list, so every reader of words takes it as it is; slicing or
    copying it gives a plain list (the source then is the caller's to carry)."""

    def __init__(self, words: Iterable[Word] = (), source: str = "textgrid") -> None:
        super().__init__(words)
        if source not in WORD_SOURCES:
            raise ValueError(f"unknown word source {source!r}; one of {', '.join(WORD_SOURCES)}")
        self.source = source

    def __repr__(self) -> str:
        return f"TimedWords({list.__repr__(self)}, source={self.source!r})"


def words_in(words: Iterable[Word], t0: float, t1: float) -> list[Word]:
    """The words that overlap [t0, t1) s, with times from t0 (a clip cut from a longer recording)."""
    return [Word(w.text, w.start - t0, w.end - t0) for w in words if w.end > t0 and w.start < t1]


def valid_time(w: Word) -> bool:
    """A word time a frame can fall in: finite, and ending no earlier than it starts."""
    return math.isfinite(w.start) and math.isfinite(w.end) and w.end >= w.start


def normalize_word(w: str) -> str:
    """Canonical form used for the vocabulary: lower case, punctuation stripped.

    Apostrophes inside a word are kept ("don't", "i'm"); curly apostrophes become straight ones.
    Returns '' when nothing is left (e.g. "--").
    """
    w = unicodedata.normalize("NFC", w).lower().replace("\u2019", "'").replace("\u2018", "'")
    kept = "".join(c for c in w if c.isalnum() or c == "'")
    return kept.strip("'")


def split_words(text: str) -> list[str]:
    """Split running text into word tokens (whitespace, dashes and slashes separate words).

    Tokens that are only punctuation are dropped; the others keep their original spelling.
    """
    tokens = re.split(r"[\s\u2013\u2014/]+|-{2,}|(?<=\w)-(?=\w)", text)
    return [t for t in tokens if normalize_word(t)]


def _frame_words(words: Iterable[Word], num_frames: int, fps: float,
                 start: float) -> tuple[list[Word], np.ndarray]:
    """(the timed words sorted by start, (num_frames,) index into them of the word spoken at each
    frame time ``start + i / fps``, -1 in silence). A frame inside ``[word.start, word.end)`` gets
    that word; where words overlap the one that started last wins."""
    # Words with impossible times (NaN, end before start) cover no frame; dropping them keeps the
    # search below on sorted, comparable starts.
    words = sorted((w for w in words if normalize_word(w.text) and valid_time(w)), key=lambda w: w.start)
    n = max(int(num_frames), 0)
    if not words or not n:
        return words, np.full(n, -1, dtype=np.int64)
    starts = np.array([w.start for w in words], dtype=np.float64)
    ends = np.array([w.end for w in words], dtype=np.float64)
    # Small epsilon so a frame exactly on a word boundary is not lost to float rounding.
    t = start + np.arange(n, dtype=np.float64) / fps + 1e-9
    idx = np.searchsorted(starts, t, side="right") - 1  # last word that started at or before t
    spoken = (idx >= 0) & (t < ends[np.maximum(idx, 0)])
    return words, np.where(spoken, idx, -1)


def words_to_frames(words: Iterable[Word], num_frames: int, fps: float = 20.0,
                    start: float = 0.0) -> list[str | None]:
    """The normalized word being spoken at each frame time ``start + i / fps`` (None in silence);
    a list of length ``num_frames``. Which word a frame gets: :func:`_frame_words`."""
    words, idx = _frame_words(words, num_frames, fps, start)
    return [normalize_word(words[k].text) if k >= 0 else None for k in idx]


def word_start_frames(words: Iterable[Word], num_frames: int, fps: float = 20.0, start: float = 0.0) -> np.ndarray:
    """(num_frames,) bool: True at the first frame :func:`words_to_frames` gives each word (a word
    already under way at ``start`` starts at frame 0), so two words in a row are two starts even
    when the model knows neither of them, or they are the same word said twice."""
    _, idx = _frame_words(words, num_frames, fps, start)
    prev = np.concatenate(([-1], idx[:-1]))
    return (idx >= 0) & (idx != prev)


def spread_words(tokens: list[str], start: float, end: float) -> list[Word]:
    """Share ``[start, end]`` among ``tokens`` in proportion to (characters + 1)."""
    if not tokens:
        return []
    if len(tokens) == 1 or not (math.isfinite(start) and math.isfinite(end)):
        # One word has the whole span (the common case: ~20x faster than the shares below);
        # without a finite time there is nothing to share: the parser drops these words.
        return [Word(t, start, end) for t in tokens]
    weights = np.array([len(normalize_word(t)) + 1 for t in tokens], dtype=np.float64)
    fractions = np.concatenate([[0.0], np.cumsum(weights)]) / weights.sum()
    # A span wider than a float holds (a damaged time of 1e308) overflows to words with infinite
    # times, which the parsers drop; there is nothing to warn about here.
    with np.errstate(over="ignore", invalid="ignore"):
        edges = start + (end - start) * fractions
    edges[0], edges[-1] = start, end  # exact ends, no float drift at the cue's boundaries
    return [Word(t, float(edges[i]), float(edges[i + 1])) for i, t in enumerate(tokens)]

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


def words_to_frames(words: Iterable[Word], num_frames: int, fps: float = 20.0,
                    start: float = 0.0) -> list[str | None]:
    """The normalized word being spoken at each frame time ``start + i / fps``.

    A frame inside ``[word.start, word.end)`` gets that word; where words overlap the one that
    started last wins; frames in silence get None.

    Returns:
        list of length ``num_frames``.
    """
    # Words with impossible times (NaN, end before start) cover no frame; dropping them keeps the
    # search below on sorted, comparable starts.
    words = [w for w in words if normalize_word(w.text) and valid_time(w)]
    out: list[str | None] = [None] * max(int(num_frames), 0)
    if not words or not out:
        return out
    words.sort(key=lambda w: w.start)
    starts = np.array([w.start for w in words], dtype=np.float64)
    ends = np.array([w.end for w in words], dtype=np.float64)
    # Small epsilon so a frame exactly on a word boundary is not lost to float rounding.
    t = start + np.arange(len(out), dtype=np.float64) / fps + 1e-9
    idx = np.searchsorted(starts, t, side="right") - 1  # last word that started at or before t
    for i, k in enumerate(idx):
        if k >= 0 and t[i] < ends[k]:
            out[i] = normalize_word(words[k].text)
    return out


def word_start_frames(words: Iterable[Word], num_frames: int, fps: float = 20.0, start: float = 0.0) -> np.ndarray:
    """(num_frames,) bool: True at the first frame of each word (the first frame time
    ``start + i / fps`` inside ``[word.start, word.end)``, as :func:`words_to_frames` assigns them),
    so two words in a row are two starts even when the model knows neither of them."""
    out = np.zeros(max(int(num_frames), 0), dtype=bool)
    for w in words:
        if not normalize_word(w.text) or not valid_time(w):
            continue
        i = int(np.ceil((w.start - start) * fps - 1e-6))  # first frame at or after the word's start
        if 0 <= i < len(out) and start + i / fps < w.end:
            out[i] = True
        elif i < 0 and start < w.end and len(out):        # a word already under way at the window's start
            out[0] = True
    return out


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

"""Forced alignment of untimed text to speech with pocketsphinx: where each word of a script is spoken.

The recording is cut at pauses (core/speech/pauses.py) and aligned chunk by chunk. Which words
belong to a chunk is left to the decoder: its grammar is the text from the first word not yet
placed, and it may end after any word in a window around the count the chunk's voiced time
predicts, so the acoustics, not a proportion, decide where the text crosses a pause; a word of
the text may be skipped at a small prior (text that was not said). Words the dictionary lacks get
a pronunciation (core/speech/pronounce.py). A chunk that cannot be aligned gets today's estimate
(core/speech/word_timing.py) for its share of the words; the whole recording always gets times.
"""

from __future__ import annotations

import logging
import math
from typing import Callable

import numpy as np

from .pauses import speech_chunks
from .pronounce import pronounce
from .sphinx import decode, decoder, restart, spoken
from .word_timing import estimate_word_times
from .words import TimedWords, Word, normalize_word, spread_words

log = logging.getLogger(__name__)

_guessed: set[str] = set()  # words given a pronunciation here (or none found), not CMUdict's

LOOKAHEAD_S = 5.0
"""Seconds of the next chunk decoded with each chunk (and then decoded again as its own start)."""

SKIP_PROB = 1e-12
"""Prior probability of a word of the text not being said (a skipped line, a changed script).

With it, 15 unsaid words inserted into a BEAT2 clip's text leave 81-87 % of its words within 100 ms
(47-50 % without); on the clean texts it costs at most 3 points of that fraction. Speech the text
lacks is not modelled: the text's next words are laid on it, so words after it come early (by up
to its length; measured: 15 unscripted words left 52 % within 100 ms, the estimate 10 %).
"""

MAX_SKIPPED_FRACTION = 0.5
"""A chunk that skips more of its words than this (and more than 3) gets the estimate instead."""

MAX_UNKNOWN_FRACTION = 0.5
"""More unknown words than this (not English, or no real words) and the text is not aligned."""


def align_words(tokens: list[str], wav: np.ndarray | None, sr: int = 16000,
                warnings: list[str] | None = None,
                progress: Callable[[float], None] | None = None) -> TimedWords:
    """Word times for untimed ``tokens`` spoken in ``wav``.

    Args:
        tokens: words in spoken order, as written (see ``words.split_words``).
        wav: (S,) float waveform at ``sr`` (16 kHz: the acoustic model's rate).
        sr: sample rate; only 16000 is aligned, other rates get the estimate.
        warnings: if given, what could not be aligned is appended here (else logged).
        progress: if given, called with the fraction of the recording aligned after each chunk
            (it may raise to stop the alignment, e.g. a cancelled request's CancelledError).

    Returns:
        one Word per non-empty token, in order, with the token's spelling; its ``source`` is
        ``aligned``, or ``estimated`` when no chunk could be aligned (the reason is a warning).
    """
    tokens = [t for t in tokens if normalize_word(t)]
    wav = None if wav is None else np.asarray(wav).reshape(-1)
    if not tokens or wav is None or len(wav) == 0:
        return _estimated(tokens, wav, sr)  # raises the transcript errors the estimate documents
    if sr != 16000:
        _warn(warnings, f"Audio at {sr} Hz cannot be aligned (16 kHz needed); word times are estimated.")
        return _estimated(tokens, wav, sr)
    keys = [normalize_word(t) for t in tokens]
    try:
        dec, lock = decoder("align")
    except ImportError:
        _warn(warnings, "pocketsphinx is not installed, so plain text cannot be aligned; word times are "
                        "estimated from the audio (pip install pocketsphinx into the engine's Python).")
        return _estimated(tokens, wav, sr)
    with lock:
        restart("align")
        unknown = _add_pronunciations(dec, keys)
        lacking = [k for k in keys if k in unknown]  # every occurrence counts
        if len(lacking) > MAX_UNKNOWN_FRACTION * len(keys):
            _warn(warnings, f"{len(lacking)} of {len(keys)} words are not English words the aligner knows "
                            f"(e.g. '{lacking[0]}'); word times are estimated from the audio instead.")
            return _estimated(tokens, wav, sr)
        unsayable = [k for k in lacking if dec.lookup_word(k) is None]
        if lacking:
            _warn(warnings, f"{len(lacking)} of {len(keys)} words are not in the pronouncing dictionary "
                            f"(e.g. {', '.join(repr(u) for u in list(dict.fromkeys(lacking))[:3])}): "
                            f"{len(lacking) - len(unsayable)} were aligned with a guessed pronunciation, "
                            f"{len(unsayable)} timed between their neighbours.")
        # Words with no pronunciation at all (another script) are left out of the grammar and
        # timed between their aligned neighbours.
        sayable = [i for i, k in enumerate(keys) if dec.lookup_word(k) is not None]
        found, estimated = _align_chunks(dec, [tokens[i] for i in sayable], [keys[i] for i in sayable], wav, sr,
                                         warnings, progress)
    times: list[tuple[float, float] | None] = [None] * len(tokens)
    for i, t in zip(sayable, found):
        times[i] = t
    skipped = sum(t is None for t in found)
    if skipped:
        _warn(warnings, f"{skipped} of {len(keys)} words were not found in the speech (not said, or said "
                        "very differently); they are timed between their neighbours.")
    source = "estimated" if estimated == len(sayable) else "aligned"
    return TimedWords(_between_neighbours(tokens, times, len(wav) / sr), source)


def _estimated(tokens: list[str], wav: np.ndarray | None, sr: int) -> TimedWords:
    """Today's estimate for the whole text (core/speech/word_timing.py), marked as such."""
    return TimedWords(estimate_word_times(tokens, wav, sr), "estimated")


def _between_neighbours(tokens: list[str], times: list[tuple[float, float] | None],
                        duration: float) -> list[Word]:
    """One Word per token: ``times[i]`` where it is known, and each run of unknown ones spread over
    the gap between its timed neighbours (sharing the previous word's time when the gap is shorter
    than 0.1 s a word)."""
    out: list[Word] = []
    i = 0
    while i < len(tokens):
        if times[i] is not None:
            out.append(Word(tokens[i], *times[i]))
            i += 1
            continue
        j = i
        while j < len(tokens) and times[j] is None:
            j += 1
        run = tokens[i:j]
        a = out[-1].end if out else 0.0
        b = times[j][0] if j < len(tokens) else duration
        if b - a < 0.1 * len(run) and out:
            prev = out.pop()  # no room: the previous word shares its time with the run
            run, a = [prev.text] + run, prev.start
        out.extend(spread_words(run, a, max(a, b)))
        i = j
    return out


def _align_chunks(dec, tokens: list[str], keys: list[str], wav: np.ndarray, sr: int,
                  warnings: list[str] | None,
                  progress: Callable[[float], None] | None) -> tuple[list[tuple[float, float] | None], int]:
    """Align chunk after chunk, each from the first word the previous ones left.

    Returns:
        ((start, end) s or None per word, how many words got the estimate of a failed chunk).

    Each chunk is decoded together with up to ``LOOKAHEAD_S`` of the next one and keeps only the words that end in its own
    time: the look-ahead makes the text cross the pause where the acoustics say. Decoded alone, a
    chunk may end its text early and call the rest silence (a disfluency, a cough), and every later
    chunk would start on the wrong word.
    """
    chunks = speech_chunks(wav, sr)
    voiced = np.array([v for _, _, v in chunks]) + 1e-3  # (C,)
    n = len(keys)
    times: list[tuple[float, float] | None] = [None] * n  # (start, end) s per word; None: not aligned
    pos = 0  # first word not yet placed
    estimated = 0
    duration = len(wav) / sr
    for c, (t0, t1, _) in enumerate(chunks):
        if progress is not None:
            progress(t0 / duration)
        last = c == len(chunks) - 1
        left = n - pos
        own = left * voiced[c] / voiced[c:].sum()  # this chunk's share of the words by voiced time
        span_end = t1 if last else min(chunks[c + 1][1], t1 + LOOKAHEAD_S)
        if last:
            ends = (n, n)
        else:
            expect = left * voiced[c:c + 2].sum() / voiced[c:].sum()
            slack = 0.5 * expect + 6
            ends = (max(pos, math.floor(expect - slack) + pos), min(n, math.ceil(expect + slack) + pos))
        span = wav[int(round(t0 * sr)):int(round(span_end * sr))]
        try:
            words = _align_chunk(dec, keys, pos, ends, span, t0) if left else {}
        except RuntimeError as e:  # pocketsphinx refused the grammar or the audio: this chunk only
            log.info("Alignment of %.2f-%.2f s failed: %s", t0, t1, e)
            words = None
        if words and not last:  # the next chunk re-aligns the rest
            words = {i: ab for i, ab in words.items() if 0.5 * (ab[0] + ab[1]) < t1}
        if words is not None:
            spanned = (n if last else max(words, default=pos - 1) + 1) - pos
            if spanned - len(words) > max(3.0, MAX_SKIPPED_FRACTION * spanned):
                words = None  # most of its text skipped: the text does not fit this speech
        if words is None:
            take = left if last else min(left, int(round(own)))
            _warn(warnings, f"Speech from {t0:.2f} s to {t1:.2f} s could not be aligned; its "
                            f"{take} words have estimated times.")
            if take:
                piece = wav[int(round(t0 * sr)):int(round(t1 * sr))]
                for i, w in enumerate(estimate_word_times(tokens[pos:pos + take], piece, sr)):
                    times[pos + i] = (w.start + t0, w.end + t0)
            pos += take
            estimated += take
            continue
        for i, (a, b) in words.items():
            times[i] = (a, b)
        pos = max(words) + 1 if words else pos
    if progress is not None:
        progress(1.0)
    return times, estimated


def _align_chunk(dec, keys: list[str], pos: int, ends: tuple[int, int], piece: np.ndarray,
                 t0: float) -> dict[int, tuple[float, float]] | None:
    """Times of words of ``keys[pos:e]`` in ``piece`` for the ``e`` in ``ends`` the decoder finds best.

    The grammar is a chain of the words from ``pos`` with an exit after each word whose index is
    in [ends[0], ends[1]]; fillers (silence, noise) may go between any two words, and a word may
    be skipped at a cost of ``SKIP_PROB`` (text that was not said: the chain stays in step).

    Returns:
        {index: (start, end) s} of the aligned words, or None when the search reached no exit.
    """
    import pocketsphinx

    lo, hi = ends
    m = hi - pos  # words in the chain
    final = m + 1
    lmath = dec.get_logmath()
    fsg = pocketsphinx.FsgModel("chunk", lmath, float(dec.config["lw"]), m + 2)
    skip = lmath.log(SKIP_PROB)
    for i in range(m):
        fsg.trans_add(i, i + 1, 0, fsg.word_add(keys[pos + i]))
        if SKIP_PROB > 0:
            fsg.null_trans_add(i, i + 1, skip)
    for j in range(lo - pos, m + 1):
        fsg.null_trans_add(j, final, 0)
    fsg.set_start_state(0)
    fsg.set_final_state(final)
    dec.add_fsg("chunk", fsg)
    dec.activate_search("chunk")
    segments = list(spoken(decode(dec, piece, t0)))
    out: dict[int, tuple[float, float]] = {}
    i = pos
    for s in segments:  # the words are a subsequence of the chain: match them in order
        while i < hi and keys[i] != s.word:
            i += 1
        if i == hi:
            return None  # the search stopped short of an exit and backtracked from elsewhere
        out[i] = (s.start, s.end)
        i += 1
    return out


def _add_pronunciations(dec, keys: list[str]) -> set[str]:
    """Give the decoder a pronunciation for each word it lacks; returns the words it lacked.

    A word with no Latin letters or digits gets none (it is counted, and its chunk can still be
    aligned only if it is rare: see ``MAX_UNKNOWN_FRACTION``).
    """
    for k in dict.fromkeys(keys):
        if k in _guessed or dec.lookup_word(k) is not None:
            continue
        _guessed.add(k)  # the shared decoder keeps the word: remember it was not the dictionary's
        phones = pronounce(k, dec.lookup_word)
        if phones:
            dec.add_word(k, phones)
    return {k for k in keys if k in _guessed}


def _warn(warnings: list[str] | None, message: str) -> None:
    """Hand a warning to the caller's list, or log it when the caller gave none."""
    if warnings is None:
        log.warning("%s", message)
    else:
        warnings.append(message)

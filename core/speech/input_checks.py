"""Plausibility checks of inputs that are valid on their own but do not fit together: a transcript
and the audio it is used with, a motion take and its recording, a transcript and a model's vocabulary.

Each check returns warnings as plain sentences with the numbers in them (empty: nothing to say). The
caller decides how to show them: the command line logs them, the engine can send them with a
result, training logs them per take. Nothing here raises: a mismatch is the user's call, and where
nothing sensible is possible (no word with a usable time at all) the parsers refuse instead.

No torch: Blender-side code may use it.
"""

from __future__ import annotations

import math
from typing import Iterable, Protocol

from .words import Word, normalize_word, valid_time

# Above this many words per second of audio, the transcript cannot be this recording's: fast speech
# is 4-5 words/s (auctioneers reach about 7).
MAX_WORDS_PER_SECOND = 8.0
# Beyond this many words per second (plus a slack for very short clips) a transcript is refused
# before any per-word work: 4 times the warning level, so no real transcript comes near it, while
# a million-word file for a minute of audio is not parsed, timed and looked up word by word.
REFUSE_WORDS_PER_SECOND = 4 * MAX_WORDS_PER_SECOND
REFUSE_WORDS_SLACK = 1000
# Characters a transcript may have per word it may hold (a TextGrid interval is ~100 characters).
REFUSE_CHARS_PER_WORD = 256
# A token longer than this is no word (the longest in dictionaries have 45 letters; a run of an
# unspaced script is warned about below): dropped, so per-word work is bounded.
MAX_WORD_CHARS = 200
# Audio and motion of one take may differ by a fraction of a second (the recorders stop at
# slightly different times: 0.57 s on the BEAT2 clip); more than this, or this fraction of the
# longer one, is another file.
LENGTH_TOLERANCE_S = 1.0
LENGTH_TOLERANCE_FRACTION = 0.02
# A TextGrid's xmax is its sound's length to the sample (aligners and Praat write it so); BEAT2's
# other takes are 2-4 s longer or shorter than the first.
SPAN_TOLERANCE_S = 0.5


class _Vocab(Protocol):
    def __contains__(self, word: str) -> bool: ...


def _s(x: float) -> str:
    return f"{x:.1f} s"


def _unspaced_script(text: str) -> bool:
    """Whether ``text`` has two or more characters of a script written without spaces between words
    (Chinese, Japanese kana, Thai, Lao, Khmer, Myanmar): then one token is a whole phrase."""
    n = 0
    for c in text:
        o = ord(c)
        if (0x3040 <= o <= 0x30FF or 0x3400 <= o <= 0x4DBF or 0x4E00 <= o <= 0x9FFF or 0xF900 <= o <= 0xFAFF
                or 0x0E00 <= o <= 0x0EFF or 0x1000 <= o <= 0x109F or 0x1780 <= o <= 0x17FF):
            n += 1
            if n >= 2:
                return True
    return False


def max_words(duration: float | None) -> int:
    """Most words a transcript of ``duration`` seconds of audio may have before it is refused
    (None: the audio is not known; the longest recording a request may cover is assumed)."""
    if duration is None or not math.isfinite(duration):
        from ...limits import LIMITS

        duration = LIMITS["seconds"][1]
    return int(REFUSE_WORDS_SLACK + REFUSE_WORDS_PER_SECOND * max(duration, 0.0))


def check_words(words: Iterable[Word], duration: float, vocab: _Vocab | None = None) -> list[str]:
    """Warnings about ``words`` used with ``duration`` seconds of audio (and a model's ``vocab``).

    Checks: times that are not numbers or end before they start; words after the audio's end (all of
    them: the transcript has no effect at all); more words than anyone can say in that time; text in
    a script without spaces read as single long words; how many of the words the model knows.
    """
    words = list(words)
    if not words:
        return []
    out: list[str] = []
    bad = [w for w in words if not valid_time(w)]
    if bad:
        out.append(f"{len(bad)} of {len(words)} words have impossible times (not a number, infinite, or ending "
                   f"before they start; e.g. '{bad[0].text}' {bad[0].start}-{bad[0].end}): they are ignored.")
    timed = [w for w in words if valid_time(w)]
    after = [w for w in timed if w.start >= duration]
    if timed and len(after) == len(timed):
        out.append(f"All {len(timed)} words of the transcript start after the audio ends ({_s(duration)}; the "
                   f"first starts at {_s(min(w.start for w in timed))}): the motion ignores the transcript. Is "
                   "it the transcript of another recording, or does it need an offset?")
    elif after:
        out.append(f"{len(after)} of {len(timed)} words start after the audio ends ({_s(duration)}; the last "
                   f"ends at {_s(max(w.end for w in timed))}): they are ignored. Is the transcript for a "
                   "longer recording?")
    # A word placed at [0, 0] (no time of its own, nothing before it) is no negative time.
    before = [w for w in timed if w.end < 0 or (w.end == 0 and w.start < 0)]
    if before:
        out.append(f"{len(before)} of {len(timed)} words end before the audio starts (negative times): "
                   "they are ignored.")
    inside = len(timed) - len(after) - len(before)
    if inside / max(duration, 1.0) > MAX_WORDS_PER_SECOND:
        out.append(f"{inside} words for {_s(duration)} of audio ({inside / max(duration, 1e-9):.0f} words per "
                   f"second; speech rarely passes 5): the transcript does not fit this recording.")
    unspaced = [w for w in words if _unspaced_script(w.text)]
    if unspaced:
        example = unspaced[0].text if len(unspaced[0].text) <= 12 else unspaced[0].text[:12] + "..."
        out.append(f"{len(unspaced)} of {len(words)} words are runs of characters of a script written without "
                   f"spaces (e.g. '{example}'): each is read as one long word, which no model vocabulary holds. "
                   "Put spaces between the words (a word-level TextGrid or JSON from an aligner is best).")
    if vocab is not None:
        norm = [n for n in (normalize_word(w.text) for w in words) if n]
        known = [n for n in norm if n in vocab]
        if len(known) < len(norm):
            distinct, distinct_known = set(norm), set(known)
            out.append(f"The model knows {len(known)} of the transcript's {len(norm)} words "
                       f"({100 * len(known) / len(norm):.0f} %; {len(distinct_known)} of {len(distinct)} different "
                       "words); the others reach it only as 'an unknown word'.")
    return out


def check_take_lengths(name: str, motion_seconds: float, audio_seconds: float) -> list[str]:
    """Warnings when a training take's motion and audio lengths differ by more than a recorder's
    slack: only the shorter part of the two is used."""
    longer, shorter = max(motion_seconds, audio_seconds), min(motion_seconds, audio_seconds)
    if longer - shorter <= max(LENGTH_TOLERANCE_S, LENGTH_TOLERANCE_FRACTION * longer):
        return []
    short_one, long_one = ("audio", "motion") if audio_seconds < motion_seconds else ("motion", "audio")
    return [f"{name}: the {short_one} is {_s(shorter)} long but the {long_one} {_s(longer)}: only the first "
            f"{_s(shorter)} ({100 * shorter / longer:.0f} % of the {long_one}) is used for training. Are they "
            "files of the same take?"]


def check_transcript_span(name: str, transcript_seconds: float | None, audio_seconds: float) -> list[str]:
    """Warning when a transcript that records its own length (a TextGrid's xmax) was made for a
    recording of another length: most likely the transcript of another take."""
    if transcript_seconds is None or not math.isfinite(transcript_seconds):
        return []
    if abs(transcript_seconds - audio_seconds) <= SPAN_TOLERANCE_S:
        return []
    return [f"{name}: the transcript covers {_s(transcript_seconds)} but the audio is {_s(audio_seconds)} long: "
            "is it the transcript of another take?"]

"""Transcripts: words with start/end times, from TextGrid, SRT, WebVTT, JSON or plain text.

Every format ends as :class:`~.words.TimedWords` (a list of :class:`Word` in seconds, sorted by
start) whose ``source`` says where the times came from. Plain text has no times, so it is aligned
to the audio (core/speech/alignment.py, which falls back to core/speech/word_timing.py's estimate).
Words per model frame are in core/speech/words.py.

Blender-side code imports this module (for its suffix list and writers; the engine parses), so it
depends on numpy only at import: pocketsphinx is imported when plain text is first aligned.
"""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ...errors import TranscriptError
from .input_checks import MAX_WORD_CHARS, REFUSE_CHARS_PER_WORD, max_words
from .alignment import align_words
from .words import TimedWords, Word, normalize_word, split_words, spread_words, valid_time

log = logging.getLogger(__name__)

KINDS = ("textgrid", "srt", "vtt", "json", "text")
"""Transcript kinds understood by :func:`parse_transcript_text`."""

# Transcript file suffixes and their kinds: the one list (the Blender side looks for a transcript
# beside the audio in this order, the file browser filters by it, the batch command uses it to tell a
# path from spoken text). Suffixes compare case-insensitively.
TRANSCRIPT_SUFFIXES = (".TextGrid", ".json", ".srt", ".vtt", ".txt", ".lab")
_EXT_KIND = {".textgrid": "textgrid", ".json": "json", ".srt": "srt", ".vtt": "vtt", ".txt": "text", ".lab": "text"}
assert set(_EXT_KIND) == {x.lower() for x in TRANSCRIPT_SUFFIXES}

# Marks some aligners write for silence instead of an empty string.
_SILENCE_MARKS = frozenset({"sil", "sp", "<sil>", "<sp>", "<eps>", "#", "<s>", "</s>"})

_FORMAT_HINT = ("Use a Praat TextGrid, an .srt or .vtt subtitle file, Whisper-style .json word "
                "timestamps, or plain text (.txt) together with the audio.")


# --------------------------------------------------------------------------------------------
# Public entry points


def load_transcript(path: str | Path, wav: np.ndarray | None = None, sr: int = 16000,
                    warnings: list[str] | None = None,
                    progress: Callable[[float], None] | None = None) -> TimedWords:
    """Read a transcript file as timed words.

    The kind comes from the extension (.TextGrid, .srt, .vtt, .json, .txt/.lab); for other
    extensions it is guessed from the content, and text without timings is plain text.

    Args:
        path: transcript file; UTF-8, UTF-8 with BOM, or UTF-16 with BOM.
        wav: (S,) speech waveform; needed only for plain text, which is aligned to it.
        sr: sample rate of ``wav``.
        warnings: if given, what was dropped or repaired is appended here (else logged).
        progress: see :func:`parse_transcript_text`.

    Returns:
        Words sorted by start time, each with finite times and ``end >= start``, and their source.

    Raises:
        TranscriptError: the file is missing, not text, holds no words, or is plain text without audio.
    """
    path = Path(path)
    if not path.is_file():
        raise TranscriptError(f"Transcript file not found: {path}",
                              "Check the path, or pick the transcript again.")
    text = _decode_bytes(path.read_bytes(), str(path))
    kind = _EXT_KIND.get(path.suffix.lower())
    if kind == "text":
        # A .txt may well hold subtitles or a TextGrid someone renamed; plain text is the fallback.
        kind = guess_kind(text)
    try:
        return parse_transcript_text(text, kind=kind, wav=wav, sr=sr, warnings=warnings, progress=progress)
    except TranscriptError as err:
        raise TranscriptError(f"{path.name}: {err.message}", err.hint) from None


def parse_transcript_text(text: str, kind: str | None = None, wav: np.ndarray | None = None,
                          sr: int = 16000, warnings: list[str] | None = None,
                          progress: Callable[[float], None] | None = None) -> TimedWords:
    """Parse a transcript held in a string (e.g. a Blender Text datablock).

    Args:
        text: the transcript's content.
        kind: one of :data:`KINDS`; guessed from the content when None.
        wav: (S,) waveform, needed when the transcript is plain text (aligned to it).
        sr: sample rate of ``wav``.
        warnings: if given, what was dropped or repaired is appended here (else logged).
        progress: plain text only: called with the fraction of the alignment done (it may raise
            to stop it); see ``alignment.align_words``.

    Returns:
        Words sorted by start time (never empty), each with finite times and ``end >= start``;
        ``source`` ``textgrid`` for a timed transcript, ``aligned`` or ``estimated`` for plain text.

    A transcript far larger than the audio can hold (:func:`~.input_checks.max_words`: by its
    characters, then its words) is refused before the per-word work, and tokens longer than any
    word are dropped with a warning.
    """
    text = text.lstrip("\ufeff")
    duration = None if wav is None else len(wav) / sr
    limit = max_words(duration)
    if len(text) > REFUSE_CHARS_PER_WORD * limit:
        _too_big(f"{len(text):,} characters", REFUSE_CHARS_PER_WORD * limit, "characters", duration)
    if kind is None:
        kind = guess_kind(text)
    kind = kind.lower()
    if kind == "txt":
        kind = "text"
    parsers = {"textgrid": parse_textgrid, "srt": parse_srt, "vtt": parse_vtt,
               "json": lambda t: parse_json(t, warnings, limit)}
    if kind == "text":
        tokens = _drop_long(split_words(text), warnings, lambda t: t)
        if not tokens:
            raise TranscriptError("The transcript has no words.",
                                  "Type or load the words that are spoken in the audio.")
        if len(tokens) > limit:
            _too_big(f"{len(tokens):,} words", limit, "words", duration)
        if wav is None:
            raise TranscriptError(
                "A plain text transcript has no word timings, and no audio was given to estimate them.",
                "Pass the speech audio too, or use a timed transcript (TextGrid, SRT, VTT, JSON).")
        return align_words(tokens, wav, sr, warnings=warnings, progress=progress)
    if kind not in parsers:
        raise TranscriptError(f"Unknown transcript format '{kind}'.", _FORMAT_HINT)
    parsed = parsers[kind](text)
    if len(parsed) > limit:
        _too_big(f"{len(parsed):,} words", limit, "words", duration)
    words = [w for w in _drop_long(parsed, warnings, lambda w: w.text) if normalize_word(w.text)]
    if not words:
        raise TranscriptError(f"No words found in the {kind} transcript.",
                              "Check that the file has non-empty word labels and is the right file.")
    # Times that are not numbers, or a cue that ends before it starts, place a word nowhere: drop
    # those words, say how many, and refuse a file where no word is left.
    timed = [w for w in words if valid_time(w)]
    if not timed:
        raise TranscriptError(f"None of the {len(words)} words of the {kind} transcript has a usable time "
                              f"(e.g. '{words[0].text}' at {words[0].start}-{words[0].end}).",
                              "Times must be numbers, and each cue or interval must end after it starts.")
    if len(timed) < len(words):
        bad = next(w for w in words if not valid_time(w))
        _warn(warnings, f"{len(words) - len(timed)} of {len(words)} words of the {kind} transcript have impossible "
                        f"times (e.g. '{bad.text}' at {bad.start}-{bad.end}: not a number, or ending before it "
                        "starts) and are ignored.")
    return TimedWords(sorted(timed, key=lambda w: (w.start, w.end)), "textgrid")


def _too_big(size: str, limit: int, unit: str, duration: float | None) -> None:
    """Refuse a transcript far beyond what the audio (or the longest request) can hold."""
    audio = f"{duration:.1f} s of audio" if duration is not None else "the longest recording a request may cover"
    raise TranscriptError(f"The transcript has {size}, but {audio} can hold at most about {limit:,} {unit} "
                          "(speech rarely passes 5 words per second): it is not this recording's transcript.",
                          "Check that the transcript belongs to this audio; for a long recording, cut both "
                          "into parts.")


def _drop_long(items: list, warnings: list[str] | None, text_of) -> list:
    """``items`` without those whose text is longer than any word (MAX_WORD_CHARS), with a warning."""
    long = [x for x in items if len(text_of(x)) > MAX_WORD_CHARS]
    if not long:
        return items
    example = text_of(long[0])
    _warn(warnings, f"{len(long):,} 'words' of the transcript are longer than {MAX_WORD_CHARS} characters "
                    f"(e.g. '{example[:20]}...', {len(example):,} characters): no word is, so they are ignored.")
    return [x for x in items if len(text_of(x)) <= MAX_WORD_CHARS]


def _warn(warnings: list[str] | None, message: str) -> None:
    """Hand a warning to the caller's list, or log it when the caller gave none."""
    if warnings is None:
        log.warning("%s", message)
    else:
        warnings.append(message)


def guess_kind(text: str) -> str:
    """Guess a transcript kind from its content: textgrid, vtt, json, srt or text."""
    head = text.lstrip("\ufeff \t\r\n")
    if head.startswith("File type") and "ooTextFile" in head[:200]:
        return "textgrid"
    if head.startswith("WEBVTT"):
        return "vtt"
    if head[:1] in "{[":
        try:
            json.loads(head)
            return "json"
        except (ValueError, RecursionError):  # RecursionError: nested deeper than Python's stack
            pass
    if _SRT_TIME_LINE.search(head):
        return "srt"
    return "text"


# --------------------------------------------------------------------------------------------
# Praat TextGrid (long and short text formats)


_TG_TOKEN = re.compile(r'"(?:[^"]|"")*"|[^\s"]+', re.S)


@dataclass
class _Tier:
    name: str
    is_interval: bool
    items: list[tuple[float, float, str]]  # (start, end, mark); points have start == end


def parse_textgrid(text: str) -> list[Word]:
    """Words from a Praat TextGrid in long ("xmin = 0") or short (bare values) text format.

    Both formats carry the same values in the same order; Praat's own reader ignores the labels
    of the long format, and so does this one: the file is read as a stream of strings, numbers and
    ``<exists>`` flags.

    The word tier is the tier named "words"/"word" (also "<speaker> - words" as MFA writes), else
    the first interval tier whose marks are single words. If the only text is utterance-level
    (several words per interval), each interval's words are spread over it by length.
    """
    tiers = _read_textgrid_tiers(text)
    interval_tiers = [t for t in tiers if t.is_interval]
    if not interval_tiers:
        raise TranscriptError("The TextGrid has no interval tier.",
                              "Export a TextGrid with a word tier (e.g. from Montreal Forced Aligner).")

    def is_word_name(name: str) -> bool:
        n = name.strip().lower()
        return n in ("words", "word") or n.endswith(("- words", "-words", " words"))

    tier = next((t for t in interval_tiers if is_word_name(t.name)), None)
    if tier is None:
        for t in interval_tiers:
            marks = [m for _, _, m in t.items if _is_spoken(m)]
            if marks and all(len(split_words(m)) == 1 for m in marks):
                tier = t
                break
    if tier is None:
        tier = next((t for t in interval_tiers if any(_is_spoken(m) for _, _, m in t.items)),
                    interval_tiers[0])

    words: list[Word] = []
    spread = False
    for a, b, mark in tier.items:
        if not _is_spoken(mark):
            continue
        tokens = split_words(mark)
        if len(tokens) == 1:
            words.append(Word(tokens[0], a, b))
        elif tokens:
            spread = True
            words.extend(spread_words(tokens, a, b))
    if spread:
        log.info("TextGrid tier '%s' holds several words per interval; word times were spread over "
                 "each interval by word length (estimated, not aligned).", tier.name)
    return words


def _is_spoken(mark: str) -> bool:
    m = mark.strip()
    return bool(m) and m.lower() not in _SILENCE_MARKS and bool(normalize_word(m))


def _read_textgrid_tiers(text: str) -> list[_Tier]:
    """Tokenise a TextGrid and walk its value stream into tiers."""
    values: list[str | float | bool] = []
    for tok in _TG_TOKEN.findall(text):
        if tok.startswith('"'):
            values.append(tok[1:-1].replace('""', '"'))
        elif tok in ("<exists>", "<absent>"):
            values.append(tok == "<exists>")
        elif tok.startswith("!"):
            continue  # Praat comment marker
        else:
            try:
                values.append(float(tok))
            except ValueError:
                continue  # a long-format label such as xmin, =, item [1]:, intervals: size
    err = TranscriptError("The TextGrid could not be read: its structure is damaged or not a TextGrid.",
                          "Open and re-save it in Praat (Save as text file), or export it again.")
    pos = 0

    def count() -> int:
        # A count can be no more than the values left: a damaged one (1e300, inf, nan) would
        # otherwise overflow or loop.
        n = take(float)
        if not (0 <= n <= len(values) - pos and n == int(n)):
            raise err
        return int(n)

    def take(kind: type):
        nonlocal pos
        if pos >= len(values) or not isinstance(values[pos], kind) or \
                (kind is float and isinstance(values[pos], bool)):
            raise err
        pos += 1
        return values[pos - 1]

    if len(values) < 2 or values[0] != "ooTextFile" or values[1] != "TextGrid":
        raise err
    pos = 2
    take(float), take(float)  # file xmin, xmax
    if not take(bool):  # "<exists>": no tiers at all
        return []
    tiers: list[_Tier] = []
    for _ in range(count()):
        cls, name = take(str), take(str)
        take(float), take(float)  # tier xmin, xmax
        n = count()
        items: list[tuple[float, float, str]] = []
        if cls == "IntervalTier":
            for _ in range(n):
                a, b, mark = take(float), take(float), take(str)
                items.append((float(a), float(b), mark))
        elif cls == "TextTier":
            for _ in range(n):
                t, mark = take(float), take(str)
                items.append((float(t), float(t), mark))
        else:
            raise err
        tiers.append(_Tier(name=name, is_interval=cls == "IntervalTier", items=items))
    return tiers


def transcript_span(path: str | Path) -> float | None:
    """The length in seconds a transcript file records for its recording (a TextGrid's xmax), or None
    for formats that record none."""
    path = Path(path)
    try:
        text = _decode_bytes(path.read_bytes()[:8192], str(path))
    except (OSError, TranscriptError):
        return None
    return textgrid_xmax(text) if guess_kind(text) == "textgrid" else None


def textgrid_xmax(text: str) -> float | None:
    """The end time a TextGrid records for itself (its recording's length), or None if unreadable."""
    values = _TG_TOKEN.findall(text[:4096])
    nums = []
    for tok in values[2:]:
        try:
            nums.append(float(tok))
        except ValueError:
            continue
        if len(nums) == 2:
            return nums[1] if math.isfinite(nums[1]) else None
    return None


def format_textgrid(words: Iterable[Word], xmax: float, short: bool = False,
                    tier_name: str = "words") -> str:
    """Write words as a one-tier Praat TextGrid, with empty intervals for the silences.

    Args:
        words: timed words (sorted, non-overlapping).
        xmax: end of the file in seconds (the audio duration).
        short: Praat's short text format instead of the long one.
        tier_name: name of the interval tier.
    """
    intervals: list[tuple[float, float, str]] = []
    t = 0.0
    for w in sorted(words, key=lambda w: w.start):
        if w.start > t + 1e-9:
            intervals.append((t, w.start, ""))
        intervals.append((max(w.start, t), w.end, w.text))
        t = w.end
    if xmax > t + 1e-9:
        intervals.append((t, xmax, ""))
    xmax = max(xmax, t)

    def q(s: str) -> str:
        return '"' + s.replace('"', '""') + '"'

    def num(x: float) -> str:
        return f"{x:.6f}".rstrip("0").rstrip(".") or "0"

    if short:
        lines = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "0", num(xmax),
                 "<exists>", "1", '"IntervalTier"', q(tier_name), "0", num(xmax), str(len(intervals))]
        for a, b, m in intervals:
            lines += [num(a), num(b), q(m)]
    else:
        lines = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "xmin = 0",
                 f"xmax = {num(xmax)}", "tiers? <exists>", "size = 1", "item []:", "    item [1]:",
                 '        class = "IntervalTier"', f"        name = {q(tier_name)}",
                 "        xmin = 0", f"        xmax = {num(xmax)}",
                 f"        intervals: size = {len(intervals)}"]
        for i, (a, b, m) in enumerate(intervals, 1):
            lines += [f"        intervals [{i}]:", f"            xmin = {num(a)}",
                      f"            xmax = {num(b)}", f"            text = {q(m)}"]
    return "\n".join(lines) + "\n"


WRITABLE_SUFFIXES = (".TextGrid", ".srt", ".json")
"""Transcript files :func:`format_words` writes (compared case-insensitively)."""


def format_words(words: Iterable[Word], suffix: str, duration: float, source: str | None = None) -> str:
    """Timed words as the content of a ``.TextGrid``, ``.srt`` or ``.json`` file (by ``suffix``).

    Args:
        words: timed words.
        suffix: file suffix, one of :data:`WRITABLE_SUFFIXES`.
        duration: the audio's length in seconds (a TextGrid's xmax).
        source: where the times came from (``aligned``, ``recognised``...), kept in JSON only.
    """
    kind = suffix.lower()
    if kind == ".textgrid":
        return format_textgrid(words, duration)
    if kind == ".srt":
        return format_srt(words)
    if kind == ".json":
        return format_json(words, source)
    raise TranscriptError(f"Cannot write a transcript as '{suffix}'.",
                          f"Use one of {', '.join(WRITABLE_SUFFIXES)}.")


# --------------------------------------------------------------------------------------------
# Subtitles: SRT and WebVTT


_TS = r"(?:(\d+):)?(\d{1,2}):(\d{2})[,.](\d{1,3})"
_SRT_TIME_LINE = re.compile(rf"^\s*{_TS}\s*-->\s*{_TS}", re.M)
_VTT_INLINE_TS = re.compile(r"<((?:\d+:)?\d{1,2}:\d{2}\.\d{1,3})>")
_TAG = re.compile(r"<[^>]*>|\{[^}]*\}")  # <i>, <v Name>, <c.red>, SRT {\an8}


def _ts_seconds(h: str | None, m: str, s: str, frac: str) -> float:
    try:
        return int(h or 0) * 3600 + int(m) * 60 + int(s) + int(frac.ljust(3, "0")) / 1000.0
    except (OverflowError, ValueError):  # an hour field of hundreds of digits: no usable time
        return math.inf


def _parse_ts(ts: str) -> float:
    m = re.fullmatch(_TS, ts.strip())
    if m is None:
        raise TranscriptError(f"Bad timestamp '{ts}'.", "Timestamps look like 00:01:02.345.")
    return _ts_seconds(*m.groups())


def _cues(text: str) -> list[tuple[float, float, str]]:
    """(start, end, raw cue text) for every cue of an SRT or VTT document."""
    cues = []
    blocks = re.split(r"\n[ \t]*\n", text.replace("\r\n", "\n").replace("\r", "\n"))
    for block in blocks:
        lines = block.strip("\n").split("\n")
        for i, line in enumerate(lines):
            m = _SRT_TIME_LINE.match(line)
            if m:
                g = m.groups()
                cues.append((_ts_seconds(*g[:4]), _ts_seconds(*g[4:]), "\n".join(lines[i + 1:])))
                break  # lines before the time line are a cue number / identifier
    return cues


def format_srt(words: Iterable[Word]) -> str:
    """Write words as SubRip subtitles, one cue per word, so :func:`parse_srt` reads the same times
    back (to the millisecond) and an editor shows each word where it is spoken."""

    def ts(x: float) -> str:
        ms = int(round(max(x, 0.0) * 1000))
        return f"{ms // 3600000:02d}:{ms // 60000 % 60:02d}:{ms // 1000 % 60:02d},{ms % 1000:03d}"

    cues = [f"{i}\n{ts(w.start)} --> {ts(w.end)}\n{w.text}\n"
            for i, w in enumerate(sorted(words, key=lambda w: w.start), 1)]
    return "\n".join(cues)


def parse_srt(text: str) -> list[Word]:
    """Words from SubRip subtitles: each cue's words are spread over the cue by word length."""
    words: list[Word] = []
    for a, b, body in _cues(text):
        words.extend(spread_words(split_words(_TAG.sub("", body)), a, b))
    return words


def parse_vtt(text: str) -> list[Word]:
    """Words from WebVTT. Inline timestamps (``<00:00:01.200>``, karaoke style) are honoured:
    the words between two timestamps are spread over that span; otherwise over the whole cue."""
    words: list[Word] = []
    for a, b, body in _cues(text):
        parts = _VTT_INLINE_TS.split(body)  # [text, ts, text, ts, text...]
        bounds = [a] + [min(max(_parse_ts(ts), a), b) for ts in parts[1::2]] + [b]
        for seg, s0, s1 in zip(parts[0::2], bounds[:-1], bounds[1:]):
            words.extend(spread_words(split_words(_TAG.sub("", seg)), s0, s1))
    return words


# --------------------------------------------------------------------------------------------
# JSON word timestamps (Whisper, WhisperX, faster-whisper dumps, or a bare list)


def parse_json(text: str, warnings: list[str] | None = None, max_entries: int | None = None) -> list[Word]:
    """Words from JSON timestamps.

    Accepted: ``{"segments": [{"words": [{"word", "start", "end"}, ...]}, ...]}`` (Whisper
    ``word_timestamps=True``), top-level ``{"words": [...]}`` / ``{"word_segments": [...]}``, or a
    top-level list of ``{"word" | "text", "start", "end"}``. Segments without word entries have
    their text spread over the segment. Words missing a time (WhisperX leaves numbers untimed) are
    placed between their timed neighbours, and so are words whose time is there but not a finite
    number (NaN, Infinity, "abc"), with a warning that says so. A word that is not text (``123``,
    ``null``, ``["x"]``, ``true``) is skipped with a warning, and more than ``max_entries`` entries
    are refused before any is read.
    """
    try:
        data = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise TranscriptError(f"The JSON transcript is not valid JSON ({str(e)[:120]}).", _FORMAT_HINT) from None
    if isinstance(data, dict):
        if isinstance(data.get("segments"), list):
            entries = []
            for seg in data["segments"]:
                if not isinstance(seg, dict):
                    continue
                if isinstance(seg.get("words"), list) and seg["words"]:
                    entries.extend(seg["words"])
                elif "text" in seg:
                    entries.append(seg)  # a segment-level entry, split below
        elif isinstance(data.get("words"), list):
            entries = data["words"]
        elif isinstance(data.get("word_segments"), list):
            entries = data["word_segments"]
        else:
            raise TranscriptError("The JSON transcript has no 'segments' or 'words' list.",
                                  "Save Whisper output with word timestamps (word_timestamps=True).")
    elif isinstance(data, list):
        entries = data
    else:
        raise TranscriptError("The JSON transcript is neither an object nor a list.", _FORMAT_HINT)

    if max_entries is not None and len(entries) > max_entries:
        _too_big(f"{len(entries):,} entries", max_entries, "words", None)

    rows: list[tuple[list[str], float | None, float | None]] = []
    not_text: list[object] = []
    bad_time: list[str] = []
    for e in entries:
        if not isinstance(e, dict):
            continue
        raw = e["word"] if "word" in e else e.get("text", "")
        if not isinstance(raw, str):
            not_text.append(raw)
            continue
        tokens = split_words(raw)
        if tokens:
            a, b = _num(e.get("start")), _num(e.get("end"))
            if (a is None and e.get("start") is not None) or (b is None and e.get("end") is not None):
                bad_time.append(raw)
            rows.append((tokens, a, b))
    if bad_time:
        _warn(warnings, f"{len(bad_time):,} words of the JSON transcript have a time that is not a finite number "
                        f"(e.g. '{bad_time[0][:40]}'; NaN, Infinity or text): each is placed between its timed "
                        "neighbours.")
    if not_text:
        _warn(warnings, f"{len(not_text):,} entries of the JSON transcript have a word that is not text "
                        f"(e.g. {json.dumps(not_text[0])[:40]}): they are ignored.")
    # The next row's known start, for each row: one backward pass (a search per row is quadratic).
    next_start: list[float | None] = [None] * len(rows)
    for i in range(len(rows) - 2, -1, -1):
        t = rows[i + 1][1]
        next_start[i] = t if t is not None else next_start[i + 1]
    words: list[Word] = []
    for i, (tokens, a, b) in enumerate(rows):
        if a is None:
            a = words[-1].end if words else (next_start[i] if next_start[i] is not None else 0.0)
        if b is None:
            b = next_start[i] if next_start[i] is not None else a
            b = max(b, a)
        words.extend(spread_words(tokens, a, b))
    return words


def format_json(words: Iterable[Word], source: str | None = None) -> str:
    """Write words as ``{"words": [{"word", "start", "end"}, ...]}`` (what :func:`parse_json`
    reads), with ``"source"`` (e.g. ``"aligned"``, ``"recognised"``) when given."""
    data: dict = {"words": [{"word": w.text, "start": round(w.start, 3), "end": round(w.end, 3)}
                            for w in sorted(words, key=lambda w: w.start)]}
    if source is not None:
        data["source"] = source
    return json.dumps(data, ensure_ascii=False, indent=1) + "\n"


def _num(x) -> float | None:
    """A time in seconds, or None when missing or not a finite number (then placed between its
    neighbours, as WhisperX's untimed words are)."""
    try:
        t = None if x is None or isinstance(x, bool) else float(x)
    except (TypeError, ValueError, OverflowError):
        return None
    return t if t is not None and math.isfinite(t) else None


# --------------------------------------------------------------------------------------------
# Plain text: the words alone, as a user edits them


def format_text(words: Iterable[Word], pause_s: float = 0.7) -> str:
    """Timed words as plain text: one line per phrase (a new line after a pause of at least
    ``pause_s`` seconds), so a recognised transcript is easy to read and correct. Line breaks carry
    no times: aligning the text again finds them in the audio."""
    lines: list[list[str]] = []
    last_end = None
    for w in sorted(words, key=lambda w: w.start):
        if last_end is None or w.start - last_end >= pause_s:
            lines.append([])
        lines[-1].append(w.text)
        last_end = w.end
    return "".join(" ".join(line) + "\n" for line in lines)


# --------------------------------------------------------------------------------------------
# Bytes -> text


def _decode_bytes(data: bytes, name: str) -> str:
    """Decode transcript bytes: BOM-marked UTF-8/UTF-16, UTF-16 without BOM, UTF-8, else Latin-1."""
    if data.startswith(b"\xef\xbb\xbf"):
        return data[3:].decode("utf-8", errors="replace")
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        return data.decode("utf-16", errors="replace")  # Praat writes UTF-16 with BOM for non-ASCII
    if len(data) >= 4 and data[1:2] == b"\x00" and data[3:4] == b"\x00":
        return data.decode("utf-16-le", errors="replace")
    if len(data) >= 4 and data[0:1] == b"\x00" and data[2:3] == b"\x00":
        return data.decode("utf-16-be", errors="replace")
    if b"\x00" in data[:4096]:
        raise TranscriptError(f"{name} is a binary file, not a transcript (unknown format).", _FORMAT_HINT)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")  # old Praat/Windows files; every byte decodes

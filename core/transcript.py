"""Transcripts: words with start/end times, from TextGrid, SRT, WebVTT, JSON or plain text.

Every format ends as a list of :class:`Word` in seconds, sorted by start. Plain text has no times,
so they are estimated from the audio's energy (:func:`estimate_word_times`). The model consumes
words per 20 fps frame (:func:`words_to_frames`).

Blender-side code imports this module (Text datablocks go through :func:`parse_transcript_text`),
so it depends on numpy only.
"""

from __future__ import annotations

import json
import logging
import re
import unicodedata
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np

from ..errors import TranscriptError

log = logging.getLogger(__name__)

KINDS = ("textgrid", "srt", "vtt", "json", "text")
"""Transcript kinds understood by :func:`parse_transcript_text`."""

_EXT_KIND = {".textgrid": "textgrid", ".srt": "srt", ".vtt": "vtt", ".json": "json",
             ".txt": "text", ".lab": "text"}

# Marks some aligners write for silence instead of an empty string.
_SILENCE_MARKS = frozenset({"sil", "sp", "<sil>", "<sp>", "<eps>", "#", "<s>", "</s>"})

_FORMAT_HINT = ("Use a Praat TextGrid, an .srt or .vtt subtitle file, Whisper-style .json word "
                "timestamps, or plain text (.txt) together with the audio.")


@dataclass(frozen=True)
class Word:
    """One spoken word. ``text`` is as written in the transcript; times are seconds."""

    text: str
    start: float
    end: float


# --------------------------------------------------------------------------------------------
# Public entry points


def load_transcript(path: str | Path, wav: np.ndarray | None = None, sr: int = 16000) -> list[Word]:
    """Read a transcript file as timed words.

    The kind comes from the extension (.TextGrid, .srt, .vtt, .json, .txt/.lab); for other
    extensions it is guessed from the content, and text without timings is plain text.

    Args:
        path: transcript file; UTF-8, UTF-8 with BOM, or UTF-16 with BOM.
        wav: (S,) speech waveform; needed only for plain text, whose times are estimated from it.
        sr: sample rate of ``wav``.

    Returns:
        Words sorted by start time.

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
        return parse_transcript_text(text, kind=kind, wav=wav, sr=sr)
    except TranscriptError as err:
        raise TranscriptError(f"{path.name}: {err.message}", err.hint) from None


def parse_transcript_text(text: str, kind: str | None = None, wav: np.ndarray | None = None,
                          sr: int = 16000) -> list[Word]:
    """Parse a transcript held in a string (e.g. a Blender Text datablock).

    Args:
        text: the transcript's content.
        kind: one of :data:`KINDS`; guessed from the content when None.
        wav: (S,) waveform, needed when the transcript is plain text.
        sr: sample rate of ``wav``.

    Returns:
        Words sorted by start time (never empty).
    """
    text = text.lstrip("\ufeff")
    if kind is None:
        kind = guess_kind(text)
    kind = kind.lower()
    if kind == "txt":
        kind = "text"
    parsers = {"textgrid": parse_textgrid, "srt": parse_srt, "vtt": parse_vtt, "json": parse_json}
    if kind == "text":
        tokens = split_words(text)
        if not tokens:
            raise TranscriptError("The transcript has no words.",
                                  "Type or load the words that are spoken in the audio.")
        if wav is None:
            raise TranscriptError(
                "A plain text transcript has no word timings, and no audio was given to estimate them.",
                "Pass the speech audio too, or use a timed transcript (TextGrid, SRT, VTT, JSON).")
        return estimate_word_times(tokens, wav, sr)
    if kind not in parsers:
        raise TranscriptError(f"Unknown transcript format '{kind}'.", _FORMAT_HINT)
    words = parsers[kind](text)
    words = sorted((w for w in words if normalize_word(w.text)), key=lambda w: (w.start, w.end))
    if not words:
        raise TranscriptError(f"No words found in the {kind} transcript.",
                              "Check that the file has non-empty word labels and is the right file.")
    return words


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
        except ValueError:
            pass
    if _SRT_TIME_LINE.search(head):
        return "srt"
    return "text"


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
    words = [w for w in words if normalize_word(w.text)]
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
            words.extend(_spread(tokens, a, b))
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
    for _ in range(int(take(float))):
        cls, name = take(str), take(str)
        take(float), take(float)  # tier xmin, xmax
        n = int(take(float))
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


# --------------------------------------------------------------------------------------------
# Subtitles: SRT and WebVTT


_TS = r"(?:(\d+):)?(\d{1,2}):(\d{2})[,.](\d{1,3})"
_SRT_TIME_LINE = re.compile(rf"^\s*{_TS}\s*-->\s*{_TS}", re.M)
_VTT_INLINE_TS = re.compile(r"<((?:\d+:)?\d{1,2}:\d{2}\.\d{1,3})>")
_TAG = re.compile(r"<[^>]*>|\{[^}]*\}")  # <i>, <v Name>, <c.red>, SRT {\an8}


def _ts_seconds(h: str | None, m: str, s: str, frac: str) -> float:
    return int(h or 0) * 3600 + int(m) * 60 + int(s) + int(frac.ljust(3, "0")) / 1000.0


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


def parse_srt(text: str) -> list[Word]:
    """Words from SubRip subtitles: each cue's words are spread over the cue by word length."""
    words: list[Word] = []
    for a, b, body in _cues(text):
        words.extend(_spread(split_words(_TAG.sub("", body)), a, b))
    return words


def parse_vtt(text: str) -> list[Word]:
    """Words from WebVTT. Inline timestamps (``<00:00:01.200>``, karaoke style) are honoured:
    the words between two timestamps are spread over that span; otherwise over the whole cue."""
    words: list[Word] = []
    for a, b, body in _cues(text):
        parts = _VTT_INLINE_TS.split(body)  # [text, ts, text, ts, text...]
        bounds = [a] + [min(max(_parse_ts(ts), a), b) for ts in parts[1::2]] + [b]
        for seg, s0, s1 in zip(parts[0::2], bounds[:-1], bounds[1:]):
            words.extend(_spread(split_words(_TAG.sub("", seg)), s0, s1))
    return words


# --------------------------------------------------------------------------------------------
# JSON word timestamps (Whisper, WhisperX, faster-whisper dumps, or a bare list)


def parse_json(text: str) -> list[Word]:
    """Words from JSON timestamps.

    Accepted: ``{"segments": [{"words": [{"word", "start", "end"}, ...]}, ...]}`` (Whisper
    ``word_timestamps=True``), top-level ``{"words": [...]}`` / ``{"word_segments": [...]}``, or a
    top-level list of ``{"word" | "text", "start", "end"}``. Segments without word entries have
    their text spread over the segment. Words missing a time (WhisperX leaves numbers untimed) are
    placed between their timed neighbours.
    """
    try:
        data = json.loads(text)
    except ValueError as e:
        raise TranscriptError(f"The JSON transcript is not valid JSON ({e}).", _FORMAT_HINT) from None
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

    rows: list[tuple[list[str], float | None, float | None]] = []
    for e in entries:
        if not isinstance(e, dict):
            continue
        raw = e.get("word", e.get("text", ""))
        tokens = split_words(str(raw))
        if tokens:
            rows.append((tokens, _num(e.get("start")), _num(e.get("end"))))
    words: list[Word] = []
    for i, (tokens, a, b) in enumerate(rows):
        if a is None:
            a = words[-1].end if words else next((r[1] for r in rows[i + 1:] if r[1] is not None), 0.0)
        if b is None:
            b = next((r[1] for r in rows[i + 1:] if r[1] is not None), a)
            b = max(b, a)
        words.extend(_spread(tokens, a, b))
    return words


def _num(x) -> float | None:
    try:
        return None if x is None else float(x)
    except (TypeError, ValueError):
        return None


# --------------------------------------------------------------------------------------------
# Plain text: timings estimated from the audio


def _spread(tokens: list[str], start: float, end: float) -> list[Word]:
    """Share ``[start, end]`` among ``tokens`` in proportion to (characters + 1)."""
    if not tokens:
        return []
    weights = np.array([len(normalize_word(t)) + 1 for t in tokens], dtype=np.float64)
    edges = start + (end - start) * np.concatenate([[0.0], np.cumsum(weights)]) / weights.sum()
    edges[0], edges[-1] = start, end  # exact ends, no float drift at the cue's boundaries
    return [Word(t, float(edges[i]), float(edges[i + 1])) for i, t in enumerate(tokens)]


def voiced_regions(wav: np.ndarray, sr: int, frame_s: float = 0.02, rel_db: float = -35.0,
                   min_gap_s: float = 0.25, min_len_s: float = 0.15) -> list[tuple[float, float]]:
    """Time ranges (seconds) where the clip is loud enough to be speech.

    Short-time RMS over non-overlapping ``frame_s`` frames; a frame is voiced when its level is
    above ``rel_db`` relative to the clip's loud level (95th percentile of frame dB), and also
    clearly above its noise floor (10th percentile + 6 dB) so that a noisy recording is not voiced
    everywhere. Gaps shorter than ``min_gap_s`` are bridged (stop closures, breaths inside a
    phrase); isolated blips shorter than ``min_len_s`` are dropped (clicks, lip smacks).
    """
    wav = np.asarray(wav, dtype=np.float64).reshape(-1)
    hop = max(int(round(frame_s * sr)), 1)
    n = len(wav) // hop
    if n == 0:
        return []
    frames = wav[: n * hop].reshape(n, hop)  # (n, hop)
    db = 10.0 * np.log10(np.mean(frames ** 2, axis=1) + 1e-12)  # (n,)
    loud = np.percentile(db, 95)
    floor = np.percentile(db, 10)
    if loud - floor < 6.0 or loud < -80.0:  # flat level: silence or constant noise, nothing to find
        return []
    thresh = max(loud + rel_db, floor + 6.0)
    voiced = db > thresh
    # Runs of voiced frames -> [a, b) frame ranges.
    padded = np.concatenate([[False], voiced, [False]])
    change = np.flatnonzero(padded[1:] != padded[:-1])
    runs = [[int(a), int(b)] for a, b in zip(change[0::2], change[1::2])]
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and (a - merged[-1][1]) * frame_s < min_gap_s:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    return [(a * frame_s, b * frame_s) for a, b in merged if (b - a) * frame_s >= min_len_s]


def syllable_nuclei(wav: np.ndarray, sr: int, regions: list[tuple[float, float]]) -> np.ndarray:
    """Times (seconds) of likely syllable nuclei: peaks of the smoothed short-time level.

    A peak counts when it is the maximum within +-50 ms, at least 4 dB above the lowest level
    within +-100 ms (a dip between syllables), and inside a voiced region. This follows the idea of
    de Jong & Wempe's syllable-nuclei speech-rate measure, in a few lines of numpy.

    Returns:
        (K,) float64 sorted times.
    """
    wav = np.asarray(wav, dtype=np.float64).reshape(-1)
    hop, win = max(int(sr * 0.01), 1), max(int(sr * 0.025), 2)
    n = (len(wav) - win) // hop + 1
    if n < 3 or not regions:
        return np.zeros(0)
    frames = np.lib.stride_tricks.sliding_window_view(wav, win)[::hop][:n] * np.hanning(win)  # (n, win)
    db = 10.0 * np.log10(np.mean(frames ** 2, axis=1) + 1e-12)  # (n,)
    kernel = np.hanning(9)[1:-1]
    db = np.convolve(db, kernel / kernel.sum(), mode="same")
    pad = np.pad(db, 10, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(pad, 21)  # (n, 21): +-100 ms around each frame
    is_max = db >= windows[:, 5:16].max(axis=1)  # maximum within +-50 ms
    prominent = db - windows.min(axis=1) >= 4.0
    times = np.flatnonzero(is_max & prominent) * hop / sr + win / (2.0 * sr)
    keep = np.zeros(len(times), dtype=bool)
    for a, b in regions:
        keep |= (times >= a) & (times < b)
    times = times[keep]
    # Plateaus give several equal maxima a frame apart; keep one per 50 ms.
    if len(times):
        times = times[np.concatenate([[True], np.diff(times) > 0.05])]
    return times


def syllable_count(word: str) -> int:
    """Rough syllable count from spelling (vowel groups; digits count one each); at least 1."""
    w = normalize_word(word)
    digits = sum(c.isdigit() for c in w)
    letters = re.sub(r"[^a-z]", "", w)
    groups = len(re.findall(r"[aeiouy]+", letters))
    if letters.endswith("e") and not letters.endswith(("le", "ee", "ye")) and groups > 1:
        groups -= 1  # silent final e: "some", "there's" -> one syllable
    if not letters and not digits:
        groups = max(1, (len(w) + 1) // 3)  # non-Latin script: about one syllable per 3 characters
    return max(1, groups + digits)


def estimate_word_times(words: list[str], wav: np.ndarray | None, sr: int = 16000) -> list[Word]:
    """Give untimed words plausible times from the audio.

    1. Voiced regions from short-time RMS energy (:func:`voiced_regions`): pauses get no words.
    2. A "speech progress" clock over the voiced time: the count of syllable nuclei found so far
       (:func:`syllable_nuclei`), so fast and slow passages get their fair share of words. With
       too few nuclei the clock is plain voiced time instead.
    3. Words are laid along that clock by their estimated syllables; each word then belongs to the
       voiced region its midpoint falls in, and each region's words are spread over the region in
       proportion to (characters + 1), so no word straddles a pause.

    This is a coarse estimate (mean midpoint error 0.55 s on the MFA test clip, 0.7-1.1 s on
    minute-long BEAT2 clips); a forced aligner's
    TextGrid is better.

    Args:
        words: word tokens in spoken order.
        wav: (S,) waveform.
        sr: sample rate of ``wav``.
    """
    tokens = [w for w in words if normalize_word(w)]
    if not tokens:
        raise TranscriptError("The transcript has no words.",
                              "Type or load the words that are spoken in the audio.")
    if wav is None:
        raise TranscriptError("Plain text needs the audio to estimate word timings.",
                              "Pass the speech audio, or use a timed transcript (TextGrid, SRT, VTT, JSON).")
    wav = np.asarray(wav).reshape(-1)
    duration = len(wav) / float(sr)
    if duration <= 0:
        raise TranscriptError("The audio is empty, so word timings cannot be estimated.",
                              "Check the audio file, or use a timed transcript.")
    regions = voiced_regions(wav, sr)
    if not regions:
        log.warning("No speech found in the audio; spreading %d words evenly over %.2f s.",
                    len(tokens), duration)
        regions = [(0.0, duration)]
    nuclei = syllable_nuclei(wav, sr, regions)
    syllables = np.array([syllable_count(t) for t in tokens], dtype=np.float64)
    log.info("Plain text transcript: word timings for %d words were ESTIMATED from the audio "
             "(%d voiced regions, %d syllable nuclei); use a TextGrid/SRT/VTT/JSON for exact timings.",
             len(tokens), len(regions), len(nuclei))

    # Progress value at the start of each region, on the chosen clock.
    if len(nuclei) >= max(3, len(regions)):
        # 4 dB prominence was the best of 2-5 dB on the MFA corpus clip and four BEAT2 clips.
        per_region = np.array([max(np.sum((nuclei >= a) & (nuclei < b)), 1) for a, b in regions],
                              dtype=np.float64)
    else:
        per_region = np.array([b - a for a, b in regions])
    region_edges = np.concatenate([[0.0], np.cumsum(per_region)])
    cum = np.concatenate([[0.0], np.cumsum(syllables)]) / syllables.sum() * region_edges[-1]
    mids = 0.5 * (cum[:-1] + cum[1:])
    owner = np.clip(np.searchsorted(region_edges, mids, side="right") - 1, 0, len(regions) - 1)
    out: list[Word] = []
    for r, (a, b) in enumerate(regions):
        out.extend(_spread([t for t, o in zip(tokens, owner) if o == r], a, b))
    return out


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

"""Property-based tests of the transcript parsers (Hypothesis): any bytes, any text, any JSON value,
and mutated real files give either words that a frame can fall in or a TranscriptError, never
another exception type or a hang.

The real files seed the mutations: random text rarely gets past a TextGrid's header, a damaged real
TextGrid does. Examples are derandomised and the example database is off, so a run is reproducible
and writes nothing into the repository.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from speech_gestures.core.speech.transcript import (KINDS, TRANSCRIPT_SUFFIXES, load_transcript, parse_transcript_text)
from speech_gestures.core.speech.words import normalize_word, words_to_frames
from speech_gestures.errors import TranscriptError

from common import SHARED_DATA

REPO = Path(__file__).resolve().parents[2]
SEEDS = {  # one real file per format
    "textgrid": SHARED_DATA / "speech" / "acoustic_corpus.TextGrid",
    "textgrid_short": REPO / "examples" / "example_speech.TextGrid",
    "text": SHARED_DATA / "speech" / "acoustic_corpus.lab",
}
SRT = ("1\n00:00:00,500 --> 00:00:01,800\nHello <i>there</i>, world.\n\n"
       "2\n00:00:02,000 --> 00:00:04,250\n{\\an8}Second cue - with dash\n")
VTT = ("WEBVTT\n\n00:00.500 --> 00:01.800\n<v Ann>Hello <00:00:01.000>there world\n\n"
       "intro\n00:00:02.000 --> 00:00:04.250 align:start\nSecond cue\n")
JSON = ('{"segments": [{"text": "Hi all", "start": 0.0, "end": 1.0, "words": [{"word": " Hi", "start": 0.0, '
        '"end": 0.4}, {"word": " all", "start": 0.5, "end": 1.0}]}, {"text": "no words here", "start": 1.2, '
        '"end": 2.0}]}')

# A short noisy "recording" for plain text, whose word times are estimated from the audio.
WAV = (0.2 * np.random.default_rng(0).standard_normal(16000 * 2)
       * (np.sin(np.linspace(0, 12, 32000)) > 0)).astype(np.float32)

FAST = settings(max_examples=150, deadline=5000, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _check(words) -> None:
    """What every parse result promises (core/speech/transcript.py): non-empty, sorted, usable times."""
    assert words, "a result is never empty"
    for w in words:
        assert math.isfinite(w.start) and math.isfinite(w.end) and w.end >= w.start, w
        assert normalize_word(w.text), w
    assert [w.start for w in words] == sorted(w.start for w in words)
    # The words can be framed (this is what generation does with them).
    words_to_frames(words, 50, 20.0, start=words[0].start)


def _parse_or_refuse(text: str, kind: str | None) -> None:
    try:
        words = parse_transcript_text(text, kind=kind, wav=WAV, warnings=[])
    except TranscriptError as e:
        assert e.message
        return
    _check(words)


def _seed_texts() -> list[str]:
    texts = [SRT, VTT, JSON]
    texts += [p.read_text(encoding="utf-8") for p in SEEDS.values() if p.is_file()]
    return texts


def _mutate(text: str, data) -> str:
    """Up to 4 edits of a real transcript: delete, duplicate or replace a span, or insert junk."""
    for _ in range(data.draw(st.integers(1, 4), label="edits")):
        n = len(text)
        a = data.draw(st.integers(0, n), label="at")
        b = data.draw(st.integers(a, min(n, a + 40)), label="to")
        op = data.draw(st.sampled_from(["delete", "duplicate", "replace", "number"]), label="op")
        if op == "delete":
            text = text[:a] + text[b:]
        elif op == "duplicate":
            text = text[:b] + text[a:b] + text[b:]
        elif op == "number":
            junk = data.draw(st.sampled_from(["nan", "inf", "-1", "1e308", "99999999999", "-0", "3.5", '"',
                                              "<exists>", "-->", "NaN", "Infinity", "null", "[]", "{}"]))
            text = text[:a] + junk + text[b:]
        else:
            text = text[:a] + data.draw(st.text(max_size=20), label="junk") + text[b:]
    return text


@FAST
@given(st.binary(max_size=3000), st.sampled_from(TRANSCRIPT_SUFFIXES + (".dat",)))
def test_any_bytes_in_a_file(tmp_path_factory, data: bytes, suffix: str) -> None:
    path = tmp_path_factory.mktemp("bytes") / f"t{suffix}"
    path.write_bytes(data)
    try:
        words = load_transcript(path, wav=WAV, warnings=[])
    except TranscriptError as e:
        assert e.message
        return
    _check(words)


@FAST
@given(st.text(max_size=2000), st.sampled_from(KINDS + (None,)))
def test_any_text_as_any_kind(text: str, kind: str | None) -> None:
    _parse_or_refuse(text, kind)


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True, allow_infinity=True) | st.integers()
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(
        st.sampled_from(["word", "text", "start", "end", "words", "segments", "word_segments", "x"]),
        inner, max_size=5),
    max_leaves=30)


@pytest.mark.slow
@FAST
@given(JSON_VALUES)
def test_any_json_value(value) -> None:
    import json
    _parse_or_refuse(json.dumps(value), "json")


ANY_TIME = (st.none() | st.booleans() | st.floats(allow_nan=True, allow_infinity=True)
            | st.integers(-10 ** 400, 10 ** 400) | st.text(max_size=6))
WORD_ENTRY = st.fixed_dictionaries({"word": st.text(max_size=10) | st.integers()},
                                   optional={"start": ANY_TIME, "end": ANY_TIME})


@pytest.mark.slow
@FAST
@given(st.lists(WORD_ENTRY, min_size=1, max_size=8), st.sampled_from(["list", "words", "segments"]))
def test_json_word_entries_with_any_times(entries, layout: str) -> None:
    """Whisper-style word lists whose times are anything JSON can hold (NaN, 1e400, strings, null)."""
    import json
    doc = {"list": entries, "words": {"words": entries}, "segments": {"segments": [{"words": entries}]}}[layout]
    _parse_or_refuse(json.dumps(doc), "json")


@pytest.mark.slow
@FAST
@given(st.sampled_from(range(len(_seed_texts()))), st.data())
def test_mutated_real_transcripts(index: int, data) -> None:
    text = _seed_texts()[index]
    _parse_or_refuse(_mutate(text, data), None)


TIME = st.one_of(st.tuples(st.integers(0, 99), st.integers(0, 99), st.integers(0, 99), st.integers(0, 999)),
                 st.just((10 ** 30, 0, 0, 0)))


@pytest.mark.slow
@FAST
@given(st.lists(st.tuples(TIME, TIME, st.text(max_size=15)), min_size=1, max_size=8), st.booleans())
def test_generated_subtitles(cues, vtt: bool) -> None:
    """Cues with any times (reversed, huge, minutes past 59) and any text."""
    sep = "." if vtt else ","
    lines = ["WEBVTT", ""] if vtt else []
    for i, (a, b, body) in enumerate(cues, 1):
        ts = [f"{h:02d}:{m:02d}:{s:02d}{sep}{f:03d}" for h, m, s, f in (a, b)]
        lines += [str(i), f"{ts[0]} --> {ts[1]}", body, ""]
    _parse_or_refuse("\n".join(lines), "vtt" if vtt else "srt")


@pytest.mark.parametrize("n", [10, 10_000])
def test_many_words_parse_in_linear_time(n: int) -> None:
    """No quadratic path: 10,000 timed words parse within a second or two (a hang guard)."""
    import json
    import time
    text = json.dumps([{"word": f"w{i}", "start": i * 0.3, "end": i * 0.3 + 0.2} for i in range(n)])
    t0 = time.perf_counter()
    assert len(parse_transcript_text(text)) == n
    assert time.perf_counter() - t0 < 5.0

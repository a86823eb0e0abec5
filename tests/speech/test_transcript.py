"""core/speech/transcript.py: TextGrid (long, short, UTF-16), SRT, VTT, JSON, plain text aligned (or estimated)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.errors import TranscriptError
from speech_gestures.core.evaluation.word_accuracy import start_errors, summary
from speech_gestures.core.speech.transcript import (_read_textgrid_tiers, format_json, format_text, format_textgrid,
                                                    format_words, guess_kind, load_transcript, parse_transcript_text)
from speech_gestures.core.speech.word_timing import estimate_word_times
from speech_gestures.core.speech.words import Word, normalize_word, split_words
from word_errors import midpoint_errors

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "examples" / "example_speech"

# First words of each real file, read off the files by hand.
FIRST_WORDS = {
    "speech/acoustic_corpus.TextGrid": ["this", "is", "the", "acoustic", "corpus"],
    "speech/mfa_michael.TextGrid": ["montreal", "forced", "aligner"],
    "speech/61-70968-0000.TextGrid": ["he", "began", "a", "confused", "complaint"],
    "beat2/2_scott_0_1_1.TextGrid": ["the", "first", "thing", "i", "like"],
    "beat2/2_scott_0_2_2.TextGrid": ["so", "when", "i"],
    "beat2/2_scott_0_3_3.TextGrid": ["well", "in", "my"],
    "beat2/2_scott_0_4_4.TextGrid": ["my", "favorite", "kind"],
}


def _xmax(path: Path) -> float:
    return max(b for t in _read_textgrid_tiers(path.read_text("utf-8")) for _, b, _ in t.items)


@pytest.mark.parametrize("name", sorted(FIRST_WORDS))
def test_real_textgrids(shared_data: Path, name: str) -> None:
    path = shared_data / name
    words = load_transcript(path)
    first = FIRST_WORDS[name]
    assert [normalize_word(w.text) for w in words[:len(first)]] == first
    xmax = _xmax(path)
    starts = np.array([w.start for w in words])
    ends = np.array([w.end for w in words])
    assert np.all(np.diff(starts) > 0) and np.all(ends > starts)
    assert np.all(ends[:-1] <= starts[1:] + 1e-9)  # no overlaps
    assert starts[0] >= 0 and ends[-1] <= xmax + 1e-9


def test_word_counts_and_first_times(shared_data: Path) -> None:
    ac = load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")
    assert len(ac) == 58  # 71 intervals minus 13 silences
    assert (ac[0].start, ac[0].end) == (1.05, 1.2) and ac[-1].text == "thanks"
    beat = load_transcript(shared_data / "beat2" / "2_scott_0_1_1.TextGrid")
    assert len(beat) > 150 and (beat[0].start, beat[0].end) == (1.42, 1.52)
    assert all(w.text != "" for w in beat)


def test_utterance_tier_is_split(shared_data: Path, caplog) -> None:
    with caplog.at_level(logging.INFO):
        words = load_transcript(shared_data / "speech" / "61-70968-0000.TextGrid")
    lab = (shared_data / "speech" / "61-70968-0000.lab").read_text().split()
    assert [w.text for w in words] == lab
    assert words[0].start == 0.0 and abs(words[-1].end - 4.905) < 1e-9
    # Longer words get longer spans.
    dur = {w.text: w.end - w.start for w in words}
    assert dur["COMPLAINT"] > dur["HE"]
    assert any("several words per interval" in r.message for r in caplog.records)


def test_short_and_long_format_agree(shared_data: Path, tmp_path: Path) -> None:
    long_path = shared_data / "beat2" / "2_scott_0_3_3.TextGrid"
    words = load_transcript(long_path)
    short_text = format_textgrid(words, _xmax(long_path), short=True)
    assert "xmin =" not in short_text and "<exists>" in short_text
    short_path = tmp_path / "short.TextGrid"
    short_path.write_text(short_text)
    assert load_transcript(short_path) == words
    # And the other way round on the short-format MFA file.
    sc = load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")
    assert parse_transcript_text(format_textgrid(sc, 26.72325)) == sc


def test_utf16_textgrid_and_unicode(tmp_path: Path, shared_data: Path) -> None:
    text = (shared_data / "speech" / "mfa_michael.TextGrid").read_text("utf-8")  # has IPA phones
    text = text.replace('"montreal"', '"Montréal,"')
    path = tmp_path / "u16.TextGrid"
    path.write_bytes(text.encode("utf-16"))  # with BOM, as Praat writes non-ASCII files
    words = load_transcript(path)
    assert [w.text for w in words] == ["Montréal,", "forced", "aligner"]
    assert normalize_word(words[0].text) == "montréal"


def test_word_tier_chosen_by_content() -> None:
    """No tier named words: the first interval tier of single words wins, and a multi-word
    (utterance) tier before it is passed over."""
    tiers = format_textgrid([Word("hello world", 0.0, 1.0)], 2.0, short=True, tier_name="utt")
    words_tier = format_textgrid([Word("hello", 0.0, 0.4), Word("world", 0.5, 1.0)], 2.0,
                                 short=True, tier_name="tokens")
    # Splice a second tier into the first file (short format: size line, then tiers).
    body2 = words_tier.split("<exists>\n1\n", 1)[1]
    two = tiers.replace("<exists>\n1\n", "<exists>\n2\n", 1) + body2
    words = parse_transcript_text(two)
    assert [(w.text, w.start, w.end) for w in words] == [("hello", 0.0, 0.4), ("world", 0.5, 1.0)]


def test_srt() -> None:
    srt = ("1\n00:00:01,000 --> 00:00:02,000\nHello <i>there</i>,\n\n"
           "2\n00:00:03,500 --> 00:00:05,500\nHow are\nyou today?\n")
    words = parse_transcript_text(srt)
    assert guess_kind(srt) == "srt"
    assert [w.text for w in words] == ["Hello", "there,", "How", "are", "you", "today?"]
    # "hello" and "there" weigh 6 each: the cue is split in half.
    assert words[0].start == 1.0 and abs(words[0].end - 1.5) < 1e-9 and words[1].end == 2.0
    assert words[2].start == 3.5 and abs(words[-1].end - 5.5) < 1e-9
    assert all(b.start >= a.end - 1e-9 for a, b in zip(words, words[1:]))


@pytest.mark.parametrize("suffix", [".TextGrid", ".srt", ".json"])
def test_written_transcripts_read_back(shared_data: Path, tmp_path: Path, suffix: str) -> None:
    """format_words writes what load_transcript reads back: the same words and times (ms)."""
    words = load_transcript(shared_data / "speech/acoustic_corpus.TextGrid")
    path = tmp_path / f"out{suffix}"
    path.write_text(format_words(words, suffix, 26.72325, source="aligned"), encoding="utf-8")
    back = load_transcript(path)
    assert [w.text for w in back] == [w.text for w in words]
    assert np.allclose([(w.start, w.end) for w in back], [(w.start, w.end) for w in words], atol=5e-4)
    if suffix == ".json":
        assert json.loads(path.read_text())["source"] == "aligned"
    with pytest.raises(TranscriptError, match="Cannot write"):
        format_words(words, ".vtt", 26.7)


def test_vtt_with_inline_timestamps() -> None:
    vtt = ("WEBVTT\n\nNOTE a comment\n\ncue-1\n00:01.000 --> 00:03.000 align:start\n"
           "<v Ann>Big <00:01.800>wide <00:02.400>hands\n\n"
           "01:00:00.000 --> 01:00:01.000\nend\n")
    words = parse_transcript_text(vtt)
    assert [w.text for w in words] == ["Big", "wide", "hands", "end"]
    assert (words[0].start, words[0].end) == (1.0, 1.8)
    assert (words[1].start, words[1].end) == (1.8, 2.4)
    assert (words[2].start, words[2].end) == (2.4, 3.0)
    assert words[3].start == 3600.0


def test_json_whisper_and_list(tmp_path: Path) -> None:
    whisper = {"text": " Hello world.", "segments": [
        {"start": 0.0, "end": 1.2, "text": " Hello world.",
         "words": [{"word": " Hello", "start": 0.1, "end": 0.5},
                   {"word": " world.", "start": 0.6, "end": 1.1}]},
        {"start": 2.0, "end": 3.0, "text": " Bye now"}]}
    path = tmp_path / "w.json"
    path.write_text(json.dumps(whisper))
    words = load_transcript(path)
    assert [(w.text, w.start, w.end) for w in words[:2]] == [("Hello", 0.1, 0.5), ("world.", 0.6, 1.1)]
    assert [w.text for w in words[2:]] == ["Bye", "now"] and words[2].start == 2.0
    flat = [{"text": "one", "start": 0.0, "end": 0.3}, {"word": "two", "start": 0.4, "end": 0.8},
            {"word": "2019"}, {"word": "three", "start": 1.0, "end": 1.2}]
    words = parse_transcript_text(json.dumps(flat))
    assert [w.text for w in words] == ["one", "two", "2019", "three"]
    assert words[2].start == 0.8 and words[2].end == 1.0  # untimed word fills the gap


def test_errors(tmp_path: Path, shared_data: Path) -> None:
    with pytest.raises(TranscriptError, match="not found"):
        load_transcript(tmp_path / "nope.TextGrid")
    empty = tmp_path / "empty.srt"
    empty.write_text("1\n00:00:01,000 --> 00:00:02,000\n...\n")
    with pytest.raises(TranscriptError, match="No words"):
        load_transcript(empty)
    with pytest.raises(TranscriptError, match="Unknown transcript format"):
        parse_transcript_text("hello", kind="docx")
    with pytest.raises(TranscriptError, match="binary") as info:
        load_transcript(shared_data / "speech" / "mfa_michael.flac")
    assert "TextGrid" in info.value.hint
    with pytest.raises(TranscriptError, match="no audio"):
        parse_transcript_text("just some words")
    with pytest.raises(TranscriptError, match="needs the audio"):
        estimate_word_times(["a", "b"], None, 16000)
    broken = tmp_path / "broken.TextGrid"
    broken.write_text('File type = "ooTextFile"\nObject class = "TextGrid"\n0\n1\n<exists>\n3\n')
    with pytest.raises(TranscriptError, match="could not be read"):
        load_transcript(broken)


def test_plain_text_is_aligned_to_real_speech(shared_data: Path) -> None:
    """A .lab file (plain text) gets its word times from the aligner (core/speech/alignment.py), and
    says so; today's estimate stays its fallback."""
    base = shared_data / "speech" / "acoustic_corpus"
    wav = load_audio(base.with_suffix(".wav"))
    notes: list[str] = []
    words = load_transcript(base.with_suffix(".lab"), wav=wav, warnings=notes)
    ref = load_transcript(base.with_suffix(".TextGrid"))
    assert (words.source, ref.source) == ("aligned", "textgrid")
    assert [w.text for w in words] == base.with_suffix(".lab").read_text().split()
    got = summary(start_errors(words, ref))
    assert got["median_ms"] <= 40 and got["within_100"] >= 0.8, got
    assert any("'yknow'" in n for n in notes), notes  # a word CMUdict lacks, counted
    # No word straddles the long pause 17.2-18.35 s (silence in the reference).
    assert not any(w.start < 17.4 and w.end > 18.2 for w in words)


def test_plain_text_example_is_aligned() -> None:
    """The synthetic example (espeak-ng, exact times): its .txt aligned is far closer than the
    estimate. espeak's voice is unlike the acoustic model's speakers, so a few words are not found
    and sit between their neighbours."""
    wav = load_audio(EXAMPLE.with_suffix(".wav"))
    words = load_transcript(EXAMPLE.with_suffix(".txt"), wav=wav, warnings=[])
    est = estimate_word_times(split_words(EXAMPLE.with_suffix(".txt").read_text()), wav)
    ref = load_transcript(EXAMPLE.with_suffix(".TextGrid"))
    assert len(words) == len(ref) and words.source == "aligned"
    assert midpoint_errors(est, ref).mean() < 0.5
    got, was = summary(start_errors(words, ref)), summary(start_errors(est, ref))
    assert got["median_ms"] <= 40 and got["median_ms"] < was["median_ms"], (got, was)


def test_timed_transcripts_say_textgrid_and_plain_text_without_audio_is_refused() -> None:
    srt = "1\n00:00:00,500 --> 00:00:01,800\nHello there\n"
    assert parse_transcript_text(srt).source == "textgrid"
    assert parse_transcript_text(format_json([Word("hi", 0.1, 0.4)])).source == "textgrid"
    with pytest.raises(TranscriptError, match="no audio was given"):
        parse_transcript_text("hello there", kind="text")


def test_format_text_breaks_lines_at_pauses() -> None:
    words = [Word("so", 0.0, 0.2), Word("then", 0.3, 0.5), Word("we", 1.5, 1.7), Word("went", 1.8, 2.0)]
    text = format_text(words)
    assert text == "so then\nwe went\n"
    assert split_words(text) == ["so", "then", "we", "went"]


def test_example_files_consistent() -> None:
    words = load_transcript(EXAMPLE.with_suffix(".TextGrid"))
    txt = EXAMPLE.with_suffix(".txt").read_text()
    assert [normalize_word(w.text) for w in words] == [normalize_word(t) for t in split_words(txt)]
    wav = load_audio(EXAMPLE.with_suffix(".wav"))
    duration = len(wav) / 16000
    assert 12.0 <= duration <= 20.0
    assert abs(duration - _xmax(EXAMPLE.with_suffix(".TextGrid"))) < 0.05
    # Every word interval holds sound, the silences between sentences do not.
    sr = 16000
    for w in words:
        seg = wav[int(w.start * sr):int(w.end * sr)]
        assert np.sqrt(np.mean(seg ** 2)) > 0.01, w
    assert np.abs(wav[: int(words[0].start * sr)]).max() == 0


# ---- issue 19: words that are not text, non-finite times blamed right, transcripts far too big ----

def test_json_words_that_are_not_text_are_skipped_with_a_warning():
    text = json.dumps([{"word": "hello", "start": 0.0, "end": 0.4}, {"word": 123, "start": 0.5, "end": 0.7},
                       {"word": None, "start": 0.8, "end": 0.9}, {"word": ["x"], "start": 1.0, "end": 1.1},
                       {"word": True, "start": 1.2, "end": 1.3}, {"word": "world", "start": 1.4, "end": 1.8}])
    notes: list[str] = []
    words = parse_transcript_text(text, kind="json", warnings=notes)
    assert [w.text for w in words] == ["hello", "world"]
    assert len(notes) == 1 and "4 entries" in notes[0] and "not text" in notes[0] and "123" in notes[0], notes


@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_json_times_are_blamed_as_such_not_as_negative(bad):
    from speech_gestures.core.speech.input_checks import check_words

    text = f'[{{"word": "alone", "start": {bad}, "end": {bad}}}]'
    notes: list[str] = []
    words = parse_transcript_text(text, kind="json", warnings=notes)
    assert [w.text for w in words] == ["alone"]
    assert len(notes) == 1 and "not a finite number" in notes[0], notes
    assert not any("negative" in m for m in check_words(words, 5.0)), check_words(words, 5.0)
    # A word that really ends before the audio starts is still reported as such.
    assert any("negative" in m for m in check_words([Word("early", -2.0, -1.0)], 5.0))


def test_a_million_timed_words_for_a_minute_of_audio_is_refused_at_once():
    import time

    text = json.dumps([{"word": "hello", "start": i * 0.1, "end": i * 0.1 + 0.05} for i in range(1_000_000)])
    t = time.monotonic()
    with pytest.raises(TranscriptError, match="not this recording's transcript") as info:
        parse_transcript_text(text, kind="json", wav=np.zeros(60 * 16000, np.float32))
    assert time.monotonic() - t < 1.0 and "60.0 s of audio" in info.value.message
    # Without audio (a Blender text block parsed alone) the longest request's bound still holds:
    # the entries are counted before any of them is turned into a word.
    short = json.dumps([{"word": "a", "start": 1, "end": 2}] * 1_000_000)
    with pytest.raises(TranscriptError, match="1,000,000 entries"):
        parse_transcript_text(short, kind="json")


def test_plain_text_far_beyond_the_audio_is_refused_before_timing_it():
    import time

    wav = np.zeros(10 * 16000, np.float32)
    t = time.monotonic()
    with pytest.raises(TranscriptError, match="characters"):
        parse_transcript_text("hello " * 5_000_000, kind="text", wav=wav)  # 30 MB
    with pytest.raises(TranscriptError, match="5,000 words"):
        parse_transcript_text("hi " * 5000, kind="text", wav=wav)  # small enough to split, not to time
    assert time.monotonic() - t < 5.0


def test_a_token_longer_than_any_word_is_dropped_with_a_warning():
    notes: list[str] = []
    words = parse_transcript_text("hello " + "a" * 50_000 + " world", kind="text",
                                  wav=np.ones(60 * 16000, np.float32) * 0.1, warnings=notes)
    assert [w.text for w in words] == ["hello", "world"]
    assert any("50,000 characters" in n for n in notes), notes
    with pytest.raises(TranscriptError, match="characters"):  # one 10 MB "word" for a minute of audio
        parse_transcript_text("a" * 10_000_000, kind="text", wav=np.zeros(60 * 16000, np.float32))

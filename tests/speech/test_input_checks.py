"""Inputs that do not fit the audio or the model (issue 10, item 10): a warning with the numbers, or
a refusal where nothing sensible is possible. Real files from ../shared/data where there are some."""

from __future__ import annotations

import json
import logging
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from speech_gestures.core.cli import main
from speech_gestures.core.training.dataset import load_clip
from speech_gestures.core.generation.generator import DEFAULT_MODEL
from speech_gestures.core.speech.input_checks import check_take_lengths, check_words
from speech_gestures.core.generation.model_folder import load_vocab
from speech_gestures.core.speech.transcript import load_transcript, parse_transcript_text
from speech_gestures.core.speech.words import Word, words_to_frames
from speech_gestures.errors import TranscriptError

BEAT2 = "2_scott_0_1_1"


@pytest.fixture(scope="module")
def vocab():
    return load_vocab(DEFAULT_MODEL)  # the bundled model's 104 words


def _one(warnings: list[str], *needles: str) -> str:
    hits = [w for w in warnings if all(n in w for n in needles)]
    assert len(hits) == 1, (needles, warnings)
    return hits[0]


# ---- words against the audio --------------------------------------------------------------------

def test_a_transcript_entirely_past_the_audio_end(shared_data):
    words = load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")  # 26.7 s of speech
    shifted = [Word(w.text, w.start + 30, w.end + 30) for w in words]
    msg = _one(check_words(shifted, 19.0), "All", "after the audio ends")
    assert f"All {len(words)} words" in msg and "19.0 s" in msg and "another recording" in msg


def test_part_of_a_transcript_past_the_audio_end(shared_data):
    words = load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")
    past = sum(w.start >= 10.0 for w in words)
    msg = _one(check_words(words, 10.0), "after the audio ends")
    assert msg.startswith(f"{past} of {len(words)} words") and "10.0 s" in msg


def test_far_too_many_words_for_the_audio():
    words = [Word(f"w{i}", 19.0 * i / 20000, 19.0 * (i + 1) / 20000) for i in range(20000)]
    msg = _one(check_words(words, 19.0), "words per second")
    assert msg.startswith("20000 words for 19.0 s") and "1053" in msg
    normal = [Word("w", i * 0.4, i * 0.4 + 0.3) for i in range(45)]  # 2.5 words/s
    assert check_words(normal, 19.0) == []


def test_chinese_text_read_as_one_word(vocab):
    words = parse_transcript_text("你好世界我们今天很高兴", kind="text", wav=_speechlike(3.0))
    assert len(words) == 1  # no spaces: one token
    warnings = check_words(words, 3.0, vocab)
    _one(warnings, "script written without spaces", "你好世界")
    _one(warnings, "knows 0 of the transcript's 1 words")


def test_vocabulary_coverage_is_counted(shared_data, vocab):
    words = load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")
    known = sum(w.text.lower().strip(".,") in vocab for w in words)
    msg = _one(check_words(words, 30.0, vocab), "The model knows")
    assert f"knows {known} of the transcript's {len(words)} words" in msg
    assert 0 < known < len(words)


def test_impossible_times_given_directly_are_reported_and_never_framed():
    words = [Word("hello", math.nan, 1.0), Word("world", 2.0, 1.0), Word("ok", 0.0, 0.5)]
    _one(check_words(words, 5.0), "2 of 3 words have impossible times")
    assert words_to_frames(words, 40, 20.0) == ["ok"] * 10 + [None] * 30


def test_consistent_input_has_nothing_to_say(shared_data, vocab):
    words = load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")
    assert [w for w in check_words(words, 26.7, vocab) if "knows" not in w] == []
    assert check_words([], 10.0, vocab) == []


# ---- parsers: impossible cues and times ----------------------------------------------------------

def test_reversed_srt_cues_are_dropped_with_a_warning():
    srt = ("1\n00:00:01,000 --> 00:00:02,000\nhello there\n\n"
           "2\n00:00:05,000 --> 00:00:03,000\nbackwards cue\n\n"
           "3\n00:00:06,000 --> 00:00:07,000\ngood bye\n")
    notes: list[str] = []
    words = parse_transcript_text(srt, warnings=notes)
    assert [w.text for w in words] == ["hello", "there", "good", "bye"]
    _one(notes, "2 of 6 words", "impossible times")
    with pytest.raises(TranscriptError, match="None of the 2 words"):
        parse_transcript_text("1\n00:00:05,000 --> 00:00:03,000\nbackwards cue\n")


@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity", "1e400", "true"])
def test_non_finite_json_times_are_untimed(bad):
    text = f'[{{"word": "one", "start": 0.0, "end": 0.5}}, {{"word": "two", "start": {bad}, "end": {bad}}},' \
           f' {{"word": "three", "start": 1.0, "end": 1.5}}]'
    words = parse_transcript_text(text)
    assert [w.text for w in words] == ["one", "two", "three"]
    assert all(math.isfinite(w.start) and math.isfinite(w.end) and w.end >= w.start for w in words)
    assert (words[1].start, words[1].end) == (0.5, 1.0)  # between its timed neighbours


def test_nan_textgrid_interval_is_dropped(shared_data):
    text = (shared_data / "beat2" / f"{BEAT2}.TextGrid").read_text()
    first = text.index("xmin = ", text.index("intervals [2]"))
    damaged = text[:first] + "xmin = nan" + text[text.index("\n", first):]
    notes: list[str] = []
    words = parse_transcript_text(damaged, warnings=notes)
    assert len(words) == len(parse_transcript_text(text)) - 1
    _one(notes, "impossible times")


@pytest.mark.parametrize("count", ["inf", "nan", "1e300", "-1", "2.5"])
def test_damaged_textgrid_counts_are_transcript_errors(count):
    text = ('File type = "ooTextFile"\nObject class = "TextGrid"\n\nxmin = 0\nxmax = 1\ntiers? <exists>\n'
            f'size = {count}\nitem []:\n')
    with pytest.raises(TranscriptError, match="could not be read"):
        parse_transcript_text(text, kind="textgrid")


def test_deeply_nested_json_is_a_transcript_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(TranscriptError):
        load_transcript(path)
    path = tmp_path / "deep.txt"  # guessed from the content, then plain text without audio
    path.write_text("[" * 100_000)
    with pytest.raises(TranscriptError):
        load_transcript(path)


def test_an_srt_hour_of_500_digits():
    words = parse_transcript_text("1\n" + "9" * 500 + ":00:01,000 --> 00:00:02,000\nhi\n\n"
                                  "2\n00:00:03,000 --> 00:00:04,000\nthere\n", kind="srt", warnings=[])
    assert [w.text for w in words] == ["there"]


# ---- training takes ------------------------------------------------------------------------------

def _take(tmp_path: Path, shared_data: Path, seconds: float | None = None, textgrid: str = BEAT2):
    src = shared_data / "beat2"
    shutil.copy(src / f"{BEAT2}.npz", tmp_path / "take.npz")
    wav, sr = sf.read(src / f"{BEAT2}.wav", dtype="float32")
    sf.write(tmp_path / "take.wav", wav[: int(seconds * sr)] if seconds else wav, sr)
    shutil.copy(src / f"{textgrid}.TextGrid", tmp_path / "take.TextGrid")
    return tmp_path / "take.npz", tmp_path / "take.wav", tmp_path / "take.TextGrid"


def test_training_wav_much_shorter_than_the_motion(tmp_path, shared_data, caplog):
    with caplog.at_level(logging.WARNING):
        clip = load_clip(*_take(tmp_path, shared_data, seconds=5.0))
    assert clip.num_frames == 100  # 5 s at 20 fps: the rest of the motion is unused ...
    msgs = [r.getMessage() for r in caplog.records]
    _one(msgs, "take: the audio is 5.0 s long but the motion 63.5 s", "(8 % of the motion)")  # ... and said so
    _one(msgs, "take: the transcript covers 64.1 s but the audio is 5.0 s")
    _one(msgs, "words start after the audio ends (5.0 s")


def test_training_textgrid_of_another_take(tmp_path, shared_data, caplog):
    with caplog.at_level(logging.WARNING):
        load_clip(*_take(tmp_path, shared_data, textgrid="2_scott_0_2_2"))
    _one([r.getMessage() for r in caplog.records], "the transcript covers 62.0 s but the audio is 64.1 s",
         "another take")


def test_a_matching_training_take_is_silent(tmp_path, shared_data, caplog):
    with caplog.at_level(logging.WARNING):
        load_clip(*_take(tmp_path, shared_data), mirror=False)
    assert [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING] == []
    assert check_take_lengths("t", 63.5, 64.1) == []


# ---- the command line shows them ----------------------------------------------------------------

@pytest.mark.slow
def test_cli_generate_warns_about_a_transcript_past_the_end(shared_data, tmp_path, caplog):
    words = load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")
    late = tmp_path / "late.json"
    late.write_text(json.dumps([{"word": w.text, "start": w.start + 60, "end": w.end + 60} for w in words]))
    with caplog.at_level(logging.WARNING):
        code = main(["generate", "--audio", str(shared_data / "speech" / "acoustic_corpus.wav"),
                     "--transcript", str(late), "--candidates", "1", "--out", str(tmp_path / "out")])
    assert code == 0
    msgs = [r.getMessage() for r in caplog.records]
    _one(msgs, f"All {len(words)} words of the transcript start after the audio ends")
    _one(msgs, "The model knows")


def _speechlike(seconds: float) -> np.ndarray:
    """Bursts of a tone with pauses, loud enough for the voiced-region finder."""
    t = np.arange(int(seconds * 16000)) / 16000
    return (0.3 * np.sin(2 * np.pi * 180 * t) * (np.sin(2 * np.pi * 1.5 * t) > 0)).astype(np.float32)

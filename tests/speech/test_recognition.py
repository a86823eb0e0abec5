"""core/speech/recognition.py: words and times recognised in real speech, vs its transcripts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from speech_gestures.core.evaluation.word_accuracy import start_errors, word_error_rate
from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.speech.recognition import recognise
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.core.speech.words import split_words
from speech_gestures.errors import AudioError

# (audio, reference words file, highest word error rate accepted, reference TextGrid with word times)
RECORDINGS = [
    ("speech/61-70968-0000.flac", "speech/61-70968-0000.lab", 0.3, None),  # read speech
    ("speech/acoustic_corpus.wav", "speech/acoustic_corpus.lab", 0.6, "speech/acoustic_corpus.TextGrid"),
    ("beat2/2_scott_0_1_1.wav", "beat2/2_scott_0_1_1.TextGrid", 0.6, "beat2/2_scott_0_1_1.TextGrid"),
]


@pytest.mark.slow
@pytest.mark.parametrize("audio,text,max_wer,grid", RECORDINGS, ids=[r[0].split("/")[1] for r in RECORDINGS])
def test_recognition_word_error_rate(shared_data: Path, audio: str, text: str, max_wer: float,
                                     grid: str | None) -> None:
    wav = load_audio(shared_data / audio)
    ref = ([w.text for w in load_transcript(shared_data / text)] if text.endswith(".TextGrid")
           else split_words((shared_data / text).read_text()))
    words = recognise(wav)
    wer = word_error_rate([w.text for w in words], ref)
    print(f"{audio}: word error rate {wer:.2f} ({len(words)} words recognised, {len(ref)} spoken)")
    assert wer <= max_wer
    assert all(a.start <= b.start and a.start <= a.end for a, b in zip(words, words[1:]))
    if grid:  # the words it got right are where the forced aligner put them
        err = start_errors(words, load_transcript(shared_data / grid))
        assert len(err) >= 0.4 * len(ref) and np.median(err) <= 0.05, np.median(err)


def test_silence_gives_no_words_and_other_rates_are_refused() -> None:
    assert recognise(np.zeros(16000 * 3, np.float32)) == []
    with pytest.raises(AudioError):
        recognise(np.zeros(8000, np.float32), sr=8000)

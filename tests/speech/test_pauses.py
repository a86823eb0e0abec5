"""core/speech/pauses.py: a recording cut into chunks at its pauses."""

from __future__ import annotations

from pathlib import Path

import pytest

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.speech.pauses import speech_chunks
from speech_gestures.core.speech.transcript import load_transcript


def test_speech_chunks_cut_in_pauses(shared_data: Path) -> None:
    wav = load_audio(shared_data / "beat2/2_scott_0_1_1.wav")
    ref = load_transcript(shared_data / "beat2/2_scott_0_1_1.TextGrid")
    chunks = speech_chunks(wav, 16000, max_s=15.0)
    assert chunks[0][0] == 0.0 and chunks[-1][1] == pytest.approx(len(wav) / 16000)
    assert all(a[1] == b[0] for a, b in zip(chunks, chunks[1:]))  # they tile the recording
    assert all(b - a <= 15.0 for a, b, _ in chunks) and len(chunks) >= 5
    for _, cut, _ in chunks[:-1]:  # no reference word is cut in two
        assert not any(w.start + 0.02 < cut < w.end - 0.02 for w in ref), cut

"""core/speech/sphinx.py: the shared pocketsphinx decoders on real speech: one per kind, segments in
the recording's seconds, fillers told from words, a restart that forgets earlier speech."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from speech_gestures.core.speech import sphinx
from speech_gestures.core.speech.audio import load_audio


def test_segments_are_in_the_recordings_seconds_and_a_restart_forgets_earlier_speech(shared_data: Path) -> None:
    wav = load_audio(shared_data / "speech/mfa_michael.flac")  # 1.4 s: "montreal forced aligner"
    other = load_audio(shared_data / "speech/61-70968-0000.flac")
    dec, lock = sphinx.decoder("recognise")
    assert sphinx.decoder("recognise") == (dec, lock)  # made once, shared
    with lock:
        sphinx.restart("recognise")
        first = sphinx.decode(dec, wav, 0.0)
        sphinx.decode(dec, other, 0.0)
        sphinx.restart("recognise")
        later = sphinx.decode(dec, wav, 10.0)  # the same chunk, 10 s into a recording
    assert first and all(a.end <= b.start + 1e-9 and a.start < a.end for a, b in zip(first, first[1:]))
    assert first[-1].end <= len(wav) / 16000 + 0.02
    assert [s.word for s in later] == [s.word for s in first]
    np.testing.assert_allclose([s.start for s in later], [s.start + 10.0 for s in first], atol=1e-9)
    words = [s.word for s in sphinx.spoken(first)]
    assert words and words[0] == "montreal" and not any(sphinx.is_filler(w) for w in words)
    assert any(sphinx.is_filler(s.word) for s in first)  # <s> / </s> / <sil> are in the path, not words
    with pytest.raises(ValueError, match="unknown decoder kind"):
        sphinx.decoder("translate")


def test_pcm16_scales_and_clips_to_16_bit() -> None:
    pcm = np.frombuffer(sphinx.pcm16(np.array([0.0, 0.5, -1.0, 2.0, -3.0])), "<i2")
    assert pcm.tolist() == [0, 16383, -32767, 32767, -32767]
    assert sphinx.is_filler("[NOISE]") and sphinx.is_filler("<sil>") and not sphinx.is_filler("the")

"""core/speech/audio.py on real files: rates, channels, durations, slicing, errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from speech_gestures.core.speech.audio import SAMPLE_RATE, file_hash, load_audio, slice_audio
from speech_gestures.errors import AudioError
from speech_gestures.core.speech.transcript import _read_textgrid_tiers



def _textgrid_xmax(path: Path) -> float:
    return max(b for tier in _read_textgrid_tiers(path.read_text("utf-8")) for _, b, _ in tier.items)


@pytest.mark.parametrize("name", ["speech/acoustic_corpus.wav", "speech/mfa_michael.flac",
                                  "speech/61-70968-0000.flac", "beat2/2_scott_0_2_2.wav"])
def test_load_real_files_match_textgrid_duration(shared_data: Path, name: str) -> None:
    path = shared_data / name
    wav = load_audio(path)
    assert wav.dtype == np.float32 and wav.ndim == 1
    assert np.all(np.isfinite(wav)) and 0.01 < np.abs(wav).max() <= 1.0
    xmax = _textgrid_xmax(path.with_suffix(".TextGrid"))
    assert abs(len(wav) / SAMPLE_RATE - xmax) < 0.05


def test_resample_and_downmix(tmp_path: Path, shared_data: Path) -> None:
    """A 44.1 kHz stereo file comes back as 16 kHz mono that matches the original signal."""
    ref = load_audio(shared_data / "speech" / "mfa_michael.flac")
    import soxr

    hi = soxr.resample(ref, SAMPLE_RATE, 44100)
    stereo = np.stack([hi, 0.5 * hi], axis=1)  # mono mix = 0.75 * hi
    path = tmp_path / "stereo.flac"
    sf.write(path, stereo, 44100, subtype="PCM_24")
    out = load_audio(path)
    assert out.ndim == 1 and abs(len(out) - len(ref)) <= 2
    n = min(len(out), len(ref))
    err = np.abs(out[:n] - 0.75 * ref[:n])[100:-100]
    assert err.max() < 0.01


def test_ogg_and_mp3_roundtrip(tmp_path: Path, shared_data: Path) -> None:
    ref = load_audio(shared_data / "speech" / "mfa_michael.flac")
    for ext, fmt in ((".ogg", "OGG"), (".mp3", "MP3")):
        if fmt not in sf.available_formats():
            continue
        path = tmp_path / f"speech{ext}"
        sf.write(path, ref, SAMPLE_RATE, format=fmt)
        out = load_audio(path)
        assert abs(len(out) - len(ref)) < 0.1 * SAMPLE_RATE, ext  # mp3 adds encoder padding
        assert 0.3 < np.abs(out).max() / np.abs(ref).max() < 1.5, ext


def test_errors(tmp_path: Path) -> None:
    with pytest.raises(AudioError, match="not found"):
        load_audio(tmp_path / "missing.wav")
    bad = tmp_path / "notes.wav"
    bad.write_text("this is not audio")
    with pytest.raises(AudioError, match="Cannot read") as info:
        load_audio(bad)
    assert "Convert" in info.value.hint
    empty = tmp_path / "empty.wav"
    sf.write(empty, np.zeros((0,), np.float32), SAMPLE_RATE)
    with pytest.raises(AudioError, match="no samples"):
        load_audio(empty)


def test_slice_pads_with_zeros() -> None:
    wav = np.arange(1, 16001, dtype=np.float32)  # 1 s, no zeros inside
    mid = slice_audio(wav, 0.25, 0.5)
    assert len(mid) == 4000 and mid[0] == 4001 and mid[-1] == 8000
    # Inside the clip: a read-only view of the recording (no copy of a long clip's range).
    assert np.shares_memory(mid, wav) and not mid.flags.writeable
    tail = slice_audio(wav, 0.9, 1.2)
    assert len(tail) == 4800 and np.all(tail[:1600] > 0) and np.all(tail[1600:] == 0)
    head = slice_audio(wav, -0.1, 0.1)
    assert len(head) == 3200 and np.all(head[:1600] == 0) and head[1600] == 1
    assert np.all(slice_audio(wav, 2.0, 2.5) == 0)
    with pytest.raises(AudioError):
        slice_audio(wav, 0.5, 0.4)


def test_file_hash(tmp_path: Path) -> None:
    a = tmp_path / "a.bin"
    a.write_bytes(b"abc")
    assert file_hash(a) == "a9993e364706816aba3e25717850c26c9cd0d89d"  # SHA-1 test vector
    a.write_bytes(b"abd")
    assert file_hash(a) != "a9993e364706816aba3e25717850c26c9cd0d89d"


def test_no_heavy_imports_at_module_level() -> None:
    code = ("import sys, speech_gestures.core.speech.audio, speech_gestures.core.speech.transcript, "
            "speech_gestures.core.speech.vocab; "
            "print(','.join(m for m in ('librosa', 'torch', 'gensim', 'bpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_a_clip_that_resamples_to_nothing_is_an_audio_error(tmp_path: Path) -> None:
    # One sample at 44.1 kHz becomes zero samples at 16 kHz: the promise "never empty" must hold.
    tiny = tmp_path / "tiny.wav"
    sf.write(tiny, np.full((1,), 0.5, np.float32), 44100)
    with pytest.raises(AudioError, match="too short"):
        load_audio(tiny)

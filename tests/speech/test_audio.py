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


# ---- issue 19: length refused from the header, memory of the output only, unusable samples -------

def _sparse_wav(path: Path, seconds: float, rate: int, channels: int) -> Path:
    """A real PCM16 wav of ``seconds`` of silence, made sparse (no disk, no time): header + holes."""
    frames = int(round(seconds * rate))
    with sf.SoundFile(path, "w", rate, channels, subtype="PCM_16", format="WAV") as f:
        f.write(np.zeros((1, channels), np.int16))
    data = path.read_bytes()
    size = 44 + frames * channels * 2
    header = bytearray(data[:44])
    header[4:8] = (size - 8).to_bytes(4, "little")
    header[40:44] = (frames * channels * 2).to_bytes(4, "little")
    with open(path, "wb") as f:
        f.write(header)
        f.truncate(size)
    assert sf.info(path).frames == frames
    return path


def _peak_mb(code: str) -> tuple[str, int]:
    """Run ``code`` in a fresh interpreter: its output and its peak resident memory in MB (VmHWM:
    ru_maxrss would carry over the forking pytest process's peak across exec)."""
    peak = "[int(ln.split()[1]) // 1024 for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0]"
    proc = subprocess.run([sys.executable, "-c", code + f"\nprint('peak', {peak})"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out, peak = proc.stdout.rsplit("peak", 1)
    return out, int(peak)


def test_a_tiny_file_at_1_hz_holding_27_hours_is_refused_from_its_header(tmp_path: Path) -> None:
    path = tmp_path / "one_hz.wav"
    sf.write(path, np.zeros(100_000, np.int16), 1, subtype="PCM_16")  # 200 kB: 27.8 h at 1 Hz
    assert path.stat().st_size < 250_000
    with pytest.raises(AudioError, match="27:46:40 long") as info:
        load_audio(path)
    assert "3:00:00" in info.value.message and "parts" in info.value.hint


def test_a_3_hour_and_1_second_stereo_file_is_refused_before_decoding(tmp_path: Path) -> None:
    path = _sparse_wav(tmp_path / "long.wav", 3 * 3600 + 1, 44100, 2)  # 1.9 GB
    out, peak = _peak_mb(f"from speech_gestures.core.speech.audio import load_audio\n"
                         f"from speech_gestures.errors import AudioError\n"
                         f"try:\n    load_audio({str(path)!r})\nexcept AudioError as e:\n    print(e.message)")
    assert "3:00:01 long" in out and "at most 3:00:00" in out and peak < 100, (out, peak)


def test_a_long_stereo_file_is_decoded_in_blocks(tmp_path: Path) -> None:
    """20 min at 44.1 kHz stereo: 423 MB as float32, 77 MB as the 16 kHz mono output."""
    path = _sparse_wav(tmp_path / "talk.wav", 20 * 60, 44100, 2)
    out, peak = _peak_mb(f"from speech_gestures.core.speech.audio import load_audio\n"
                         f"w = load_audio({str(path)!r})\nprint(len(w), float(abs(w).max()))")
    n, amp = out.split()
    assert int(n) == 20 * 60 * 16000 and float(amp) == 0.0
    assert peak < 250, peak  # whole-file decoding peaks above 700 MB


def test_blockwise_resampling_gives_the_one_shot_samples(tmp_path: Path, shared_data: Path) -> None:
    import soxr

    from speech_gestures.core.speech import audio

    data, rate = sf.read(shared_data / "speech" / "mfa_michael.flac", dtype="float32", always_2d=True)
    hi = soxr.resample(data[:, 0], rate, 44100, quality="HQ")
    path = tmp_path / "hi.wav"
    sf.write(path, np.stack([hi, -0.5 * hi], axis=1), 44100, subtype="FLOAT")
    mixed = sf.read(path, dtype="float32", always_2d=True)[0].mean(axis=1)
    expected = soxr.resample(mixed, 44100, SAMPLE_RATE, quality="HQ")
    old = audio._BLOCK_FRAMES
    audio._BLOCK_FRAMES = 10_000  # many blocks, each boundary inside speech
    try:
        np.testing.assert_array_equal(load_audio(path), expected)
    finally:
        audio._BLOCK_FRAMES = old


@pytest.mark.parametrize("value,shown", [(1e30, "1e+30"), (float("nan"), "nan"), (float("inf"), "inf"),
                                         (-float("inf"), "-inf")])
def test_unusable_float_samples_are_an_audio_error_saying_where(tmp_path: Path, value: float, shown: str) -> None:
    x = np.zeros(3 * SAMPLE_RATE, np.float32)
    x[int(1.5 * SAMPLE_RATE)] = value
    path = tmp_path / "bad.wav"
    sf.write(path, x, SAMPLE_RATE, subtype="FLOAT")
    with pytest.raises(AudioError, match="unusable samples") as info:
        load_audio(path)
    assert shown in info.value.message and "1.50 s" in info.value.message, info.value.message
    assert "export" in info.value.hint.lower()

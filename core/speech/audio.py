"""Speech audio I/O: load any common audio file as 16 kHz mono float32, slice it, hash it.

Blender-side code imports this module, so it must stay light: numpy, soundfile and soxr only at
module level; librosa (a heavy import that pulls numba) is imported only as a fallback decoder.
"""

from __future__ import annotations

import hashlib
import logging
import warnings
from pathlib import Path

import numpy as np

from ...errors import AudioError

log = logging.getLogger(__name__)

SAMPLE_RATE = 16000
"""Rate of every waveform the model sees, in Hz."""

_SUPPORTED = "wav, flac, ogg or mp3"


def load_audio(path: str | Path, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Read an audio file as a mono float32 waveform at ``sr`` Hz.

    Channels are averaged (a stereo interview mic becomes one track); the rate is converted with
    soxr's high quality resampler.

    Args:
        path: wav, flac, ogg or mp3 file (anything libsndfile reads; librosa/audioread as a fallback).
        sr: output sample rate in Hz.

    Returns:
        wav: (S,) float32, nominally in [-1, 1].

    Raises:
        AudioError: the file is missing, cannot be decoded, or holds no samples.
    """
    path = Path(path)
    if not path.is_file():
        raise AudioError(f"Audio file not found: {path}",
                         "Check the path, or re-link the sound strip's file in Blender.")
    if sr <= 0:
        raise AudioError(f"Invalid target sample rate {sr}.", "Use a positive rate such as 16000.")

    data, in_sr = _decode(path)  # (S, C) float32
    if data.size == 0 or data.shape[0] == 0:
        raise AudioError(f"Audio file has no samples: {path}",
                         "Export the speech again; the file is empty or was cut to zero length.")
    mono = data.mean(axis=1) if data.shape[1] > 1 else data[:, 0]  # (S,)
    if not np.all(np.isfinite(mono)):
        # A few broken float wav writers leave NaN/inf; they would poison every later frame.
        log.warning("Audio %s contains non-finite samples; replacing them with 0.", path)
        mono = np.nan_to_num(mono, nan=0.0, posinf=0.0, neginf=0.0)
    if in_sr != sr:
        import soxr  # light C extension; imported here so a missing wheel only fails when resampling

        mono = soxr.resample(mono, in_sr, sr, quality="HQ")
        if mono.shape[0] == 0:
            # A clip of a few samples at a high rate can resample to nothing (1 sample at 44.1 kHz).
            raise AudioError(f"Audio file {path} is too short to use ({data.shape[0]} samples at {in_sr} Hz).",
                             "Use a speech recording of at least 0.2 s.")
    return np.ascontiguousarray(mono, dtype=np.float32)


def _decode(path: Path) -> tuple[np.ndarray, int]:
    """Decode ``path`` to ((S, C) float32, sample rate); soundfile first, librosa as a fallback."""
    import soundfile as sf

    try:
        data, in_sr = sf.read(str(path), dtype="float32", always_2d=True)
        return data, int(in_sr)
    except Exception as sf_err:  # libsndfile raises LibsndfileError/RuntimeError/TypeError by version
        first_error = sf_err
    log.info("soundfile could not read %s (%s); trying librosa.", path, first_error)
    try:
        with warnings.catch_warnings():
            # librosa warns that it retries soundfile before audioread; we already know.
            warnings.simplefilter("ignore")
            import librosa

            data, in_sr = librosa.load(str(path), sr=None, mono=False)
    except Exception as lr_err:
        raise AudioError(
            f"Cannot read audio file {path}: unsupported or damaged format ({first_error}; {lr_err}).",
            f"Convert it to {_SUPPORTED}, e.g. `ffmpeg -i INPUT -ac 1 -ar 16000 speech.wav`.",
        ) from lr_err
    data = np.asarray(data, dtype=np.float32)
    data = data[:, None] if data.ndim == 1 else data.T  # librosa gives (C, S)
    return data, int(in_sr)


def slice_audio(wav: np.ndarray, start_s: float, end_s: float, sr: int = SAMPLE_RATE) -> np.ndarray:
    """Cut ``[start_s, end_s)`` out of ``wav``, zero-padding where the range leaves the clip.

    The output always has ``round(end_s * sr) - round(start_s * sr)`` samples, so windows that run
    past the end of the speech (or start before it) keep their fixed length.

    Args:
        wav: (S,) waveform.
        start_s: start time in seconds (may be negative).
        end_s: end time in seconds (may be past the end).
        sr: sample rate of ``wav``.

    Returns:
        (round(end_s*sr) - round(start_s*sr),) array of ``wav``'s dtype (float32 for an integer
        ``wav``). A range inside a float ``wav`` comes back as a read-only view, not a copy: the
        engine slices a strip's range out of a whole cached recording (20 minutes: 77 MB).
    """
    if end_s < start_s:
        raise AudioError(f"Audio slice ends ({end_s:.3f} s) before it starts ({start_s:.3f} s).",
                         "Pass start <= end.")
    wav = np.asarray(wav)
    a = int(round(start_s * sr))
    b = int(round(end_s * sr))
    if 0 <= a and b <= wav.shape[0] and wav.dtype.kind == "f":
        view = wav[a:b]
        view.flags.writeable = False  # writing into it would change the recording
        return view
    out = np.zeros(b - a, dtype=wav.dtype if wav.dtype.kind == "f" else np.float32)
    # Overlap of [a, b) with [0, len(wav)), in source and output coordinates.
    src_a, src_b = max(a, 0), min(b, wav.shape[0])
    if src_b > src_a:
        out[src_a - a:src_b - a] = wav[src_a:src_b]
    return out


def file_hash(path: str | Path) -> str:
    """Hex SHA-1 of the file's bytes: identifies the exact audio a take was generated from."""
    path = Path(path)
    if not path.is_file():
        raise AudioError(f"Audio file not found: {path}", "Check the path of the sound file.")
    h = hashlib.sha1()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()

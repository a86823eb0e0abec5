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
from ...limits import HINTS, LIMITS

log = logging.getLogger(__name__)

SAMPLE_RATE = 16000
"""Rate of every waveform the model sees, in Hz."""

MAX_SECONDS = LIMITS["seconds"][1]
"""Longest recording read (3 h): what one request may cover. Longer files are refused from their
header, before decoding (a 200 kB wav at 1 Hz holds 27.8 h: 1.6 GB once resampled)."""

MAX_AMPLITUDE = 1000.0
"""Largest sample magnitude taken as audio: PCM is within [-1, 1] and float files that clip a
little exceed it, but 1e30 is no recording (its features overflow to NaN probabilities)."""

_BLOCK_FRAMES = 1 << 20  # decoded and resampled a block at a time: memory is the output's, not the file's
_SUPPORTED = "wav, flac, ogg or mp3"


def load_audio(path: str | Path, sr: int = SAMPLE_RATE, max_seconds: float = MAX_SECONDS) -> np.ndarray:
    """Read an audio file as a mono float32 waveform at ``sr`` Hz.

    Channels are averaged (a stereo interview mic becomes one track); the rate is converted with
    soxr's high quality resampler. The length is checked from the file's header before anything
    is decoded, and the file is then decoded, mixed down and resampled a block at a time, so the
    memory is the (S,) output plus one block, whatever the file's rate and channels.

    Args:
        path: wav, flac, ogg or mp3 file (anything libsndfile reads; librosa/audioread as a fallback).
        sr: output sample rate in Hz.
        max_seconds: longest recording accepted.

    Returns:
        wav: (S,) float32, nominally in [-1, 1].

    Raises:
        AudioError: the file is missing, cannot be decoded, holds no samples, is longer than
        ``max_seconds``, or holds NaN, infinite or absurdly large samples.
    """
    path = Path(path)
    if not path.is_file():
        raise AudioError(f"Audio file not found: {path}",
                         "Check the path, or re-link the sound strip's file in Blender.")
    if sr <= 0:
        raise AudioError(f"Invalid target sample rate {sr}.", "Use a positive rate such as 16000.")

    header = _header(path)  # (frames, rate) from libsndfile, or None: decoded whole by the fallback
    if header is not None:
        frames, in_sr = header
        _check_length(path, frames, in_sr, max_seconds)
        blocks = _blocks(path)
    else:
        data, in_sr = _decode(path)  # (S, C) float32
        frames = data.shape[0]
        _check_length(path, frames, in_sr, max_seconds)
        blocks = iter([data])
    out = _Resampler(in_sr, sr, frames)
    seen = 0
    for block in blocks:  # (B, C) float32
        mono = block.mean(axis=1) if block.shape[1] > 1 else block[:, 0]  # (B,)
        _check_samples(path, mono, seen, in_sr)
        out.add(mono)
        seen += len(mono)
    if seen == 0:
        raise AudioError(f"Audio file has no samples: {path}",
                         "Export the speech again; the file is empty or was cut to zero length.")
    wav = out.finish()
    if wav.shape[0] == 0:
        # A clip of a few samples at a high rate can resample to nothing (1 sample at 44.1 kHz).
        raise AudioError(f"Audio file {path} is too short to use ({seen} samples at {in_sr} Hz).",
                         "Use a speech recording of at least 0.2 s.")
    return wav


def _header(path: Path) -> tuple[int, int] | None:
    """(frames, sample rate) as libsndfile reads them from the header; None when it cannot."""
    import soundfile as sf

    try:
        info = sf.info(str(path))
        return int(info.frames), int(info.samplerate)
    except Exception:  # libsndfile raises LibsndfileError/RuntimeError/TypeError by version
        return None


def _blocks(path: Path):
    """(B, C) float32 blocks of the whole file, in order."""
    import soundfile as sf

    try:
        with sf.SoundFile(str(path)) as f:
            while True:
                block = f.read(_BLOCK_FRAMES, dtype="float32", always_2d=True)
                if not len(block):
                    return
                yield block
    except AudioError:
        raise
    except Exception as e:  # a file damaged after its header
        raise AudioError(f"Cannot read audio file {path}: damaged after its header ({e}).",
                         f"Convert it to {_SUPPORTED}, e.g. `ffmpeg -i INPUT -ac 1 -ar 16000 speech.wav`.") from None


def _check_length(path: Path, frames: int, rate: int, max_seconds: float) -> None:
    if rate <= 0:
        raise AudioError(f"Audio file {path} declares a sample rate of {rate} Hz.",
                         f"Export the speech again as {_SUPPORTED}.")
    seconds = frames / rate
    if seconds > max_seconds:
        raise AudioError(f"Audio file {path} is {_duration(seconds)} long ({frames:,} samples at {rate:,} Hz); "
                         f"at most {_duration(max_seconds)} can be used.",
                         f"{HINTS['seconds']} Cut it, e.g. `ffmpeg -i INPUT -ss 0 -t 3600 part1.wav`.")


def _check_samples(path: Path, mono: np.ndarray, offset: int, rate: int) -> None:
    """Refuse NaN, infinite and absurdly large samples (``offset``: samples before ``mono``)."""
    bad = ~np.isfinite(mono) | (np.abs(mono) > MAX_AMPLITUDE)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise AudioError(f"Audio file {path} holds unusable samples: {float(mono[i]):g} at "
                         f"{(offset + i) / rate:.2f} s ({int(bad.sum()):,} in that part; audio is within [-1, 1]).",
                         "The file is damaged or was written wrongly; export the speech again "
                         "(e.g. `ffmpeg -i INPUT -ac 1 -ar 16000 -c:a pcm_s16le speech.wav`).")


def _duration(seconds: float) -> str:
    """H:MM:SS, whole seconds rounded up (3 h + 0.4 s is over the limit, so not "3:00:00")."""
    s = int(np.ceil(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class _Resampler:
    """Blocks at ``in_sr`` in, one (S,) float32 array at ``sr`` out, written into place (no list
    of blocks and concatenation: that doubles the peak). soxr's stream gives the same samples as
    its one-shot ``resample`` (checked in tests/speech/test_audio.py)."""

    def __init__(self, in_sr: int, sr: int, frames: int) -> None:
        self.stream = None
        if in_sr != sr:
            import soxr  # light C extension; imported here so a missing wheel only fails when resampling

            self.stream = soxr.ResampleStream(in_sr, sr, 1, dtype="float32", quality="HQ")
        self.out = np.empty(int(np.ceil(frames * sr / in_sr)) + 16, np.float32)
        self.n = 0

    def add(self, mono: np.ndarray, last: bool = False) -> None:
        part = mono if self.stream is None else self.stream.resample_chunk(np.ascontiguousarray(mono), last=last)
        if self.n + len(part) > len(self.out):  # the header undercounted: grow
            self.out = np.concatenate([self.out[:self.n], np.empty(self.n + 2 * len(part), np.float32)])
        self.out[self.n:self.n + len(part)] = part
        self.n += len(part)

    def finish(self) -> np.ndarray:
        if self.stream is not None:
            self.add(np.zeros(0, np.float32), last=True)
        return self.out[:self.n]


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
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha1").hexdigest()

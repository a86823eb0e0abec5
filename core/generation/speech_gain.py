"""Speech dynamics: gestures calm down when the speaker does, as real speakers do.

One minute of training motion teaches the prior little about silence (its pauses are short and
few), so the decoded motion keeps its energy where the speech stops. This stage makes the motion's
amplitude follow the speech activity of the audio, per 20 fps frame:

    q'_t = base * (base^-1 q_t) ^ g_t,   g_t = quiet + (1 - quiet) * a_t

with ``base`` the model's mean pose (its feature normalisation), ``a_t`` in [0, 1] the speech
activity (log RMS energy against the clip's own speech level, held over short gaps and smoothed),
and ``quiet`` the gain in silence. Joints move towards the rest of the mean pose and slow down in
pauses, and keep the model's motion while words are spoken. With a timed transcript, its pauses
count as silence even where the recording is not quiet (background noise, music, a compressed
recording: on the MFA corpus recording the pauses are only 3 dB below the words). Each frame depends only on its own
rotation and the audio around it, so a reroll still changes only its slot plus the cross-fade.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..speech.audio import SAMPLE_RATE
from ..motion.rotations import aa_to_quat, quat_conjugate, quat_mul, quat_to_aa

MODEL_FPS = 20.0
QUIET_GAIN = 0.35       # motion amplitude in silence relative to speech (0 = frozen, 1 = off)
_FLOOR_DB = 28.0        # a frame this far below the clip's speech level is silence
_WIDTH_DB = 4.0         # softness of that threshold
_REF_FRAMES = 4000       # frames (200 s at 20 fps) the reference level is measured on, at most
_QUIETEST_SPEECH_DB = -50.0  # dBFS: a clip whose loud frames are below this holds no speech
_HOLD_S = 0.15          # gaps shorter than twice this (between syllables) stay "speaking"
_SMOOTH_S = 0.12        # std of the Gaussian that smooths the gain (no jerk at its changes)
# Measured on held-out speech (seed 0, beat search 8): hold 0.25 s / smoothing 0.2 s -> 0.15 / 0.12:
# speech/pause arm speed 1.31 -> 1.38, silence 0.50 -> 0.44, jitter 1.03 -> 1.01; 0.1 / 0.1 no better.


def _frame_db(frames: np.ndarray) -> np.ndarray:
    """(n, hop) samples -> (n,) frame energy in dB (sum of squares in one float64 pass, no copy)."""
    return 10.0 * np.log10(np.einsum("ij,ij->i", frames, frames, dtype=np.float64) / frames.shape[1] + 1e-10)


def speech_level_db(wav: np.ndarray, fps: float = MODEL_FPS) -> float:
    """The speech level of 16 kHz ``wav`` in dBFS: the 95th percentile of its frame energies (frames
    of 1 / fps s, at most _REF_FRAMES of them spread over the clip), never below
    _QUIETEST_SPEECH_DB (a clip of silence has no speech level to speak of). The same recording at
    another gain has the same level shifted by that gain."""
    hop = int(round(SAMPLE_RATE / fps))
    n = len(wav) // hop
    if n == 0:
        return _QUIETEST_SPEECH_DB
    by_frame = np.asarray(wav[: n * hop]).reshape(n, hop)  # a view of the recording
    return max(float(np.percentile(_frame_db(by_frame[:: max(1, -(-n // _REF_FRAMES))]), 95)), _QUIETEST_SPEECH_DB)


def level_gain(wav: np.ndarray, level_db: float, max_change_db: float = 40.0, level: float | None = None) -> float:
    """The factor that brings ``wav``'s speech level (:func:`speech_level_db`, or ``level`` when the
    caller measured it) to ``level_db``, by at most ``max_change_db``; 1 for a recording without
    speech (its level at the floor), so silence is never raised into noise. A factor, not a scaled
    copy: a 20-minute recording is 77 MB."""
    level = speech_level_db(wav) if level is None else level
    if level <= _QUIETEST_SPEECH_DB:
        return 1.0
    return float(10.0 ** (np.clip(level_db - level, -max_change_db, max_change_db) / 20.0))


@dataclass(frozen=True)
class SpeechGain:
    """The speech-activity gain of one request: when its transcript says someone speaks, and how
    strongly the motion calms outside speech (``strength`` 0 = the model's motion alone, 1 = the
    full calming, motion amplitude QUIET_GAIN in silence)."""

    spans: np.ndarray | None = None  # (W, 2) seconds of the words (word_spans), None: the audio alone
    strength: float = 1.0
    level_db: float | None = None    # the recording's speech_level_db, measured once per request; None: measure

    @property
    def quiet(self) -> float:
        """Motion amplitude in silence: 1 (unchanged) at strength 0, QUIET_GAIN at strength 1."""
        return 1.0 - self.strength * (1.0 - QUIET_GAIN)


def word_spans(words) -> np.ndarray:
    """(W, 2) float64 [start, end) seconds of ``words`` (core.speech.words.Word), sorted by start: when
    the transcript says someone speaks, for :func:`speech_activity`."""
    spans = np.array([(w.start, w.end) for w in words], np.float64).reshape(-1, 2)
    return spans[np.argsort(spans[:, 0], kind="stable")]


def _in_words(times: np.ndarray, spans: np.ndarray) -> np.ndarray:
    """(T,) bool: each time inside a word of ``spans`` (sorted by start), or outside the
    transcript's span (before its first word or after its last: the transcript says nothing there)."""
    reach = np.maximum.accumulate(spans[:, 1])  # the latest end of the words starting so far
    i = np.searchsorted(spans[:, 0], times, side="right") - 1
    inside = (i >= 0) & (times < reach[np.maximum(i, 0)])
    return inside | (times < spans[0, 0]) | (times >= reach[-1])


def speech_activity(wav: np.ndarray, num_frames: int, fps: float = MODEL_FPS,
                    frames: tuple[int, int] | None = None, words: np.ndarray | None = None,
                    level_db: float | None = None) -> np.ndarray:
    """Speech activity in [0, 1] at ``fps`` for 16 kHz ``wav`` (frame i at i / fps): of frames
    ``[first, end)`` (default all ``num_frames``), (end - first,).

    The reference level is the clip's loud speech (95th percentile of frame energy, from at most
    _REF_FRAMES frames spread over the clip), so the same recording at another gain gives the same
    activity; digital silence is about 0. Only the frames asked for and the hold and smoothing
    margin around them are analysed, and they get exactly the values of the whole clip's analysis:
    a reroll's activity costs the same on a 10 s or a 20 min clip.

    ``words``: (W, 2) spans of the transcript's timed words (:func:`word_spans`); a frame between
    two of them is silent whatever its energy (the hold still joins gaps shorter than 2 x _HOLD_S).
    None or empty: the recording alone decides.

    ``level_db``: the clip's :func:`speech_level_db` at ``fps`` when the caller has it (a chunked
    decode asks for every chunk; each measurement is about 2 % of a one-slot reroll).
    """
    hop = int(round(SAMPLE_RATE / fps))
    n = len(wav) // hop
    first, end = frames if frames is not None else (0, num_frames)
    out = np.zeros(end - first)
    if n == 0:
        return out
    by_frame = np.asarray(wav[: n * hop]).reshape(n, hop)  # a view of the recording
    # The clip's speech level, but never below that of quiet speech: silence alone stays silent.
    ref = speech_level_db(wav, fps) if level_db is None else level_db
    h = max(1, int(round(_HOLD_S * fps)))
    sigma = _SMOOTH_S * fps
    k = np.arange(-int(3 * sigma), int(3 * sigma) + 1)
    # Frame i depends on the energy of frames i +- (h + k.max()); pads are applied at the clip's ends only.
    lo, hi = max(0, first - h - k.max()), min(n, end + h + k.max())
    if lo >= hi:
        return out
    act = 1.0 / (1.0 + np.exp(-(_frame_db(by_frame[lo:hi]) - (ref - _FLOOR_DB)) / _WIDTH_DB))
    if words is not None and len(words):
        act = act * _in_words((np.arange(lo, hi) + 0.5) / fps, words)
    # Hold: a frame counts as speaking if any frame within _HOLD_S does (syllable gaps are speech).
    padded = np.pad(act, h, mode="edge")
    act = np.max(np.lib.stride_tricks.sliding_window_view(padded, 2 * h + 1), axis=1)
    # Smooth, so the gain itself adds no jerk.
    kernel = np.exp(-0.5 * (k / sigma) ** 2)
    act = np.convolve(np.pad(act, len(k) // 2, mode="edge"), kernel / kernel.sum(), mode="valid")
    # act[j] is frame lo + j; frames past the audio stay silent (0).
    a, b = max(first, lo), min(end, hi)
    if a < b:
        out[a - first:b - first] = act[a - lo:b - lo]
    return np.clip(out, 0.0, 1.0)


def apply_speech_dynamics(quats: np.ndarray, base: np.ndarray, activity: np.ndarray,
                          quiet: float = QUIET_GAIN) -> np.ndarray:
    """quats (K, M, J, 4) wxyz, base (J, 4) mean pose, activity (M,) -> (K, M, J, 4).

    Each joint's rotation away from ``base`` is scaled (as an axis-angle) by the frame's gain.
    ``quiet`` 1 returns the rotations unchanged.
    """
    if quiet >= 1.0:
        return quats
    gain = quiet + (1.0 - quiet) * np.asarray(activity, np.float64)  # (M,)
    q = np.asarray(quats, np.float64)
    b = np.broadcast_to(base, q.shape)
    rel = quat_to_aa(quat_mul(quat_conjugate(b), q))  # (K, M, J, 3)
    out = quat_mul(b, aa_to_quat(rel * gain[None, :, None, None]))
    return out.astype(quats.dtype)

"""Speech dynamics: gestures calm down when the speaker does, as real speakers do.

One minute of training motion teaches the prior little about silence (its pauses are short and
few), so the decoded motion keeps its energy where the speech stops. This stage makes the motion's
amplitude follow the speech activity of the audio, per 20 fps frame:

    q'_t = base * (base^-1 q_t) ^ g_t,   g_t = quiet + (1 - quiet) * a_t

with ``base`` the model's mean pose (its feature normalisation), ``a_t`` in [0, 1] the speech
activity (log RMS energy against the clip's own speech level, held over short gaps and smoothed),
and ``quiet`` the gain in silence. Joints move towards the rest of the mean pose and slow down in
pauses, and keep the model's motion while words are spoken. Each frame depends only on its own
rotation and the audio around it, so a reroll still changes only its slot plus the cross-fade.
"""

from __future__ import annotations

import numpy as np

from .audio import SAMPLE_RATE
from .rotations import aa_to_quat, quat_conjugate, quat_mul, quat_to_aa

MODEL_FPS = 20.0
QUIET_GAIN = 0.35       # motion amplitude in silence relative to speech (0 = frozen, 1 = off)
_FLOOR_DB = 28.0        # a frame this far below the clip's speech level is silence
_WIDTH_DB = 4.0         # softness of that threshold
_QUIETEST_SPEECH_DB = -50.0  # dBFS: a clip whose loud frames are below this holds no speech
_HOLD_S = 0.25          # gaps shorter than this (between syllables) stay "speaking"
_SMOOTH_S = 0.2         # std of the Gaussian that smooths the gain (no jerk at its changes)


def _frame_db(wav: np.ndarray, fps: float) -> np.ndarray:
    hop = int(round(SAMPLE_RATE / fps))
    n = len(wav) // hop
    frames = np.asarray(wav[: n * hop], np.float64).reshape(n, hop)
    return 10.0 * np.log10(np.mean(frames ** 2, axis=1) + 1e-10)  # (n,)


def speech_activity(wav: np.ndarray, num_frames: int, fps: float = MODEL_FPS) -> np.ndarray:
    """(num_frames,) speech activity in [0, 1] at ``fps`` for 16 kHz ``wav`` (frame i at i / fps).

    The reference level is the clip's loud speech (95th percentile of frame energy), so the same
    recording at another gain gives the same activity; digital silence is about 0.
    """
    db = _frame_db(wav, fps)
    if len(db) == 0:
        return np.zeros(num_frames)
    # The clip's speech level, but never below that of quiet speech: silence alone stays silent.
    ref = max(float(np.percentile(db, 95)), _QUIETEST_SPEECH_DB)
    act = 1.0 / (1.0 + np.exp(-(db - (ref - _FLOOR_DB)) / _WIDTH_DB))
    # Hold: a frame counts as speaking if any frame within _HOLD_S does (syllable gaps are speech).
    h = max(1, int(round(_HOLD_S * fps)))
    padded = np.pad(act, h, mode="edge")
    act = np.max(np.lib.stride_tricks.sliding_window_view(padded, 2 * h + 1), axis=1)
    # Smooth, so the gain itself adds no jerk.
    sigma = _SMOOTH_S * fps
    k = np.arange(-int(3 * sigma), int(3 * sigma) + 1)
    kernel = np.exp(-0.5 * (k / sigma) ** 2)
    act = np.convolve(np.pad(act, len(k) // 2, mode="edge"), kernel / kernel.sum(), mode="valid")
    out = np.zeros(num_frames)
    m = min(num_frames, len(act))
    out[:m] = act[:m]
    if m < num_frames:  # frames past the audio: silence
        out[m:] = 0.0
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

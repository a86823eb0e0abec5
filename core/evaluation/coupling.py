"""Speech-motion coupling measures that nothing in generation selects on.

Beat search selects on kinematic beats (speed minima) against audio onsets, so its own score
(``listening.beat_gain``) cannot tell whether motion listens. These measures look at other events
and other signals, each as *own speech minus mismatched speech* (the same motion scored against its speech
circularly shifted, and against another recording), so a take that ignores its speech scores
about 0:

- ``word_wrist_gain``: fraction of word starts with a wrist acceleration peak within ``tol`` s;
- ``word_hand_gain``: the same with peaks of hand (wrist) speed;
- ``envelope_coupling``: the best Pearson correlation, over lags within 0.5 s, between upper-body
  speed and the speech's RMS envelope;
- ``wrist_jerk``: mean positional jerk of both wrists (m/s^3), against real motion's (not a gain);
- ``words_pause_speed``: arm speed inside words over arm speed in pauses of 0.4 s or more.

Positions come from the SMPL-X skeleton of the poses (``motion.skeleton.joint_positions``), at the
motion's own frame rate. Everything is numpy.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..motion.skeleton import joint_positions
from ..speech.audio import SAMPLE_RATE
from ..speech.words import Word

WRISTS = (20, 21)
# Spine 3, neck, collars, shoulders, elbows, wrists (SMPL-X indices): what a viewer reads as gesture.
UPPER_BODY = (9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
MAX_LAG_S = 0.5
PAUSE_MIN_S = 0.4


def _smooth(x: np.ndarray, fps: float, sigma_s: float = 0.05) -> np.ndarray:
    """Gaussian smoothing along axis 0 (sigma in seconds), edges held."""
    sigma = sigma_s * fps
    half = max(1, int(np.ceil(3 * sigma)))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(x[:1], half, 0), x, np.repeat(x[-1:], half, 0)], 0)
    out = np.apply_along_axis(lambda c: np.convolve(c, k, mode="valid"), 0, pad.reshape(len(pad), -1))
    return out.reshape((len(x),) + x.shape[1:])


def _peaks(x: np.ndarray) -> np.ndarray:
    """Indices of local maxima of ``x`` (T,) above its median (small wiggles are not events)."""
    mid = x[1:-1]
    keep = (mid > x[:-2]) & (mid >= x[2:]) & (mid > np.median(x))
    return np.flatnonzero(keep) + 1


def wrist_events(joints: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(acceleration peak times, speed peak times) in s of the wrists of joints (N, J, 3)."""
    p = _smooth(joints[:, list(WRISTS)], fps)                        # (N, 2, 3)
    v = np.diff(p, axis=0) * fps                                     # (N-1, 2, 3)
    speed = np.linalg.norm(v, axis=-1)                               # (N-1, 2)
    acc = np.linalg.norm(np.diff(v, axis=0) * fps, axis=-1)          # (N-2, 2)
    acc_t = np.concatenate([(_peaks(acc[:, i]) + 1.0) / fps for i in range(2)])
    speed_t = np.concatenate([(_peaks(speed[:, i]) + 0.5) / fps for i in range(2)])
    return np.sort(acc_t), np.sort(speed_t)


def hit_rate(word_starts: np.ndarray, events: np.ndarray, tol: float) -> float:
    """Fraction of ``word_starts`` (s) with an event within ``tol`` s."""
    if len(word_starts) == 0 or len(events) == 0:
        return 0.0
    i = np.clip(np.searchsorted(events, word_starts), 1, len(events) - 1)
    d = np.minimum(np.abs(events[i] - word_starts), np.abs(events[i - 1] - word_starts))
    return float((d <= tol).mean())


def speech_envelope(wav: np.ndarray, num_frames: int, fps: float) -> np.ndarray:
    """(num_frames,) RMS of the 16 kHz audio in each motion frame's span (silence past its end)."""
    hop = SAMPLE_RATE / fps
    out = np.zeros(num_frames)
    for i in range(num_frames):
        seg = wav[int(i * hop):int((i + 1) * hop)]
        out[i] = np.sqrt(np.mean(np.square(seg, dtype=np.float64))) if len(seg) else 0.0
    return out


def best_lag_correlation(a: np.ndarray, b: np.ndarray, max_lag: int) -> float:
    """Max over lags |l| <= max_lag of the Pearson correlation of a[t] and b[t + l]."""
    best = -1.0
    for lag in range(-max_lag, max_lag + 1):
        x, y = (a[:len(a) - lag], b[lag:]) if lag >= 0 else (a[-lag:], b[:len(b) + lag])
        n = min(len(x), len(y))
        x, y = x[:n], y[:n]
        if n > 2 and x.std() > 0 and y.std() > 0:
            best = max(best, float(np.corrcoef(x, y)[0, 1]))
    return best


def upper_body_speed(joints: np.ndarray, fps: float) -> np.ndarray:
    """(N, J, 3) -> (N,) mean speed of the upper-body joints (m/s), first frame repeated."""
    d = np.linalg.norm(np.diff(joints[:, list(UPPER_BODY)], axis=0), axis=-1).mean(1) * fps
    return np.concatenate([d[:1], d])


def wrist_jerk(joints: np.ndarray, fps: float) -> float:
    """Mean magnitude of the wrists' positional jerk (m/s^3)."""
    j3 = np.diff(joints[:, list(WRISTS)], n=3, axis=0) * fps ** 3
    return float(np.linalg.norm(j3, axis=-1).mean())


def words_pause_speed(joints: np.ndarray, fps: float, words: Sequence[Word], duration: float) -> float:
    """Arm (shoulder..wrist) speed inside words over speed in pauses of PAUSE_MIN_S or more; nan
    without such a pause."""
    speed = np.linalg.norm(np.diff(joints[:, 16:22], axis=0), axis=-1).mean(1)
    t = (np.arange(len(speed)) + 0.5) / fps
    inside = np.zeros(len(t), bool)
    for w in words:
        inside |= (t >= w.start) & (t < w.end)
    gaps = [(a.end, b.start) for a, b in zip(words, words[1:]) if b.start - a.end >= PAUSE_MIN_S]
    if words and words[0].start >= PAUSE_MIN_S:
        gaps.append((0.0, words[0].start))
    if words and duration - words[-1].end >= PAUSE_MIN_S:
        gaps.append((words[-1].end, duration))
    paused = np.zeros(len(t), bool)
    for a, b in gaps:
        paused |= (t >= a) & (t < b)
    if not paused.any() or not inside.any():
        return float("nan")
    return float(speed[inside].mean() / max(speed[paused].mean(), 1e-9))


def _speech_scores(joints: np.ndarray, fps: float, speed: np.ndarray, events: tuple[np.ndarray, np.ndarray],
                   wav: np.ndarray, starts: np.ndarray) -> dict[str, float]:
    """The event and envelope scores of one motion against one speech (audio, word starts)."""
    acc_t, speed_t = events
    out = {}
    for tol in (0.1, 0.2):
        out[f"word_wrist_gain@{tol}"] = hit_rate(starts, acc_t, tol)
        out[f"word_hand_gain@{tol}"] = hit_rate(starts, speed_t, tol)
    out["envelope_coupling"] = best_lag_correlation(speed, speech_envelope(wav, len(joints), fps),
                                                    int(round(MAX_LAG_S * fps)))
    return out


def coupling(poses_aa: np.ndarray, fps: float, wav: np.ndarray, words: Sequence[Word],
             other_wav: np.ndarray | None = None, other_words: Sequence[Word] | None = None,
             shifts: int = 8) -> dict[str, float]:
    """The measures of one motion (N, 55, 3) axis-angle at ``fps`` against its own speech
    (``wav``, ``words``) minus the mean of mismatched speeches: the own speech circularly shifted
    by ``shifts`` offsets spread over the clip (the same speech statistics, other timing), and
    ``other_wav`` / ``other_words`` (another recording, cut or repeated to the length) when given."""
    joints = joint_positions(np.asarray(poses_aa, np.float64))
    n = len(joints)
    duration = n / fps
    events = wrist_events(joints, fps)
    speed = upper_body_speed(joints, fps)
    wav = np.resize(np.asarray(wav, np.float32), int(round(duration * SAMPLE_RATE)))
    starts = np.array([w.start for w in words if w.start < duration])
    own = _speech_scores(joints, fps, speed, events, wav, starts)
    nulls = []
    for i in range(1, shifts + 1):
        offset = duration * i / (shifts + 1)
        nulls.append(_speech_scores(joints, fps, speed, events, np.roll(wav, int(offset * SAMPLE_RATE)),
                                    np.sort((starts + offset) % duration)))
    if other_wav is not None and other_words is not None:
        nulls.append(_speech_scores(joints, fps, speed, events, np.resize(other_wav, len(wav)),
                                    np.array([w.start for w in other_words if w.start < duration])))
    out = {k: v - float(np.mean([s[k] for s in nulls])) for k, v in own.items()}
    out["wrist_jerk"] = wrist_jerk(joints, fps)
    out["words_pause_speed"] = words_pause_speed(joints, fps, words, duration)
    out["arm_speed"] = float(np.linalg.norm(np.diff(joints[:, 16:22], axis=0), axis=-1).mean() * fps)
    return out

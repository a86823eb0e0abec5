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
- ``words_pause_speed``: arm speed inside words over arm speed in pauses of 0.4 s or more
  (listening.py's ``speech_pause_ratio``); ``words_pause_turn`` the same by the arm joints'
  angular speed (not gains either);

and, with ``prosody=True`` (pitch tracking costs about 5 s per minute of speech on one thread, once per
recording: 5.6 s for the 64 s BEAT2 clip):

- ``voicing_coupling``: the best correlation, over lags within 0.5 s, between upper-body speed and
  the voicing probability (librosa's pYIN);
- ``pitch_accent_wrist_gain@0.2`` / ``pitch_accent_hand_gain@0.2``: fraction of pitch accents (f0
  peaks standing 1.5 semitones above the voiced track around them) with a wrist acceleration peak /
  a hand-speed peak within 0.2 s;
- ``energy_accent_wrist_gain@0.2`` / ``energy_accent_hand_gain@0.2``: the same for energy accents
  (loudness peaks standing 6 dB above the frames around them, in the louder half of the recording).

Both kinds of hand event are reported because real motion treats them differently: the BEAT2
mocap's wrists accelerate near accents (pitch +0.01, energy +0.06) while its hand-speed peaks keep
away from pitch accents (-0.10 to -0.12: a stroke ends, and the hand slows, on the accent).

Positions come from the SMPL-X skeleton of the poses (``motion.skeleton.joint_positions``), at the
motion's own frame rate. Everything is numpy.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..motion.skeleton import joint_positions
from ..speech.audio import SAMPLE_RATE
from ..speech.words import Word
from .listening import angular_speed, arm_speed, speech_pause_ratio, words_over_pauses
from .metrics import ARM_JOINTS

WRISTS = (20, 21)
# Spine 3, neck, collars, shoulders, elbows, wrists (SMPL-X indices): what a viewer reads as gesture.
UPPER_BODY = (9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
MAX_LAG_S = 0.5
PROSODY_HOP = 640          # samples between pitch / loudness frames (40 ms at 16 kHz)
PROSODY_FPS = SAMPLE_RATE / PROSODY_HOP
PITCH_PROMINENCE_ST = 1.5  # semitones a pitch accent stands above the voiced track beside it
ENERGY_PROMINENCE_DB = 6.0  # decibels an energy accent stands above the frames beside it
ACCENT_GAP_S = 0.2         # accents closer than this are one
ACCENT_TOL_S = 0.2
MIN_VOICED_S = 0.1         # voiced stretches shorter than this (pYIN's blips in noise) are not speech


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


def words_pause_turn(poses_aa: np.ndarray, fps: float, words: Sequence[Word], duration: float) -> float:
    """``words_pause_speed`` (listening.speech_pause_ratio) with the arm joints' angular speed (the
    local rotations of shoulders, elbows and wrists) instead of their positions' speed, so a turn
    that moves the joints little (an arm twisting about itself, a wrist turning) counts as much as
    a swing. The real BEAT2 mocap reads 1.21 here (issue 18's figure for it), 1.02 by positions."""
    return words_over_pauses(angular_speed(poses_aa, fps, ARM_JOINTS).mean(1), fps, words, duration)


@dataclass(frozen=True)
class Prosody:
    """A recording's pitch and loudness events, for the prosody measures (:func:`prosody_of`)."""

    voicing: np.ndarray         # (P,) voicing probability per PROSODY_HOP frame (PROSODY_FPS), 0-1
    pitch_accents: np.ndarray   # (A,) times in s
    energy_accents: np.ndarray  # (B,) times in s

    def shifted(self, offset: float, duration: float) -> "Prosody":
        """The same recording circularly shifted by ``offset`` s within ``duration`` s (as np.roll of its audio)."""
        return Prosody(np.roll(self.voicing, int(round(offset * PROSODY_FPS))),
                       np.sort((self.pitch_accents + offset) % duration),
                       np.sort((self.energy_accents + offset) % duration))


# By the audio's content: a study scores every take against the same few recordings.
_PROSODY_CACHE: dict[str, Prosody] = {}


def prosody_of(wav: np.ndarray) -> Prosody:
    """Pitch accents, energy accents and voicing of 16 kHz audio ``wav`` (S,), computed once per content."""
    import librosa  # slow to import; only the prosody measures need it
    from scipy.signal import find_peaks

    y = np.ascontiguousarray(wav, np.float32)
    key = hashlib.sha1(y.tobytes()).hexdigest()
    if key in _PROSODY_CACHE:
        return _PROSODY_CACHE[key]
    fps = PROSODY_FPS
    gap = max(1, int(round(ACCENT_GAP_S * fps)))
    f0, voiced, prob = librosa.pyin(y, fmin=65.0, fmax=500.0, sr=SAMPLE_RATE, frame_length=1024,
                                    hop_length=PROSODY_HOP)  # (P,) Hz (nan unvoiced), bool, probability
    # pYIN's Viterbi path may call a frame voiced at a probability near 0 (the tail after a phrase).
    voiced = _without_blips(voiced & (np.nan_to_num(prob) >= 0.5), max(2, int(round(MIN_VOICED_S * fps))))
    pitch = np.zeros(0)
    if voiced.sum() > 2:
        st = 12.0 * np.log2(np.where(voiced, f0, np.nan) / np.nanmedian(f0[voiced]))
        # Unvoiced frames sit below every voiced one, so each voiced stretch is its own hill and an
        # accent's prominence is measured within the speech around it.
        track = np.where(voiced, st, np.nanmin(st) - PITCH_PROMINENCE_ST)
        peaks, _ = find_peaks(track, prominence=PITCH_PROMINENCE_ST, distance=gap)
        inner = voiced[peaks] & voiced[np.maximum(peaks - 1, 0)] & voiced[np.minimum(peaks + 1, len(voiced) - 1)]
        pitch = peaks[inner] / fps  # a stretch's edge frame is no accent
    rms = librosa.feature.rms(y=y, frame_length=1024, hop_length=PROSODY_HOP)[0]
    db = 20.0 * np.log10(np.maximum(rms, 1e-5))
    peaks, _ = find_peaks(db, prominence=ENERGY_PROMINENCE_DB, distance=gap)
    energy = peaks[db[peaks] > np.median(db)] / fps
    out = Prosody(np.nan_to_num(prob.astype(np.float64)), pitch, energy)
    if len(_PROSODY_CACHE) > 32:
        _PROSODY_CACHE.clear()
    _PROSODY_CACHE[key] = out
    return out


def _without_blips(mask: np.ndarray, min_len: int) -> np.ndarray:
    """``mask`` (P,) bool with its True runs shorter than ``min_len`` frames set False."""
    out = mask.copy()
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a < min_len:
            out[a:b] = False
    return out


def _speech_scores(joints: np.ndarray, fps: float, speed: np.ndarray, events: tuple[np.ndarray, np.ndarray],
                   wav: np.ndarray, starts: np.ndarray, prosody: Prosody | None = None) -> dict[str, float]:
    """The event and envelope scores of one motion against one speech (audio, word starts, and
    its prosody when given)."""
    acc_t, speed_t = events
    out = {}
    for tol in (0.1, 0.2):
        out[f"word_wrist_gain@{tol}"] = hit_rate(starts, acc_t, tol)
        out[f"word_hand_gain@{tol}"] = hit_rate(starts, speed_t, tol)
    max_lag = int(round(MAX_LAG_S * fps))
    out["envelope_coupling"] = best_lag_correlation(speed, speech_envelope(wav, len(joints), fps), max_lag)
    if prosody is not None:
        t = np.arange(len(joints)) / fps  # the voicing at the motion's frames (0 past the audio's end)
        voicing = np.interp(t, np.arange(len(prosody.voicing)) / PROSODY_FPS, prosody.voicing, right=0.0)
        out["voicing_coupling"] = best_lag_correlation(speed, voicing, max_lag)
        for kind, accents in (("pitch", prosody.pitch_accents), ("energy", prosody.energy_accents)):
            out[f"{kind}_accent_wrist_gain@{ACCENT_TOL_S}"] = hit_rate(accents, acc_t, ACCENT_TOL_S)
            out[f"{kind}_accent_hand_gain@{ACCENT_TOL_S}"] = hit_rate(accents, speed_t, ACCENT_TOL_S)
    return out


def coupling(poses_aa: np.ndarray, fps: float, wav: np.ndarray, words: Sequence[Word],
             other_wav: np.ndarray | None = None, other_words: Sequence[Word] | None = None,
             shifts: int = 8, prosody: bool = False) -> dict[str, float]:
    """The measures of one motion (N, 55, 3) axis-angle at ``fps`` against its own speech
    (``wav``, ``words``) minus the mean of mismatched speeches: the own speech circularly shifted
    by ``shifts`` offsets spread over the clip (the same speech statistics, other timing), and
    ``other_wav`` / ``other_words`` (another recording, cut or repeated to the length) when given.
    ``prosody``: also the voicing and accent measures (module docstring)."""
    joints = joint_positions(np.asarray(poses_aa, np.float64))
    n = len(joints)
    duration = n / fps
    events = wrist_events(joints, fps)
    speed = upper_body_speed(joints, fps)
    wav = np.resize(np.asarray(wav, np.float32), int(round(duration * SAMPLE_RATE)))
    starts = np.array([w.start for w in words if w.start < duration])
    tracks = prosody_of(wav) if prosody else None
    own = _speech_scores(joints, fps, speed, events, wav, starts, tracks)
    nulls = []
    for i in range(1, shifts + 1):
        offset = duration * i / (shifts + 1)
        roll = int(offset * SAMPLE_RATE)  # samples: the audio, its word starts and its prosody move together
        nulls.append(_speech_scores(joints, fps, speed, events, np.roll(wav, roll),
                                    np.sort((starts + offset) % duration),
                                    None if tracks is None else tracks.shifted(roll / SAMPLE_RATE, duration)))
    if other_wav is not None and other_words is not None:
        other = np.resize(np.asarray(other_wav, np.float32), len(wav))
        nulls.append(_speech_scores(joints, fps, speed, events, other,
                                    np.array([w.start for w in other_words if w.start < duration]),
                                    prosody_of(other) if prosody else None))
    out = {k: v - float(np.mean([s[k] for s in nulls])) for k, v in own.items()}
    out["wrist_jerk"] = wrist_jerk(joints, fps)
    out["words_pause_speed"] = speech_pause_ratio(joints, fps, words, duration)
    out["words_pause_turn"] = words_pause_turn(poses_aa, fps, words, duration)
    out["arm_speed"] = float(arm_speed(joints, fps).mean())
    return out

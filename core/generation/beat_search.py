"""Beat-aware sampling: of several samples of each window, keep the one whose kinematic beats land
on the speech's onsets.

One minute of training motion teaches the prior almost nothing about *when* a beat gesture lands:
its takes score the same beat consistency with their own audio as with another clip's (listening
evaluation, ``beat_gain`` about 0). Distorting the motion towards the onsets (a time warp that
slows the arms at every onset) raises the score but adds jerk (1.5-2x). Choosing does not: the
prior's samples of a window differ in where their speed minima fall, so sampling ``n`` of each
window and keeping the best aligned moves beats onto onsets without changing how any of the
motion moves.

The score of a sample is the listening measure itself, on the motion the take will have: the
sample is decoded in its take's context (the decoding windows around it, as the take is decoded,
when the tokens around it are decided: a generation's second pass and every reroll; its window
alone in a first pass), and for each upper-body joint the beat consistency (speed minima vs
onsets, sigma 0.1 s, ``core.evaluation.metrics``' definition) summed over the onsets of the window, minus what
the same number of beats would score at random (so a jittery sample with many minima does not
win). Onsets are librosa's, as EMAGE defines audio beats, found once per recording
(:class:`Onsets`). Measured on held-out speech (the model card): scoring in context instead of
alone raised the beat gain at 4 choices from 0.011 to 0.021.
"""

from __future__ import annotations

import math

import numpy as np

from ..evaluation.metrics import EMAGE_UPPER_BODY_JOINTS, audio_beats

BEAT_SIGMA_S = 0.1      # tolerance of a beat landing on an onset (the listening evaluation's)
BEAT_ORDER_S = 7 / 30   # a beat is the slowest frame within this (core.evaluation.metrics.motion_beats' default)
BEAT_THRESHOLD = 0.3    # ... and faster than this times the mean speed (motion_beats' default)


class Onsets:
    """The onset times of a recording, detected once per audio and reused (a reroll on a 20-minute
    clip then costs no onset detection; detecting costs about 30 ms per minute).

    "The same audio" is the same memory: the engine hands every request a new read-only view of its
    cached recording (core/speech/audio.py ``slice_audio``), so the key is where the samples live (data
    address, length, stride, dtype), not the array object. The last array is held, so its memory
    cannot be freed and reused by another recording while the key stands.

    Detection runs on the whole recording (librosa normalises the onset strength by its maximum
    over the signal), so a reroll's window sees exactly the onsets of the whole take's.
    """

    def __init__(self) -> None:
        self._wav: np.ndarray | None = None  # the array the times belong to (kept alive, see above)
        self._key: tuple | None = None
        self._times = np.zeros(0)

    @staticmethod
    def _key_of(wav: np.ndarray) -> tuple:
        return (wav.__array_interface__["data"][0], wav.shape, wav.strides, wav.dtype.str)

    def of(self, wav: np.ndarray) -> np.ndarray:
        """(O,) sorted onset times in seconds of the 16 kHz recording ``wav``."""
        key = self._key_of(wav)
        if key != self._key:
            self._times = audio_beats(wav) if len(wav) else np.zeros(0)
            self._wav, self._key = wav, key
        return self._times


def beat_scores(joints: np.ndarray, fps: float, onsets: np.ndarray, span: tuple[int, int]) -> np.ndarray:
    """How well each sample's beats land on the onsets in frames ``span`` = [f0, f1).

    Args:
        joints: (R, T, J, 3) world joint positions of R samples of one window, frame 0 at time 0.
        fps: frame rate of ``joints``.
        onsets: (O,) onset times in seconds relative to frame 0 (any; only those in ``span`` count).
        span: the frames whose onsets are scored (the frames this window's free slots decide).
    Returns:
        (R,) score: summed over the span's onsets, mean over joints, of the beat consistency
        minus its value for beats at random times (rate-matched). 0 for every sample when the
        span holds no onset.

    All samples and joints at once (the beats are ``core.evaluation.metrics.motion_beats``' with its
    defaults, each sample's own mean speed as the reference; tested equal to it): scoring runs for
    every window of every take x beat choice, and a loop over them cost as much as decoding.
    """
    r, t = joints.shape[:2]
    lo, hi = span[0] / fps, span[1] / fps
    inside = np.asarray(onsets, np.float64)
    inside = inside[(inside >= lo) & (inside < hi)]
    if inside.size == 0:
        return np.zeros(r)
    j = np.asarray(joints, np.float64)[:, :, list(EMAGE_UPPER_BODY_JOINTS)]  # (R, T, J, 3)
    speed = np.linalg.norm(np.gradient(j, axis=1), axis=-1) * fps  # (R, T, J) m/s, central differences
    speed = speed / np.maximum(speed.mean(axis=1, keepdims=True), 1e-8)  # relative to each sample's mean
    # Strict minima within +-order frames; the ends compare with themselves, so they never are.
    order = max(1, int(round(BEAT_ORDER_S * fps)))
    idx = np.arange(t)
    is_beat = speed > BEAT_THRESHOLD
    for shift in range(1, order + 1):
        is_beat &= speed < speed[:, np.maximum(idx - shift, 0)]
        is_beat &= speed < speed[:, np.minimum(idx + shift, t - 1)]
    # Distance of every onset to the nearest beat of each sample and joint: (R, J, O).
    gap = np.abs(idx[:, None] / fps - inside[None, :])  # (T, O)
    gap = np.where(is_beat[..., None], gap[None, :, None, :], np.inf).min(axis=1)  # (R, J, O)
    hit = np.exp(-(gap ** 2) / (2.0 * BEAT_SIGMA_S ** 2)).mean(axis=-1)  # (R, J); 0 without beats
    chance_per_beat = BEAT_SIGMA_S * math.sqrt(2.0 * math.pi) / (t / fps)  # P(a random onset is "hit")
    chance = np.minimum(1.0, is_beat.sum(axis=1) * chance_per_beat)  # (R, J)
    return inside.size * (hit - chance).mean(axis=1)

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

The beat detection both sides use lives here (``audio_beats``, ``EMAGE_UPPER_BODY_JOINTS``):
core/evaluation/metrics.py imports it from generation, never the other way. Like the metrics this
module imports no torch; :class:`BeatSearch` reaches the decoder only through the object it is given.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ...errors import InputError
from ..motion.rotations import quat_to_matrix
from ..motion.skeleton import forward_kinematics
from ..motion.windows import MODEL_FPS, SLOT_FRAMES, SLOT_SECONDS, WindowPlan, plan_windows
from .speech_gain import SpeechGain
from .callbacks import Cancelled, stop_if

if TYPE_CHECKING:
    from .decoding import Decoder

# EMAGE's ``upper_body`` list: spine1-3, neck, collars, head, shoulders, elbows, wrists (SMPL-X
# joint indices, standard 55-joint order). The joints whose speed minima are kinematic beats.
EMAGE_UPPER_BODY_JOINTS = (3, 6, 9, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21)
BEAT_SIGMA_S = 0.1      # tolerance of a beat landing on an onset (the listening evaluation's)
BEAT_ORDER_S = 7 / 30   # a beat is the slowest frame within this (core.evaluation.metrics.motion_beats' default)
BEAT_THRESHOLD = 0.3    # ... and faster than this times the mean speed (motion_beats' default)

ONSET_BLOCK_S = 60.0   # audio analysed at a time by audio_beats (bounds its memory on long clips)


def audio_beats(wav: np.ndarray, sr: int = 16000, hop_length: int = 512) -> np.ndarray:
    """Audio beats: librosa onset times in seconds, (K,) float64.

    Same call as EMAGE: ``onset_detect(y, sr, hop_length=512, units='time')`` on the raw waveform.
    At 16 kHz librosa's default peak-picking windows (given in seconds, converted to frames) round
    down to 0 frames, so one sharp onset can be reported in two adjacent 32 ms frames; we keep
    EMAGE's call rather than tune it, so scores stay comparable with that definition.

    The mel spectrogram is computed in blocks of ONSET_BLOCK_S seconds (overlapping by a margin
    whose frames are discarded) and joined, then turned into onset strength and peak-picked over the
    whole clip exactly as librosa does: the same onsets, but a 20-minute clip needs ~20 MB of mel
    frames instead of ~0.5 GB of spectrogram at once.
    """
    import librosa  # imported here: librosa import is slow and only this function needs it

    y = np.asarray(wav)
    if y.ndim != 1 or y.size == 0:
        raise InputError(f"wav must be a non-empty mono array (S,), got shape {y.shape}.",
                         "Load audio with core.speech.audio.load_audio.")
    n_fft = 2048  # librosa's onset_strength default
    block = int(ONSET_BLOCK_S * sr) // hop_length * hop_length  # whole frames
    margin = 4 * n_fft  # frames near a block's edge see its padding: analysed twice, kept once
    frames = 1 + y.size // hop_length  # librosa's frame count (centred frames)
    mel = None
    for a in range(0, y.size, block):
        lo = max(0, a - margin)
        part = librosa.feature.melspectrogram(y=y[lo:min(y.size, a + block + margin)], sr=sr, n_fft=n_fft,
                                              hop_length=hop_length)  # (128, frames of the part) power
        mel = np.empty((part.shape[0], frames), part.dtype) if mel is None else mel
        f0, f1 = a // hop_length, min(frames, (a + block) // hop_length)
        mel[:, f0:f1] = part[:, f0 - lo // hop_length:f1 - lo // hop_length]
    env = librosa.onset.onset_strength(S=librosa.power_to_db(mel), sr=sr, hop_length=hop_length, n_fft=n_fft)
    onsets = librosa.onset.onset_detect(onset_envelope=env, sr=sr, hop_length=hop_length, units="time")
    return np.asarray(onsets, dtype=np.float64)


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


class BeatSearch:
    """Chooses, of the n samples of each take's window, the one whose beats best land on the onsets."""

    def __init__(self, decoder: Decoder) -> None:
        self.decoder = decoder  # decodes a sample as the take will move there
        self.onsets = Onsets()  # the last recording's onsets

    def best(self, wav: np.ndarray, plan: WindowPlan, tokens: np.ndarray, codes: np.ndarray, starts: list[int],
             free: np.ndarray, run: int, cancelled: Cancelled | None = None,
             gain: SpeechGain = SpeechGain()) -> np.ndarray:
        """(K, Wc) int64 index of the best-aligned of the n samples ``codes`` (K, n, Wc, run, D) of
        each take's window starting at slot ``starts[j]``, given the clip's ``tokens`` (K,
        padded_slots, D) (-1 where free) and the slots ``free`` (padded_slots,) bool this pass
        samples; ``gain``: the request's speech-activity gain, as the take gets it.

        Each sample is scored against the recording's onsets as the take will move there: decoded
        in the take's context (the half-overlapping decoding windows around it, blended, as
        :meth:`Decoder.decode` does for the whole take) and scored over its window's frames, when
        every token that decoding reads outside the sample is already decided (a generation's
        second pass, every reroll). Else (a generation's first pass, whose neighbours are not
        sampled yet) its window is decoded alone and scored on its free slots' frames, two wider
        on each side. Scoring in context raised the held-out beat gain at 4 choices from 0.011 to
        0.021 (model card). Deterministic given the tokens and the audio, so a local reroll
        chooses as the whole take's reroll does. ``cancelled`` is polled between windows (a chunk
        of 256 rows takes tenths of a second to score).
        """
        k, n, wc = codes.shape[:3]
        t, d = self.decoder.window_slots, self.decoder.depth
        total = plan.num_slots * SLOT_FRAMES
        onsets = self.onsets.of(wav)
        scores = np.zeros((k, n, wc))
        for j, s in enumerate(starts):  # one window at a time: its k x n samples
            stop_if(cancelled)
            frames = (s * SLOT_FRAMES, min(total, (s + t) * SLOT_FRAMES))  # the window's model frames
            r0, r1 = self.decoder.reads(plan, frames)
            known = np.concatenate([tokens[:, r0:s], tokens[:, s + run:r1]], 1)  # the context, outside the sample
            in_context = bool((known >= 0).all())
            if in_context:
                ctx = np.repeat(tokens[:, None, r0:r1], n, axis=1)  # (K, n, L, D)
                # ``run`` is the chunk's: near the clip's end it reaches past what this window reads.
                ctx[:, :, s - r0:s - r0 + run] = codes[:, :, j, :r1 - s]
                q = self.decoder.decode(ctx.reshape(k * n, r1 - r0, d), plan, frames, first_slot=r0)
            else:  # decoded alone, as a clip of one window: the sample, then the locked slots after ``run``
                rest = np.broadcast_to(tokens[:, None, s + run:s + t], (k, n, t - run, d))
                alone = np.concatenate([codes[:, :, j], rest], 2).reshape(k * n, t, d)  # (kn, t, D)
                q = self.decoder.decode(alone, plan_windows(t, t), (0, frames[1] - frames[0]))
            # The take's speech dynamics, as the take's decoding applies them (they set which minima
            # pass the beat threshold in quiet stretches), then the body on a resting root.
            q = self.decoder.with_speech_dynamics(q, wav, total, frames, gain)
            local = np.empty((k * n, q.shape[1], 22, 3, 3), np.float32)  # root + body: the joints beats use
            local[:, :, 0] = np.eye(3, dtype=np.float32)
            local[:, :, 1:] = quat_to_matrix(q)
            if in_context:  # the window's frames, which the sample moves (the decoder spreads it)
                span = (0, q.shape[1])
            else:  # its free slots' frames, two wider each side: the frames it decides
                slots = np.flatnonzero(free[s:s + run])
                span = (max(0, int(slots[0]) * SLOT_FRAMES - 2), min(q.shape[1], (int(slots[-1]) + 1) * SLOT_FRAMES + 2))
            scores[:, :, j] = beat_scores(forward_kinematics(local), MODEL_FPS, onsets - s * SLOT_SECONDS,
                                          span).reshape(k, n)
        return scores.argmax(1)

"""Listening evaluation: does the motion follow the speech it was generated for?

Independent of training losses, on any speech the user gives (``speech-gestures evaluate-listening``).
For each clip and model it generates K takes at 20 fps and measures:

- ``silence_ratio``: several 2.4 s stretches of the audio set to zero (and their words removed, as a
  speaker who stops talking says nothing), generated with the same seed: arm speed inside the
  stretches over arm speed in the same stretches of the unsilenced run (a listening model calms
  down: < 1; wanted <= 0.8);
- ``speech_pause_ratio``: arm speed inside words over arm speed in pauses of at least 0.4 s (from
  the word timings; BEAT2 scott 1.21, talk-show speakers 1.5-3);
- ``beat_gain``: beat consistency (sigma 0.1 s) with the take's own audio minus with another clip's
  audio (about +0.02 for real motion);
- ``seam_ratio``: a stride-free periodic hitch score: the worst stride (1.6-4 s) and phase of arm
  angular acceleration within 0.15 s of phase + k * stride, over the same for block-shuffled
  surrogates (a hitch every 2.8 s shows as > 1; real motion about 1);
- ``arm_speed_ratio``, ``jitter_ratio``, ``finger_speed_ratio``: against a real motion file
  (jitter = mean arm jerk; fingers = mean angular speed of SMPL-X joints 25-54);
- ``diversity``: mean distance between the joint positions of different takes (metres).

Arm = shoulders, elbows and wrists (SMPL-X 16-21). Everything is numpy; only generation uses torch.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ...errors import InputError
from ...sampling_settings import SamplingSettings
from ..speech.audio import SAMPLE_RATE, load_audio
from .metrics import ARM_JOINTS, beat_consistency
from ..motion.clip import load_motion, resample_motion
from ..motion.rotations import aa_to_quat, quat_conjugate, quat_mul
from ..motion.skeleton import joint_positions
from ..speech.transcript import load_transcript
from ..motion.windows import MODEL_FPS
from ..speech.words import Word

log = logging.getLogger(__name__)

SILENCE_S = 2.4          # length of each silenced stretch
PAUSE_MIN_S = 0.4        # shortest gap between words that counts as a pause
SEAM_HALF_WIDTH_S = 0.15  # "near a join": within this of a window join
BEAT_SIGMA_S = 0.1
FINGER_JOINTS = tuple(range(25, 55))
# The "wanted" column of the listening issue: what a take must reach on held-out speech.
WANTED = {"silence_ratio": ("<=", 0.8), "speech_pause_ratio": (">=", 1.2), "beat_gain": (">=", 0.02),
          "seam_ratio": ("<=", 1.1), "finger_speed_ratio": (">=", 0.3), "arm_speed_ratio": ("in", (0.7, 1.3)),
          "jitter_ratio": ("<=", 1.3)}


@dataclass(frozen=True)
class Clip:
    """One recording to evaluate: 16 kHz audio and timed words."""

    name: str
    wav: np.ndarray
    words: list[Word]

    @property
    def duration(self) -> float:
        return len(self.wav) / SAMPLE_RATE


def load_clip(audio: str | Path, transcript: str | Path | None = None) -> Clip:
    """A clip from an audio file and its transcript (default: a TextGrid beside it, if any)."""
    audio = Path(audio)
    wav = load_audio(audio)
    if transcript is None:
        beside = audio.with_suffix(".TextGrid")
        transcript = beside if beside.is_file() else None
    words = load_transcript(transcript, wav=wav) if transcript else []
    return Clip(audio.stem, wav, words)


# ==== motion measures (numpy) =====================================================================

def arm_speed(joints: np.ndarray, fps: float) -> np.ndarray:
    """(N, J, 3) joint positions -> (N - 1,) mean speed of the arm joints between frames (m/s)."""
    d = np.linalg.norm(np.diff(joints[:, list(ARM_JOINTS)], axis=0), axis=-1)  # (N-1, 6)
    return d.mean(axis=1) * fps


def arm_jitter(joints: np.ndarray, fps: float) -> float:
    """Mean magnitude of the arm joints' jerk (third derivative of position, m/s^3)."""
    j3 = np.diff(joints[:, list(ARM_JOINTS)], n=3, axis=0) * fps ** 3  # (N-3, 6, 3)
    return float(np.linalg.norm(j3, axis=-1).mean())


def angular_speed(poses_aa: np.ndarray, fps: float, joints: Sequence[int]) -> np.ndarray:
    """(N, 55, 3) axis-angle poses -> (N - 1, len(joints)) local angular speed (rad/s)."""
    q = aa_to_quat(np.asarray(poses_aa, np.float64)[:, list(joints)])  # (N, J, 4)
    rel = quat_mul(quat_conjugate(q[:-1]), q[1:])  # rotation from one frame to the next
    return 2.0 * np.arccos(np.clip(np.abs(rel[..., 0]), 0.0, 1.0)) * fps


def arm_angular_acceleration(poses_aa: np.ndarray, fps: float) -> np.ndarray:
    """(N, 55, 3) -> (N - 2,) mean over arm joints of |d(angular speed)/dt| (rad/s^2)."""
    w = angular_speed(poses_aa, fps, ARM_JOINTS)  # (N-1, 6)
    return np.abs(np.diff(w, axis=0)).mean(axis=1) * fps


def _mask(times: np.ndarray, spans: Iterable[tuple[float, float]]) -> np.ndarray:
    m = np.zeros(len(times), bool)
    for a, b in spans:
        m |= (times >= a) & (times < b)
    return m


def pauses(words: Sequence[Word], duration: float, min_s: float = PAUSE_MIN_S) -> list[tuple[float, float]]:
    """Gaps of at least ``min_s`` with no word (before the first, between, after the last)."""
    edges = sorted((w.start, w.end) for w in words)
    gaps, t = [], 0.0
    for a, b in edges:
        if a - t >= min_s:
            gaps.append((t, a))
        t = max(t, b)
    if duration - t >= min_s:
        gaps.append((t, duration))
    return gaps


def silence_stretches(duration: float, count: int = 3, length: float = SILENCE_S) -> list[tuple[float, float]]:
    """``count`` stretches of ``length`` seconds spread evenly over the clip, 1 s from its ends."""
    usable = duration - 2.0
    count = min(count, int(usable // (2 * length)))
    if count < 1:
        raise InputError(f"The clip is {duration:.1f} s long; the silence test needs at least "
                         f"{2 * length + 2:.1f} s.", "Evaluate on longer recordings (10 s or more).")
    step = usable / count
    return [(1.0 + i * step + (step - length) / 2, 1.0 + i * step + (step + length) / 2) for i in range(count)]


def seam_ratio(poses_aa: np.ndarray | Sequence[np.ndarray], fps: float, half_width: float = SEAM_HALF_WIDTH_S,
               strides: Sequence[float] = tuple(np.arange(1.6, 4.01, 0.2)), surrogates: int = 24,
               block_s: float = 1.0, seed: int = 0) -> float:
    """Stride-free periodic hitch score of the arm angular acceleration (1 = none).

    For every stride P (default 1.6-4 s, which holds any window stride) and phase, the mean
    acceleration within ``half_width`` of the times phase + k P over the clip's mean; the worst
    (largest) of these, divided by the same worst score of surrogates whose 1 s blocks are shuffled
    (same local statistics, no long-range period). A hitch every 2.8 s gives > 1 whatever the
    window plan; real motion about 1. ``poses_aa`` may be several takes of one clip (a list of
    (N, 55, 3)): their accelerations are averaged first, as the takes share their window plan.
    """
    takes = [poses_aa] if isinstance(poses_aa, np.ndarray) else list(poses_aa)
    acc = np.mean([arm_angular_acceleration(p, fps) for p in takes], axis=0)  # (N-2,)
    t = (np.arange(len(acc)) + 1) / fps

    def worst(a: np.ndarray) -> float:
        best = 0.0
        for period in strides:
            if period * 2 > t[-1]:
                continue
            for phase in np.arange(0.0, period, 0.1):
                d = np.abs(((t - phase + period / 2) % period) - period / 2)
                near = d <= half_width
                best = max(best, float(a[near].mean()))
        return best / max(float(a.mean()), 1e-9)

    score = worst(acc)
    if score == 0.0:
        return float("nan")
    rng = np.random.default_rng(seed)
    block = max(1, int(round(block_s * fps)))
    blocks = [acc[i:i + block] for i in range(0, len(acc), block)]
    sur = [worst(np.concatenate([blocks[j] for j in rng.permutation(len(blocks))])) for _ in range(surrogates)]
    return float(score / np.mean(sur))


def speech_pause_ratio(joints: np.ndarray, fps: float, words: Sequence[Word], duration: float) -> float:
    """Arm speed (positions, :func:`arm_speed`) inside words over in pauses (:func:`words_over_pauses`)."""
    return words_over_pauses(arm_speed(joints, fps), fps, words, duration)


def words_over_pauses(speed: np.ndarray, fps: float, words: Sequence[Word], duration: float) -> float:
    """Mean of a per-step ``speed`` (N - 1,) (frame i to i + 1, at ``fps``) inside words over its
    mean in pauses of PAUSE_MIN_S or more (:func:`pauses`); nan without either."""
    t = (np.arange(len(speed)) + 0.5) / fps
    spoken = _mask(t, [(w.start, w.end) for w in words])
    quiet = _mask(t, pauses(words, duration))
    if not spoken.any() or not quiet.any():
        return float("nan")
    return float(speed[spoken].mean() / max(speed[quiet].mean(), 1e-9))


# ==== generation and the table ====================================================================

def _take_motion(takes, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Take ``k`` of a GeneratedMotion -> (poses (N, 55, 3) with its fingers, joints (N, 55, 3))."""
    poses = takes.motion(k).poses
    return poses, joint_positions(poses)


def _real_reference(real: str | Path) -> dict:
    m = resample_motion(load_motion(real), MODEL_FPS)
    joints = joint_positions(m.poses)
    return {"arm_speed": float(arm_speed(joints, MODEL_FPS).mean()), "jitter": arm_jitter(joints, MODEL_FPS),
            "finger_speed": float(angular_speed(m.poses, MODEL_FPS, FINGER_JOINTS).mean()),
            "poses": m.poses}


def evaluate_clip(gen, clip: Clip, other: Clip, real: dict, settings: SamplingSettings,
                  guidance: float | None = None) -> dict:
    """The listening measures of one clip (mean over ``settings.candidates`` takes)."""
    if guidance is not None:
        settings = settings.replace(guidance=guidance)
    takes = gen.generate(clip.wav, clip.words, settings, fps=MODEL_FPS)
    stretches = silence_stretches(clip.duration)
    silenced_wav = clip.wav.copy()
    for a, b in stretches:
        silenced_wav[int(a * SAMPLE_RATE):int(b * SAMPLE_RATE)] = 0.0
    silenced_words = [w for w in clip.words if not any(w.end > a and w.start < b for a, b in stretches)]
    quiet = gen.generate(silenced_wav, silenced_words, settings, fps=MODEL_FPS)
    other_wav = np.resize(other.wav, len(clip.wav))  # another clip's speech, repeated to this length
    rows = []
    all_joints, all_poses = [], []
    for k in range(settings.candidates):
        poses, joints = _take_motion(takes, k)
        _qp, quiet_joints = _take_motion(quiet, k)
        all_joints.append(joints)
        all_poses.append(poses)
        speed, quiet_speed = arm_speed(joints, MODEL_FPS), arm_speed(quiet_joints, MODEL_FPS)
        t = (np.arange(len(speed)) + 0.5) / MODEL_FPS
        inside = _mask(t, stretches)
        rows.append({
            "silence_ratio": float(quiet_speed[inside].mean() / max(speed[inside].mean(), 1e-9)),
            "speech_pause_ratio": speech_pause_ratio(joints, MODEL_FPS, clip.words, clip.duration),
            "beat_gain": beat_consistency(joints, clip.wav, MODEL_FPS, sigma=BEAT_SIGMA_S)
            - beat_consistency(joints, other_wav, MODEL_FPS, sigma=BEAT_SIGMA_S),
            "arm_speed_ratio": float(speed.mean() / real["arm_speed"]),
            "jitter_ratio": arm_jitter(joints, MODEL_FPS) / real["jitter"],
            "finger_speed_ratio": float(angular_speed(poses, MODEL_FPS, FINGER_JOINTS).mean() / real["finger_speed"]),
        })
    result = {key: float(np.nanmean([r[key] for r in rows])) for key in rows[0]}
    result["seam_ratio"] = seam_ratio(all_poses, MODEL_FPS)
    pairs = [(a, b) for a in range(len(all_joints)) for b in range(a + 1, len(all_joints))]
    result["diversity"] = float(np.mean([np.abs(all_joints[a] - all_joints[b]).mean() for a, b in pairs])) \
        if pairs else 0.0
    result["duration_s"] = round(clip.duration, 2)
    return result


def evaluate_listening(model_dir: str | Path | None, clips: Sequence[Clip], real_motion: str | Path,
                       settings: SamplingSettings = SamplingSettings(candidates=3),
                       guidance: float | None = None) -> dict:
    """The listening table of a model on ``clips`` (at least two: each is the others' "other clip")."""
    from ..generation.generator import Generator  # torch only here, so the measures import light

    if len(clips) < 2:
        raise InputError("The listening evaluation needs at least two recordings (beats are compared with "
                         "another clip's audio).", "Pass two or more --audio files.")
    gen = Generator(model_dir)
    real = _real_reference(real_motion)
    per_clip = {}
    for i, clip in enumerate(clips):
        per_clip[clip.name] = evaluate_clip(gen, clip, clips[(i + 1) % len(clips)], real, settings, guidance)
    keys = [k for k in next(iter(per_clip.values())) if k != "duration_s"]
    mean = {k: float(np.nanmean([c[k] for c in per_clip.values()])) for k in keys}
    # The same measures on the real motion itself, as a reference row (its own audio is not known
    # here, so only the motion-only measures).
    reference = {"seam_ratio": seam_ratio(real["poses"], MODEL_FPS),
                 "arm_speed_ratio": 1.0, "jitter_ratio": 1.0, "finger_speed_ratio": 1.0,
                 "arm_speed_m_s": real["arm_speed"], "real_frames": int(len(real["poses"]))}
    return {"model": gen.id, "settings": settings.to_dict(), "guidance": guidance, "clips": per_clip,
            "mean": mean, "real_motion": str(real_motion), "real_reference": reference,
            "wanted": {k: list(v) if isinstance(v, tuple) else v for k, v in WANTED.items()}}


def meets(key: str, value: float) -> bool:
    """Whether ``value`` meets the wanted column for ``key`` (True for keys without a target)."""
    if key not in WANTED or not np.isfinite(value):
        return key not in WANTED
    op, target = WANTED[key]
    if op == "<=":
        return value <= target
    if op == ">=":
        return value >= target
    return target[0] <= value <= target[1]


def format_listening(result: dict) -> str:
    """A plain-text table: one row per clip and the mean, one column per measure."""
    keys = list(result["mean"])
    width = max(len(n) for n in [*result["clips"], "mean"]) + 2
    head = "clip".ljust(width) + "".join(k.rjust(20) for k in keys)
    lines = [f"model {result['model']}  (guidance {result['guidance']}, {result['settings']})", head]
    for name, row in [*result["clips"].items(), ("mean", result["mean"])]:
        lines.append(name.ljust(width) + "".join(f"{row[k]:20.3f}" for k in keys))
    lines.append("wanted".ljust(width) + "".join(
        (f"{WANTED[k][0]} {WANTED[k][1]}" if k in WANTED else "").rjust(20) for k in keys))
    lines.append("met".ljust(width) + "".join(
        (("yes" if meets(k, result["mean"][k]) else "NO") if k in WANTED else "").rjust(20) for k in keys))
    return "\n".join(lines)

"""Coupling measures (core/evaluation/coupling.py): motion that follows its speech scores above
zero, the same motion against other speech about zero, and real mocap is read as real."""

from __future__ import annotations

import numpy as np
import pytest

from speech_gestures.core.evaluation.coupling import coupling, hit_rate, wrist_jerk
from speech_gestures.core.speech.audio import SAMPLE_RATE
from speech_gestures.core.speech.words import Word

FPS = 30.0


def _speech_and_motion(seconds: float, seed: int, follow: bool):
    """Words at random times, a waveform loud inside them, and poses whose elbows swing once per
    word starting at its start (``follow``) or at unrelated times."""
    rng = np.random.default_rng(seed)
    starts = np.sort(rng.uniform(0.5, seconds - 1.0, int(seconds / 1.2)))
    words = [Word(f"w{i}", float(s), float(s) + 0.35) for i, s in enumerate(starts)]
    wav = rng.normal(0, 1e-3, int(seconds * SAMPLE_RATE)).astype(np.float32)
    for w in words:
        a, b = int(w.start * SAMPLE_RATE), int(w.end * SAMPLE_RATE)
        wav[a:b] += rng.normal(0, 0.2, b - a).astype(np.float32)
    n = int(seconds * FPS)
    t = np.arange(n) / FPS
    events = starts if follow else np.sort(rng.uniform(0.5, seconds - 1.0, len(starts)))
    swing = np.zeros(n)
    for s in events:  # a 0.4 s raised-cosine swing of the forearm
        inside = (t >= s) & (t < s + 0.4)
        swing[inside] += 0.5 * (1 - np.cos(2 * np.pi * (t[inside] - s) / 0.4))
    poses = np.zeros((n, 55, 3))
    poses[:, 18, 1] = -0.8 * swing  # left elbow
    poses[:, 19, 1] = 0.8 * swing   # right elbow
    return poses, wav, words


def test_motion_that_follows_its_words_scores_above_motion_that_does_not():
    def score(seed: int, follow: bool) -> dict:
        poses, wav, words = _speech_and_motion(40.0, seed, follow)
        return coupling(poses, FPS, wav, words)

    follows = [score(s, True) for s in range(3)]
    ignores = [score(s, False) for s in range(3)]
    for key in ("word_wrist_gain@0.2", "word_hand_gain@0.2", "envelope_coupling"):
        a, b = np.mean([f[key] for f in follows]), np.mean([f[key] for f in ignores])
        assert a > 0.1 and a > b + 0.1, (key, a, b)
        assert abs(b) < 0.15, (key, b)
    # Motion only inside words: faster in words than in pauses.
    assert np.mean([f["words_pause_speed"] for f in follows]) > 2.0


def test_hit_rate_and_jerk():
    assert hit_rate(np.array([1.0, 2.0, 3.0]), np.array([1.05, 2.5]), 0.1) == pytest.approx(1 / 3)
    assert hit_rate(np.array([1.0]), np.array([]), 0.1) == 0.0
    still = np.zeros((30, 55, 3))
    assert wrist_jerk(still, FPS) == 0.0
    # A constant-speed wrist has no jerk; a wrist that jumps has.
    moving = np.cumsum(np.full((30, 55, 3), 0.01), axis=0)
    assert wrist_jerk(moving, FPS) < 1e-6
    moving[15] += 0.05
    assert wrist_jerk(moving, FPS) > 100


def test_real_mocap_against_its_own_speech(shared_data):
    from speech_gestures.core.motion.clip import load_motion, resample_motion
    from speech_gestures.core.speech.audio import load_audio
    from speech_gestures.core.speech.transcript import load_transcript

    beat2 = shared_data / "beat2"
    wav = load_audio(beat2 / "2_scott_0_1_1.wav")
    words = load_transcript(beat2 / "2_scott_0_1_1.TextGrid", wav)
    motion = resample_motion(load_motion(beat2 / "2_scott_0_1_1.npz"), FPS)
    s = coupling(motion.poses, FPS, wav, words)
    # Real motion's word starts meet wrist events more often than the shifted speech's do, and its
    # jerk and speed are those of a person (not a still or a shaking pose).
    assert s["word_wrist_gain@0.1"] > 0 and s["word_hand_gain@0.2"] > 0
    assert 20 < s["wrist_jerk"] < 200 and 0.1 < s["arm_speed"] < 1.0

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
    # Motion only inside words: faster in words than in pauses, by positions and by arm angles.
    assert np.mean([f["words_pause_speed"] for f in follows]) > 2.0
    assert np.mean([f["words_pause_turn"] for f in follows]) > 2.0


def test_words_pause_turn_counts_turns_that_move_no_joint():
    """A torso that sways all the time (it carries the arms, their own angles still) and straight
    arms that twist about themselves only inside words: the twist moves the arm's joints little,
    so by positions the arms are about as fast in words as in pauses, while by arm angles they are
    clearly faster in words."""
    from speech_gestures.core.motion.skeleton import REST_JOINTS

    poses, wav, words = _speech_and_motion(40.0, 0, True)
    twist = poses[:, 19, 1].copy() / 0.8  # 0..1, a raised cosine at each word start
    t = np.arange(len(poses)) / FPS
    poses[:, 18:20] = 0.0
    poses[:, 9, 1] = 0.3 * np.sin(2 * np.pi * t / 2.0)  # spine 3 turns the shoulders about the body
    poses[:, 20, 0] = 0.05 * np.sin(2 * np.pi * t / 2.0)  # and the wrists turn a little (no position)
    for shoulder, elbow in ((16, 18), (17, 19)):
        axis = REST_JOINTS[elbow] - REST_JOINTS[shoulder]
        poses[:, shoulder] = 0.8 * twist[:, None] * axis / np.linalg.norm(axis)
    s = coupling(poses, FPS, wav, words)
    assert s["words_pause_speed"] < 1.3 and s["words_pause_turn"] > 1.8, (s["words_pause_speed"], s["words_pause_turn"])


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
    # A real speaker keeps moving in pauses: words/pauses near 1 by positions, 1.2 by arm angles.
    assert 0.9 < s["words_pause_speed"] < 1.15 and 1.1 < s["words_pause_turn"] < 1.3


def _accented_speech_and_motion(seconds: float, seed: int, follow: bool):
    """A voiced tone (120 Hz, harmonics) in phrases, with accents at random times where its pitch
    rises 3 semitones and its level 12 dB for about 0.15 s, and elbows that swing so the hands are
    fastest at each accent (``follow``) or at unrelated times."""
    rng = np.random.default_rng(seed)
    sr = SAMPLE_RATE
    t = np.arange(int(seconds * sr)) / sr
    grid = np.arange(0.8, seconds - 0.8, 1.3)
    accents = grid + rng.uniform(-0.25, 0.25, len(grid))
    accents = accents[(accents % 2.6 > 0.3) & (accents % 2.6 < 1.9)]  # inside the phrases (below)
    bump = sum(np.exp(-0.5 * ((t - a) / 0.06) ** 2) for a in accents)
    f0 = 120.0 * 2.0 ** (3.0 * bump / 12.0)
    phase = 2 * np.pi * np.cumsum(f0) / sr
    tone = sum(np.sin(h * phase) / h for h in range(1, 6))
    voiced = (t % 2.6) < 2.2  # phrases with short pauses (a clip of whole phrases: 2.6 s each)
    wav = (0.05 * (1.0 + 3.0 * bump) * tone * voiced + rng.normal(0, 1e-4, len(t))).astype(np.float32)
    words = [Word(f"w{i}", float(a) - 0.15, float(a) + 0.2) for i, a in enumerate(accents)]
    n = int(seconds * FPS)
    tm = np.arange(n) / FPS
    events = accents if follow else np.sort(rng.uniform(0.5, seconds - 0.5, len(accents)))
    swing = np.zeros(n)
    for a in events:  # a 0.4 s raised-cosine swing whose speed peaks 0.1 s in: start it 0.1 s early
        s = a - 0.1
        inside = (tm >= s) & (tm < s + 0.4)
        swing[inside] += 0.5 * (1 - np.cos(2 * np.pi * (tm[inside] - s) / 0.4))
    poses = np.zeros((n, 55, 3))
    poses[:, 18, 1] = -0.8 * swing
    poses[:, 19, 1] = 0.8 * swing
    return poses, wav, words, accents


def test_prosody_measures_find_the_accents_and_score_motion_that_meets_them():
    from speech_gestures.core.evaluation.coupling import prosody_of

    poses, wav, words, accents = _accented_speech_and_motion(15.6, 0, True)
    tracks = prosody_of(wav)
    for found in (tracks.pitch_accents, tracks.energy_accents):  # every accent found, nothing else
        assert len(found) == len(accents), (found, accents)
        assert np.abs(found - accents).max() < 0.1
    assert tracks.voicing.min() < 0.2 < 0.8 < tracks.voicing.max()  # pauses unvoiced, phrases voiced
    follows = coupling(poses, FPS, wav, words, prosody=True)
    ignores = coupling(_accented_speech_and_motion(15.6, 0, False)[0], FPS, wav, words, prosody=True)
    for key in ("pitch_accent_hand_gain@0.2", "energy_accent_hand_gain@0.2",
                "pitch_accent_wrist_gain@0.2", "energy_accent_wrist_gain@0.2"):
        assert follows[key] > 0.3 and follows[key] > ignores[key] + 0.3, (key, follows[key], ignores[key])
    assert "voicing_coupling" in follows and "pitch_accent_hand_gain@0.2" not in coupling(poses, FPS, wav, words)
    # Voicing: arms that swing through the voiced phrases follow the voicing; arms that swing only
    # in the pauses do not.
    tm = np.arange(len(poses)) / FPS
    scores = {}
    for name, moving in (("phrases", tm % 2.6 < 2.2), ("pauses", tm % 2.6 >= 2.2)):
        swinging = np.zeros_like(poses)
        swinging[:, 18, 1] = -0.5 * np.sin(2 * np.pi * 2.0 * tm) * moving
        swinging[:, 19, 1] = 0.5 * np.sin(2 * np.pi * 2.0 * tm) * moving
        scores[name] = coupling(swinging, FPS, wav, words, prosody=True)["voicing_coupling"]
    assert scores["phrases"] > 0.2 and scores["phrases"] > scores["pauses"] + 0.2, scores

"""Objective metrics (core/evaluation/metrics.py).

Synthetic cases check each definition against a number worked out by hand; the real BEAT2 clip
checks that the numbers behave sensibly on real motion and speech.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from speech_gestures.core.evaluation import metrics as M
from speech_gestures.core.generation.beat_search import EMAGE_UPPER_BODY_JOINTS, audio_beats
from speech_gestures.errors import InputError
from speech_gestures.core.motion.skeleton import REST_JOINTS

log = logging.getLogger(__name__)

SR = 16000
CLIP = "2_scott_0_1_1"


# -- fixtures -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def beat2(shared_data):
    """The real BEAT2 clip: Motion at 30 fps, its (N, 55, 3) joints, the 16 kHz speech and onsets."""
    from speech_gestures.core.speech.audio import load_audio
    from speech_gestures.core.motion.clip import load_motion
    from speech_gestures.core.motion.skeleton import joint_positions

    motion = load_motion(shared_data / "beat2" / f"{CLIP}.npz")
    joints = np.asarray(joint_positions(motion.poses, motion.trans))
    wav = load_audio(shared_data / "beat2" / f"{CLIP}.wav")
    return {"motion": motion, "joints": joints, "wav": wav, "onsets": audio_beats(wav, SR)}


def _click_track(times: np.ndarray, duration: float) -> np.ndarray:
    """(S,) silence with a 10 ms decaying noise burst at each time."""
    rng = np.random.default_rng(1)
    wav = np.zeros(int(duration * SR), np.float32)
    n = int(0.01 * SR)
    burst = (rng.standard_normal(n) * np.exp(-np.arange(n) / (0.002 * SR))).astype(np.float32)
    for t in times:
        i = int(t * SR)
        wav[i:i + n] += 0.5 * burst[: len(wav) - i]
    return wav


def _motion_with_minima(times: np.ndarray, duration: float, fps: float) -> np.ndarray:
    """(N, 55, 3) joints all moving along one circle with speed minima at ``times``.

    Speed = 1 - 0.6 * exp(-dt^2 / (2 * 0.1^2)), dt = distance to the nearest time: minima of 0.4 m/s,
    above the 0.3 x mean-speed threshold, and one minimum per time.
    """
    t = np.arange(int(duration * fps)) / fps
    dt = np.min(np.abs(t[:, None] - np.asarray(times)[None, :]), axis=1)
    speed = 1.0 - 0.6 * np.exp(-dt ** 2 / (2 * 0.1 ** 2))
    radius = 0.3
    theta = np.cumsum(speed) / fps / radius  # arc length / radius
    path = np.stack([radius * np.cos(theta), radius * np.sin(theta), np.zeros_like(theta)], -1)
    return REST_JOINTS[None].astype(np.float64) + path[:, None, :]


# -- Frechet distance -----------------------------------------------------------------------------


def test_frechet_distance_identity_shift_symmetry():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((20000, 6))
    assert M.frechet_distance(x, x) == pytest.approx(0.0, abs=1e-6)
    shift = np.array([0.5, -1.0, 0.0, 2.0, 0.0, 0.0])
    # same covariance, mean moved: d^2 = |shift|^2 exactly
    assert M.frechet_distance(x, x + shift) == pytest.approx(float(shift @ shift), rel=1e-4)
    # independent samples of N(0, I) and N(shift, I): |shift|^2 up to sampling error
    y = rng.standard_normal((20000, 6)) + shift
    assert M.frechet_distance(x, y) == pytest.approx(float(shift @ shift), abs=0.15)
    assert M.frechet_distance(x, y) == pytest.approx(M.frechet_distance(y, x), rel=1e-6)
    # scale only: S vs 4 S -> Tr(S + 4S - 2 * 2S) = Tr(S)
    assert M.frechet_distance(x, 2 * x) == pytest.approx(np.trace(np.cov(x, rowvar=False)), rel=1e-4)


def test_frechet_distance_few_samples_is_finite():
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((5, 32)), rng.standard_normal((7, 32))  # M < C: singular covariances
    d = M.frechet_distance(a, b)
    assert np.isfinite(d) and d > 0
    assert M.frechet_distance(a, a) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(InputError):
        M.frechet_distance(a[:1], b)
    with pytest.raises(InputError):
        M.frechet_distance(a, b[:, :3])


# -- speeds ---------------------------------------------------------------------------------------


def test_joint_speed_constant_velocity():
    fps = 30.0
    v = np.array([0.3, 0.0, 0.4])  # 0.5 m/s
    joints = REST_JOINTS[None] + (np.arange(10)[:, None, None] / fps) * v  # (10, 55, 3)
    s = M.joint_speed(joints, fps)
    assert s.shape == (9, 55)
    np.testing.assert_allclose(s, 0.5, rtol=1e-5)
    assert M.mean_wrist_speed(joints, fps) == pytest.approx(0.5, rel=1e-5)
    # half the displacement per frame at the same rate -> half the speed
    assert M.wrist_speed_ratio(REST_JOINTS[None] + (joints - REST_JOINTS[None]) * 0.5, joints, fps) == \
        pytest.approx(0.5, rel=1e-5)
    with pytest.raises(InputError):
        M.joint_speed(joints[:, :, :2], fps)


def test_real_wrist_speed_is_plausible(beat2):
    v = M.mean_wrist_speed(beat2["joints"], beat2["motion"].fps)
    log.info("BEAT2 %s mean wrist speed: %.3f m/s", CLIP, v)
    assert 0.05 < v < 2.0
    # the same motion resampled to the model rate moves at (nearly) the same speed in m/s
    from speech_gestures.core.motion.clip import resample_motion
    from speech_gestures.core.motion.skeleton import joint_positions

    m20 = resample_motion(beat2["motion"], 20.0)
    v20 = M.mean_wrist_speed(np.asarray(joint_positions(m20.poses, m20.trans)), 20.0)
    assert v20 == pytest.approx(v, rel=0.15)
    assert v20 < v  # coarser sampling cuts corners of the path


# -- beat consistency -----------------------------------------------------------------------------


def test_beat_alignment_score_definition():
    audio = np.array([1.0, 2.0, 3.0])
    assert M.beat_alignment_score(audio, audio, 0.3) == pytest.approx(1.0)
    # nearest motion beat 0.3 s from every audio beat -> exp(-0.5)
    assert M.beat_alignment_score(audio, audio + 0.3, 0.3) == pytest.approx(np.exp(-0.5))
    # mean runs over AUDIO beats: one extra motion beat far away changes nothing
    assert M.beat_alignment_score(audio, np.r_[audio, 10.0], 0.3) == pytest.approx(1.0)
    assert M.beat_alignment_score(audio, np.array([]), 0.3) == 0.0


def test_beat_consistency_synthetic_click_track():
    fps, duration = 30.0, 20.0
    rng = np.random.default_rng(0)
    clicks = 1.0 + np.cumsum(rng.uniform(1.0, 1.6, 12))
    clicks = clicks[clicks < duration - 1.0]
    wav = _click_track(clicks, duration)
    onsets = audio_beats(wav, SR)
    # onset detection finds every click and nothing else. (At 16 kHz librosa's default peak-picking
    # windows round to 0 frames, so one click may give onsets in two adjacent 32 ms frames; EMAGE
    # calls it the same way, so we keep that.)
    dist = np.abs(onsets[:, None] - clicks[None, :])
    assert dist.min(axis=0).max() < 0.05 and dist.min(axis=1).max() < 0.05

    aligned = M.beat_consistency(_motion_with_minima(clicks, duration, fps), wav, fps, SR)
    shifted = M.beat_consistency(_motion_with_minima(clicks + 0.5, duration, fps), wav, fps, SR)
    log.info("synthetic BC aligned %.3f, minima shifted by 0.5 s %.3f", aligned, shifted)
    assert aligned > 0.9
    assert shifted < 0.5
    assert aligned > shifted + 0.4
    # precomputed onsets give the same number
    same = M.beat_consistency(_motion_with_minima(clicks, duration, fps), None, fps, SR,
                              audio_times=onsets)
    assert same == pytest.approx(aligned)


def test_beat_consistency_real_beats_shifted(beat2):
    """Real motion against its own speech scores higher than against time-shifted speech.

    The effect is small on this clip (dense speech onsets, ~5.6 per second, make any motion score
    well), so the shifted score is the mean over several shifts of a few seconds.
    """
    joints, fps, onsets = beat2["joints"], beat2["motion"].fps, beat2["onsets"]
    real = M.beat_consistency(joints, None, fps, audio_times=onsets)
    shifts_s = (2.0, 3.0, 4.0, 5.0, -3.0, -5.0)
    shifted = [M.beat_consistency(np.roll(joints, int(s * fps), axis=0), None, fps, audio_times=onsets)
               for s in shifts_s]
    log.info("BEAT2 %s BC real %.4f; shifted %s -> mean %.4f", CLIP, real,
             ", ".join(f"{s:+.0f}s {b:.4f}" for s, b in zip(shifts_s, shifted)), np.mean(shifted))
    assert 0.0 < real < 1.0
    assert real > np.mean(shifted) + 0.01
    assert real > max(shifted)


def test_motion_beats_threshold_ignores_still_joints():
    fps = 30.0
    rng = np.random.default_rng(0)
    still = REST_JOINTS[None] + 1e-4 * rng.standard_normal((90, 55, 3))  # mocap-like jitter at rest
    moving = _motion_with_minima(np.array([1.0, 2.0]), 3.0, fps)
    # against the moving clip's speeds, the jittering rest pose has no beats at all
    ref = M.beat_reference_speed(moving, fps)  # (55,)
    assert ref.shape == (55,) and ref[20] == pytest.approx(0.9, abs=0.1)
    beats = M.motion_beats(still, fps, reference_speed=ref)
    assert all(len(b) == 0 for b in beats)
    beats = M.motion_beats(moving, fps)
    assert len(beats) == len(EMAGE_UPPER_BODY_JOINTS)
    np.testing.assert_allclose(beats[0], [1.0, 2.0], atol=1.5 / fps)


# -- diversity, L1, codebook usage ----------------------------------------------------------------


def test_diversity_static_zero_and_grows_with_noise():
    rng = np.random.default_rng(0)
    static = np.tile(REST_JOINTS.reshape(1, -1), (640, 1))  # (640, 165)
    assert M.diversity(static, 64) == 0.0
    small = M.diversity(static + 0.01 * rng.standard_normal(static.shape), 64)
    large = M.diversity(static + 0.1 * rng.standard_normal(static.shape), 64)
    assert 0 < small < large
    # i.i.d. N(0, s^2) elements: E|a - b| = 2 s / sqrt(pi)
    assert large == pytest.approx(2 * 0.1 / np.sqrt(np.pi), rel=0.02)
    # (N, J, 3) input is flattened per frame; a subset of segments gives a close estimate
    assert M.diversity(static.reshape(640, 55, 3), 64) == 0.0
    noisy = rng.standard_normal((64 * 40, 8))
    assert M.diversity(noisy, 64, max_segments=10) == pytest.approx(M.diversity(noisy, 64), rel=0.05)
    with pytest.raises(InputError):
        M.diversity(static[:100], 64)


def test_diversity_real_motion_beats_static(beat2):
    joints = beat2["joints"].reshape(beat2["joints"].shape[0], -1)
    real = M.diversity(joints, 64)
    frozen = M.diversity(np.repeat(joints[:1], joints.shape[0], axis=0), 64)
    log.info("BEAT2 %s diversity of joint positions (64-frame segments): %.4f m", CLIP, real)
    assert frozen == 0.0 and real > 0.01


def test_reconstruction_l1():
    a = np.zeros((2, 4, 3))
    assert M.reconstruction_l1(a, a) == 0.0
    b = a.copy()
    b[0, 0, 0] = 2.4  # one element of 24
    assert M.reconstruction_l1(a, b) == pytest.approx(0.1)
    with pytest.raises(InputError):
        M.reconstruction_l1(a, b[:1])


def test_codebook_usage_and_perplexity():
    n = 8
    # depth 0 uses all 8 codes uniformly, depth 1 only code 3
    codes = np.stack([np.arange(64) % n, np.full(64, 3)], axis=1)  # (64, 2)
    usage, perplexity = M.codebook_usage(codes, n)
    np.testing.assert_allclose(usage, [1.0, 1 / 8])
    np.testing.assert_allclose(perplexity, [8.0, 1.0])
    # two codes with 3:1 frequencies -> exp(entropy)
    usage, perplexity = M.codebook_usage(np.array([[0], [0], [0], [1]]), n)
    h = -(0.75 * np.log(0.75) + 0.25 * np.log(0.25))
    assert usage[0] == pytest.approx(2 / 8) and perplexity[0] == pytest.approx(np.exp(h))
    # (B, T, D) codes as RQVAE.encode returns them are flattened
    usage3, _ = M.codebook_usage(codes.reshape(4, 16, 2), n)
    np.testing.assert_allclose(usage3, [1.0, 1 / 8])
    with pytest.raises(InputError):
        M.codebook_usage(codes, 4)


def test_metrics_module_does_not_import_torch():
    import subprocess
    import sys

    code = ("import sys, speech_gestures.core.evaluation.metrics as m; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr

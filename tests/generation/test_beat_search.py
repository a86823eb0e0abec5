"""Beat-aware sampling (core/generation/beat_search.py): the score prefers beats on onsets, the onsets are found once
per recording, and the choice is part of generation (seeded, local in rerolls, measurably better)."""

from __future__ import annotations

import numpy as np
import pytest

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.generation.beat_search import EMAGE_UPPER_BODY_JOINTS, Onsets, audio_beats, beat_scores

FPS = 20.0


def _swinging(stops: np.ndarray, frames: int = 64) -> np.ndarray:
    """(T, 22, 3) joints whose upper body slows down at each time in ``stops`` (a beat: a speed
    minimum above EMAGE's threshold of 0.3 x the mean speed, as real beats are, not a full stop)."""
    t = np.arange(frames) / FPS
    speed = 0.6 + np.minimum(np.min(np.abs(t[:, None] - stops[None]), axis=1), 0.3)
    x = np.cumsum(speed) / FPS
    j = np.zeros((frames, 22, 3))
    for n, joint in enumerate(EMAGE_UPPER_BODY_JOINTS):
        j[:, joint, 0] = x * (1 + 0.1 * n)
    return j


def test_score_prefers_beats_on_the_onsets():
    onsets = np.array([0.5, 1.0, 1.6, 2.3, 2.8])
    on = _swinging(onsets)
    off = _swinging(onsets + 0.22)  # the same motion, beats a quarter second late
    scores = beat_scores(np.stack([off, on]), FPS, onsets, (0, 64))
    assert scores[1] > scores[0] + 1.0, scores
    # Only the onsets inside the span count: none there, no preference.
    assert np.all(beat_scores(np.stack([off, on]), FPS, onsets, (58, 64)) == 0.0)


def test_many_minima_do_not_win_by_number():
    onsets = np.array([0.5, 1.0, 1.6, 2.3, 2.8])
    aligned = _swinging(onsets)
    jittery = _swinging(np.arange(0.05, 3.2, 0.25))  # a beat every 0.25 s, wherever the onsets are
    scores = beat_scores(np.stack([jittery, aligned]), FPS, onsets, (0, 64))
    assert scores[1] > scores[0], scores


def test_onsets_are_librosa_onsets_found_once_per_recording(shared_data):
    wav = load_audio(shared_data / "beat2" / "2_scott_0_2_2.wav")[: 16000 * 10]
    memo = Onsets()
    first = memo.of(wav)
    np.testing.assert_array_equal(first, audio_beats(wav))
    assert memo.of(wav) is first                 # same array: not detected again
    assert memo.of(wav[:]) is first              # a new view of the same samples (the engine's): neither
    assert memo.of(wav[16000:]) is not first     # another range of the recording: detected for it
    assert memo.of(wav.copy()) is not first      # the same values elsewhere in memory: detected again
    quiet = wav * 0.0
    assert memo.of(quiet).size == 0              # another array: detected again (silence has none)


@pytest.mark.slow
def test_beat_search_lands_more_beats_on_the_speech(shared_data):
    """On held-out BEAT2 speech (30 s of two clips the bundled model never saw), choosing among 4
    samples per window raises the listening beat gain (own audio minus another clip's) over
    sampling once, with the same seed."""
    from speech_gestures.core.generation.generator import Generator
    from speech_gestures.core.evaluation.listening import Clip, _real_reference, evaluate_clip, load_clip
    from speech_gestures.sampling_settings import SamplingSettings

    beat2 = shared_data / "beat2"
    own, other = (load_clip(beat2 / f"2_scott_0_{i}_{i}.wav", beat2 / f"2_scott_0_{i}_{i}.TextGrid") for i in (2, 3))
    own = Clip(own.name, own.wav[: 16000 * 30], [w for w in own.words if w.end <= 30.0])
    real = _real_reference(beat2 / "2_scott_0_1_1.npz")
    gen = Generator(None)
    gains = {n: evaluate_clip(gen, own, other, real,
                              SamplingSettings(candidates=3, seed=0, beat_choices=n))["beat_gain"] for n in (1, 4)}
    gains = {n: evaluate_clip(gen, own, other, real,
                              SamplingSettings(candidates=3, seed=0, beat_choices=n))["beat_gain"] for n in (1, 4)}
    assert gains[4] > gains[1] + 0.005, gains


def test_a_cancel_is_seen_while_the_samples_are_scored(shared_data):
    """Scoring a 256-row chunk takes tenths of a second: the cancel is polled per window there too,
    so the engine stops within the issue's 0.5 s (scripts/bench_cancel.py measures it)."""
    from speech_gestures.core.generation.generator import Generator
    from speech_gestures.core.evaluation.listening import load_clip
    from speech_gestures.errors import CancelledError
    from speech_gestures.sampling_settings import SamplingSettings

    beat2 = shared_data / "beat2"
    clip = load_clip(beat2 / "2_scott_0_2_2.wav", beat2 / "2_scott_0_2_2.TextGrid")
    wav = clip.wav[: 16000 * 20]
    gen = Generator(None)
    polls = {"scoring": 0}
    real = gen.sampler.beats.best

    def scoring(*args, **kwargs):
        polls["scoring"] += 1
        try:
            return real(*args, **kwargs)
        except CancelledError:
            polls["inside"] = True
            raise

    gen.sampler.beats.best = scoring
    with pytest.raises(CancelledError):
        # True from the first poll inside the scorer on: the sampling loop before it never sees it.
        gen.generate(wav, clip.words, SamplingSettings(candidates=2, beat_choices=3),
                     cancelled=lambda: polls["scoring"] > 0)
    assert polls["scoring"] == 1 and polls.get("inside"), polls  # stopped inside the first scoring


def test_vectorised_score_is_the_metrics_beat_consistency():
    """beat_scores (all samples and joints at once) is core.evaluation.metrics' beat consistency of each joint's
    motion_beats, minus the rate-matched chance, summed over the span's onsets."""
    import math

    from speech_gestures.core.generation.beat_search import BEAT_SIGMA_S
    from speech_gestures.core.evaluation.metrics import beat_alignment_score, motion_beats

    rng = np.random.default_rng(3)
    walk = np.cumsum(np.cumsum(rng.normal(size=(6, 64, 22, 3)) * 0.01, axis=1), axis=1)  # smooth paths
    joints = (walk + np.cumsum(rng.normal(size=walk.shape) * 0.01, axis=1)).astype(np.float32)
    onsets = np.sort(rng.uniform(-0.5, 3.6, size=16))
    span = (3, 60)
    chance_per_beat = BEAT_SIGMA_S * math.sqrt(2 * math.pi) / (64 / FPS)
    inside = onsets[(onsets >= span[0] / FPS) & (onsets < span[1] / FPS)]
    want = [inside.size * np.mean([beat_alignment_score(inside, b, BEAT_SIGMA_S) - min(1.0, len(b) * chance_per_beat)
                                   for b in motion_beats(sample, FPS, EMAGE_UPPER_BODY_JOINTS)])
            for sample in joints]
    np.testing.assert_allclose(beat_scores(joints, FPS, onsets, span), want, rtol=0, atol=1e-12)
    assert np.ptp(want) > 0.1  # the samples really differ


def test_a_second_pass_sample_is_scored_as_the_take_moves(shared_data, monkeypatch):
    """A second-pass window's samples are decoded in the take's context: the joints scored for the
    kept sample are the final take's joints over that window (decoded with its neighbours, blended,
    smoothed, with the speech dynamics), not its window decoded alone."""
    from speech_gestures.core.generation import beat_search
    from speech_gestures.core.generation.speech_gain import SpeechGain, apply_speech_dynamics, speech_activity, word_spans
    from speech_gestures.core.generation.generator import Generator
    from speech_gestures.core.evaluation.listening import load_clip
    from speech_gestures.core.motion.rotations import quat_to_matrix
    from speech_gestures.core.motion.skeleton import forward_kinematics
    from speech_gestures.core.motion.windows import (MODEL_FPS, SLOT_FRAMES, SLOT_SECONDS, num_slots_for, plan_windows)
    from speech_gestures.sampling_settings import SamplingSettings

    beat2 = shared_data / "beat2"
    clip = load_clip(beat2 / "2_scott_0_3_3.wav", beat2 / "2_scott_0_3_3.TextGrid")
    wav = clip.wav[: 16000 * 10]
    gen = Generator(None)
    calls = []

    def spy(joints, fps, onsets, span):  # the real scorer; records what it scored
        scores = beat_scores(joints, fps, onsets, span)
        calls.append((joints, onsets, scores))
        return scores

    monkeypatch.setattr(beat_search, "beat_scores", spy)
    k, n = 2, 3
    settings = SamplingSettings(candidates=k, seed=4, beat_choices=n)
    take = gen.generate(wav, clip.words, settings, fps=MODEL_FPS)
    plan = plan_windows(num_slots_for(len(wav) / 16000), gen.window_slots)
    all_onsets = gen.sampler.beats.onsets.of(wav)
    odd = [w for w in plan.passes()[1]]
    assert odd, plan
    checked = 0
    for joints, onsets, scores in calls:
        s = int(round((all_onsets[0] - onsets[0]) / SLOT_SECONDS))
        if plan.starts.index(s) not in odd:
            continue
        frames = (s * SLOT_FRAMES, min(plan.num_slots, s + gen.window_slots) * SLOT_FRAMES)
        q = gen.decoder.decode(take.tokens, plan, frames)  # the final take over the window
        act = speech_activity(wav, plan.num_slots * SLOT_FRAMES, MODEL_FPS, frames=frames, words=word_spans(clip.words))
        q = apply_speech_dynamics(q, gen.decoder.mean_pose, act, SpeechGain(strength=settings.speech_gain).quiet)
        local = np.concatenate([np.broadcast_to(np.eye(3, dtype=np.float32), q.shape[:2] + (1, 3, 3)),
                                quat_to_matrix(q)], axis=2)
        final = forward_kinematics(local)  # (K, F, 22, 3)
        best = scores.reshape(k, n).argmax(1)
        for take_k in range(k):
            np.testing.assert_allclose(joints[take_k * n + best[take_k]], final[take_k], atol=1e-5)
        checked += 1
    assert checked == len(odd), (checked, odd)


def test_audio_beats_in_blocks_equal_librosa_on_the_whole_clip(shared_data):
    """Past one block (60 s) the mel spectrogram is computed in blocks; the onsets stay librosa's."""
    import librosa

    from speech_gestures.core.generation.beat_search import ONSET_BLOCK_S

    wav = np.concatenate([load_audio(shared_data / "beat2" / f"2_scott_0_{i}_{i}.wav") for i in (2, 3)])
    assert len(wav) > 2 * ONSET_BLOCK_S * 16000  # three blocks
    whole = librosa.onset.onset_detect(y=wav, sr=16000, hop_length=512, units="time")
    np.testing.assert_array_equal(audio_beats(wav), whole)

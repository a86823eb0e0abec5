"""Beat-aware sampling (core/beats.py): the score prefers beats on onsets, the onsets are found once
per recording, and the choice is part of generation (seeded, local in rerolls, measurably better)."""

from __future__ import annotations

import numpy as np
import pytest

from speech_gestures.core.audio import load_audio
from speech_gestures.core.beats import Onsets, beat_scores
from speech_gestures.core.metrics import EMAGE_UPPER_BODY_JOINTS, audio_beats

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
    from speech_gestures.core.generate import Generator
    from speech_gestures.core.listening import Clip, _real_reference, evaluate_clip, load_clip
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
    from speech_gestures.core.generate import Generator
    from speech_gestures.core.listening import load_clip
    from speech_gestures.errors import CancelledError
    from speech_gestures.sampling_settings import SamplingSettings

    beat2 = shared_data / "beat2"
    clip = load_clip(beat2 / "2_scott_0_2_2.wav", beat2 / "2_scott_0_2_2.TextGrid")
    wav = clip.wav[: 16000 * 20]
    gen = Generator(None)
    polls = {"scoring": 0}
    real = gen._best_by_beats

    def scoring(*args, **kwargs):
        polls["scoring"] += 1
        try:
            return real(*args, **kwargs)
        except CancelledError:
            polls["inside"] = True
            raise

    gen._best_by_beats = scoring
    with pytest.raises(CancelledError):
        # True from the first poll inside the scorer on: the sampling loop before it never sees it.
        gen.generate(wav, clip.words, SamplingSettings(candidates=2, beat_choices=3),
                     cancelled=lambda: polls["scoring"] > 0)
    assert polls["scoring"] == 1 and polls.get("inside"), polls  # stopped inside the first scoring

"""Token sampling (core/generation/sampling.py): only windows with a free slot are conditioned and
sampled, locked tokens are kept, and a seed gives the same tokens."""

from __future__ import annotations

import numpy as np
import pytest

from speech_gestures.core.generation.generator import Generator
from speech_gestures.core.motion.windows import num_slots_for, plan_windows
from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.sampling_settings import SamplingSettings as S


@pytest.fixture(scope="module")
def gen(tiny_model):
    return Generator(tiny_model)


def test_only_free_slots_are_sampled_and_only_their_windows_conditioned(gen, shared_data, conditioned_windows):
    wav = load_audio(shared_data / "speech" / "acoustic_corpus.wav")
    words = load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")
    plan = plan_windows(num_slots_for(len(wav) / 16000), gen.window_slots)
    take = gen.generate(wav, words, S(candidates=1, seed=0, beat_choices=1), fps=20.0)
    slot = 40
    locked = take.tokens.copy()
    locked[:, slot] = -1
    conditioned = conditioned_windows(gen)
    tokens = gen.sampler.sample(wav, words, plan, S(candidates=1, seed=3, beat_choices=2), locked=locked)
    one_free = list(conditioned)
    conditioned.clear()
    none_free = gen.sampler.sample(wav, words, plan, S(candidates=1, seed=3), locked=take.tokens)
    # One window (holding the slot) conditioned and sampled, though the slot may lie in two windows'
    # overlap: the second pass finds it filled.
    assert len(one_free) == 1 and len(one_free[0]) == 1, one_free
    w = one_free[0][0]
    assert plan.starts[w] <= slot < plan.starts[w] + gen.window_slots
    keep = np.ones(plan.num_slots, bool)
    keep[slot] = False
    np.testing.assert_array_equal(tokens[:, keep], take.tokens[:, keep])
    assert tokens.min() >= 0 and tokens.shape == take.tokens.shape
    # Nothing free: nothing conditioned, the tokens come back as they were.
    assert conditioned == []
    np.testing.assert_array_equal(none_free, take.tokens)
    # The same seed samples the same tokens.
    again = gen.sampler.sample(wav, words, plan, S(candidates=1, seed=3, beat_choices=2), locked=locked)
    np.testing.assert_array_equal(again, tokens)

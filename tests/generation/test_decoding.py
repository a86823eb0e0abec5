"""Decoding (core/generation/decoding.py): the windows a frame range reads, a slice of the slot grid
decoding as the whole take does, chunked span decoding equal to one decode, sign-continuous output."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from speech_gestures.core.generation.decoding import CHUNK_ROWS, SMOOTH_FRAMES, output_quats
from speech_gestures.core.generation.generator import Generator
from speech_gestures.core.generation.speech_gain import SpeechGain, apply_speech_dynamics, speech_activity, word_spans
from speech_gestures.core.motion.clip import output_positions
from speech_gestures.core.motion.rotations import aa_to_quat
from speech_gestures.core.motion.windows import SLOT_FRAMES, plan_windows
from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.sampling_settings import SamplingSettings as S


@pytest.fixture(scope="module")
def gen(tiny_model):
    return Generator(tiny_model)


def test_decode_windows_cover_the_frames_and_their_smoothing_margin(gen):
    plan = plan_windows(150, gen.window_slots)  # 30 s
    total = plan.num_slots * SLOT_FRAMES
    for m0, m1 in ((0, 64), (56, 120), (total - 40, total)):
        dec = gen.decoder.windows_for(plan, m0, m1)
        e0, e1 = dec.frames
        assert (e0, e1) == (max(0, m0 - SMOOTH_FRAMES), min(total, m1 + SMOOTH_FRAMES))
        t = gen.window_slots
        assert dec.plan.stride == t - t // 2  # the decoding windows overlap by half a window
        # Every frame decoded lies in some window, and every window holds some of them.
        covered = set()
        for w in dec.windows:
            a, b = dec.plan.starts[w] * SLOT_FRAMES, (dec.plan.starts[w] + t) * SLOT_FRAMES
            assert a < e1 and b > e0
            covered |= set(range(a, b))
        assert set(range(e0, e1)) <= covered
        assert dec.reads == (dec.plan.starts[dec.windows[0]], min(plan.num_slots, dec.plan.starts[dec.windows[-1]] + t))
        assert gen.decoder.reads(plan, (m0, m1)) == dec.reads
    with pytest.raises(dataclasses.FrozenInstanceError):
        dec.frames = (0, 1)


def test_decoding_a_slice_of_the_slot_grid_gives_the_whole_takes_frames(gen, shared_data):
    """decode() on the slots reads() names gives exactly the frames of decoding the whole take
    (beat search decodes its samples that way), and a slice that misses some of them is refused."""
    wav = load_audio(shared_data / "beat2" / "2_scott_0_2_2.wav")[: 30 * 16000]
    take = gen.generate(wav, [], S(candidates=2, seed=1, beat_choices=1), fps=20.0)
    plan = plan_windows(take.tokens.shape[1], gen.window_slots)
    for frames in ((0, 64), (56, 120), (300, 360), (plan.num_slots * 4 - 40, plan.num_slots * 4)):
        r0, r1 = gen.decoder.reads(plan, frames)
        assert r1 - r0 < plan.num_slots
        whole = gen.decoder.decode(take.tokens, plan, frames)
        np.testing.assert_array_equal(gen.decoder.decode(take.tokens[:, r0:r1], plan, frames, first_slot=r0), whole)
        with pytest.raises(ValueError, match="reads slots"):
            gen.decoder.decode(take.tokens[:, r0 + 1:r1], plan, frames, first_slot=r0 + 1)


def test_chunked_decoding_equals_one_decode_of_the_whole_clip(gen, shared_data):
    wav = load_audio(shared_data / "beat2" / "2_scott_0_1_1.wav")
    words = load_transcript(shared_data / "beat2" / "2_scott_0_1_1.TextGrid")
    k = 5  # 128 s with 5 takes: several decode chunks of CHUNK_ROWS // 5 windows
    for fps in (30.0, 24.0, 10.0):  # below 20 fps a chunk may skip model frames
        takes = gen.generate(wav, words, S(candidates=k, seed=1), fps=fps)
        plan = gen._plan(wav, fps, None, k)[2]
        assert len(plan.starts) > CHUNK_ROWS // k  # more than one decode chunk
        n = takes.num_frames
        m0, m1, pos = output_positions(0, n, fps, plan.num_slots * SLOT_FRAMES)
        m1 = min(plan.num_slots * SLOT_FRAMES, m1 + 1)  # the spline's neighbour past the last position
        activity = speech_activity(wav, plan.num_slots * SLOT_FRAMES, words=word_spans(words))[m0:m1]  # the speech dynamics stage too
        decoded = apply_speech_dynamics(gen.decoder.decode(takes.tokens, plan, (m0, m1)), gen.decoder.mean_pose,
                                        activity, SpeechGain(strength=S().speech_gain).quiet)
        whole = output_quats(decoded, pos)
        np.testing.assert_allclose(takes.quats, whole, atol=2e-5)


def test_output_quats_are_sign_continuous():
    # Decoded rotations come from matrices (w >= 0 per frame); the output must not flip sign between keys.
    rng = np.random.default_rng(1)
    q20 = aa_to_quat(np.cumsum(rng.normal(0, 0.05, (1, 40, 21, 3)), axis=1))
    q20 = q20 * np.where(rng.random((1, 40, 21, 1)) < 0.5, -1.0, 1.0)
    m0, m1, pos = output_positions(0, 59, 30.0, 40)
    assert (m0, m1) == (0, 40)
    out = output_quats(q20, pos)
    assert out.shape == (1, 59, 21, 4)
    assert np.all(np.sum(out[:, 1:] * out[:, :-1], axis=-1) > 0)

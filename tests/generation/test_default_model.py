"""The bundled default model on real speech it was not trained on.

Training used only the motion take 2_scott_0_1_1; these clips (other BEAT2 takes of the speaker, the
MFA corpus recording) are held out. Checked: K distinct, seeded, moving takes whose wrist speed is of
the same order as the real BEAT2 motion, from a TextGrid and from a plain-text transcript.
"""

import numpy as np
import pytest

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.generation.generator import DEFAULT_MODEL, Generator
from speech_gestures.sampling_settings import SamplingSettings as S
from speech_gestures.core.evaluation.metrics import mean_wrist_speed
from speech_gestures.core.motion.clip import load_motion
from speech_gestures.core.motion.skeleton import joint_positions
from speech_gestures.core.speech.transcript import load_transcript


@pytest.fixture(scope="module")
def gen():
    return Generator()  # the bundled default


@pytest.fixture(scope="module")
def real_wrist_speed(shared_data):
    motion = load_motion(shared_data / "beat2" / "2_scott_0_1_1.npz")
    body = motion.poses.copy()
    body[:, 0] = 0.0  # the generated takes have no root motion: compare like with like
    return mean_wrist_speed(joint_positions(body), motion.fps)


def test_default_model_is_bundled_and_small():
    files = {p.name for p in DEFAULT_MODEL.iterdir()}
    assert {"rqvae.safetensors", "prior.safetensors", "rqvae.json", "prior.json", "vocab.json",
            "normalization.json", "MODEL_CARD.md"} <= files
    assert not any(f.endswith(".train.safetensors") for f in files), "optimizer state is not shipped"
    assert sum(p.stat().st_size for p in DEFAULT_MODEL.iterdir()) < 30 * 2**20


@pytest.mark.parametrize("clip,transcript", [
    ("beat2/2_scott_0_3_3.wav", "beat2/2_scott_0_3_3.TextGrid"),
    ("speech/acoustic_corpus.wav", "speech/acoustic_corpus.lab"),  # plain text: aligned timings
])
def test_held_out_speech_gives_distinct_seeded_lively_takes(gen, shared_data, real_wrist_speed, clip, transcript):
    wav = load_audio(shared_data / clip)[: 30 * 16000]
    words = load_transcript(shared_data / transcript, wav=load_audio(shared_data / clip))
    a = gen.generate(wav, words, S(candidates=3, seed=11), fps=30.0)
    b = gen.generate(wav, words, S(candidates=3, seed=11), fps=30.0)
    np.testing.assert_array_equal(a.quats, b.quats)
    speeds = []
    for k in range(3):
        joints = joint_positions(a.motion(k).poses)
        speeds.append(mean_wrist_speed(joints, 30.0))
        for j in range(k):
            assert np.abs(a.quats[k] - a.quats[j]).mean() > 0.005, "takes are near copies"
    ratio = np.array(speeds) / real_wrist_speed
    # Of the same order as the real motion: neither frozen nor jittering.
    assert np.all((ratio > 0.25) & (ratio < 4.0)), ratio

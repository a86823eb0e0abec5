"""Generation with a (tiny, really trained) model: seeded, distinct takes, slot grid, rerolls, CLI."""

import json

import numpy as np
import pytest

from speech_gestures.core.audio import load_audio
from speech_gestures.core.cli import main
from speech_gestures.errors import InputError, ModelError
from speech_gestures.core.generate import Generator
from speech_gestures.core.metrics import mean_wrist_speed
from speech_gestures.core.motion import load_motion
from speech_gestures.core.skeleton import joint_positions
from speech_gestures.core.transcript import load_transcript
from speech_gestures.core.windows import num_slots_for, plan_windows


@pytest.fixture(scope="module")
def gen(tiny_model):
    return Generator(tiny_model)


@pytest.fixture(scope="module")
def speech(shared_data):
    wav = load_audio(shared_data / "speech" / "acoustic_corpus.wav")
    return wav, load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")


def test_takes_cover_the_audio_on_the_slot_grid(gen, speech):
    wav, words = speech
    takes = gen.generate(wav, words, candidates=3, seed=1, fps=24.0)
    duration = len(wav) / 16000
    assert takes.quats.shape == (3, int(np.ceil(duration * 24 - 1e-6)), 21, 4)
    assert takes.tokens.shape == (3, num_slots_for(duration), gen.depth)
    assert np.allclose(np.linalg.norm(takes.quats, axis=-1), 1.0, atol=1e-4)
    assert takes.tokens.min() >= 0 and takes.tokens.max() < gen.vae.cfg.codebook_size


def test_same_seed_same_takes_and_candidates_differ(gen, speech):
    wav, words = speech
    a = gen.generate(wav, words, candidates=3, seed=7, fps=20.0)
    b = gen.generate(wav, words, candidates=3, seed=7, fps=20.0)
    c = gen.generate(wav, words, candidates=3, seed=8, fps=20.0)
    np.testing.assert_array_equal(a.tokens, b.tokens)
    np.testing.assert_array_equal(a.quats, b.quats)
    assert not np.array_equal(a.tokens, c.tokens)
    for i in range(3):
        for j in range(i + 1, 3):
            assert not np.array_equal(a.tokens[i], a.tokens[j])
            assert np.abs(a.quats[i] - a.quats[j]).mean() > 1e-3


def test_takes_move(gen, speech):
    wav, words = speech
    takes = gen.generate(wav, words, candidates=2, seed=0, fps=20.0)
    joints = joint_positions(takes.motion(0).poses)
    assert mean_wrist_speed(joints, 20.0) > 0.01  # metres per second: not a static pose


def test_long_audio_windows_share_their_overlap_tokens(gen, shared_data):
    wav = load_audio(shared_data / "beat2" / "2_scott_0_2_2.wav")
    words = load_transcript(shared_data / "beat2" / "2_scott_0_2_2.TextGrid")
    takes = gen.generate(wav, words, candidates=2, seed=3, fps=30.0)
    plan = plan_windows(num_slots_for(len(wav) / 16000))
    assert len(plan.starts) > 4 and takes.tokens.shape[1] == plan.num_slots
    # Motion is continuous across window joins: no frame-to-frame jump far above the typical step.
    q = takes.quats[0]
    step = np.abs(np.diff(q, axis=0)).max(axis=(1, 2))
    assert step.max() < 10 * np.median(step) + 0.05


def test_reroll_keeps_every_other_slot(gen, speech):
    wav, words = speech
    take = gen.generate(wav, words, candidates=1, seed=0, fps=20.0)
    slots = [5, 6, 40]
    new = gen.reroll(wav, words, take.tokens[0], slots, seed=99, top_k=0, temperature=2.0, fps=20.0)
    keep = np.ones(take.tokens.shape[1], bool)
    keep[slots] = False
    np.testing.assert_array_equal(new.tokens[0][keep], take.tokens[0][keep])
    assert not np.array_equal(new.tokens[0][slots], take.tokens[0][slots])


def test_reroll_rejects_stale_tokens_and_bad_slots(gen, speech):
    wav, words = speech
    take = gen.generate(wav, words, candidates=1, seed=0, fps=20.0)
    with pytest.raises(InputError, match="audio or the model changed"):
        gen.reroll(wav[:16000], words, take.tokens[0], [0], seed=1)
    with pytest.raises(InputError, match="outside this take"):
        gen.reroll(wav, words, take.tokens[0], [10_000], seed=1)


def test_bad_sampling_arguments(gen, speech):
    wav, words = speech
    for kwargs in ({"candidates": 0}, {"top_k": -1}, {"temperature": 0.0}, {"fps": 0.0}):
        with pytest.raises(InputError):
            gen.generate(wav, words, **kwargs)


def test_missing_model_is_a_clear_error(tmp_path):
    with pytest.raises(ModelError, match="No trained model"):
        Generator(tmp_path)


def test_cli_generate_writes_beat2_layout_and_tokens(tiny_model, shared_data, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["generate", "--audio", str(shared_data / "speech" / "acoustic_corpus.wav"),
            "--transcript", str(shared_data / "speech" / "acoustic_corpus.lab"), "--model", str(tiny_model),
            "--candidates", "2", "--seed", "5", "--fps", "30", "--out", str(out)]
    assert main(args) == 0
    m1, m2 = load_motion(out / "candidate_1.npz"), load_motion(out / "candidate_2.npz")
    duration = 26.7
    assert m1.fps == 30 and abs(m1.num_frames / 30 - duration) < 0.2
    assert not np.array_equal(m1.poses, m2.poses)
    raw = np.load(out / "candidate_1.npz", allow_pickle=False)
    assert raw["poses"].shape == (m1.num_frames, 165) and raw["trans"].shape == (m1.num_frames, 3)
    tokens = json.loads((out / "tokens.json").read_text())
    assert tokens["seed"] == 5 and len(tokens["tokens"]["candidate_2"]) == tokens["num_slots"]
    assert "wrote 2 takes" in capsys.readouterr().out


def test_cli_reports_user_errors_without_traceback(tmp_path, capsys):
    code = main(["generate", "--audio", str(tmp_path / "missing.wav"), "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and "Traceback" not in err


def test_empty_audio_and_negative_frame_counts_are_input_errors(gen, speech):
    wav, words = speech
    with pytest.raises(InputError, match="num_frames"):
        gen.generate(wav[:16000], words, candidates=1, num_frames=-3)
    take = gen.generate(wav[:3200], [], candidates=1, seed=0)
    with pytest.raises(InputError, match="empty"):
        gen.reroll(wav[:0], [], take.tokens[0][:1], [0], seed=1)
    # A float frame count (as JSON may carry it) is taken as the whole number it is.
    assert gen.generate(wav[:16000], words, candidates=1, fps=20.0, num_frames=7.0).num_frames == 7

"""Generation with a (tiny, really trained) model: seeded, distinct takes, slot grid, rerolls, CLI."""

import json

import numpy as np
import pytest

from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.cli import main
from speech_gestures.errors import InputError, ModelError
from speech_gestures.core.generation.generator import Generator
from speech_gestures.limits import range_text
from speech_gestures.sampling_settings import SamplingSettings as S
from speech_gestures.core.evaluation.metrics import mean_wrist_speed
from speech_gestures.core.motion.clip import load_motion
from speech_gestures.core.motion.skeleton import joint_positions
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.core.motion.windows import num_slots_for, plan_windows


@pytest.fixture(scope="module")
def gen(tiny_model):
    return Generator(tiny_model)


@pytest.fixture(scope="module")
def speech(shared_data):
    wav = load_audio(shared_data / "speech" / "acoustic_corpus.wav")
    return wav, load_transcript(shared_data / "speech" / "acoustic_corpus.TextGrid")


def test_takes_cover_the_audio_on_the_slot_grid(gen, speech):
    wav, words = speech
    takes = gen.generate(wav, words, S(candidates=3, seed=1), fps=24.0)
    duration = len(wav) / 16000
    assert takes.quats.shape == (3, int(np.ceil(duration * 24 - 1e-6)), 21, 4)
    assert takes.tokens.shape == (3, num_slots_for(duration), gen.depth)
    assert np.allclose(np.linalg.norm(takes.quats, axis=-1), 1.0, atol=1e-4)
    assert takes.tokens.min() >= 0 and takes.tokens.max() < gen.vae.cfg.codebook_size


def test_same_seed_same_takes_and_candidates_differ(gen, speech):
    wav, words = speech
    a = gen.generate(wav, words, S(candidates=3, seed=7), fps=20.0)
    b = gen.generate(wav, words, S(candidates=3, seed=7), fps=20.0)
    c = gen.generate(wav, words, S(candidates=3, seed=8), fps=20.0)
    np.testing.assert_array_equal(a.tokens, b.tokens)
    np.testing.assert_array_equal(a.quats, b.quats)
    assert not np.array_equal(a.tokens, c.tokens)
    for i in range(3):
        for j in range(i + 1, 3):
            assert not np.array_equal(a.tokens[i], a.tokens[j])
            assert np.abs(a.quats[i] - a.quats[j]).mean() > 1e-3


def test_takes_move(gen, speech):
    wav, words = speech
    takes = gen.generate(wav, words, S(candidates=2, seed=0), fps=20.0)
    joints = joint_positions(takes.motion(0).poses)
    assert mean_wrist_speed(joints, 20.0) > 0.01  # metres per second: not a static pose


def test_long_audio_windows_share_their_overlap_tokens(gen, shared_data):
    wav = load_audio(shared_data / "beat2" / "2_scott_0_2_2.wav")
    words = load_transcript(shared_data / "beat2" / "2_scott_0_2_2.TextGrid")
    takes = gen.generate(wav, words, S(candidates=2, seed=3), fps=30.0)
    plan = plan_windows(num_slots_for(len(wav) / 16000))
    assert len(plan.starts) > 4 and takes.tokens.shape[1] == plan.num_slots
    # Motion is continuous across window joins: no frame-to-frame jump far above the typical step.
    q = takes.quats[0]
    step = np.abs(np.diff(q, axis=0)).max(axis=(1, 2))
    assert step.max() < 10 * np.median(step) + 0.05


def test_reroll_keeps_every_other_slot(gen, speech):
    wav, words = speech
    take = gen.generate(wav, words, S(seed=0), fps=20.0)
    slots = [5, 6, 40]
    new = gen.reroll(wav, words, take.tokens[0], slots, S(seed=99, top_k=0, temperature=2.0), fps=20.0)
    keep = np.ones(take.tokens.shape[1], bool)
    keep[slots] = False
    np.testing.assert_array_equal(new.tokens[0][keep], take.tokens[0][keep])
    assert not np.array_equal(new.tokens[0][slots], take.tokens[0][slots])


def test_reroll_rejects_stale_tokens_and_bad_slots(gen, speech):
    wav, words = speech
    take = gen.generate(wav, words, S(seed=0), fps=20.0)
    with pytest.raises(InputError, match="audio or the model changed"):
        gen.reroll(wav[:16000], words, take.tokens[0], [0], S(seed=1))
    with pytest.raises(InputError, match="outside this take"):
        gen.reroll(wav, words, take.tokens[0], [10_000], S(seed=1))


def test_bad_sampling_settings_name_the_field_and_its_range(gen, speech):
    wav, words = speech
    for kwargs, field in (({"candidates": 0}, "candidates"), ({"top_k": -1}, "top_k"),
                          ({"temperature": 0.0}, "temperature"), ({"seed": 2**64}, "seed"),
                          ({"candidates": "many"}, "candidates"), ({"temperature": float("nan")}, "temperature"),
                          ({"seed": 1.5}, "seed"), ({"top_k": None}, "top_k"), ({"candidates": True}, "candidates")):
        with pytest.raises(InputError, match=rf"{field} must be .* {range_text(field)}, not "):
            S(**kwargs)
    # A whole float (as JSON may carry it) is the integer it is; the engine parses requests the same way.
    assert S.from_mapping({"candidates": 3.0, "seed": 7, "cmd": "generate"}) == S(candidates=3, seed=7)
    with pytest.raises(InputError, match="fps"):
        gen.generate(wav, words, S(), fps=0.0)


def test_local_reroll_returns_exactly_the_full_rerolls_frames(gen, shared_data, conditioned_windows):
    # 60 s: a one-slot reroll asked for a span samples one window and decodes the windows covering
    # the span, and gives the same tokens and, on the span, the same frames as the whole-take reroll.
    wav = load_audio(shared_data / "beat2" / "2_scott_0_2_2.wav")[: 60 * 16000]
    words = [w for w in load_transcript(shared_data / "beat2" / "2_scott_0_2_2.TextGrid") if w.start < 60]
    take = gen.generate(wav, words, S(candidates=1, seed=2), fps=30.0)
    conditioned = conditioned_windows(gen)
    for slot, span in ((150, (438, 474)), (14, (30, 66)), (0, (0, 12)), (take.tokens.shape[1] - 1, (1785, 1800))):
        full = gen.reroll(wav, words, take.tokens[0], [slot], S(seed=5), fps=30.0)
        conditioned.clear()
        local = gen.reroll(wav, words, take.tokens[0], [slot], S(seed=5), fps=30.0, frames=span)
        assert [len(w) for w in conditioned] == [1], conditioned  # one window conditioned and sampled
        np.testing.assert_array_equal(local.tokens, full.tokens)
        assert local.first_frame == span[0] and local.num_frames == span[1] - span[0]
        # Same rotations (q or -q: the local span starts its own sign-continuous run).
        dots = np.abs(np.sum(local.quats[0] * full.quats[0, span[0]:span[1]], axis=-1))
        assert dots.min() > 1 - 1e-5
        assert not np.array_equal(full.tokens[0, slot], take.tokens[0, slot]) or slot == 0
    with pytest.raises(InputError, match="frames"):
        gen.reroll(wav, words, take.tokens[0], [3], S(seed=5), fps=30.0, frames=(10, 5))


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
        gen.generate(wav[:16000], words, S(candidates=1), num_frames=-3)
    take = gen.generate(wav[:3200], [], S(seed=0))
    with pytest.raises(InputError, match="empty"):
        gen.reroll(wav[:0], [], take.tokens[0][:1], [0], S(seed=1))
    # A float frame count (as JSON may carry it) is taken as the whole number it is.
    assert gen.generate(wav[:16000], words, S(candidates=1), fps=20.0, num_frames=7.0).num_frames == 7


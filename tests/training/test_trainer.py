"""Training on the real BEAT2 clip: losses drop, checkpoints reload without pickle, resume continues."""

import csv
import dataclasses
import json
from pathlib import Path

import pytest
import torch

from speech_gestures.core.training.trainer import TrainOptions, apply_overrides, train_prior, train_vae
from speech_gestures.errors import InputError, ModelError
from speech_gestures.models.checkpoint import load_module
from speech_gestures.models.config import PriorConfig, RQVAEConfig
from speech_gestures.models.rqvae import RQVAE


TINY_VAE = RQVAEConfig(hidden=(32, 64, 64), attn_blocks=1, res_blocks=1)
TINY_PRIOR = PriorConfig(width=64, heads=4, temporal_layers=2, depth_layers=1, tcn_blocks=2, tcn_channels=64)


def _with_bundled_vae(folder: Path) -> Path:
    """A new model folder holding the bundled RQ-VAE (and its normalisation), for training a prior on."""
    import shutil

    from speech_gestures.core.generation.generator import DEFAULT_MODEL

    folder.mkdir()
    for name in ("rqvae.json", "rqvae.safetensors", "normalization.json"):
        shutil.copy(DEFAULT_MODEL / name, folder / name)
    return folder


def _log(folder: Path, part: str) -> list[dict]:
    with (folder / f"{part}_log.csv").open() as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def trained(tmp_path_factory, shared_data):
    folder = tmp_path_factory.mktemp("trained")
    # A higher learning rate than the paper's so that a handful of epochs shows the drop.
    train_vae(shared_data / "beat2", folder, TINY_VAE, TrainOptions(epochs=16, lr=2e-3, progress=False))
    train_prior(shared_data / "beat2", folder, TINY_PRIOR, TrainOptions(epochs=6, lr=2e-3, progress=False))
    return folder


@pytest.mark.slow  # trains
def test_vae_loss_clearly_drops_on_real_beat2(trained):
    rows = _log(trained, "rqvae")
    assert len(rows) == 16
    assert rows[-1]["train_recon_loss"] < 0.85 * rows[0]["train_recon_loss"]
    assert all(0 < rows[-1][f"usage_d{d}"] <= 1 for d in range(1, 5))
    assert (trained / "rqvae_loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow  # trains
def test_prior_loss_clearly_drops_on_real_beat2(trained):
    rows = _log(trained, "prior")
    assert rows[-1]["train_loss"] < 0.8 * rows[0]["train_loss"]
    vocab = json.loads((trained / "vocab.json").read_text())
    assert len(vocab["words"]) > 50  # the BEAT2 transcript's words


@pytest.mark.slow  # trains
def test_checkpoint_reloads_without_pickle(trained, no_unpickling):
    model, meta = load_module(trained, "rqvae", RQVAE)
    assert meta["config"] == TINY_VAE
    assert meta["epoch"] == 16


@pytest.mark.slow  # trains
def test_resume_continues_from_the_saved_epoch(tmp_path, shared_data):
    opts = TrainOptions(epochs=2, progress=False)
    train_vae(shared_data / "beat2", tmp_path, TINY_VAE, opts)
    train_vae(shared_data / "beat2", tmp_path, TINY_VAE, TrainOptions(epochs=4, progress=False, resume=True))
    rows = _log(tmp_path, "rqvae")
    assert [r["epoch"] for r in rows] == [1, 2, 3, 4]


@pytest.mark.slow  # trains
def test_same_seed_same_weights(tmp_path, shared_data):
    opts = TrainOptions(epochs=1, progress=False)
    for name in ("a", "b"):
        train_vae(shared_data / "beat2", tmp_path / name, TINY_VAE, opts)
    a = (tmp_path / "a" / "rqvae.safetensors").read_bytes()
    assert a == (tmp_path / "b" / "rqvae.safetensors").read_bytes()


def test_config_overrides_are_typed_and_checked():
    cfg = apply_overrides(RQVAEConfig(), {"hidden": "16,32,32", "depth": "2", "beta": "0.5"})
    assert cfg.hidden == (16, 32, 32) and cfg.depth == 2 and cfg.beta == 0.5
    with pytest.raises(InputError, match="Unknown config field"):
        apply_overrides(RQVAEConfig(), {"nope": "1"})
    with pytest.raises(InputError):
        apply_overrides(RQVAEConfig(), {"depth": "four"})


def test_missing_model_folder_is_a_clear_error(tmp_path):
    with pytest.raises(ModelError, match="rqvae.json"):
        load_module(tmp_path, "rqvae", RQVAE)


@pytest.mark.slow  # trains
def test_resume_with_another_config_says_which_fields_differ(tmp_path, shared_data):
    train_vae(shared_data / "beat2", tmp_path, TINY_VAE, TrainOptions(epochs=1, progress=False))
    other = RQVAEConfig(hidden=(32, 32, 32), attn_blocks=1, res_blocks=1)
    with pytest.raises(InputError, match=r"hidden=\(32, 64, 64\)") as info:
        train_vae(shared_data / "beat2", tmp_path, other, TrainOptions(epochs=2, progress=False, resume=True))
    assert "--set" in info.value.hint


@pytest.mark.slow  # trains
def test_resume_with_nothing_left_returns_the_last_epoch(tmp_path, shared_data):
    train_vae(shared_data / "beat2", tmp_path, TINY_VAE, TrainOptions(epochs=1, progress=False))
    row = train_vae(shared_data / "beat2", tmp_path, TINY_VAE, TrainOptions(epochs=1, progress=False, resume=True))
    assert row["epoch"] == 1.0 and row["train_loss"] > 0
    assert [r["epoch"] for r in _log(tmp_path, "rqvae")] == [1]


@pytest.mark.slow  # trains
def test_a_validation_part_shorter_than_a_window_is_skipped(tmp_path, shared_data):
    # 3 % of the 63.5 s clip is 1.9 s, less than one 3.2 s window: train anyway, without validation.
    row = train_vae(shared_data / "beat2", tmp_path, TINY_VAE,
                    TrainOptions(epochs=1, progress=False, train_fraction=0.97))
    assert row["epoch"] == 1 and "val_recon_loss" not in row


@pytest.mark.slow  # trains
def test_prior_resume_without_prior_state_rebuilds_vocabulary_and_vectors(tmp_path, shared_data):
    # A prior run stopped in its first epoch leaves vocab.json but no prior state: resuming must
    # start afresh with the data's vocabulary (and its word vectors), not the stale file.
    train_vae(shared_data / "beat2", tmp_path, TINY_VAE, TrainOptions(epochs=1, progress=False))
    (tmp_path / "vocab.json").write_text(json.dumps({"words": ["<pad>", "<unk>", "zzz"]}))
    train_prior(shared_data / "beat2", tmp_path, TINY_PRIOR, TrainOptions(epochs=1, progress=False, resume=True))
    assert len(json.loads((tmp_path / "vocab.json").read_text())["words"]) > 50


def test_learning_rate_warm_up_and_cosine_schedule():
    from speech_gestures.core.training.trainer import lr_factor
    assert [lr_factor(s, 10) for s in range(10)] == [1.0] * 10  # off by default
    assert [lr_factor(s, 10, warmup=4) for s in range(5)] == [0.25, 0.5, 0.75, 1.0, 1.0]
    cos = [lr_factor(s, 11, warmup=1, cosine=True) for s in range(11)]
    assert cos[0] == 1.0 and cos[1] == 1.0 and 0 < cos[-1] < 0.03  # 0 one step after the last
    assert all(a >= b for a, b in zip(cos[1:], cos[2:]))


@pytest.mark.slow  # trains
def test_schedule_reaches_the_optimizer_and_cuda_is_refused_without_a_gpu(tmp_path, shared_data):
    train_vae(shared_data / "beat2", tmp_path, TINY_VAE,
              TrainOptions(epochs=1, progress=False, warmup_steps=2, cosine=True, cache=str(tmp_path / "cache")))
    groups = json.loads((tmp_path / "rqvae.train.json").read_text())["param_groups"]
    assert 0 < groups[0]["lr"] < 5e-4 * 0.2  # the last step of a cosine run
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="no CUDA GPU"):
            train_vae(shared_data / "beat2", tmp_path / "gpu", TINY_VAE, TrainOptions(epochs=1, device="cuda"))


@pytest.mark.slow  # trains two priors
def test_the_energy_objective_makes_the_prior_expect_motion_where_the_speech_is_loud(tmp_path, shared_data):
    """train_prior with energy_coupling (the bundled recipe's objective, through the whole training
    path: code energies from the corpus in batches, the loss, tempo reading) ends with a prior whose
    expected motion energy follows the training windows' loudness more than the same prior trained
    without it, same seed and data."""
    import numpy as np

    from speech_gestures.core.generation.model_folder import load_prior, load_vae
    from speech_gestures.core.training.corpus import WindowSource, open_corpus
    from speech_gestures.core.training.energy_coupling import code_energy, coupling, slot_activity

    listening = dict(tempo_augment=1.25, word_dropout=0.5, energy_smoothing=5)
    scores = {}
    for weight in (0.0, 2.0):
        folder = _with_bundled_vae(tmp_path / f"coupling_{weight:g}")
        cfg = dataclasses.replace(TINY_PRIOR, energy_coupling=weight, **listening)
        train_prior(shared_data / "beat2", folder, cfg, TrainOptions(epochs=4, lr=2e-3, progress=False,
                                                                     cache=str(tmp_path / "cache")))
        vae, norm = load_vae(folder)
        prior, vocab = load_prior(folder, vae)
        corpus = open_corpus(shared_data / "beat2", tmp_path / "cache", progress=False)
        rows = corpus.windows("train", 64, 10, 0.85, mirror=False)
        b = WindowSource(corpus, norm, 64, audio=True, vocab=vocab).batch(rows)
        with torch.no_grad():
            feats, wav, ids = (torch.from_numpy(b[k]) for k in ("features", "wav", "ids"))
            codes = vae.encode(feats)
            logits = prior.eval()(prior.condition(wav, ids), codes)
            energy = code_energy(vae, [b["features"]], norm.mean, norm.std, torch.device("cpu"))
            scores[weight] = float(coupling(logits, energy, slot_activity(wav, codes.shape[1], 5)))
    assert np.isfinite(list(scores.values())).all()
    assert scores[2.0] > scores[0.0] + 0.1, scores


@pytest.mark.slow  # trains two priors
def test_the_mismatch_objective_is_part_of_the_trained_loss(tmp_path, shared_data):
    """train_prior with mismatch_weight (the bundled recipe's objective) trains on NLL + weight x the
    hinge through the whole training path (config, loss, log): on one minute the motion never becomes
    likelier under its own speech by the 0.3-nat margin (the bundled prior ends 0.008 nats per token
    apart), so each logged training loss sits about weight x margin above the same run's without it,
    and the saved prior records the objective."""
    logs = {}
    for weight in (0.0, 1.0):
        folder = _with_bundled_vae(tmp_path / f"mismatch_{weight:g}")
        cfg = dataclasses.replace(TINY_PRIOR, mismatch_weight=weight, mismatch_margin=0.3)
        train_prior(shared_data / "beat2", folder, cfg, TrainOptions(epochs=2, lr=2e-3, progress=False,
                                                                     cache=str(tmp_path / "cache")))
        logs[weight] = [r["train_loss"] for r in _log(folder, "prior")]
        saved = json.loads((folder / "prior.json").read_text())["config"]
        assert saved["mismatch_weight"] == weight and saved["mismatch_margin"] == 0.3
    for with_it, without in zip(logs[1.0], logs[0.0]):
        assert 0.2 < with_it - without < 0.4, logs

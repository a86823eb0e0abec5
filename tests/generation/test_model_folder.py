"""Damaged and mismatched model folders (issue 10, items 5-7): every one is a ModelError that names
the file and says what to do, found when the folder is loaded, never a traceback or a NaN take.

Each test damages a copy of the bundled model (or of a tiny model trained here); the bundled folder
itself is never written.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from speech_gestures.core.cli import main
from speech_gestures.core.generation.generator import DEFAULT_MODEL, Generator
from speech_gestures.core.training.trainer import TrainOptions, train_prior, train_vae
from speech_gestures.core.speech.vocab import Vocabulary, word_vectors
from speech_gestures.errors import InputError, ModelError
from speech_gestures.models.config import PriorConfig, RQVAEConfig
from speech_gestures.sampling_settings import SamplingSettings

TINY_VAE = RQVAEConfig(hidden=(32, 32, 32), attn_blocks=1, res_blocks=1)
TINY_PRIOR = PriorConfig(width=64, heads=4, temporal_layers=2, depth_layers=1, tcn_blocks=2, tcn_channels=64)
QUIET = dict(progress=False)


@pytest.fixture
def model(tmp_path: Path) -> Path:
    """A writable copy of the bundled model, its file hashes dropped (as a folder written before
    they were recorded), so each test reaches the content check it damages; the hash checks have
    their own tests below (``stamped``)."""
    dst = tmp_path / "model"
    shutil.copytree(DEFAULT_MODEL, dst)
    for part in ("rqvae", "prior"):
        _edit_json(dst / f"{part}.json", lambda d: d.pop("files", None))
    return dst


def test_the_bundled_model_records_its_files_and_a_changed_one_is_refused(tmp_path):
    stamped = tmp_path / "stamped"
    shutil.copytree(DEFAULT_MODEL, stamped)
    meta = json.loads((stamped / "prior.json").read_text())
    assert set(meta["files"]) == {"prior.safetensors", "vocab.json"} and meta["vae"]
    _edit_json(stamped / "normalization.json", lambda d: d["std"].__setitem__(0, 2.0))
    err = _refused(stamped, "normalization.json")
    assert "does not belong" in err.message


def _refused(folder: Path, file: str) -> ModelError:
    with pytest.raises(ModelError) as info:
        Generator(folder)
    err = info.value
    assert file in err.message, err.message
    assert "retrain" in err.hint.lower() or "reinstall" in err.hint.lower(), err.hint
    return err


def _edit_json(path: Path, edit) -> None:
    d = json.loads(path.read_text())
    edit(d)
    path.write_text(json.dumps(d))


# ---- item 7: damaged files are ModelErrors naming the file ------------------------------------

def test_the_bundled_model_loads(model):
    assert Generator(model).prior.cfg.vocab_size == len(Generator(model).vocab)


@pytest.mark.parametrize("name", ["rqvae.safetensors", "prior.safetensors"])
def test_truncated_weights(model, name):
    data = (model / name).read_bytes()
    (model / name).write_bytes(data[: len(data) // 2])
    _refused(model, name)


@pytest.mark.parametrize("name", ["rqvae.safetensors", "prior.safetensors"])
def test_random_bytes_as_weights(model, name):
    (model / name).write_bytes(np.random.default_rng(0).bytes(4096))
    _refused(model, name)


@pytest.mark.parametrize("name", ["prior.json", "rqvae.json", "vocab.json", "normalization.json"])
def test_corrupt_json(model, name):
    text = (model / name).read_text()
    (model / name).write_text(text[: len(text) // 2])
    _refused(model, name)


@pytest.mark.parametrize("name", ["prior.json", "rqvae.json"])
def test_missing_or_wrong_config_type(model, name):
    _edit_json(model / name, lambda d: d["config"].pop("__type__"))
    _refused(model, name)
    _edit_json(model / name, lambda d: d["config"].update(__type__="FGDConfig"))
    _refused(model, name)


def test_config_field_of_the_wrong_type(model):
    _edit_json(model / "prior.json", lambda d: d["config"].update(width="192"))
    _refused(model, "prior.json")


def test_json_that_is_not_an_object(model):
    (model / "prior.json").write_text("[1, 2, 3]")
    _refused(model, "prior.json")
    (model / "vocab.json").write_text('{"words": "hello"}')
    shutil.copy(DEFAULT_MODEL / "prior.json", model / "prior.json")
    _refused(model, "vocab.json")


# ---- item 6: non-finite or inconsistent statistics and weights, found on load -------------------

@pytest.mark.parametrize("field,index,value", [("std", 3, float("nan")), ("mean", 0, float("inf")),
                                                ("std", 5, 0.0), ("std", 7, -1.0)])
def test_bad_normalization_value(model, field, index, value):
    _edit_json(model / "normalization.json", lambda d: d[field].__setitem__(index, value))
    err = _refused(model, "normalization.json")
    assert field in err.message


def test_normalization_of_the_wrong_length(model):
    _edit_json(model / "normalization.json", lambda d: (d["mean"].pop(), d["std"].pop()))
    err = _refused(model, "normalization.json")
    assert "125" in err.message and "126" in err.message


def test_nan_in_the_weights(model):
    tensors = load_file(str(model / "rqvae.safetensors"))
    name = next(k for k, v in tensors.items() if v.is_floating_point() and v.numel() > 1)
    tensors[name] = tensors[name].clone()
    tensors[name].view(-1)[0] = float("nan")
    save_file(tensors, str(model / "rqvae.safetensors"))
    err = _refused(model, "rqvae.safetensors")
    assert name in err.message


def test_vocabulary_larger_than_the_prior_embedding(model):
    _edit_json(model / "vocab.json", lambda d: d["words"].extend(["zzextra1", "zzextra2"]))
    err = _refused(model, "vocab.json")
    assert "106" in err.message and "104" in err.message


def test_a_non_finite_take_is_never_returned(model, monkeypatch):
    gen = Generator(model)
    monkeypatch.setattr(gen.vae, "decode", lambda codes: torch.full((codes.shape[0], 64, 126), float("nan")))
    with pytest.raises(ModelError, match="not finite"):
        gen.generate(np.zeros(16000, np.float32), [], SamplingSettings(candidates=1))


def test_cli_exits_2_with_the_file_name_on_a_damaged_model(model, tmp_path, capsys, shared_data):
    _edit_json(model / "normalization.json", lambda d: d["std"].__setitem__(0, float("nan")))
    out = tmp_path / "takes"
    code = main(["generate", "--audio", str(shared_data / "speech" / "acoustic_corpus.wav"),
                 "--model", str(model), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "normalization.json" in err and "Traceback" not in err
    assert not out.exists() or not any(out.glob("candidate_*.npz"))


# ---- item 5: a model folder's stages stay consistent -------------------------------------------

@pytest.fixture(scope="module")
def trained(tmp_path_factory, shared_data) -> Path:
    """A tiny VAE + prior trained for one epoch each (new-format files)."""
    folder = tmp_path_factory.mktemp("stages")
    train_vae(shared_data / "beat2", folder, TINY_VAE, TrainOptions(epochs=1, **QUIET))
    train_prior(shared_data / "beat2", folder, TINY_PRIOR, TrainOptions(epochs=1, **QUIET))
    return folder


@pytest.fixture
def stages(trained, tmp_path) -> Path:
    dst = tmp_path / "stages"
    shutil.copytree(trained, dst)
    return dst


@pytest.mark.parametrize("epochs", [0, -1])
def test_epochs_below_one_is_an_error_and_writes_nothing(tmp_path, shared_data, epochs, capsys):
    with pytest.raises(InputError, match="epochs"):
        train_vae(shared_data / "beat2", tmp_path / "m", TINY_VAE, TrainOptions(epochs=epochs, **QUIET))
    assert not (tmp_path / "m").exists() or not any((tmp_path / "m").iterdir())
    assert main(["train-vae", "--data", str(shared_data / "beat2"), "--out", str(tmp_path / "m"),
                 "--epochs", str(epochs), "--quiet"]) == 2
    assert "--epochs" in capsys.readouterr().err


@pytest.mark.slow
def test_epochs_zero_never_replaces_a_trained_models_normalization(stages, shared_data):
    before = (stages / "normalization.json").read_bytes()
    with pytest.raises(InputError):
        train_vae(shared_data / "beat2", stages, TINY_VAE, TrainOptions(epochs=0, train_fraction=0.5, **QUIET))
    assert (stages / "normalization.json").read_bytes() == before


@pytest.mark.slow
def test_resume_keeps_the_normalization_it_was_trained_with(stages, shared_data):
    # Another train fraction fits other statistics: a resumed model must keep its own.
    before = (stages / "normalization.json").read_bytes()
    train_vae(shared_data / "beat2", stages, TINY_VAE,
              TrainOptions(epochs=1, resume=True, train_fraction=0.5, **QUIET))   # nothing left to do
    assert (stages / "normalization.json").read_bytes() == before
    train_vae(shared_data / "beat2", stages, TINY_VAE,
              TrainOptions(epochs=2, resume=True, train_fraction=0.5, **QUIET))   # one more epoch
    assert json.loads((stages / "normalization.json").read_text()) == json.loads(before)


@pytest.mark.slow
def test_a_prior_trained_on_another_vae_is_refused(stages, shared_data):
    Generator(stages)  # the pair as trained loads
    train_vae(shared_data / "beat2", stages, TINY_VAE, TrainOptions(epochs=1, seed=7, **QUIET))
    with pytest.raises(ModelError, match="prior") as info:
        Generator(stages)
    assert "train-prior" in info.value.hint
    # Resuming that prior would train it on another VAE's tokens: refused the same way.
    with pytest.raises(ModelError, match="another RQ-VAE"):
        train_prior(shared_data / "beat2", stages, TINY_PRIOR, TrainOptions(epochs=2, resume=True, **QUIET))
    train_prior(shared_data / "beat2", stages, TINY_PRIOR, TrainOptions(epochs=1, **QUIET))
    Generator(stages)


def test_a_normalization_from_another_training_is_refused(stages):
    _edit_json(stages / "normalization.json", lambda d: d.update(mean=[m + 0.1 for m in d["mean"]]))
    _refused(stages, "normalization.json")


@pytest.mark.slow
def test_an_interrupted_save_leaves_the_previous_set(stages, shared_data, monkeypatch):
    """A prior run stopped while saving (here: the vocabulary of other data fails to be written)
    leaves the earlier prior, vocabulary and weights as they were."""
    before = {p.name: p.read_bytes() for p in stages.iterdir() if p.name.startswith(("prior.", "vocab"))}
    import speech_gestures.models.checkpoint as ckpt
    real = ckpt.save_file

    def failing_save(tensors, path):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(ckpt, "save_file", failing_save)
    with pytest.raises(OSError):
        train_prior(shared_data / "beat2", stages, TINY_PRIOR,
                    TrainOptions(epochs=1, train_fraction=0.4, **QUIET))
    monkeypatch.setattr(ckpt, "save_file", real)
    after = {p.name: p.read_bytes() for p in stages.iterdir() if p.name.startswith(("prior.", "vocab"))}
    assert after == before
    assert not list(stages.glob("*.tmp"))
    Generator(stages)


@pytest.mark.parametrize("name", ["rqvae.train.safetensors", "rqvae.train.json"])
def test_damaged_training_state_on_resume(stages, shared_data, name):
    data = (stages / name).read_bytes()
    (stages / name).write_bytes(data[: len(data) // 3])
    with pytest.raises(ModelError) as info:
        train_vae(shared_data / "beat2", stages, TINY_VAE, TrainOptions(epochs=2, resume=True, **QUIET))
    assert name in info.value.message and "--resume" in info.value.hint


# ---- item 7: a damaged --fasttext file ----------------------------------------------------------

@pytest.mark.parametrize("name,content", [
    ("random.bin", np.random.default_rng(1).bytes(5000)),
    ("empty.bin", b""),
    ("garbage.vec", b"abc def\nhello 0.1\n"),
    ("truncated.vec", b"3 300\nhello " + b" ".join([b"0.1"] * 300) + b"\nwor"),
    ("huge.vec", b"999999999 300\nhello " + b" ".join([b"0.1"] * 300) + b"\n"),
])
def test_damaged_fasttext_file(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputError) as info:
        word_vectors(Vocabulary(["hello"]), fasttext_path=path)
    assert name in info.value.message and "fasttext" in info.value.hint.lower()


@pytest.mark.slow
def test_the_engine_answers_a_damaged_model_with_a_model_error(model, shared_data):
    """What Blender shows: a typed ModelError naming the file, not 'Internal engine error'."""
    from speech_gestures.core.engine.client import EngineClient

    _edit_json(model / "prior.json", lambda d: d["config"].pop("__type__"))
    client = EngineClient(env={"OMP_NUM_THREADS": "1"})
    try:
        with pytest.raises(ModelError, match="prior.json") as info:
            client.request("generate", timeout=120, model=str(model), candidates=1,
                           audio=str(shared_data / "speech" / "acoustic_corpus.wav"))
        assert "Internal" not in str(info.value)
        assert client.request("ping", timeout=60)["pid"]  # and keeps serving
    finally:
        client.stop()


# ---- issue 19: nothing read outside the folder, nothing allocated before the sizes are checked ---

@pytest.mark.parametrize("entry", ["../outside.bin", "../../outside.bin", "/OUTSIDE", "sub/../../outside.bin",
                                   "..", "", "link.bin", "\x00", "prior\x00.bin"])  # NUL: found by the property test
def test_a_files_entry_naming_a_path_outside_the_folder_is_refused(model, tmp_path, entry):
    outside = tmp_path / "outside.bin"
    outside.write_bytes(b"the user's private file")
    (model / "link.bin").symlink_to(outside)  # a link inside the folder that leads out of it
    entry = str(outside) if entry == "/OUTSIDE" else entry
    _edit_json(model / "prior.json", lambda d: d.update(files={entry: "0" * 64}))
    err = _refused(model, "prior.json")
    assert "not a file of the model folder" in err.message, err.message


@pytest.mark.parametrize("part,field,value", [
    ("prior", "width", 16384), ("prior", "temporal_layers", 100000), ("rqvae", "hidden", [8192] * 3),
    ("rqvae", "latent_dim", 1000000), ("prior", "width", 4096), ("prior", "depth_layers", 3),
    ("rqvae", "codebook_size", 512),
])
def test_a_config_that_does_not_fit_the_weights_is_refused_before_building(model, part, field, value):
    """Inside or outside limits.CONFIG_LIMITS: refused from the safetensors header, never built."""
    _edit_json(model / f"{part}.json", lambda d: d["config"].update({field: value}))
    err = _refused(model, f"{part}.json")
    assert field in err.message or "do not match" in err.message, err.message


def test_a_huge_config_is_refused_without_allocating(model):
    """A real process: a 4096-wide prior (within the limits, against 192-wide weights) would take
    gigabytes; refused from the header, the process stays at what torch and the small VAE need."""
    import subprocess
    import sys

    _edit_json(model / "prior.json", lambda d: d["config"].update(width=4096, temporal_layers=64, depth_layers=64))
    code = ("import resource, sys\n"
            "from speech_gestures.core.generation.generator import Generator\n"
            "from speech_gestures.errors import ModelError\n"
            f"try:\n    Generator({str(model)!r})\nexcept ModelError as e:\n    print('refused:', e.message)\n"
            "print('maxrss_mb', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "refused:" in proc.stdout and "do not match" in proc.stdout, proc.stdout
    assert int(proc.stdout.split("maxrss_mb")[1]) < 1500, proc.stdout  # the built prior: ~13 GB

"""`speech-gestures evaluate` / `train-fgd` on the real BEAT2 clip with a tiny trained model."""

import json

import pytest

from speech_gestures.core.cli import main


@pytest.fixture(scope="module")
def fgd_dir(tmp_path_factory, shared_data):
    out = tmp_path_factory.mktemp("fgd")
    assert main(["train-fgd", "--data", str(shared_data / "beat2"), "--out", str(out), "--epochs", "5"]) == 0
    return out


def test_evaluate_prints_the_table_and_writes_json(tiny_model, shared_data, fgd_dir, tmp_path, capsys):
    out = tmp_path / "eval.json"
    code = main(["evaluate", "--model", str(tiny_model), "--data", str(shared_data / "beat2"), "--fgd", str(fgd_dir),
                 "--candidates", "2", "--json", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "| VAE FGD |" in text and "not comparable" in text
    r = json.loads(out.read_text())
    assert r["validation_windows"] == 13  # last 15 % of the 63.5 s clip, 64-frame windows every 10 frames
    assert len(r["vae"]["codebook_usage"]) == 4 and all(0 < u <= 1 for u in r["vae"]["codebook_usage"])
    inf = r["inference"]
    assert inf["fgd"] >= 0 and inf["diversity"] > 0 and inf["diversity_between_takes"] > 0
    assert 0 <= inf["beat_consistency"] <= 1 and inf["wrist_speed_ratio"] > 0


def test_no_validation_window_is_a_clear_error(tiny_model, shared_data, fgd_dir, tmp_path, capsys):
    # 3 % of the 63.5 s clip is 1.9 s: shorter than one 64-frame window.
    code = main(["evaluate", "--model", str(tiny_model), "--data", str(shared_data / "beat2"), "--fgd", str(fgd_dir),
                 "--candidates", "1", "--train-fraction", "0.97", "--json", str(tmp_path / "e.json")])
    assert code == 2
    assert "No validation part" in capsys.readouterr().err
    assert not (tmp_path / "e.json").exists()


def test_train_fgd_and_evaluate_read_the_streaming_corpus(tiny_model, shared_data, tmp_path, capsys):
    """A BEAT2-layout corpus whose split file makes take 4 the validation take: both commands read
    its preprocessed cache (core/training/corpus.py), the split file decides what validates (the end of each
    16 s take, the in-memory split, holds no 3.2 s window at all), and the FGD statistics are the
    corpus' streaming ones."""
    import numpy as np
    import torch

    from speech_gestures.core.training.corpus import open_corpus
    from speech_gestures.models.checkpoint import load_module
    from speech_gestures.models.fgd import FGDAutoencoder
    from synthetic_beat2 import build_corpus

    data, cache, fgd = tmp_path / "beat2", tmp_path / "cache", tmp_path / "fgd"
    build_corpus(data, shared_data / "beat2", 4, split={3: "val"})
    assert main(["train-fgd", "--data", str(data), "--out", str(fgd), "--epochs", "2", "--cache", str(cache)]) == 0
    corpus = open_corpus(data, cache, progress=False)
    assert corpus.processed == []  # train-fgd preprocessed every take into --cache already
    meta = json.loads((fgd / "fgd.json").read_text())
    train_rows = corpus.windows("train", 64, 10, 0.85, mirror=True)
    assert meta["windows"] == len(train_rows) == 3 * 2 * 26  # 3 train takes of 320 frames, plain + mirrored
    model, _ = load_module(fgd, "fgd", FGDAutoencoder)
    stats = corpus.normalizer(0.85, mirror=True)
    torch.testing.assert_close(model.mean, torch.from_numpy(stats.mean))
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--model", str(tiny_model), "--data", str(data), "--fgd", str(fgd), "--cache", str(cache),
                 "--candidates", "1", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["validation_windows"] == len(corpus.windows("val", 64, 10, 0.85, mirror=False)) == 26  # the val take
    assert np.isfinite(r["vae"]["fgd"]) and np.isfinite(r["inference"]["fgd"]) and r["inference"]["fgd"] >= 0

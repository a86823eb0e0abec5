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

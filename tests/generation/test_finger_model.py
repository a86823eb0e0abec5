"""The finger model (core/generation/finger_model.py): fitted on real BEAT2 finger mocap, used by generation."""

import json
import shutil

import numpy as np
import pytest

from speech_gestures.core.generation import finger_model
from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.cli import main
from speech_gestures.core.generation.generator import DEFAULT_MODEL, Generator
from speech_gestures.core.motion.clip import load_motion, resample_motion
from speech_gestures.core.motion.rotations import aa_to_quat
from speech_gestures.errors import ModelError, MotionError
from speech_gestures.sampling_settings import SamplingSettings


def test_fit_predicts_held_out_fingers_better_than_their_mean(shared_data):
    clip = shared_data / "beat2" / "2_scott_0_1_1.npz"
    model, stats = finger_model.fit([clip])
    assert stats["validation_r2"] > 0.05 and 1.0 <= stats["scale"] <= 3.0, stats
    m = resample_motion(load_motion(clip), 20.0)
    body = aa_to_quat(m.poses[:, 1:22].astype(np.float64))
    pred = model.predict(body)
    assert pred.shape == (len(body), 30, 3) and np.isfinite(pred).all()
    assert np.abs(np.diff(pred, axis=0)).mean() > 0.1 * np.abs(np.diff(m.poses[:, 25:55], axis=0)).mean()
    # JSON round trip gives the same model.
    again = finger_model.HandModel.from_json(json.loads(json.dumps(model.to_json())))
    np.testing.assert_allclose(again.predict(body), pred)


def test_damaged_or_fingerless_inputs_are_clear_errors(shared_data, tmp_path):
    (tmp_path / "hands.json").write_text('{"__type__": "HandModel", "mean": [1, 2]}')
    with pytest.raises(ModelError, match="hands.json"):
        finger_model.load(tmp_path)
    (tmp_path / "hands.json").write_text("{not json")
    with pytest.raises(ModelError, match="cannot be read"):
        finger_model.load(tmp_path)
    assert finger_model.load(tmp_path / "none") is None
    m = load_motion(shared_data / "beat2" / "2_scott_0_1_1.npz")
    flat = tmp_path / "flat.npz"
    poses = m.poses.reshape(len(m.poses), -1).copy()
    poses[:, 75:] = 0.0
    np.savez(flat, poses=poses, trans=m.trans, mocap_frame_rate=30, betas=np.zeros(10))
    with pytest.raises(MotionError, match="no finger motion"):
        finger_model.fit([flat])


def test_generation_with_the_bundled_finger_model_moves_the_fingers(shared_data, tmp_path):
    assert (DEFAULT_MODEL / "hands.json").is_file()
    wav = load_audio(shared_data / "speech" / "acoustic_corpus.wav")[: 10 * 16000]
    takes = Generator().generate(wav, [], SamplingSettings(candidates=2), fps=30.0)
    assert takes.hands.shape == (2, takes.num_frames, 30, 3) and np.isfinite(takes.hands).all()
    assert np.abs(np.diff(takes.hands, axis=1)).mean() > 1e-3  # they move
    assert np.allclose(takes.motion(0).poses[:, 25:55], takes.hands[0])
    # Without hands.json the same model makes none (relaxed hands on the Blender side).
    folder = tmp_path / "nohands"
    shutil.copytree(DEFAULT_MODEL, folder)
    (folder / "hands.json").unlink()
    assert Generator(folder).generate(wav, [], SamplingSettings(candidates=1)).hands is None


def test_cli_train_hands_writes_the_model(tiny_model, shared_data, tmp_path, capsys):
    folder = tmp_path / "m"
    shutil.copytree(tiny_model, folder)
    assert main(["train-hands", "--model", str(folder), "--motion", str(shared_data / "beat2" / "2_scott_0_1_1.npz")]) == 0
    assert "validation_r2" in capsys.readouterr().out and finger_model.load(folder) is not None


# ---- issue 19: hands.json has the integrity checks of the other model files ----------------------

def _bundled_hands() -> dict:
    return json.loads((DEFAULT_MODEL / "hands.json").read_text())


@pytest.mark.parametrize("edit,why", [
    (lambda d: [d], "list"), (lambda d: None, "NoneType"), (lambda d: {**d, "scale": float("nan")}, "scale"),
    (lambda d: {**d, "scale": 1e308}, "scale"), (lambda d: {**d, "scale": None}, "scale"),
    (lambda d: {**d, "scale": True}, "scale"), (lambda d: {**d, "scale": [1.0]}, "scale"),
    (lambda d: {**d, "weights": [[1e308] * len(d["weights"][0])] * len(d["weights"])}, "beyond"),
    (lambda d: {**d, "basis": [], "weights": [[] for _ in d["weights"]]}, "shapes"),
    (lambda d: {**d, "weights": d["weights"][:-1]}, "shapes"),
    (lambda d: {**d, "mean": "x"}, "could not convert"),
])
def test_a_damaged_hands_file_is_a_model_error_naming_it(tmp_path, edit, why):
    (tmp_path / "hands.json").write_text(json.dumps(edit(_bundled_hands())))
    with pytest.raises(ModelError, match="hands.json") as info:
        finger_model.load(tmp_path)
    assert why in info.value.message and "train-hands" in info.value.hint, info.value.message


def test_a_generator_refuses_a_folder_with_non_finite_hands(tmp_path):
    folder = tmp_path / "m"
    shutil.copytree(DEFAULT_MODEL, folder)
    (folder / "hands.json").write_text(json.dumps({**_bundled_hands(), "scale": float("nan")}))
    with pytest.raises(ModelError, match="hands.json"):
        Generator(folder)


def test_predicted_fingers_are_checked_finite():
    d = _bundled_hands()
    m = finger_model.HandModel(np.asarray(d["mean"]), np.asarray(d["basis"]),
                             np.full_like(np.asarray(d["weights"]), np.inf), 1.0)
    with pytest.raises(ModelError, match="non-finite finger"):
        m.predict(np.tile([1.0, 0.0, 0.0, 0.0], (4, 21, 1)))


@pytest.mark.parametrize("option,value", [("--ridge", "nan"), ("--ridge", "-1"), ("--ridge", "inf"),
                                          ("--components", "0"), ("--components", "91")])
def test_train_hands_refuses_bad_options_before_replacing_hands_json(tiny_model, shared_data, tmp_path, capsys,
                                                                    option, value):
    folder = tmp_path / "m"
    shutil.copytree(tiny_model, folder)
    shutil.copy(DEFAULT_MODEL / "hands.json", folder / "hands.json")
    before = (folder / "hands.json").read_bytes()
    assert main(["train-hands", "--model", str(folder), "--motion", str(shared_data / "beat2" / "2_scott_0_1_1.npz"),
                 option, value]) == 2
    err = capsys.readouterr().err
    assert option in err and "Traceback" not in err, err
    assert (folder / "hands.json").read_bytes() == before

"""The listening evaluation (core/evaluation/listening.py): its measures on constructed motion, and the command on real speech."""

import json

import numpy as np
import pytest

from speech_gestures.core.cli import main
from speech_gestures.core.evaluation.listening import (arm_speed, pauses, seam_ratio, silence_stretches, speech_pause_ratio)
from speech_gestures.core.motion.skeleton import joint_positions
from speech_gestures.core.speech.words import Word
from speech_gestures.errors import InputError

FPS = 20.0


def _poses(n: int, elbow_angle: np.ndarray) -> np.ndarray:
    """(n, 55, 3) poses whose left elbow (joint 18) bends by ``elbow_angle`` (n,) radians about y."""
    poses = np.zeros((n, 55, 3))
    poses[:, 18, 1] = elbow_angle
    return poses


def test_speech_pause_ratio_sees_motion_only_while_speaking():
    n = 200  # 10 s
    t = np.arange(n) / FPS
    words = [Word("a", 1.0, 3.0), Word("b", 6.0, 8.0)]
    speaking = ((t >= 1) & (t < 3)) | ((t >= 6) & (t < 8))
    angle = np.cumsum(np.where(speaking, 0.05, 0.005))  # fast while speaking, slow in pauses
    joints = joint_positions(_poses(n, angle))
    assert pauses(words, 10.0) == [(0.0, 1.0), (3.0, 6.0), (8.0, 10.0)]
    assert speech_pause_ratio(joints, FPS, words, 10.0) > 5
    still = joint_positions(_poses(n, np.cumsum(np.full(n, 0.02))))  # steady motion: no preference
    assert abs(speech_pause_ratio(still, FPS, words, 10.0) - 1.0) < 0.05


def test_seam_ratio_finds_a_hitch_at_every_window_join():
    duration = 30.0
    n = int(duration * FPS)
    t = np.arange(n) / FPS
    rng = np.random.default_rng(0)
    # Gesture-like motion: smoothed noise (no period), and the same with a small bump every 2.8 s.
    smooth = np.convolve(rng.normal(0, 1, n + 40), np.hanning(40) / 20, mode="same")[20:20 + n]
    joins = np.arange(3.0, duration, 2.8)
    hitch = smooth + sum(0.05 * np.exp(-((t - j) / 0.05) ** 2) for j in joins)
    assert seam_ratio(_poses(n, hitch), FPS) > 1.3  # found without being told the stride
    assert 0.8 < seam_ratio(_poses(n, smooth), FPS) < 1.15


def test_silence_stretches_fit_the_clip_and_short_clips_are_refused():
    s = silence_stretches(60.0)
    assert len(s) == 3 and all(abs((b - a) - 2.4) < 1e-9 for a, b in s)
    assert s[0][0] >= 1.0 and s[-1][1] <= 59.0 and all(s[i][1] < s[i + 1][0] for i in range(2))
    with pytest.raises(InputError, match="at least"):
        silence_stretches(4.0)


def test_arm_speed_is_metres_per_second():
    n = 40
    joints = np.zeros((n, 55, 3))
    joints[:, 16:22, 0] = np.arange(n)[:, None] * 0.01  # every arm joint moves 1 cm per frame
    np.testing.assert_allclose(arm_speed(joints, FPS), 0.2)


def test_evaluate_listening_on_real_speech(tiny_model, shared_data, tmp_path, capsys):
    out = tmp_path / "listening.json"
    code = main(["evaluate-listening", "--model", str(tiny_model),
                 "--audio", str(shared_data / "speech" / "acoustic_corpus.wav"),
                 "--audio", str(shared_data / "beat2" / "2_scott_0_2_2.wav"),
                 "--real", str(shared_data / "beat2" / "2_scott_0_1_1.npz"), "--candidates", "2", "--json", str(out)])
    assert code == 0
    table = capsys.readouterr().out
    assert "silence_ratio" in table and "acoustic_corpus" in table and "wanted" in table
    r = json.loads(out.read_text())
    assert set(r["clips"]) == {"acoustic_corpus", "2_scott_0_2_2"}
    for key in ("silence_ratio", "speech_pause_ratio", "seam_ratio", "arm_speed_ratio", "jitter_ratio", "diversity"):
        assert np.isfinite(r["mean"][key]) and r["mean"][key] > 0, key
    assert abs(r["mean"]["beat_gain"]) < 1
    # The model generates no finger motion yet; the real reference moves its fingers.
    assert r["mean"]["finger_speed_ratio"] == 0.0
    # Real motion has no periodic hitch.
    assert 0.8 < r["real_reference"]["seam_ratio"] < 1.25


def test_evaluate_listening_needs_two_clips(shared_data, capsys):
    code = main(["evaluate-listening", "--audio", str(shared_data / "speech" / "acoustic_corpus.wav"),
                 "--real", str(shared_data / "beat2" / "2_scott_0_1_1.npz")])
    assert code == 2 and "at least two recordings" in capsys.readouterr().err

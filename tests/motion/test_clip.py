"""core/motion/clip.py: motion I/O, resampling, features and mirroring, on the real BEAT2 clip."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from speech_gestures.core.motion import skeleton as sk
from speech_gestures.errors import MotionError
from speech_gestures.core.motion.clip import (Motion, body_features, features_to_poses, load_motion, mirror_poses, mirror_trans, resample_motion, resample_quats, save_motion)
from speech_gestures.core.motion.rotations import aa_to_matrix, aa_to_quat

J = {name: i for i, name in enumerate(sk.SMPLX_JOINT_NAMES)}


@pytest.fixture(scope="module")
def beat2(shared_data) -> Motion:
    return load_motion(shared_data / "beat2" / "2_scott_0_1_1.npz")


# -- I/O ----------------------------------------------------------------------------------------


def test_load_beat2(beat2):
    assert beat2.num_frames == 1906 and beat2.fps == 30.0
    assert beat2.poses.shape == (1906, 55, 3) and beat2.poses.dtype == np.float32
    assert beat2.trans.shape == (1906, 3) and beat2.betas.shape == (300,)
    assert beat2.gender == "neutral" and beat2.model == "smplx2020"
    assert beat2.duration == pytest.approx(1906 / 30)
    assert np.abs(beat2.poses[:, 1:22]).max() > 0.1  # real motion, not zeros


def test_save_reload_bitwise(beat2, shared_data, tmp_path):
    out = tmp_path / "clip.motion"  # no .npz suffix: must be written to exactly this path
    save_motion(out, beat2)
    with np.load(out, allow_pickle=False) as npz:
        assert npz["poses"].shape == (1906, 165) and npz["poses"].dtype == np.float32
        assert npz["expressions"].shape == (1906, 100) and int(npz["mocap_frame_rate"]) == 30
        with np.load(shared_data / "beat2" / "2_scott_0_1_1.npz", allow_pickle=False) as src:
            np.testing.assert_array_equal(npz["poses"], src["poses"])
    back = load_motion(out)
    np.testing.assert_array_equal(back.poses, beat2.poses)
    np.testing.assert_array_equal(back.trans, beat2.trans)
    np.testing.assert_array_equal(back.betas, beat2.betas)
    assert (back.fps, back.gender, back.model) == (30.0, "neutral", "smplx2020")


def test_load_other_layouts(tmp_path, caplog):
    rng = np.random.default_rng(0)
    smplh = rng.normal(size=(5, 156)).astype(np.float32)
    np.savez(tmp_path / "h.npz", poses=smplh, mocap_framerate=np.array(120.0))
    m = load_motion(tmp_path / "h.npz")
    assert m.fps == 120.0 and m.model == "smplx" and np.all(m.trans == 0)
    h = smplh.reshape(5, 52, 3)
    np.testing.assert_array_equal(m.poses[:, :22], h[:, :22])
    np.testing.assert_array_equal(m.poses[:, 22:25], 0.0)  # jaw and eyes
    np.testing.assert_array_equal(m.poses[:, J["left_index1"]], h[:, 22])
    np.testing.assert_array_equal(m.poses[:, J["right_index1"]], h[:, 37])

    body = rng.normal(size=(4, 63)).astype(np.float32)
    np.savez(tmp_path / "b.npz", poses=body, gender=np.array("female"))
    with caplog.at_level(logging.WARNING):
        m = load_motion(tmp_path / "b.npz")
    assert m.fps == 30.0 and "mocap_frame_rate" in caplog.text and m.gender == "female"
    np.testing.assert_array_equal(m.poses[:, 0], 0.0)
    np.testing.assert_array_equal(m.poses[:, 1:22].reshape(4, 63), body)

    np.savez(tmp_path / "g.npz", poses=np.ones((3, 66)), trans=np.ones((3, 3)), mocap_frame_rate=25)
    m = load_motion(tmp_path / "g.npz")
    assert np.all(m.poses[:, :22] == 1) and np.all(m.poses[:, 22:] == 0) and m.fps == 25.0


def test_load_errors(tmp_path):
    with pytest.raises(MotionError, match="not found"):
        load_motion(tmp_path / "missing.npz")
    np.savez(tmp_path / "nop.npz", trans=np.zeros((3, 3)))
    with pytest.raises(MotionError, match="no 'poses'"):
        load_motion(tmp_path / "nop.npz")
    np.savez(tmp_path / "shape.npz", poses=np.zeros((3, 70)))
    with pytest.raises(MotionError, match=r"\(3, 70\)"):
        load_motion(tmp_path / "shape.npz")
    np.savez(tmp_path / "trans.npz", poses=np.zeros((3, 165)), trans=np.zeros((2, 3)))
    with pytest.raises(MotionError, match="'trans'"):
        load_motion(tmp_path / "trans.npz")
    np.savez(tmp_path / "pickled.npz", poses=np.array([{"a": 1}], dtype=object))
    with pytest.raises(MotionError, match="pickled"):
        load_motion(tmp_path / "pickled.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(MotionError, match="Could not read"):
        load_motion(tmp_path / "junk.npz")
    np.save(tmp_path / "single.npy", np.zeros((3, 165)))
    with pytest.raises(MotionError, match="single .npy"):
        load_motion(tmp_path / "single.npy")


# -- resampling ---------------------------------------------------------------------------------


def test_resample_quats_30_to_20(beat2):
    q = aa_to_quat(beat2.poses)  # (1906, 55, 4) float32
    out = resample_quats(q, 30, 20)
    assert out.shape == (1271, 55, 4)  # 1905 / 30 s span -> floor(63.5 * 20) + 1
    # output frame i is at source position 1.5 i: even frames land exactly on source frames
    np.testing.assert_array_equal(out[::2], q[::3])
    # odd frames are the slerp midpoints of source frames 3k+1 and 3k+2
    mid = out[1::2]
    a, b = q[1::3][: len(mid)], q[2::3][: len(mid)]
    np.testing.assert_allclose(np.abs(np.sum(mid * a, -1)), np.abs(np.sum(mid * b, -1)), atol=1e-5)
    assert resample_quats(q, 30, 20, num_out=1300).shape == (1300, 55, 4)  # past the end: held
    np.testing.assert_array_equal(resample_quats(q, 30, 30), q)


def test_resample_motion(beat2):
    m = resample_motion(beat2, 20.0)
    assert m.fps == 20.0 and m.num_frames == 1271 and m.poses.dtype == np.float32
    np.testing.assert_array_equal(m.poses[::2], beat2.poses[::3])
    between = (beat2.trans[1::3] + beat2.trans[2::3])[:635] / 2
    np.testing.assert_allclose(m.trans[1::2], between, atol=1e-6)
    np.testing.assert_allclose(m.duration, beat2.duration, atol=0.05)
    up = resample_motion(beat2, 60.0)
    assert up.num_frames == 3811
    np.testing.assert_array_equal(up.poses[::2], beat2.poses)


# -- features and mirroring ---------------------------------------------------------------------


def test_body_features_round_trip(beat2):
    feat = body_features(beat2.poses[:200])
    assert feat.shape == (200, 126) and feat.dtype == np.float32
    poses = features_to_poses(feat)
    assert poses.shape == (200, 55, 3)
    np.testing.assert_array_equal(poses[:, 0], 0.0)
    np.testing.assert_array_equal(poses[:, 22:], 0.0)
    np.testing.assert_allclose(aa_to_matrix(poses[:, 1:22]), aa_to_matrix(beat2.poses[:200, 1:22]),
                               atol=1e-5)
    with pytest.raises(MotionError):
        features_to_poses(np.zeros((3, 120)))


def test_mirror_twice_is_identity(beat2):
    np.testing.assert_array_equal(mirror_poses(mirror_poses(beat2.poses)), beat2.poses)
    np.testing.assert_array_equal(mirror_trans(mirror_trans(beat2.trans)), beat2.trans)
    once = mirror_poses(beat2.poses)
    assert not np.allclose(once, beat2.poses)
    np.testing.assert_array_equal(once[:, J["left_wrist"], 0], beat2.poses[:, J["right_wrist"], 0])
    np.testing.assert_array_equal(once[:, J["left_wrist"], 1:],
                                  -beat2.poses[:, J["right_wrist"], 1:])


def test_mirror_keeps_joint_speeds(beat2):
    poses, trans = beat2.poses[:600].astype(np.float64), beat2.trans[:600].astype(np.float64)
    mirror = np.array(sk.MIRROR_JOINTS)
    # On a left/right symmetric skeleton the mirrored motion is exactly the reflected motion.
    rest = (sk.REST_JOINTS + sk.REST_JOINTS[mirror] * (-1, 1, 1)) / 2
    pos = sk.joint_positions(poses, trans, rest_joints=rest)
    pos_m = sk.joint_positions(mirror_poses(poses), mirror_trans(trans), rest_joints=rest)
    np.testing.assert_allclose(pos_m, pos[:, mirror] * (-1, 1, 1), atol=1e-6)

    def speed(p, joint):
        return np.linalg.norm(np.diff(p[:, J[joint]], axis=0), axis=-1) * beat2.fps

    np.testing.assert_allclose(speed(pos_m, "left_wrist"), speed(pos, "right_wrist"), atol=1e-5)
    assert speed(pos, "right_wrist").mean() > 0.05  # the speaker really moves (m/s)
    # with the (slightly asymmetric) approximate rest joints the statistics still agree closely
    pos = sk.joint_positions(poses, trans)
    pos_m = sk.joint_positions(mirror_poses(poses), mirror_trans(trans))
    assert speed(pos_m, "left_wrist").mean() == pytest.approx(speed(pos, "right_wrist").mean(),
                                                              rel=0.05)


def test_continuous_quats_removes_sign_flips_and_keeps_rotations():
    from speech_gestures.core.motion.clip import continuous_quats
    rng = np.random.default_rng(0)
    aa = np.cumsum(rng.normal(0, 0.05, (50, 3, 3)), axis=0)   # a smooth random track
    q = aa_to_quat(aa)
    flipped = q * np.where(rng.random((50, 3, 1)) < 0.5, -1.0, 1.0)
    out = continuous_quats(flipped)
    assert np.all(np.sum(out[1:] * out[:-1], axis=-1) > 0)
    # Same rotations: each frame equals the input up to a global sign.
    assert np.allclose(np.abs(np.sum(out * flipped, axis=-1)), 1.0)


def test_body_quats_are_converted_in_blocks_exactly_as_in_one_pass(monkeypatch) -> None:
    from speech_gestures.core.motion import clip

    q = aa_to_quat(np.random.default_rng(0).normal(size=(50, 21, 3)) * 0.7).astype(np.float32)
    whole = Motion.from_body_quats(q, 30.0).poses
    monkeypatch.setattr(clip, "_BLOCK_FRAMES", 7)  # 8 blocks, the last one short
    assert np.array_equal(Motion.from_body_quats(q, 30.0).poses, whole)


def test_smooth_resampling_passes_through_frames_and_has_no_speed_jumps():
    from speech_gestures.core.motion.clip import quats_at, quats_at_smooth
    from speech_gestures.core.motion.rotations import aa_to_quat

    # A joint turning with a changing speed, at 20 fps, upsampled 3x.
    angle = np.sin(np.linspace(0, 3, 21)) * 1.2
    q = aa_to_quat(np.stack([angle, 0 * angle, 0 * angle], -1)[:, None])  # (21, 1, 4)
    pos = np.arange(0, 20.0001, 1 / 3)
    smooth, linear = quats_at_smooth(q, pos), quats_at(q, pos)
    whole = np.isclose(pos, np.round(pos))
    np.testing.assert_allclose(smooth[whole], q[np.round(pos[whole]).astype(int)])  # through every frame
    assert np.allclose(np.linalg.norm(smooth, axis=-1), 1.0)

    def angle_of(track):
        return 2 * np.arctan2(track[:, 0, 1], track[:, 0, 0])

    # Speed changes from one output frame to the next: the slerp's jump at each model frame, the
    # spline's follow the motion (the third difference, jerk, much smaller).
    jerk = lambda x: np.abs(np.diff(x, n=3)).mean()
    assert jerk(angle_of(smooth)) < 0.5 * jerk(angle_of(linear))
    # Signs flipped on some frames (the same rotations) give the same rotations back.
    flipped = q.copy()
    flipped[::3] *= -1
    a = quats_at_smooth(flipped, pos)
    np.testing.assert_allclose(np.abs(np.sum(a * smooth, -1)), 1.0, atol=1e-6)

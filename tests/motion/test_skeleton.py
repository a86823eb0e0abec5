"""core/motion/skeleton.py: the SMPL-X joint tables, mirror map, rest joints and forward kinematics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from speech_gestures.core.motion import skeleton as sk
from speech_gestures.errors import ModelError

J = {name: i for i, name in enumerate(sk.SMPLX_JOINT_NAMES)}


def test_skeleton_tables():
    assert len(sk.SMPLX_JOINT_NAMES) == 55 and len(sk.SMPLX_PARENTS) == 55
    assert sk.SMPLX_JOINT_NAMES[22] == "jaw" and sk.SMPLX_JOINT_NAMES[25] == "left_index1"
    assert sk.SMPLX_JOINT_NAMES[54] == "right_thumb3" and sk.BODY_JOINT_NAMES[-1] == "right_wrist"
    assert all(p < j for j, p in enumerate(sk.SMPLX_PARENTS))  # parents come first
    assert sk.SMPLX_PARENTS[J["left_index1"]] == J["left_wrist"]
    assert sk.SMPLX_PARENTS[J["right_thumb3"]] == J["right_thumb2"]
    assert sk.SMPLX_PARENTS[J["jaw"]] == J["head"]
    mirror = np.array(sk.MIRROR_JOINTS)
    assert sorted(mirror) == list(range(55)) and np.all(mirror[mirror] == np.arange(55))
    assert mirror[J["left_wrist"]] == J["right_wrist"] and mirror[J["spine2"]] == J["spine2"]
    assert mirror[J["left_pinky2"]] == J["right_pinky2"]
    # rest joints: left side on +x, mirrored joints roughly symmetric, y up
    rest = sk.REST_JOINTS
    assert rest.shape == (55, 3) and rest.dtype == np.float32
    sym = rest[mirror] * (-1, 1, 1)
    assert np.abs(sym - rest).max() < 0.04
    assert rest[J["head"], 1] > rest[J["pelvis"], 1] > rest[J["left_ankle"], 1]


def test_rest_joints_from_missing_model(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        sk.rest_joints_from_model(tmp_path / "SMPLX_NEUTRAL.npz")


def test_fk_of_the_body_alone_equals_the_whole_skeletons_body():
    """A prefix of the joints (parents precede children) gives those joints of the full FK."""
    rots = sk.aa_to_matrix(np.random.default_rng(3).normal(0, 0.4, (4, 55, 3)))
    np.testing.assert_allclose(sk.forward_kinematics(rots[:, :22]), sk.forward_kinematics(rots)[:, :22], atol=1e-12)


def test_fk_rest_pose_reproduces_rest_joints():
    rots = np.broadcast_to(np.eye(3), (3, 55, 3, 3))
    np.testing.assert_allclose(sk.forward_kinematics(rots, sk.REST_JOINTS),
                               np.broadcast_to(sk.REST_JOINTS, (3, 55, 3)), atol=1e-7)
    trans = np.array([0.5, -0.2, 1.0])
    np.testing.assert_allclose(sk.joint_positions(np.zeros((2, 55, 3)), np.tile(trans, (2, 1))),
                               np.broadcast_to(sk.REST_JOINTS + trans, (2, 55, 3)), atol=1e-6)


def test_fk_elbow_rotation_moves_wrist():
    rest = sk.REST_JOINTS.astype(np.float64)
    poses = np.zeros((1, 55, 3))
    poses[0, J["left_elbow"]] = (0.0, 0.0, np.pi / 2)  # 90 degrees about z: forearm swings to +y
    pos = sk.joint_positions(poses)[0]
    el, wr = rest[J["left_elbow"]], rest[J["left_wrist"]]
    d = wr - el
    np.testing.assert_allclose(pos[J["left_elbow"]], el, atol=1e-7)
    np.testing.assert_allclose(pos[J["left_wrist"]], el + (-d[1], d[0], d[2]), atol=1e-7)
    np.testing.assert_allclose(pos[J["right_wrist"]], rest[J["right_wrist"]], atol=1e-7)
    # the hand moves rigidly with the forearm
    np.testing.assert_allclose(np.linalg.norm(pos[J["left_middle3"]] - pos[J["left_elbow"]]),
                               np.linalg.norm(rest[J["left_middle3"]] - el), atol=1e-7)
    # torch gives the same answer through the same code
    out = sk.joint_positions(torch.tensor(poses))
    assert isinstance(out, torch.Tensor)
    np.testing.assert_allclose(out.numpy(), pos[None], atol=1e-10)

"""Rotation conversions: round trips, small angles, slerp, 6D, numpy and torch alike."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from speech_gestures.core.motion import rotations as rot

# (backend, dtype, tolerance): float32 keeps ~1e-7 relative precision, a few ulps per conversion.
CASES = [("numpy", np.float64, 1e-10), ("numpy", np.float32, 1e-5),
         ("torch", torch.float64, 1e-10), ("torch", torch.float32, 1e-5)]


def random_aa(n: int, seed: int = 0, max_angle: float = np.pi - 1e-3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis * rng.uniform(0.0, max_angle, size=(n, 1))


def as_backend(x: np.ndarray, backend: str, dtype):
    return torch.tensor(x, dtype=dtype) if backend == "torch" else x.astype(dtype)


def to_np(x) -> np.ndarray:
    x = x.detach().numpy() if isinstance(x, torch.Tensor) else x
    return x.astype(np.float64)


@pytest.mark.parametrize("backend,dtype,tol", CASES)
def test_round_trips(backend, dtype, tol):
    aa_np = random_aa(2 * 3 * 50).reshape(2, 3, 50, 3)  # leading batch dims
    aa = as_backend(aa_np, backend, dtype)
    q = rot.aa_to_quat(aa)
    m = rot.aa_to_matrix(aa)
    d6 = rot.aa_to_6d(aa)
    for out in (q, m, d6):
        assert type(out) is type(aa) and out.dtype == aa.dtype
    assert q.shape == (2, 3, 50, 4) and m.shape == (2, 3, 50, 3, 3) and d6.shape == (2, 3, 50, 6)
    # angles stay below pi, so axis-angle is unique and must come back exactly
    for back in (rot.quat_to_aa(q), rot.matrix_to_aa(m), rot.sixd_to_aa(d6)):
        np.testing.assert_allclose(to_np(back), aa_np, atol=20 * tol)
    np.testing.assert_allclose(to_np(rot.quat_to_matrix(q)), to_np(m), atol=tol)
    np.testing.assert_allclose(to_np(rot.matrix_to_quat(m)), to_np(q), atol=tol)  # both w >= 0
    np.testing.assert_allclose(to_np(rot.sixd_to_matrix(rot.matrix_to_6d(m))), to_np(m), atol=tol)
    # 6D is the first two columns
    np.testing.assert_array_equal(to_np(d6)[..., :3], to_np(m)[..., :, 0])
    np.testing.assert_array_equal(to_np(d6)[..., 3:], to_np(m)[..., :, 1])


def test_matches_rodrigues():
    aa = random_aa(100, seed=1)
    angle = np.linalg.norm(aa, axis=-1)[:, None, None]
    k = aa / angle[..., 0]
    kx = np.zeros((100, 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx -= kx.transpose(0, 2, 1)
    expected = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
    np.testing.assert_allclose(rot.aa_to_matrix(aa), expected, atol=1e-12)


def test_near_pi_matrix_to_quat_is_stable():
    aa = random_aa(200, seed=2)
    aa = aa / np.linalg.norm(aa, axis=-1, keepdims=True) * (np.pi - 1e-7)
    m = rot.aa_to_matrix(aa)
    # at pi axis-angle is ambiguous in sign, so compare the rotations themselves
    np.testing.assert_allclose(rot.aa_to_matrix(rot.matrix_to_aa(m)), m, atol=1e-9)


@pytest.mark.parametrize("scale", [0.0, 1e-12, 1e-8, 1e-5, 9e-4, 1.1e-3])
def test_small_angles(scale):
    aa = random_aa(20, seed=3) / np.pi * scale
    q = rot.aa_to_quat(aa)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(rot.quat_to_aa(q), aa, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(rot.matrix_to_aa(rot.aa_to_matrix(aa)), aa, rtol=1e-6, atol=1e-15)
    # w close to -1 is the same small rotation: it must not come back as an angle near 2 pi
    np.testing.assert_allclose(rot.quat_to_aa(-q), aa, rtol=1e-9, atol=1e-18)


def test_torch_gradients_finite_at_identity():
    aa = torch.zeros(4, 3, dtype=torch.float64, requires_grad=True)
    rot.matrix_to_aa(rot.aa_to_matrix(aa)).sum().backward()
    np.testing.assert_allclose(aa.grad.numpy(), 1.0, atol=1e-12)  # the round trip is identity
    aa = torch.tensor(random_aa(8, seed=4), requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: rot.sixd_to_aa(rot.aa_to_6d(a)), (aa,))


def test_quat_mul_and_conjugate():
    a, b = rot.aa_to_quat(random_aa(50, seed=5)), rot.aa_to_quat(random_aa(50, seed=6))
    np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_mul(a, b)),
                               rot.quat_to_matrix(a) @ rot.quat_to_matrix(b), atol=1e-12)
    ident = rot.quat_mul(a, rot.quat_conjugate(a))
    np.testing.assert_allclose(ident, np.broadcast_to([1.0, 0, 0, 0], ident.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(rot.quat_normalize(3.0 * a), axis=-1), 1.0)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_slerp(backend):
    q0 = rot.aa_to_quat(random_aa(30, seed=7))
    q1 = rot.aa_to_quat(random_aa(30, seed=8))
    q0t, q1t = (torch.tensor(q0), torch.tensor(q1)) if backend == "torch" else (q0, q1)
    np.testing.assert_allclose(to_np(rot.quat_slerp(q0t, q1t, 0.0)), q0, atol=1e-12)
    end = to_np(rot.quat_slerp(q0t, q1t, 1.0))
    np.testing.assert_allclose(np.abs(np.sum(end * q1, -1)), 1.0, atol=1e-12)  # q1 or -q1

    def angle(a, b):  # rotation angle between two unit quaternions
        return 2 * np.arccos(np.clip(np.abs(np.sum(a * b, -1)), 0, 1))

    mid = to_np(rot.quat_slerp(q0t, q1t, 0.5))
    np.testing.assert_allclose(angle(q0, mid), angle(q0, q1) / 2, atol=1e-7)
    np.testing.assert_allclose(angle(mid, q1), angle(q0, q1) / 2, atol=1e-7)
    # shortest path: -q1 is the same rotation, so the result must not change
    np.testing.assert_allclose(to_np(rot.quat_slerp(q0t, -q1t, 0.3)),
                               to_np(rot.quat_slerp(q0t, q1t, 0.3)), atol=1e-12)
    # t broadcast per element
    t = np.linspace(0, 1, 30)
    out = to_np(rot.quat_slerp(q0t, q1t, torch.tensor(t) if backend == "torch" else t))
    np.testing.assert_allclose(angle(q0, out), t * angle(q0, q1), atol=1e-7)


def test_slerp_nearly_identical():
    q0 = rot.aa_to_quat(np.array([[0.3, -0.2, 0.1]]))
    q1 = rot.aa_to_quat(np.array([[0.3, -0.2, 0.1 + 1e-9]]))
    out = rot.quat_slerp(q0, q1, 0.5)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, (q0 + q1) / 2, atol=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_sixd_to_matrix_is_rotation(backend):
    d6 = np.random.default_rng(9).normal(size=(500, 6))
    m = to_np(rot.sixd_to_matrix(torch.tensor(d6) if backend == "torch" else d6))
    np.testing.assert_allclose(m.transpose(0, 2, 1) @ m, np.broadcast_to(np.eye(3), m.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    # Gram-Schmidt keeps the direction of the first column
    first = d6[:, :3] / np.linalg.norm(d6[:, :3], axis=-1, keepdims=True)
    np.testing.assert_allclose(m[:, :, 0], first, atol=1e-12)


def test_numpy_path_never_imports_torch():
    code = (
        "import sys, numpy as np\n"
        "from speech_gestures.core.motion import rotations, skeleton, clip\n"
        "aa = np.random.default_rng(0).normal(size=(4, 55, 3))\n"
        "clip.body_features(aa); skeleton.joint_positions(aa)\n"
        "rotations.quat_slerp(rotations.aa_to_quat(aa), rotations.aa_to_quat(-aa), 0.5)\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr

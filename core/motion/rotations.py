"""Rotation conversions for numpy arrays and torch tensors.

Every function takes a numpy array or a torch tensor, batched over any leading dims ``(...)``, and
returns the same type (torch results stay differentiable, also at the identity). There is one
implementation per function; the few array-library calls that differ live in a small backend
namespace picked from the input's type, so torch is imported only when a tensor is passed in and
this module works from Blender's Python without torch.

Conventions: quaternions are ``(w, x, y, z)`` (Blender's order), axis-angle is ``axis * angle``,
rotation matrices act on column vectors, and 6D is the first two COLUMNS of the matrix,
``concat(m[..., :, 0], m[..., :, 1])`` (Zhou et al. 2019).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np

Array = Any  # np.ndarray or torch.Tensor; kept loose so torch need not be importable

# Below this squared norm the Taylor series is used instead of dividing by a vanishing angle
# (angle < 1e-3 rad; the dropped terms are < 1e-12 relative, under float64 resolution).
_SMALL_SQ = 1e-6

_NUMPY_OPS = SimpleNamespace(
    is_torch=False,
    sqrt=np.sqrt, sin=np.sin, cos=np.cos, acos=np.arccos, atan2=np.arctan2, where=np.where,
    stack=lambda xs, axis: np.stack(xs, axis=axis),
    cat=lambda xs, axis: np.concatenate(xs, axis=axis),
    sum=lambda x, axis, keepdims=False: np.sum(x, axis=axis, keepdims=keepdims),
    clip=lambda x, lo=None, hi=None: np.clip(x, lo, hi),
    argmax=lambda x, axis: np.argmax(x, axis=axis),
    broadcast_to=np.broadcast_to,
    arange=lambda n, like: np.arange(n),
    like=lambda v, like: np.asarray(v, dtype=like.dtype),
    take=lambda x, index: np.take_along_axis(x, index, axis=-1),  # along the last axis
)
_TORCH_OPS: SimpleNamespace | None = None


def _torch_ops() -> SimpleNamespace:
    global _TORCH_OPS
    if _TORCH_OPS is None:
        import torch

        _TORCH_OPS = SimpleNamespace(
            is_torch=True,
            sqrt=torch.sqrt, sin=torch.sin, cos=torch.cos, acos=torch.acos, atan2=torch.atan2,
            where=torch.where,
            stack=lambda xs, axis: torch.stack(xs, dim=axis),
            cat=lambda xs, axis: torch.cat(xs, dim=axis),
            sum=lambda x, axis, keepdims=False: torch.sum(x, dim=axis, keepdim=keepdims),
            clip=lambda x, lo=None, hi=None: torch.clamp(x, min=lo, max=hi),
            argmax=lambda x, axis: torch.argmax(x, dim=axis),
            broadcast_to=torch.broadcast_to,
            arange=lambda n, like: torch.arange(n, device=like.device),
            like=lambda v, like: torch.as_tensor(v, dtype=like.dtype, device=like.device),
            take=lambda x, index: torch.take_along_dim(x, index, dim=-1),
        )
    return _TORCH_OPS


def is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def float_array_and_ops(x: Any) -> tuple[Array, SimpleNamespace]:
    """Return ``x`` as a floating array of its own library and that library's ops."""
    if is_torch(x):
        ops = _torch_ops()
        if not x.is_floating_point():
            import torch

            x = x.to(torch.get_default_dtype())
        return x, ops
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    return x, _NUMPY_OPS


def _safe_sqrt(ops: SimpleNamespace, sq: Array, small: Array) -> Array:
    # sqrt has an infinite derivative at 0; feeding 1 where the value is unused keeps torch
    # gradients finite (the discarded branch of `where` still gets a 0 * grad product).
    return ops.sqrt(ops.where(small, 1.0, sq))


# -- quaternions --------------------------------------------------------------------------------


def quat_normalize(q: Array, eps: float = 1e-12) -> Array:
    """Unit quaternions. ``q`` (..., 4) -> (..., 4)."""
    q, ops = float_array_and_ops(q)
    norm = ops.sqrt(ops.clip(ops.sum(q * q, -1, keepdims=True), eps * eps))
    return q / norm


def quat_conjugate(q: Array) -> Array:
    """Conjugate (the inverse for unit quaternions). (..., 4) -> (..., 4)."""
    q, ops = float_array_and_ops(q)
    return ops.cat([q[..., :1], -q[..., 1:]], -1)


def quat_mul(a: Array, b: Array) -> Array:
    """Hamilton product ``a * b`` (rotate by ``b``, then ``a``). (..., 4), (..., 4) -> (..., 4)."""
    a, ops = float_array_and_ops(a)
    b, _ = float_array_and_ops(b)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return ops.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], -1)


def quat_slerp(q0: Array, q1: Array, t: Array | float) -> Array:
    """Spherical interpolation along the shortest arc.

    ``q0``, ``q1`` (..., 4) unit quaternions; ``t`` a scalar or an array broadcastable to
    ``q0.shape[:-1]`` (0 gives ``q0``, 1 gives ``q1`` or ``-q1``). Returns (..., 4), unit length.
    """
    q0, ops = float_array_and_ops(q0)
    q1, _ = float_array_and_ops(q1)
    t = ops.like(t, q0)[..., None]  # (..., 1)
    dot = ops.sum(q0 * q1, -1, keepdims=True)
    # q and -q are the same rotation: flip q1 into q0's hemisphere to take the short way round.
    q1 = ops.where(dot < 0, -q1, q1)
    dot = ops.clip(abs(dot), hi=1.0)
    # Nearly identical quaternions: sin(theta) -> 0, so fall back to normalised lerp.
    near = dot > 1.0 - 1e-6
    theta = ops.acos(ops.where(near, 0.5, dot))
    sin_theta = ops.sin(theta)
    w0 = ops.where(near, 1.0 - t, ops.sin((1.0 - t) * theta) / sin_theta)
    w1 = ops.where(near, t, ops.sin(t * theta) / sin_theta)
    return quat_normalize(w0 * q0 + w1 * q1)


# -- axis-angle <-> quaternion ------------------------------------------------------------------


def aa_to_quat(aa: Array) -> Array:
    """Axis-angle (..., 3) -> unit quaternion (..., 4) with w >= 0 for angles <= pi."""
    aa, ops = float_array_and_ops(aa)
    sq = ops.sum(aa * aa, -1, keepdims=True)  # angle^2, (..., 1)
    small = sq < _SMALL_SQ
    angle = _safe_sqrt(ops, sq, small)
    half = 0.5 * angle
    # sin(a/2)/a = 1/2 - a^2/48 + ...; cos(a/2) = 1 - a^2/8 + ...
    k = ops.where(small, 0.5 - sq / 48.0, ops.sin(half) / angle)
    w = ops.where(small, 1.0 - sq / 8.0, ops.cos(half))
    return ops.cat([w, aa * k], -1)


def quat_to_aa(q: Array) -> Array:
    """Quaternion (..., 4) -> axis-angle (..., 3) with angle in [0, pi]."""
    q, ops = float_array_and_ops(q)
    q = ops.where(q[..., :1] < 0, -q, q)  # same rotation; w >= 0 keeps the angle <= pi
    w, xyz = q[..., :1], q[..., 1:]
    sq = ops.sum(xyz * xyz, -1, keepdims=True)  # sin(angle/2)^2 for unit q
    small = sq < _SMALL_SQ
    s = _safe_sqrt(ops, sq, small)
    # angle / sin(angle/2) = 2 atan2(s, w) / s; near w = 1 its series is 2/w - 2 s^2 / (3 w^3).
    w_safe = ops.where(small, w, 1.0)
    k = ops.where(small, 2.0 / w_safe - 2.0 * sq / (3.0 * w_safe ** 3), 2.0 * ops.atan2(s, w) / s)
    return xyz * k


# -- quaternion <-> matrix ----------------------------------------------------------------------


def quat_to_matrix(q: Array) -> Array:
    """Quaternion (..., 4), any non-zero norm -> rotation matrix (..., 3, 3)."""
    q, ops = float_array_and_ops(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    s = 2.0 / ops.sum(q * q, -1)  # divides out the norm, so q need not be unit
    rows = [
        [1.0 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1.0 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1.0 - s * (x * x + y * y)],
    ]
    return ops.stack([ops.stack(r, -1) for r in rows], -2)


def matrix_to_quat(m: Array) -> Array:
    """Rotation matrix (..., 3, 3) -> unit quaternion (..., 4) with w >= 0.

    Each of the four components can be recovered from the diagonal; dividing by the largest one
    (always >= 1/2) keeps every case well conditioned, including 180-degree rotations.
    """
    m, ops = float_array_and_ops(m)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 w^2, 4 x^2, 4 y^2, 4 z^2 for a proper rotation
    sq = ops.stack([1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22,
                    1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22], -1)
    positive = sq > 0
    two_abs = ops.where(positive, ops.sqrt(ops.where(positive, sq, 1.0)), 0.0)  # 2|w|, 2|x|, ...
    # Candidate row c is 4 * q_c * q, so dividing it by 2 * (2 |q_c|) gives q up to sign. Its
    # entries are among 10 values (the 4 diagonal sums, 6 off-diagonal sums / differences): only
    # the row of the largest |q_c| is gathered from them (_QUAT_ROWS), not all four built.
    vals = ops.cat([sq, ops.stack([m21 - m12, m02 - m20, m10 - m01, m10 + m01, m02 + m20, m12 + m21], -1)], -1)
    best = ops.argmax(two_abs, -1)[..., None]  # (..., 1)
    index = ops.like(_QUAT_ROWS, best)[best[..., 0]]  # (..., 4) positions in vals
    q = ops.take(vals, index) / (2.0 * ops.clip(ops.take(two_abs, best), lo=0.1))
    q = ops.where(q[..., :1] < 0, -q, q)
    return quat_normalize(q)


# Positions in matrix_to_quat's ``vals`` (sq0..sq3, m21-m12, m02-m20, m10-m01, m10+m01, m02+m20,
# m12+m21) of candidate row c = 0..3 (w, x, y, z).
_QUAT_ROWS = np.array([[0, 4, 5, 6], [4, 1, 7, 8], [5, 7, 2, 9], [6, 8, 9, 3]])


# -- compositions -------------------------------------------------------------------------------


def aa_to_matrix(aa: Array) -> Array:
    """Axis-angle (..., 3) -> rotation matrix (..., 3, 3)."""
    return quat_to_matrix(aa_to_quat(aa))


def matrix_to_aa(m: Array) -> Array:
    """Rotation matrix (..., 3, 3) -> axis-angle (..., 3), angle in [0, pi]."""
    return quat_to_aa(matrix_to_quat(m))


def matrix_to_6d(m: Array) -> Array:
    """Rotation matrix (..., 3, 3) -> 6D (..., 6): first column, then second column."""
    m, ops = float_array_and_ops(m)
    return ops.cat([m[..., :, 0], m[..., :, 1]], -1)


def sixd_to_matrix(d6: Array, eps: float = 1e-8) -> Array:
    """6D (..., 6) -> rotation matrix (..., 3, 3) by Gram-Schmidt (any input gives det = +1)."""
    d6, ops = float_array_and_ops(d6)

    def unit(v: Array) -> Array:
        return v / ops.sqrt(ops.clip(ops.sum(v * v, -1, keepdims=True), eps * eps))

    b1 = unit(d6[..., :3])
    a2 = d6[..., 3:]
    b2 = unit(a2 - ops.sum(b1 * a2, -1, keepdims=True) * b1)
    b3 = ops.stack([  # b1 x b2
        b1[..., 1] * b2[..., 2] - b1[..., 2] * b2[..., 1],
        b1[..., 2] * b2[..., 0] - b1[..., 0] * b2[..., 2],
        b1[..., 0] * b2[..., 1] - b1[..., 1] * b2[..., 0],
    ], -1)
    return ops.stack([b1, b2, b3], -1)  # as columns


def aa_to_6d(aa: Array) -> Array:
    """Axis-angle (..., 3) -> 6D (..., 6)."""
    return matrix_to_6d(aa_to_matrix(aa))


def sixd_to_aa(d6: Array) -> Array:
    """6D (..., 6) -> axis-angle (..., 3)."""
    return matrix_to_aa(sixd_to_matrix(d6))

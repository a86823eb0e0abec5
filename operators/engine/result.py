"""The engine's answer to a generate or reroll request, as the armature's bone rotations.

The result event names an ``.npz`` with ``quats`` (K, N, 21, 4) SMPL-X body rotations (w, x, y, z)
and ``tokens`` (K, S, D); this module checks its shapes against the request and converts the
rotations to the armature's bones (operators/rig/armature.py).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from ...errors import EngineError, MotionError
from ..rig.armature import smplx_to_bone_quats


def load_result_npz(result: dict) -> tuple[np.ndarray, np.ndarray]:
    """(quats (K, N, 21, 4) float64, tokens (K, S, D) int64) from the engine's result file."""
    path = result.get("npz")
    if not path or not os.path.isfile(path):
        raise EngineError(f"The engine's result file is missing: {path!r}.", "Try again; report it if it persists.")
    with np.load(path) as data:
        return np.asarray(data["quats"], dtype=np.float64), np.asarray(data["tokens"], dtype=np.int64)


def result_finger_offsets(result: dict, candidates: int, num_frames: int) -> np.ndarray | None:
    """The engine's finger offsets (K, N, 30, 3) from the relaxed hand, or None when its model makes
    no finger motion (then the rig gets the relaxed hand)."""
    with np.load(result["npz"]) as data:
        if "hands" not in data.files:
            return None
        hands = np.asarray(data["hands"], dtype=np.float64)
    if hands.shape != (candidates, num_frames, 30, 3):
        raise MotionError(f"The engine returned finger motion of shape {hands.shape}, expected "
                          f"({candidates}, {num_frames}, 30, 3).", "The extension and engine versions may differ.")
    return hands


def result_bone_quats(result: dict, arm: Any, bones: list[str], candidates: int, num_frames: int,
                      tokens_shape: tuple[int, int] | None, hint: str,
                      target: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """The engine's motion as the armature's bone quaternions (K, N, B, 4), and its tokens (K, S, D).

    ``target`` (operators/rig/target.py RigTarget) converts for any mapped rig; None: ``bones`` are SMPL-X
    joints of an SMPL-X armature. Raises MotionError (with ``hint``) when the shapes are not the
    requested ``candidates`` x ``num_frames`` x 21 joints, or the tokens are not ``(K, *tokens_shape)`` (any (K, S, D) when None).
    """
    quats, tokens = load_result_npz(result)
    want_q = (candidates, num_frames, 21 if target is not None else len(bones), 4)
    tokens_ok = tokens.ndim == 3 and tokens.shape[0] == candidates
    if tokens_shape is not None:
        tokens_ok = tokens_ok and tokens.shape[1:] == tuple(tokens_shape)
    if quats.shape != want_q or not tokens_ok:
        want_t = f" / ({candidates}, {', '.join(map(str, tokens_shape))})" if tokens_shape is not None else ""
        raise MotionError(f"The engine returned motion of shape {quats.shape} / tokens {tokens.shape}, expected "
                          f"{want_q}{want_t}.", hint)
    if target is not None:
        k, n = quats.shape[:2]
        return target.to_bones(quats.reshape(k * n, 21, 4)).reshape(k, n, len(target.bones), 4), tokens
    return smplx_to_bone_quats(arm, bones, quats), tokens

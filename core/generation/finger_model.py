"""Finger motion from arm motion: a small linear model fitted on finger mocap (BEAT2 has it).

The token model makes the 21 body joints only. Fingers in speech move with the arms (they open on
strokes, relax in holds), so this predicts the 30 finger joints' offsets from the relaxed hand
(BEAT2 / SMPL-X ``flat_hand_mean=False`` convention, joints 25-54) from the arm motion around each
frame:

    x_t = [6D rotations of collars, shoulders, elbows, wrists at t; their change over +-2 frames]
    c_t = W^T [x_t, 1]        (P,) coefficients on the P principal finger poses
    hand_t = mean + c_t B      (30 * 3,) axis-angle offsets

fitted by ridge regression at 20 fps (``fit``), stored as ``hands.json`` in a model folder. It is
deterministic and per-frame (with +-2 frames of context), so a reroll's frames get the same hands
the whole take would. A folder without ``hands.json`` gives no finger motion (a relaxed hand).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ...errors import ModelError, MotionError
from ...limits import check
from ..motion.clip import load_motion, resample_motion
from ..motion.rotations import aa_to_6d, quat_to_matrix, matrix_to_6d

MODEL_FPS = 20.0
HANDS_FILE = "hands.json"
# Body joints (SMPL-X index) whose motion drives the fingers: collars, shoulders, elbows, wrists.
ARM_INPUTS = (13, 14, 16, 17, 18, 19, 20, 21)
CONTEXT = 2  # frames on each side whose change is an input
NUM_INPUTS = 5 * 6 * len(ARM_INPUTS) + 1  # F_in of _inputs: rotations, 4 changes, the bias
# Largest magnitude a stored value may have: fitted values are below 100; far larger finite ones
# (1e308) overflow to infinite fingers at prediction.
MAX_VALUE = 1e6
MAX_SCALE = 10.0  # fit clips the gain to [1, 3]
RETRAIN = "Retrain it with 'speech-gestures train-hands', or delete it for relaxed hands."


def _inputs(arm6d: np.ndarray) -> np.ndarray:
    """(N, len(ARM_INPUTS) * 6) arm rotations -> (N, F_in) features with their local changes."""
    n = len(arm6d)
    pad = np.pad(arm6d, ((CONTEXT, CONTEXT), (0, 0)), mode="edge")
    parts = [arm6d] + [pad[CONTEXT + d: CONTEXT + d + n] - arm6d for d in (-2, -1, 1, 2)]
    return np.concatenate(parts + [np.ones((n, 1))], axis=1)  # (N, 5 * 48 + 1)


@dataclass(frozen=True)
class HandModel:
    mean: np.ndarray    # (90,) mean finger offsets (axis-angle, joints 25-54)
    basis: np.ndarray   # (P, 90) principal finger poses
    weights: np.ndarray  # (F_in, P) ridge weights, the last row the bias
    scale: float        # finger motion gain at prediction (ridge shrinks the motion; see fit)

    def predict(self, body_quats: np.ndarray) -> np.ndarray:
        """(N, 21, 4) body rotations (joints 1-21, wxyz) at 20 fps -> (N, 30, 3) finger offsets."""
        arm = matrix_to_6d(quat_to_matrix(np.asarray(body_quats, np.float64)[:, [j - 1 for j in ARM_INPUTS]]))
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported below, as an error
            coef = _inputs(arm.reshape(len(arm), -1)) @ self.weights  # (N, P)
            hands = (self.mean + self.scale * coef @ self.basis).reshape(-1, 30, 3)
        if not np.isfinite(hands).all():  # as the body's: a take is never written with non-finite fingers
            raise ModelError("The finger model gave non-finite finger rotations for this take.", RETRAIN)
        return hands

    def to_json(self) -> dict:
        return {"__type__": "HandModel", "arm_inputs": list(ARM_INPUTS), "context": CONTEXT,
                "mean": self.mean.tolist(), "basis": self.basis.tolist(), "weights": self.weights.tolist(),
                "scale": self.scale}

    @classmethod
    def from_json(cls, d: dict, name: str = HANDS_FILE) -> "HandModel":
        try:
            if not isinstance(d, dict):
                raise ValueError(f"it holds {type(d).__name__}, not an object")
            if d.get("__type__") != "HandModel" or tuple(d["arm_inputs"]) != ARM_INPUTS or d["context"] != CONTEXT:
                raise ValueError("another layout")
            scale = d["scale"]
            if isinstance(scale, bool) or not isinstance(scale, (int, float)):
                raise ValueError(f"scale is {str(scale)[:40]!r}, not a number")
            m = cls(np.asarray(d["mean"], np.float64), np.asarray(d["basis"], np.float64),
                    np.asarray(d["weights"], np.float64), float(scale))
            p = m.basis.shape[0] if m.basis.ndim == 2 else 0
            if m.mean.shape != (90,) or m.basis.shape != (p, 90) or not 1 <= p <= 90 \
                    or m.weights.shape != (NUM_INPUTS, p):
                raise ValueError(f"shapes mean {m.mean.shape}, basis {m.basis.shape}, weights {m.weights.shape}; "
                                 f"expected (90,), (P, 90), ({NUM_INPUTS}, P) with P from 1 to 90")
            if not all(np.isfinite(a).all() and np.abs(a).max() <= MAX_VALUE for a in (m.mean, m.basis, m.weights)):
                raise ValueError(f"values that are not finite or beyond {MAX_VALUE:g}")
            if not (np.isfinite(m.scale) and 0.0 <= m.scale <= MAX_SCALE):
                raise ValueError(f"scale {m.scale!r}, expected from 0 to {MAX_SCALE:g}")
        except (KeyError, TypeError, ValueError, OverflowError) as err:
            raise ModelError(f"The finger model {name} is damaged or of another version ({err}).", RETRAIN) from None
        return m


def fit(motion_files: Sequence[str | Path], components: int = 8, ridge: float = 1.0) -> tuple[HandModel, dict]:
    """Fit the hand model on SMPL-X motion files with finger mocap; returns it and fit statistics.

    The held-out last 15 % of each file measures the fit (R^2 of the finger poses). Ridge shrinks
    the predicted motion, so ``scale`` restores the training data's finger speed on average.
    Options out of range are refused first, before any file is read (and so before hands.json is
    replaced): ``ridge`` NaN fits NaN fingers, ``components`` 0 a model that cannot predict.
    """
    components = int(check("components", components, "--components"))
    ridge = float(check("ridge", ridge, "--ridge"))
    xs, ys = [], []
    for path in motion_files:
        m = resample_motion(load_motion(path), MODEL_FPS)
        hands = m.poses[:, 25:55].reshape(len(m.poses), 90).astype(np.float64)
        if np.abs(hands).max() < 1e-6:
            raise MotionError(f"{path} has no finger motion (all finger joints are zero).",
                              "Fit the hand model on mocap with fingers, e.g. BEAT2's smplxflame_30 files.")
        arm = aa_to_6d(m.poses[:, list(ARM_INPUTS)].astype(np.float64)).reshape(len(m.poses), -1)
        xs.append(_inputs(arm))
        ys.append(hands)
    if not xs:
        raise MotionError("No motion files to fit the hand model on.", "Pass one or more .npz files.")
    split = [int(0.85 * len(x)) for x in xs]
    x_tr = np.concatenate([x[:s] for x, s in zip(xs, split)])
    y_tr = np.concatenate([y[:s] for y, s in zip(ys, split)])
    mean = y_tr.mean(0)
    _, _, vt = np.linalg.svd(y_tr - mean, full_matrices=False)
    basis = vt[:components]  # (P, 90)
    target = (y_tr - mean) @ basis.T  # (N, P)
    reg = ridge * np.eye(x_tr.shape[1])
    reg[-1, -1] = 0.0  # no penalty on the bias
    weights = np.linalg.solve(x_tr.T @ x_tr + reg, x_tr.T @ target)  # (F_in, P)
    pred = x_tr @ weights
    speed_true = np.abs(np.diff(target, axis=0)).mean()
    speed_pred = np.abs(np.diff(pred, axis=0)).mean()
    scale = float(np.clip(speed_true / max(speed_pred, 1e-9), 1.0, 3.0))
    model = HandModel(mean, basis, weights, scale)
    x_va = np.concatenate([x[s:] for x, s in zip(xs, split)])
    y_va = np.concatenate([y[s:] for y, s in zip(ys, split)])
    y_hat = mean + (x_va @ weights) @ basis
    r2 = 1.0 - ((y_va - y_hat) ** 2).sum() / max(((y_va - y_va.mean(0)) ** 2).sum(), 1e-12)
    stats = {"frames": int(len(x_tr)), "validation_frames": int(len(x_va)), "components": components,
             "validation_r2": float(r2), "scale": scale}
    return model, stats


def save(folder: str | Path, model: HandModel) -> Path:
    path = Path(folder) / HANDS_FILE
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(model.to_json()))
    tmp.replace(path)
    return path


def load(folder: str | Path) -> HandModel | None:
    """The folder's hand model, or None when it has none (relaxed hands)."""
    path = Path(folder) / HANDS_FILE
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as err:
        raise ModelError(f"The finger model {path} cannot be read ({err}).", RETRAIN) from None
    return HandModel.from_json(d, str(path))

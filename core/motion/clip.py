"""SMPL-X motion clips: the ``Motion`` container, BEAT2/AMASS ``.npz`` I/O, resampling, model
features and left/right mirroring.

Poses are axis-angle in the standard SMPL-X joint order (see ``skeleton.SMPLX_JOINT_NAMES``).
Files are read with ``allow_pickle=False`` always: a motion file must never run code.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import MotionError
from .rotations import aa_to_6d, aa_to_quat, quat_normalize, quat_slerp, quat_to_aa, sixd_to_aa
from .skeleton import MIRROR_JOINTS

log = logging.getLogger(__name__)

NUM_JOINTS = 55
_BLOCK_FRAMES = 4096  # frames converted at a time where a whole take's temporaries would grow with its length
BODY_SLICE = slice(1, 22)  # the model's 21 body joints (pelvis/global orientation excluded)
NUM_FEATURES = 21 * 6
DEFAULT_FPS = 30.0  # BEAT2's rate; assumed when a file does not say

# Width of `poses` -> SMPL-X joint indices its joints go to, in file order.
_LAYOUTS: dict[int, np.ndarray] = {
    165: np.arange(55),  # SMPL-X: all 55 joints
    156: np.r_[0:22, 25:55],  # SMPL-H: 22 body + 2 x 15 hand joints (no jaw, no eyes)
    66: np.arange(22),  # global orientation + 21 body joints
    63: np.arange(1, 22),  # 21 body joints only
}


@dataclass
class Motion:
    """One SMPL-X clip.

    poses (N, 55, 3) float32 axis-angle; trans (N, 3) float32 root translation in metres;
    fps frames per second; betas (B,) float32 shape coefficients; gender and model as in the file.
    """

    poses: np.ndarray
    trans: np.ndarray
    fps: float
    betas: np.ndarray = field(default_factory=lambda: np.zeros(10, np.float32))
    gender: str = "neutral"
    model: str = "smplx"

    def __post_init__(self) -> None:
        self.poses = np.asarray(self.poses, np.float32)
        self.trans = np.asarray(self.trans, np.float32)
        self.betas = np.asarray(self.betas, np.float32).reshape(-1)
        self.fps = float(self.fps)
        n = self.poses.shape[0] if self.poses.ndim == 3 else -1
        if self.poses.shape != (n, NUM_JOINTS, 3):
            raise MotionError(f"Motion poses must have shape (N, 55, 3), got {self.poses.shape}.",
                              "Reshape SMPL-X axis-angle poses to (frames, 55, 3).")
        if self.trans.shape != (n, 3):
            raise MotionError(f"Motion trans must have shape ({n}, 3), got {self.trans.shape}.",
                              "Give one root translation per pose frame.")
        if not (self.fps > 0 and math.isfinite(self.fps)):
            raise MotionError(f"Motion fps must be positive, got {self.fps}.",
                              "Set the capture frame rate, e.g. 30.")

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def duration(self) -> float:
        """Seconds covered, ``num_frames / fps`` (each frame lasts 1/fps)."""
        return self.num_frames / self.fps

    @classmethod
    def from_body_quats(cls, quats: np.ndarray, fps: float) -> "Motion":
        """SMPL-X motion from the 21 body joints' rotations (N, 21, 4) (w, x, y, z), as the model
        makes them: root, jaw, eyes, hands and translation at rest; betas / gender / model as the
        SMPL-X 2020 neutral body that BEAT2 files name."""
        n = int(quats.shape[0])
        poses = np.zeros((n, NUM_JOINTS, 3), np.float32)
        # In blocks of frames: the float64 conversion and its temporaries would otherwise be ~4x
        # the take itself (94 MB per 20-minute take), the peak of writing a long clip's takes.
        for a in range(0, n, _BLOCK_FRAMES):
            block = np.asarray(quats[a:a + _BLOCK_FRAMES], np.float64)  # (<= _BLOCK_FRAMES, 21, 4)
            poses[a:a + _BLOCK_FRAMES, 1:22] = quat_to_aa(block)
        return cls(poses=poses, trans=np.zeros((n, 3), np.float32), fps=fps,
                   betas=np.zeros(300, np.float32), gender="neutral", model="smplx2020")


# -- file I/O -----------------------------------------------------------------------------------


def _scalar_str(value: np.ndarray) -> str:
    v = value.item() if value.ndim == 0 else value.reshape(-1)[0]
    return v.decode() if isinstance(v, bytes) else str(v)


def load_motion(path: str | Path) -> Motion:
    """Read a BEAT2 / AMASS ``.npz`` into a ``Motion`` with SMPL-X joint order.

    ``poses`` may be (N, 165) SMPL-X, (N, 156) SMPL-H (jaw and eyes are set to zero), (N, 66)
    global orientation + body, or (N, 63) body only (global orientation zero). ``trans`` (N, 3)
    defaults to zeros, ``betas`` to ten zeros; the rate comes from ``mocap_frame_rate`` or
    ``mocap_framerate`` (30 fps with a warning if neither is present).
    """
    path = Path(path)
    hint = "Use a BEAT2/AMASS .npz with a 'poses' array of SMPL-X axis-angle rotations."
    if not path.is_file():
        raise MotionError(f"Motion file not found: {path}", "Check the path.")
    try:
        # numpy treats anything that is neither .npz nor .npy as a pickle, refused here
        npz = np.load(path, allow_pickle=False)
    except Exception as err:
        raise MotionError(f"Could not read motion file {path}: not an .npz archive ({err}).",
                          hint) from err
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise MotionError(f"{path} is a single .npy array, not an .npz archive.", hint)
    try:
        with npz:
            data = {k: npz[k] for k in npz.files}
    except ValueError as err:  # object arrays need pickle, which is refused on purpose
        raise MotionError(f"{path} holds pickled objects, which are not loaded for safety.",
                          "Re-save it with plain numeric/string arrays (np.savez).") from err
    except Exception as err:  # a truncated or corrupt archive
        raise MotionError(f"Could not read motion file {path}: {err}", hint) from err

    if "poses" not in data:
        raise MotionError(f"{path} has no 'poses' array (keys: {sorted(data)}).", hint)
    poses = data["poses"]
    if poses.ndim == 3 and poses.shape[-1] == 3:  # (N, J, 3) -> (N, 3J)
        poses = poses.reshape(poses.shape[0], -1)
    if poses.ndim != 2 or poses.shape[1] not in _LAYOUTS or poses.shape[0] == 0:
        raise MotionError(f"{path}: 'poses' has shape {poses.shape}, expected (N, 165) SMPL-X, "
                          "(N, 156) SMPL-H, (N, 66) or (N, 63) with N >= 1.", hint)
    if not np.all(np.isfinite(poses)):
        raise MotionError(f"{path}: 'poses' contains NaN or infinite values.", hint)
    n = poses.shape[0]
    full = np.zeros((n, NUM_JOINTS, 3), np.float32)
    full[:, _LAYOUTS[poses.shape[1]]] = poses.reshape(n, -1, 3)

    trans = data.get("trans")
    if trans is None:
        trans = np.zeros((n, 3), np.float32)
    elif trans.shape != (n, 3):
        raise MotionError(f"{path}: 'trans' has shape {trans.shape}, expected ({n}, 3).", hint)

    betas = data.get("betas", np.zeros(10, np.float32))
    if betas.ndim == 2:  # some exporters store one row per frame; the shape is constant
        betas = betas[0]

    rate = data.get("mocap_frame_rate", data.get("mocap_framerate"))
    if rate is None:
        log.warning("%s has no mocap_frame_rate; assuming %g fps.", path, DEFAULT_FPS)
        fps = DEFAULT_FPS
    else:
        fps = float(np.asarray(rate).reshape(-1)[0])

    gender = _scalar_str(data["gender"]) if "gender" in data else "neutral"
    model = _scalar_str(data["model"]) if "model" in data else "smplx"
    return Motion(full, trans, fps, betas, gender, model)


def save_motion(path: str | Path, motion: Motion) -> None:
    """Write ``motion`` in the BEAT2 layout, readable with ``allow_pickle=False``.

    Keys: poses (N, 165) float32, trans (N, 3), betas (B,), mocap_frame_rate (int32 when whole,
    as BEAT2, else float64), gender, model (0-d strings), expressions (N, 100) zeros. The file is
    written to ``path`` exactly (numpy would otherwise append ``.npz``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fps = motion.fps
    rate = np.array(int(fps), np.int32) if float(fps).is_integer() else np.array(fps, np.float64)
    from ..output_files import write_npz

    with open(path, "wb") as f:
        write_npz(
            f,
            poses=np.asarray(motion.poses.reshape(motion.num_frames, -1), np.float32),  # no copy: float32 already
            trans=motion.trans,
            betas=motion.betas,
            expressions=np.zeros((motion.num_frames, 100), np.float32),
            mocap_frame_rate=rate,
            gender=np.array(motion.gender),
            model=np.array(motion.model),
        )


# -- resampling ---------------------------------------------------------------------------------


def _sample_points(n: int, src_fps: float, dst_fps: float,
                   num_out: int | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bracketing source frames ``i0``, ``i1`` (M,) and blend weight ``frac`` (M,) of each output
    frame ``i`` at time ``i / dst_fps``. By default M covers the source span
    ``[0, (n - 1) / src_fps]`` and no further, so no frame is extrapolated; a larger ``num_out``
    holds the last frame."""
    if src_fps <= 0 or dst_fps <= 0:
        raise MotionError(f"Frame rates must be positive (got {src_fps} -> {dst_fps}).",
                          "Pass rates in frames per second.")
    if num_out is None:
        # the tiny epsilon keeps a last frame landing exactly on the span end despite rounding
        num_out = int(math.floor((n - 1) * dst_fps / src_fps + 1e-9)) + 1
    pos = np.arange(num_out) * src_fps / dst_fps  # source frame position; exact for whole rates
    i0 = np.clip(np.floor(pos).astype(np.int64), 0, n - 1)
    i1 = np.minimum(i0 + 1, n - 1)
    frac = np.clip(pos - i0, 0.0, 1.0)
    frac[i0 == n - 1] = 0.0
    return i0, i1, frac


def quats_at(q: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Quaternion tracks (N, J, 4) at fractional frame positions ``pos`` (M,) -> (M, J, 4).

    Each output is the shortest-path slerp of the two frames around its position (positions are
    clipped to [0, N - 1], so the ends are held); a whole position copies its frame unchanged. The
    one resampler: rate changes, partial spans and irregular keys (:func:`key_positions`) use it.
    """
    q = np.asarray(q)
    n = q.shape[0]
    pos = np.clip(np.asarray(pos, np.float64), 0.0, n - 1)
    i0 = np.floor(pos).astype(np.int64)
    i1 = np.minimum(i0 + 1, n - 1)
    frac = pos - i0
    out = quat_slerp(q[i0], q[i1], frac[:, None].astype(q.dtype))  # t (M, 1) over (M, J)
    exact = frac == 0
    out[exact] = q[i0[exact]]
    return out


def quats_at_smooth(q: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Like :func:`quats_at`, with a Catmull-Rom spline through the four frames around each
    position instead of a slerp of two: (N, J, 4) sign-continuous tracks, (M,) positions -> (M, J, 4).

    Why: a slerp between model frames moves at a constant speed from one frame to the next, so the
    speed jumps at every model frame; upsampled from 20 to 30 fps that showed as positional jerk
    of the wrists 1.6x real mocap's. The spline is C1 (the speed is continuous) and passes through
    every frame, so a whole position still copies its frame and nothing overshoots a held pose.
    The ends are held (the frame beyond an end is the end frame).
    """
    q = np.asarray(q)
    n = q.shape[0]
    pos = np.clip(np.asarray(pos, np.float64), 0.0, n - 1)
    i1 = np.floor(pos).astype(np.int64)
    t = (pos - i1)[:, None, None]
    p0, p1 = q[np.maximum(i1 - 1, 0)].astype(np.float64), q[i1].astype(np.float64)
    p2, p3 = q[np.minimum(i1 + 1, n - 1)].astype(np.float64), q[np.minimum(i1 + 2, n - 1)].astype(np.float64)
    # Neighbours into p1's hemisphere (tracks are sign-continuous; this guards a caller's that are not).
    p0, p2 = (_same_hemisphere(x, p1) for x in (p0, p2))
    p3 = _same_hemisphere(p3, p2)
    out = 0.5 * (2 * p1 + (p2 - p0) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t ** 2
                 + (3 * p1 - p0 - 3 * p2 + p3) * t ** 3)
    out = quat_normalize(out).astype(q.dtype)
    exact = t[:, 0, 0] == 0
    out[exact] = q[i1[exact]]
    return out


def _same_hemisphere(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q`` (..., 4) with each quaternion's sign flipped where it points away from ``ref``."""
    return q * np.where(np.sum(q * ref, axis=-1, keepdims=True) < 0, -1.0, 1.0)


def key_positions(key_frames: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Fractional positions in a sorted key list ``key_frames`` (K,) of ``frames`` (M,), for
    :func:`quats_at`: a frame on a key gets its index, one between keys a fraction, one outside is
    held at the first / last key."""
    key_frames = np.asarray(key_frames, np.float64)
    if len(key_frames) < 2:
        return np.zeros(len(frames))
    return np.interp(np.asarray(frames, np.float64), key_frames, np.arange(len(key_frames), dtype=np.float64))


def resample_quats(q: np.ndarray, src_fps: float, dst_fps: float,
                   num_out: int | None = None) -> np.ndarray:
    """Resample quaternion tracks (N, J, 4) from ``src_fps`` to ``dst_fps`` -> (M, J, 4).

    Output frame ``i`` is at time ``i / dst_fps`` and is the shortest-path slerp of the two source
    frames around it. By default M = floor((N - 1) / src_fps * dst_fps) + 1, the frames inside the
    source span; output frames landing on a source frame are copied from it unchanged.
    """
    i0, i1, frac = _sample_points(np.asarray(q).shape[0], src_fps, dst_fps, num_out)
    return quats_at(q, i0 + frac)


def output_positions(first: int, end: int, fps: float, num_model_frames: int,
                     model_fps: float = 20.0) -> tuple[int, int, np.ndarray]:
    """Which model-rate frames output frames ``[first, end)`` at ``fps`` need, and where they fall.

    Output frame ``i`` is at time ``i / fps``. Returns ``(m0, m1, pos)``: the model frames
    ``[m0, m1)`` to compute and the positions (end - first,) of the output frames within them, for
    :func:`quats_at` (past the last model frame it is held, as :func:`resample_quats` does).
    """
    pos = np.clip(np.arange(first, end, dtype=np.float64) * model_fps / fps, 0.0, num_model_frames - 1)
    m0 = int(np.floor(pos[0]))
    m1 = min(int(np.floor(pos[-1])) + 2, num_model_frames)
    return m0, m1, pos - m0


def continuous_quats(q: np.ndarray) -> np.ndarray:
    """Flip signs along time so consecutive quaternions of each joint lie in one hemisphere.

    q and -q are the same rotation, but keys are interpolated component-wise between frames (and by
    exporters): a sign flip between two keys would swing the joint through a spurious turn.
    (N, J, 4) -> (N, J, 4), the same rotations.
    """
    q = np.asarray(q)
    if q.shape[0] < 2:
        return q.copy()
    dots = np.sum(q[1:] * q[:-1], axis=-1)                    # (N-1, J)
    flips = np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)  # sign of frame t relative to frame 0
    signs = np.concatenate([np.ones_like(flips[:1]), flips], axis=0)
    return (q * signs[..., None]).astype(q.dtype)


def resample_motion(motion: Motion, fps: float) -> Motion:
    """``motion`` at ``fps``: rotations by slerp, translation linearly (frame count as
    ``resample_quats``)."""
    i0, i1, frac = _sample_points(motion.num_frames, motion.fps, fps, None)
    q = aa_to_quat(motion.poses.astype(np.float64))
    poses = quat_to_aa(quat_slerp(q[i0], q[i1], frac[:, None])).astype(np.float32)
    exact = frac == 0
    poses[exact] = motion.poses[i0[exact]]  # bit-exact where no interpolation is needed
    w = frac[:, None]
    trans = (1.0 - w) * motion.trans[i0] + w * motion.trans[i1]
    return Motion(poses, trans, fps, motion.betas.copy(), motion.gender, motion.model)


# -- model features -----------------------------------------------------------------------------


def body_features(poses: np.ndarray) -> np.ndarray:
    """Model features: body joints 1..21 as 6D. poses (..., 55, 3) -> (..., 126) float32."""
    poses = np.asarray(poses)
    feat = aa_to_6d(poses[..., BODY_SLICE, :])  # (..., 21, 6)
    return feat.reshape(*feat.shape[:-2], NUM_FEATURES).astype(np.float32)


def features_to_poses(feat: np.ndarray) -> np.ndarray:
    """Inverse of ``body_features``: (..., 126) -> poses (..., 55, 3) float32, other joints zero."""
    feat = np.asarray(feat)
    if feat.shape[-1] != NUM_FEATURES:
        raise MotionError(f"Body features must have {NUM_FEATURES} values per frame, "
                          f"got shape {feat.shape}.", "Pass (frames, 126) 6D body features.")
    lead = feat.shape[:-1]
    poses = np.zeros((*lead, NUM_JOINTS, 3), np.float32)
    poses[..., BODY_SLICE, :] = sixd_to_aa(feat.reshape(*lead, 21, 6))
    return poses


# -- mirroring ----------------------------------------------------------------------------------

# Reflecting across the x = 0 plane maps a rotation R to M R M with M = diag(-1, 1, 1); for an
# axis-angle vector that is (x, y, z) -> (x, -y, -z).
_MIRROR_INDEX = np.array(MIRROR_JOINTS)
_AA_REFLECT = np.array([1.0, -1.0, -1.0], np.float32)
_TRANS_REFLECT = np.array([-1.0, 1.0, 1.0], np.float32)


def mirror_poses(poses: np.ndarray) -> np.ndarray:
    """Left/right mirror image: swap sides, reflect across x = 0. (..., 55, 3) -> (..., 55, 3)."""
    poses = np.asarray(poses)
    return poses[..., _MIRROR_INDEX, :] * _AA_REFLECT.astype(poses.dtype)


def mirror_trans(trans: np.ndarray) -> np.ndarray:
    """Root translation of the mirrored motion: x negated. (..., 3) -> (..., 3)."""
    trans = np.asarray(trans)
    return trans * _TRANS_REFLECT.astype(trans.dtype)


def smooth_frames(x: np.ndarray, sigma: float, half: int = 3) -> np.ndarray:
    """Gaussian smoothing along time of (K, M, C) features (edges held); sigma 0 returns x.

    Used on decoded 6D features (core/generation/decoding.py: the decoded motion's jitter) and on
    slow motion signals (core/motion/weight_shift.py); here, torch-free, so the Blender side can use
    it too. ``half`` is the kernel's half width in frames.
    """
    if sigma <= 0 or x.shape[1] < 2:
        return x
    k = np.arange(-half, half + 1)
    w = np.exp(-0.5 * (k / sigma) ** 2)
    w /= w.sum()
    padded = np.pad(x, ((0, 0), (half, half), (0, 0)), mode="edge")
    return sum(w[i] * padded[:, i: i + x.shape[1]] for i in range(len(k))).astype(x.dtype)

"""Objective gesture metrics: beat consistency, diversity, wrist speed, L1, codebook usage, Frechet distance.

numpy + librosa (+ scipy) only, no torch, so the metrics run anywhere, Blender's Python included.
The learned FGD feature extractor lives in ``models/fgd.py``; the distance itself is here because
it is plain linear algebra on feature arrays.

Every function takes frame rates explicitly: a joint array carries no fps of its own, and the
paper's model rate (20 fps) is not the capture rate (BEAT2: 30 fps).

Definitions follow the papers the gesture paper cites (Objective Evaluations):

- Beat consistency: Liu et al. 2022 / BEAT / EMAGE (``alignment.calculate_align``).
- Diversity: Li et al. 2021 (Audio2Gestures): mean L1 distance between all pairs of equal segments.
- Frechet distance: Heusel et al. 2017 (FID) as used for the FGD of Yoon et al. 2020.
"""

from __future__ import annotations

import logging
from typing import Sequence

import numpy as np

from ...errors import InputError
from ..generation.beat_search import EMAGE_UPPER_BODY_JOINTS, audio_beats  # beat detection generation uses too

log = logging.getLogger(__name__)

# SMPL-X joint indices used here (standard 55-joint order).
LEFT_WRIST = 20
RIGHT_WRIST = 21
WRIST_JOINTS = (LEFT_WRIST, RIGHT_WRIST)
# Shoulders, elbows, wrists: the joints the paper names for kinematic beats ("the shoulder, elbow,
# and wrist rotations are used to obtain the local optima as kinematic beats").
ARM_JOINTS = (16, 17, 18, 19, 20, 21)


# --------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------

def _as_joints(joints: np.ndarray, name: str = "joints", min_frames: int = 2) -> np.ndarray:
    """Check a (N, J, 3) joint-position array and return it as float64."""
    arr = np.asarray(joints, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[-1] != 3:
        raise InputError(f"{name} must have shape (N, J, 3), got {arr.shape}.",
                         "Pass world joint positions, e.g. from core.motion.skeleton.joint_positions.")
    if arr.shape[0] < min_frames:
        raise InputError(f"{name} has {arr.shape[0]} frames; at least {min_frames} are needed.",
                         "Use a longer motion clip.")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} contains NaN or infinite values.", "Check the motion data.")
    return arr


def _check_fps(fps: float) -> float:
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise InputError(f"fps must be a positive number, got {fps}.", "Pass the motion's frame rate.")
    return fps


# --------------------------------------------------------------------------------------------------
# Speeds
# --------------------------------------------------------------------------------------------------

def joint_speed(joints: np.ndarray, fps: float) -> np.ndarray:
    """Per-joint speed between consecutive frames.

    Args:
        joints: (N, J, 3) world joint positions in metres, sampled at ``fps``.
        fps: frame rate of ``joints``.
    Returns:
        (N-1, J) float64 speeds in m/s (forward differences times fps).
    """
    j = _as_joints(joints)
    fps = _check_fps(fps)
    return np.linalg.norm(np.diff(j, axis=0), axis=-1) * fps  # (N-1, J)


def mean_wrist_speed(joints: np.ndarray, fps: float,
                     wrist_indices: Sequence[int] = WRIST_JOINTS) -> float:
    """Mean speed of the wrists (SMPL-X 20 and 21) over all frames, in m/s.

    Args:
        joints: (N, J, 3) world joint positions in metres at ``fps``; J must include the wrists.
        fps: frame rate of ``joints``.
    """
    j = _as_joints(joints)
    idx = list(wrist_indices)
    if max(idx) >= j.shape[1]:
        raise InputError(f"joints has {j.shape[1]} joints; wrist indices {idx} are out of range.",
                         "Pass all SMPL-X joints (55, or at least the first 22).")
    return float(joint_speed(j[:, idx], fps).mean())


def wrist_speed_ratio(gen_joints: np.ndarray, real_joints: np.ndarray, fps: float,
                      real_fps: float | None = None) -> float:
    """Mean wrist speed of generated motion divided by that of real motion.

    The paper reports 78 % for its model on Trinity against 50-60 % for damped baselines.

    Args:
        gen_joints: (N, J, 3) generated joint positions at ``fps``.
        real_joints: (M, J, 3) real joint positions at ``real_fps`` (defaults to ``fps``).
        fps: frame rate of ``gen_joints``; speeds are in m/s, so the two rates may differ.
    """
    v_real = mean_wrist_speed(real_joints, fps if real_fps is None else real_fps)
    if v_real <= 0:
        raise InputError("The real motion's wrists do not move, so the ratio is undefined.",
                         "Use a real clip with arm motion as the reference.")
    return mean_wrist_speed(gen_joints, fps) / v_real


# --------------------------------------------------------------------------------------------------
# Beat consistency
# --------------------------------------------------------------------------------------------------

def _local_minima(x: np.ndarray, order: int) -> np.ndarray:
    """Indices i with x[i] < x[k] for all 0 < |k - i| <= order (scipy's argrelextrema with
    np.less, as EMAGE). Its mode='clip' compares the end frames with themselves, so the first and
    last frames are never beats: a clip boundary is not a kinematic event."""
    from scipy.signal import argrelextrema

    return argrelextrema(x, np.less, order=order)[0]


def motion_beats(joints: np.ndarray, fps: float,
                 joint_indices: Sequence[int] = EMAGE_UPPER_BODY_JOINTS,
                 order_s: float = 7 / 30, threshold: float = 0.3,
                 reference_speed: np.ndarray | None = None,
                 per_joint: bool = True) -> list[np.ndarray]:
    """Kinematic beats: times (s) of local minima of joint speed.

    Speed uses central differences (``np.gradient``), as EMAGE does, which also smooths it lightly
    (a 3-tap filter); no further smoothing, so beats are not shifted in time. A minimum counts
    only when

    - it is a strict minimum within +-``order_s`` seconds (EMAGE: order 7 frames at 30 fps), which
      suppresses jitter minima, and
    - the speed there is above ``threshold`` times the joint's reference speed (EMAGE: 0.3 times the
      data set's mean speed), so a resting arm does not produce beats from noise.

    Args:
        joints: (N, J, 3) world joint positions in metres at ``fps``.
        fps: frame rate of ``joints``.
        joint_indices: joints that produce beats. Default EMAGE's upper body (spine1-3, neck,
            collars, head, shoulders, elbows, wrists); ``ARM_JOINTS`` is the paper's wording
            (shoulders, elbows, wrists). On the BEAT2 clip the EMAGE set separates real from
            time-shifted motion more clearly, so it is the default.
        order_s: half-width in seconds of the neighbourhood a minimum must win.
        threshold: relative speed a minimum must exceed (0 disables the test).
        reference_speed: (len(joint_indices),) or (J,) mean speeds in m/s to normalise by; default
            the clip's own per-joint mean speed. Pass the real data's speeds to score generated
            motion on the same scale (what EMAGE does with its training-set mean).
        per_joint: True: one beat list per joint (EMAGE). False: one list from the mean speed of the
            joints.
    Returns:
        list of (K_i,) float64 beat times, one per joint (or a single one when ``per_joint=False``).
    """
    j = _as_joints(joints, min_frames=3)
    fps = _check_fps(fps)
    idx = list(joint_indices)
    if not idx or max(idx) >= j.shape[1] or min(idx) < 0:
        raise InputError(f"joint_indices {idx} are not valid for {j.shape[1]} joints.",
                         "Use SMPL-X joint indices, e.g. core.evaluation.metrics.ARM_JOINTS.")
    speed = np.linalg.norm(np.gradient(j[:, idx], axis=0), axis=-1) * fps  # (N, len(idx)) m/s

    if reference_speed is None:
        ref = speed.mean(axis=0)
    else:
        ref = np.asarray(reference_speed, dtype=np.float64)
        if ref.shape == (j.shape[1],):
            ref = ref[idx]
        if ref.shape != (len(idx),):
            raise InputError(f"reference_speed has shape {ref.shape}; expected ({len(idx)},) or "
                             f"({j.shape[1]},).", "Pass one mean speed per joint.")
    ref = np.maximum(ref, 1e-8)  # a joint that never moves: no beat passes the threshold
    speed = speed / ref          # relative speed, so the threshold is scale free

    if not per_joint:
        speed = speed.mean(axis=1, keepdims=True)  # (N, 1)
    order = max(1, int(round(order_s * fps)))
    beats = []
    for c in range(speed.shape[1]):
        s = speed[:, c]
        m = _local_minima(s, order)
        m = m[s[m] > threshold]
        beats.append(m.astype(np.float64) / fps)
    return beats


def beat_reference_speed(joints: np.ndarray, fps: float) -> np.ndarray:
    """Per-joint mean speed (J,) in m/s, measured as ``motion_beats`` measures it (central
    differences). Compute it on real motion and pass it as ``reference_speed`` when scoring
    generated motion, so the beat threshold means the same for every take.

    Args:
        joints: (N, J, 3) world joint positions in metres at ``fps``.
    """
    j = _as_joints(joints, min_frames=3)
    return np.linalg.norm(np.gradient(j, axis=0), axis=-1).mean(axis=0) * _check_fps(fps)


def beat_alignment_score(audio_times: np.ndarray, motion_times: np.ndarray, sigma: float = 0.3) -> float:
    """Mean over audio beats of exp(-d^2 / (2 sigma^2)), d = distance (s) to the nearest motion beat.

    Args:
        audio_times: (K,) audio beat times in seconds.
        motion_times: (L,) motion beat times in seconds.
    Returns:
        score in [0, 1]; 0 when there are no motion beats; NaN when there are no audio beats.
    """
    a = np.asarray(audio_times, dtype=np.float64).reshape(-1)
    m = np.sort(np.asarray(motion_times, dtype=np.float64).reshape(-1))
    if a.size == 0:
        return float("nan")
    if m.size == 0:
        return 0.0
    # nearest motion beat by binary search: O(K log L) instead of EMAGE's double loop
    pos = np.searchsorted(m, a)
    left = m[np.clip(pos - 1, 0, m.size - 1)]
    right = m[np.clip(pos, 0, m.size - 1)]
    d = np.minimum(np.abs(a - left), np.abs(a - right))
    return float(np.mean(np.exp(-(d ** 2) / (2.0 * sigma ** 2))))


def beat_consistency(joints: np.ndarray, wav: np.ndarray | None, fps: float, sr: int = 16000,
                     sigma: float = 0.3, joint_indices: Sequence[int] = EMAGE_UPPER_BODY_JOINTS,
                     order_s: float = 7 / 30, threshold: float = 0.3,
                     reference_speed: np.ndarray | None = None, per_joint: bool = True,
                     hop_length: int = 512, audio_times: np.ndarray | None = None) -> float:
    """Beat consistency (BC) between motion and speech, as in BEAT / EMAGE.

    BC = mean over audio beats t_a of exp(-min_k (t_a - t_m,k)^2 / (2 sigma^2)), where t_m are the
    kinematic beats (``motion_beats``) and t_a the librosa onsets (``audio_beats``). With
    ``per_joint=True`` (EMAGE) the score is computed for each joint's beats and averaged over joints.

    Direction: the mean runs over AUDIO beats (EMAGE's ``GAHR(pose_bt, audio_bt)``), i.e. "does the
    motion have a kinematic beat near each speech onset". That is the definition EMAGE publishes
    (docs/design.md, "Listening"). Absolute values still depend on the data, frame rate,
    joints and onset detector, so compare only numbers computed by this function with the same
    settings, not with the paper's table. Its weakness: motion with many minima (jitter) scores
    high; ``order_s`` and ``threshold`` limit that, and FGD / wrist speed catch jitter. Speech has
    dense onsets (BEAT2: ~5.6 per second), so even unrelated motion scores well: on the BEAT2 clip
    real motion scores 0.360 and the same motion shifted by 2-5 s about 0.33.

    Only audio beats inside the motion's time span [0, (N-1)/fps] count, so audio longer than the
    motion is not penalised for the missing part.

    Args:
        joints: (N, J, 3) world joint positions in metres at ``fps``, frame 0 at audio time 0.
        wav: (S,) mono waveform at ``sr``.
        fps: frame rate of ``joints``.
        sr: sample rate of ``wav``.
        sigma: tolerance in seconds (EMAGE: 0.3).
        joint_indices, order_s, threshold, reference_speed, per_joint: see ``motion_beats``.
        hop_length: onset detection hop in samples.
        audio_times: (K,) audio beat times in seconds from ``audio_beats``; when given, ``wav``
            is not analysed again (onset detection dominates the cost when scoring many takes of
            one clip). Pass ``wav=None`` then.
    Returns:
        BC in [0, 1].
    """
    fps = _check_fps(fps)
    j = _as_joints(joints, min_frames=3)
    if audio_times is None:
        a = audio_beats(wav, sr=sr, hop_length=hop_length)
    else:
        a = np.asarray(audio_times, dtype=np.float64).reshape(-1)
    a = a[(a >= 0) & (a <= (j.shape[0] - 1) / fps)]
    if a.size == 0:
        raise InputError("No audio onsets were found within the motion's time span.",
                         "Check that the audio contains speech and matches the motion.")
    beats = motion_beats(j, fps, joint_indices, order_s=order_s, threshold=threshold,
                         reference_speed=reference_speed, per_joint=per_joint)
    scores = [beat_alignment_score(a, b, sigma) for b in beats]
    return float(np.mean(scores))


# --------------------------------------------------------------------------------------------------
# Diversity, reconstruction, codebook usage
# --------------------------------------------------------------------------------------------------

def diversity(features: np.ndarray, segment_frames: int, max_segments: int | None = None,
              seed: int = 0) -> float:
    """Diversity of a long sequence (Li et al. 2021, Audio2Gestures).

    The sequence is cut into equal, non-overlapping segments of ``segment_frames`` frames (a
    trailing remainder is dropped) and the L1 distance is averaged over all unordered pairs of
    segments. Normalisation: the L1 distance of a pair is the MEAN absolute difference over all
    elements of the segment (frames x channels), so the number does not grow with the segment length
    or the number of channels and is in the units of the features (e.g. metres for joint positions).

    Args:
        features: (N, C) per-frame features (any (N, ...) array is flattened to (N, C)), e.g. joint
            positions (N, J*3) or 6D rotation features (N, 126).
        segment_frames: frames per segment.
        max_segments: if given and there are more segments, a seeded random subset is used (the
            pair count grows quadratically).
        seed: seed of that subset.
    Returns:
        mean pairwise L1 distance (>= 0); 0 for a static motion.
    """
    x = np.asarray(features, dtype=np.float64)
    if x.ndim < 2:
        raise InputError(f"features must have shape (N, C), got {x.shape}.", "Pass per-frame features.")
    x = x.reshape(x.shape[0], -1)
    segment_frames = int(segment_frames)
    if segment_frames < 1:
        raise InputError(f"segment_frames must be >= 1, got {segment_frames}.", "Use e.g. 64 frames.")
    k = x.shape[0] // segment_frames
    if k < 2:
        raise InputError(f"{x.shape[0]} frames give {k} segment(s) of {segment_frames} frames; "
                         "diversity needs at least 2.", "Use a longer sequence or shorter segments.")
    segs = x[: k * segment_frames].reshape(k, -1)  # (K, segment_frames * C)
    if max_segments is not None and k > max_segments:
        rng = np.random.default_rng(seed)
        segs = segs[np.sort(rng.choice(k, size=max_segments, replace=False))]
        k = max_segments
    total = 0.0
    for i in range(k - 1):  # one row at a time keeps memory at O(K * L) instead of O(K^2 * L)
        total += np.abs(segs[i + 1:] - segs[i]).mean(axis=1).sum()
    return float(total / (k * (k - 1) / 2))


def reconstruction_l1(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute error between two arrays of the same shape (e.g. (B, F, 126) features)."""
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise InputError(f"Shapes differ: {x.shape} vs {y.shape}.",
                         "Compare a reconstruction with its own input.")
    if x.size == 0:
        raise InputError("Cannot compute L1 of empty arrays.", "Pass at least one element.")
    return float(np.mean(np.abs(x - y)))


def codebook_usage(codes: np.ndarray, codebook_size: int) -> tuple[np.ndarray, np.ndarray]:
    """How much of the codebook each residual depth uses.

    Args:
        codes: (M, D) integer code indices (any (..., D) array is flattened to (M, D)), D = depth.
        codebook_size: N, the number of codes.
    Returns:
        usage: (D,) fraction of the N codes that occur at least once at each depth.
        perplexity: (D,) exp(entropy) of the code histogram at each depth: the effective number of
            codes in use (1 = collapsed, N = uniform).
    """
    c = np.asarray(codes)
    if c.ndim < 1 or c.size == 0:
        raise InputError(f"codes must be a non-empty (M, D) array, got shape {c.shape}.",
                         "Pass the codes returned by RQVAE.encode.")
    if not np.issubdtype(c.dtype, np.integer):
        raise InputError(f"codes must be integers, got {c.dtype}.", "Pass code indices, not latents.")
    if c.ndim == 1:
        c = c[:, None]
    c = c.reshape(-1, c.shape[-1])
    n = int(codebook_size)
    if c.min() < 0 or c.max() >= n:
        raise InputError(f"codes lie in [{c.min()}, {c.max()}], outside [0, {n - 1}].",
                         "Check codebook_size matches the model.")
    usage = np.empty(c.shape[1])
    perplexity = np.empty(c.shape[1])
    for d in range(c.shape[1]):
        counts = np.bincount(c[:, d], minlength=n).astype(np.float64)
        p = counts / counts.sum()
        usage[d] = np.count_nonzero(counts) / n
        nz = p[p > 0]
        perplexity[d] = float(np.exp(-(nz * np.log(nz)).sum()))
    return usage, perplexity


# --------------------------------------------------------------------------------------------------
# Frechet distance
# --------------------------------------------------------------------------------------------------

def frechet_distance(feat_a: np.ndarray, feat_b: np.ndarray, eps: float = 1e-6) -> float:
    """Frechet distance between Gaussians fitted to two feature sets (FID / FGD).

    d^2 = ||mu_a - mu_b||^2 + Tr(S_a + S_b - 2 (S_a S_b)^(1/2)).

    Robust for few samples: ``eps`` (relative to the mean feature variance) is added to both
    covariance diagonals, which makes them positive definite even when M < C; the trace of
    (S_a S_b)^(1/2) is computed as Tr((S_a^(1/2) S_b S_a^(1/2))^(1/2)) — a symmetric PSD matrix,
    so its eigenvalues are real and clipped at 0 — with S_a^(1/2) from ``scipy.linalg.sqrtm``
    (real part). The result is clipped at 0 (round-off can make it slightly negative).

    Args:
        feat_a: (M, C) features of one set (e.g. real windows through the FGD encoder).
        feat_b: (K, C) features of the other set.
    Returns:
        the squared Frechet distance (the number FID/FGD papers report), >= 0.
    """
    from scipy import linalg

    a = np.asarray(feat_a, dtype=np.float64)
    b = np.asarray(feat_b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise InputError(f"Features must be (M, C) and (K, C) with the same C; got {a.shape}, {b.shape}.",
                         "Encode both sets with the same FGD model.")
    if a.shape[0] < 2 or b.shape[0] < 2:
        raise InputError(f"Need at least 2 samples per set, got {a.shape[0]} and {b.shape[0]}.",
                         "Evaluate on more windows.")
    mu_a, mu_b = a.mean(axis=0), b.mean(axis=0)
    s_a = np.atleast_2d(np.cov(a, rowvar=False))
    s_b = np.atleast_2d(np.cov(b, rowvar=False))
    scale = max(float(np.trace(s_a) + np.trace(s_b)) / (2 * s_a.shape[0]), 1e-12)
    offset = np.eye(s_a.shape[0]) * eps * scale
    s_a = s_a + offset
    s_b = s_b + offset
    root_a = np.real(linalg.sqrtm(s_a))
    root_a = (root_a + root_a.T) / 2  # sqrtm of a symmetric matrix is symmetric up to round-off
    inner = root_a @ s_b @ root_a
    inner = (inner + inner.T) / 2
    tr_covmean = float(np.sqrt(np.clip(np.linalg.eigvalsh(inner), 0.0, None)).sum())
    diff = mu_a - mu_b
    d2 = float(diff @ diff + np.trace(s_a) + np.trace(s_b) - 2.0 * tr_covmean)
    return max(d2, 0.0)

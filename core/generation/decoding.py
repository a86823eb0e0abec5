"""Decoding: token stacks on the global slot grid -> a take's body (and finger) rotations at the output rate.

Steps 3-4 of generation (core/generation/generator.py): the RQ-VAE decoder per window -> (K, W',
F, 126) normalised -> de-normalised -> windows blended -> smoothed -> quaternions at the model
rate; then the speech dynamics (core/generation/speech_gain.py), the fingers
(core/generation/finger_model.py) and slerp to the requested rate, one chunk of output frames at a
time into the preallocated output.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from ...errors import ModelError
from ..motion.clip import continuous_quats, output_positions, quats_at_smooth, smooth_frames
from ..motion.rotations import aa_to_quat, matrix_to_quat, quat_to_aa, sixd_to_matrix
from ..motion.windows import MODEL_FPS, SLOT_FRAMES, WindowPlan, blend_windows, plan_windows
from .callbacks import Cancelled, Progress, report, stop_if
from .speech_gain import SpeechGain, apply_speech_dynamics, speech_activity

if TYPE_CHECKING:
    from ...models.rqvae import RQVAE
    from .finger_model import HandModel

# Rows (candidates x windows) of one decoding batch. Bounds the memory of a chunk (decoder
# activations) and the time between cancel checks. Both are constants (not a function of free
# memory or device) so a seed gives the same takes everywhere.
CHUNK_ROWS = 64
# Gaussian smoothing of the decoded features along time: sigma 1.5 frames at 20 fps (0.075 s),
# chosen by wrist jerk against real mocap on held-out speech and confirmed on other recordings by
# arm speed and the listening measures, which it keeps (docs/performance.md, "Wrist jerk").
SMOOTH_SIGMA = 1.5
SMOOTH_FRAMES = 5    # the kernel's half width (3.3 sigma)


def chunk_windows(rows_per_window: int, rows: int = CHUNK_ROWS) -> int:
    """Windows per batch of at most ``rows`` rows (at least one window) when each window takes
    ``rows_per_window`` rows: the takes to decode, or takes x beat choices to sample."""
    return max(1, rows // rows_per_window)


@dataclass(frozen=True)
class DecodeWindows:
    """What decoding some model frames of a clip takes (:meth:`Decoder.windows_for`)."""

    plan: WindowPlan               # the decoding windows (half-overlapping, not the sampling windows)
    windows: tuple[int, ...]       # those of ``plan`` covering the frames and their smoothing margin
    frames: tuple[int, int]        # [e0, e1): the model frames decoded (the wanted ones + the margin)
    reads: tuple[int, int]         # [r0, r1): the global slots those windows read


class Decoder:
    """The decoding half of a loaded model: the RQ-VAE decoder, the feature normalisation, and
    what turns decoded rotations into the take's motion (speech dynamics, fingers)."""

    def __init__(self, vae: RQVAE, norm, device: torch.device, window_slots: int, depth: int,
                 hands: HandModel | None) -> None:
        self.vae = vae
        self.norm = norm  # core.training.dataset.Normalizer (core/generation/model_folder.py load_vae)
        self.device = device
        self.window_slots = window_slots
        self.depth = depth
        self.hands = hands  # finger motion from the arms, or None
        self.overlap = window_slots // 2  # see windows_for()
        # The model's mean pose (its feature normalisation) for the speech dynamics, (21, 4) wxyz.
        self.mean_pose = matrix_to_quat(sixd_to_matrix(norm.mean.reshape(21, 6).astype(np.float64)))

    def windows_for(self, plan: WindowPlan, m0: int, m1: int) -> DecodeWindows:
        """The decoding windows, frames and slots that decoding model frames [m0, m1) of ``plan``'s clip takes."""
        t = self.window_slots
        # Decoding windows are not the sampling windows: they overlap by half a window, so every
        # frame is the raised-cosine blend of two decodings and none comes from the edge of a
        # window, where a decoder sees only one side of the motion (a hitch every 2.8 s otherwise).
        # Tokens sit on one global slot grid, so any window placement decodes the same take.
        dplan = plan_windows(plan.num_slots, t, self.overlap)
        # Decode SMOOTH_FRAMES beyond the frames wanted, so their smoothing sees real neighbours
        # (a local reroll then gives exactly the whole take's frames).
        total = plan.num_slots * SLOT_FRAMES
        e0, e1 = max(0, m0 - SMOOTH_FRAMES), min(total, m1 + SMOOTH_FRAMES)
        windows = dplan.windows_covering(e0 // SLOT_FRAMES, -(-e1 // SLOT_FRAMES))
        reads = (dplan.starts[windows[0]], min(plan.num_slots, dplan.starts[windows[-1]] + t))
        return DecodeWindows(dplan, tuple(windows), (e0, e1), reads)

    def reads(self, plan: WindowPlan, frames: tuple[int, int]) -> tuple[int, int]:
        """[first, end) global slots whose tokens decoding model frames ``frames`` reads."""
        return self.windows_for(plan, *frames).reads

    @torch.no_grad()
    def decode(self, tokens: np.ndarray, plan: WindowPlan, frames: tuple[int, int] | None = None,
               first_slot: int = 0) -> np.ndarray:
        """(K, S, D) tokens of global slots ``first_slot ..`` -> (K, m1 - m0, 21, 4) quaternions at
        the model rate.

        ``frames`` = (m0, m1): the model frames wanted (default all, ``num_slots * 4``); only the
        windows that cover them are decoded, so a reroll's splice costs one or two windows.
        ``tokens`` need hold only the slots :meth:`reads` names (beat search decodes a sample in
        its take's context that way); by default it is the whole clip's.
        """
        k, t = tokens.shape[0], self.window_slots
        m0, m1 = frames if frames is not None else (0, plan.num_slots * SLOT_FRAMES)
        dec = self.windows_for(plan, m0, m1)
        dplan, windows, (e0, e1), (r0, r1) = dec.plan, list(dec.windows), dec.frames, dec.reads
        if r0 < first_slot or r1 > first_slot + tokens.shape[1]:
            raise ValueError(f"decoding frames {m0}..{m1} reads slots {r0}..{r1}, tokens hold "
                             f"{first_slot}..{first_slot + tokens.shape[1]}")
        # The windows' tokens; padding slots beyond the audio repeat the last real slot, so the
        # decoder sees no jump.
        last = plan.num_slots - 1 - first_slot
        wins = np.stack([tokens[:, np.minimum(np.arange(dplan.starts[w], dplan.starts[w] + t) - first_slot, last)]
                         for w in windows], 1)  # (K, W', T, D)
        # Each distinct window decoded once: beat search decodes a window's n samples in their take's
        # context, where the decoding windows beside the sample hold the same tokens for all n.
        flat = np.ascontiguousarray(wins, np.int64).reshape(k * len(windows), t * self.depth)
        distinct, back = np.unique(flat, axis=0, return_inverse=True)
        x = self.vae.decode(torch.from_numpy(distinct.reshape(-1, t, self.depth)).to(self.device))
        x = self.norm.denormalize(x.cpu().numpy())[back.reshape(-1)].reshape(k, len(windows), t * SLOT_FRAMES, -1)
        span0 = dplan.starts[windows[0]] * SLOT_FRAMES
        feats = np.stack([blend_windows(x[i], dplan, windows=windows) for i in range(k)])[:, e0 - span0: e1 - span0]
        feats = smooth_frames(feats, SMOOTH_SIGMA, SMOOTH_FRAMES)[:, m0 - e0: m1 - e0]  # (K, m1 - m0, 126)
        mats = sixd_to_matrix(feats.reshape(k, m1 - m0, 21, 6).astype(np.float64))   # (K, M, 21, 3, 3)
        return matrix_to_quat(mats).astype(np.float32)

    def with_speech_dynamics(self, q: np.ndarray, wav: np.ndarray, total: int, frames: tuple[int, int],
                             gain: SpeechGain) -> np.ndarray:
        """Decoded rotations (K, M, 21, 4) of model frames ``frames`` of a ``total``-frame clip,
        their amplitude following the speech activity (of the audio ``wav`` and the words' spans)
        as strongly as ``gain`` says: the take's motion there, as the whole take has it."""
        if gain.quiet >= 1.0:  # strength 0: the model's motion alone
            return q
        activity = speech_activity(wav, total, MODEL_FPS, frames=frames, words=gain.spans,
                                   level_db=gain.level_db)  # (M,): as the whole clip's
        return apply_speech_dynamics(q, self.mean_pose, activity, gain.quiet)

    def decode_span(self, wav: np.ndarray, gain: SpeechGain, tokens: np.ndarray, plan: WindowPlan, fps: float,
                    span: tuple[int, int], progress: Progress | None,
                    cancelled: Cancelled | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Steps 3-4 for output frames ``span`` = [first, end): (K, end - first, 21, 4) float32, and
        the finger offsets (K, end - first, 30, 3) float32 when the model has a finger model.

        After decoding, the motion's amplitude follows the speech activity
        (:meth:`with_speech_dynamics`) and the fingers are predicted from the final arm motion.

        Decoded in chunks of about CHUNK_ROWS windows' worth of frames, each written into the
        output; a chunk starts on a model frame its predecessor also decoded, so the sign
        continuity of the quaternions carries across chunks and the result equals one decode of
        the whole span.
        """
        k = tokens.shape[0]
        first, end = span
        total = plan.num_slots * SLOT_FRAMES  # model frames of the clip
        out = np.empty((k, end - first, 21, 4), np.float32)
        hands = None if self.hands is None else np.empty((k, end - first, 30, 3), np.float32)

        # Output frames per chunk: the model frames of chunk_windows(k) window strides, at fps.
        step = max(1, int(chunk_windows(k) * plan.stride * SLOT_FRAMES * fps / MODEL_FPS))
        prev: tuple[int, np.ndarray] | None = None  # (first model frame, its sign-continuous rotations)
        for a in range(first, end, step):
            stop_if(cancelled)  # between decode chunks, each short (docs/performance.md)
            b = min(a + step, end)
            report(progress, 0.85 + 0.14 * (a - first) / (end - first), "decoding motion")
            m0, m1, pos = output_positions(a, b, fps, total)
            # One more model frame each side: the spline of quats_at_smooth reads four around a position.
            lo, hi = max(0, m0 - 1), min(total, m1 + 1)
            if prev is not None:
                # Start on a frame the chunk before decoded (below 20 fps a chunk may skip some).
                lo = min(lo, prev[0] + prev[1].shape[1] - 1)
            pos = pos + (m0 - lo)
            # (K, M, 21, 4); ref (K, 21, 4): model frame lo as the chunk before decoded it.
            decoded = self.with_speech_dynamics(_finite(self.decode(tokens, plan, (lo, hi))), wav, total, (lo, hi),
                                                gain)
            q20 = continuous_takes(decoded, None if prev is None else prev[1][:, lo - prev[0]])
            out[:, a - first:b - first] = np.stack([quats_at_smooth(q, pos) for q in q20])
            if hands is not None:  # fingers follow the (final) arm motion, at the model rate
                h20 = np.stack([aa_to_quat(self.hands.predict(q)) for q in q20])  # (K, M, 30, 4)
                hands[:, a - first:b - first] = np.stack([quat_to_aa(quats_at_smooth(continuous_quats(h), pos))
                                                          for h in h20])
            prev = (lo, q20)
        return out, hands


def output_quats(q20: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Model-rate rotations (K, M, 21, 4) -> (K, len(pos), 21, 4) float32 at the output positions
    (core.motion.clip.output_positions; a C1 spline between model frames, quats_at_smooth), sign-continuous along time so keys never interpolate through a
    spurious turn (decoded quaternions come from matrices, w >= 0 per frame)."""
    return np.stack([quats_at_smooth(q, pos) for q in continuous_takes(q20)]).astype(np.float32)


def continuous_takes(q20: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """(K, M, 21, 4) rotations made sign-continuous along time per take; with ``ref`` (K, 21, 4),
    the same rotations as frame 0 from an earlier chunk, frame 0 takes ref's signs (so chunks join)."""
    q = np.stack([continuous_quats(t) for t in q20])
    if ref is not None:
        q *= np.where(np.sum(q[:, 0] * ref, axis=-1) < 0, -1.0, 1.0)[:, None, :, None].astype(q.dtype)
    return q


def _finite(q: np.ndarray) -> np.ndarray:
    """``q`` unchanged if every value is finite; a take with NaN or infinity is never returned."""
    if not np.isfinite(q).all():
        raise ModelError(f"The model produced motion that is not finite ({int((~np.isfinite(q)).sum())} values "
                         "are NaN or infinite).",
                         "The model folder is damaged or was trained badly: retrain it or reinstall / re-download it.")
    return q

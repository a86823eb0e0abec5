"""Token slots and sliding windows on one global 0.2 s grid.

The model sees windows of ``window_slots`` slots (16 slots = 64 frames = 3.2 s). A clip of any length
is covered by windows whose starts lie on the slot grid, consecutive windows sharing ``overlap_slots``
slots. The paper blends 10 frames; we use 2 slots = 8 frames so that every window boundary falls on the
global 0.2 s grid: each global slot then has exactly one stack of D tokens, which is what a reroll
addresses and what the .blend stores.

Sampling order (see core/generation/sampling.py): even windows do not overlap each other (stride * 2 >= window),
so they are sampled together in one batch; odd windows are sampled in a second batch with their
overlap slots locked to the tokens the even windows chose. Two batched passes, whatever the length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SLOT_SECONDS = 0.2
MODEL_FPS = 20.0
SLOT_FRAMES = 4  # frames per slot at MODEL_FPS


@dataclass(frozen=True)
class WindowPlan:
    num_slots: int            # slots that cover the audio (the last one may be partly silent)
    window_slots: int         # slots per window (T)
    overlap_slots: int        # slots shared by consecutive windows
    starts: tuple[int, ...]   # first global slot of each window

    @property
    def stride(self) -> int:
        return self.window_slots - self.overlap_slots

    @property
    def padded_slots(self) -> int:
        """Slots covered by all windows together (>= num_slots)."""
        return self.starts[-1] + self.window_slots

    def windows_covering(self, first_slot: int, end_slot: int) -> list[int]:
        """Indices of the windows that share a slot with ``[first_slot, end_slot)`` (at least one)."""
        hit = [i for i, s in enumerate(self.starts) if s < end_slot and s + self.window_slots > first_slot]
        if not hit:
            raise ValueError(f"slots [{first_slot}, {end_slot}) are outside the plan's {self.padded_slots} slots")
        return hit

    def passes(self) -> tuple[list[int], list[int]]:
        """Window indices of the two sampling passes: even windows, then odd windows."""
        idx = list(range(len(self.starts)))
        return idx[0::2], idx[1::2]


def num_slots_for(duration: float) -> int:
    """Slots on the 0.2 s grid needed to cover ``duration`` seconds (at least one)."""
    return max(1, math.ceil(duration / SLOT_SECONDS - 1e-6))


def plan_windows(num_slots: int, window_slots: int = 16, overlap_slots: int = 2) -> WindowPlan:
    if not 0 <= overlap_slots <= window_slots // 2:
        raise ValueError("overlap_slots must be in [0, window_slots / 2] so even windows never overlap")
    stride = window_slots - overlap_slots
    count = 1 if num_slots <= window_slots else 1 + math.ceil((num_slots - window_slots) / stride)
    return WindowPlan(num_slots, window_slots, overlap_slots, tuple(i * stride for i in range(count)))


def blend_windows(frames: np.ndarray, plan: WindowPlan, slot_frames: int = SLOT_FRAMES,
                  windows: list[int] | None = None) -> np.ndarray:
    """Join decoded windows into one sequence, cross-fading linearly where windows overlap.

    frames: (W', F, C) with F = window_slots * slot_frames, the decoded ``windows`` of ``plan``
    (consecutive indices; default all) -> (span, C), the frames from the first window's start to
    the last one's end. A frame of the span that all its covering windows are in is exactly what
    blending the whole plan gives there; a frame at the span's edge whose other covering window is
    missing is only that window's (the caller asks for the windows covering what it keeps).
    """
    windows = list(range(len(plan.starts))) if windows is None else list(windows)
    w_count, f, c = frames.shape
    if w_count != len(windows) or f != plan.window_slots * slot_frames or windows != list(
            range(windows[0], windows[0] + len(windows))):
        raise ValueError(f"frames {frames.shape} do not match windows {windows} of the plan")
    first = plan.starts[windows[0]] * slot_frames
    out = np.zeros((plan.starts[windows[-1]] * slot_frames + f - first, c), dtype=np.float64)
    weight = np.zeros(out.shape[0], dtype=np.float64)
    o = plan.overlap_slots * slot_frames
    # Ramp weights (0, 1) at the edges a window shares with a neighbour; 1 elsewhere. Raised cosine
    # (sin^2), so the ramps of two overlapping windows sum to exactly 1 (the division below is a
    # no-op except at the ends of the clip or of a partial span) and the blend has no kink where a
    # ramp starts or ends (a linear ramp's slope jumps there: a small hitch at every join).
    ramp = np.sin(0.5 * np.pi * (np.arange(o) + 0.5) / o) ** 2 if o else np.zeros(0)
    for j, i in enumerate(windows):
        w = np.ones(f)
        if i > 0 and o:
            w[:o] = ramp
        if i < len(plan.starts) - 1 and o:
            w[f - o:] = ramp[::-1]
        a = plan.starts[i] * slot_frames - first
        out[a:a + f] += frames[j] * w[:, None]
        weight[a:a + f] += w
    return (out / weight[:, None]).astype(frames.dtype)


def slot_of_time(seconds: float) -> int:
    """Global slot index under a time (seconds from the clip start)."""
    return int(math.floor(seconds / SLOT_SECONDS + 1e-9))


def slot_time_range(slot: int) -> tuple[float, float]:
    return slot * SLOT_SECONDS, (slot + 1) * SLOT_SECONDS

"""Request sizing: a request's output frame count, refused up front beyond the limits or the memory budget."""

from __future__ import annotations

import logging
import os

import numpy as np

from ...errors import InputError
from ...limits import check
from ..motion.windows import SLOT_SECONDS
from ..speech.audio import SAMPLE_RATE

log = logging.getLogger(__name__)


def memory_budget() -> int:
    """Bytes a request's clip-length-dependent arrays may take: half the machine's memory, or
    ``SG_MEMORY_BUDGET_MB`` when set (for a machine shared with other work)."""
    env = os.environ.get("SG_MEMORY_BUDGET_MB", "").strip()
    if env:
        try:
            return int(float(env) * 2**20)
        except ValueError:
            log.warning("SG_MEMORY_BUDGET_MB=%r is not a number; using half the machine's memory", env)
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (ValueError, OSError, AttributeError):
        return 4 << 30


def check_take_size(seconds: float, candidates: int, fps: float, num_frames: int | None) -> int:
    """The output frame count of a request for ``seconds`` of audio, checked before any work.

    ``num_frames``: None / 0 = enough frames at ``fps`` to cover the audio; more than that plus
    one slot (rounding of a strip's frame range) is refused: frames past the audio would only
    hold the last pose. Refuses too, with the numbers, audio longer than LIMITS["seconds"] and
    what the output and the audio would need beyond the memory budget. Chunked generation keeps
    everything else flat in clip length.
    """
    fps = check("fps", fps)
    if not seconds > 0:
        raise InputError("The audio is empty.", "Use a speech recording of at least 0.2 s.")
    check("seconds", seconds, label=f"The audio range ({seconds:.1f} s) in seconds")
    covering = max(1, int(np.ceil(seconds * fps - 1e-6)))
    if num_frames is None or num_frames == 0:
        frames = covering
    else:
        limit = covering + int(np.ceil(SLOT_SECONDS * fps))
        if isinstance(num_frames, bool) or not isinstance(num_frames, (int, float)) \
                or not float(num_frames).is_integer() or not 1 <= num_frames <= limit:
            raise InputError(f"num_frames must be a whole number from 1 to {limit} for {seconds:.2f} s of audio "
                             f"at {fps:g} fps (or 0 for the audio's length), not {num_frames!r}.",
                             "Ask for the frames the audio covers, or widen the audio range (end).")
        frames = int(num_frames)
    # Clip-length-dependent arrays: the audio (the file and its slice, float32), the output
    # quaternions (K, N, 21, 4) float32 and one more copy of them while they are written out.
    need = int(seconds * SAMPLE_RATE * 4 * 2 + candidates * frames * 21 * 4 * 4 * 2)
    budget = memory_budget()
    if need > budget:
        raise InputError(f"{candidates} take(s) of {seconds:.0f} s at {fps:g} fps need about {need / 2**30:.1f} GB, "
                         f"more than the {budget / 2**30:.1f} GB memory budget.",
                         "Ask for fewer takes, a lower frame rate or a shorter audio range "
                         "(or raise SG_MEMORY_BUDGET_MB).")
    return frames

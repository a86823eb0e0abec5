"""A recording cut into chunks of speech at its pauses, so the aligner and recogniser decode short pieces.

Decoding a long recording as one utterance is slow and fragile (a search over the whole text, one
cepstral mean for all of it); pieces of at most ``max_s`` seconds cut in the middle of pauses keep
each search small and its memory bounded, and a word never straddles a cut.
"""

from __future__ import annotations

import numpy as np

from .word_timing import voiced_regions


def speech_chunks(wav: np.ndarray, sr: int, max_s: float = 15.0,
                  min_pause_s: float = 0.3) -> list[tuple[float, float, float]]:
    """Cut ``[0, duration]`` into consecutive chunks at pauses.

    A cut goes in the middle of a pause of at least ``min_pause_s``; of the pauses that keep the
    chunk within ``max_s``, the longest in the second half of that span wins (long pauses are
    phrase ends). A stretch of speech longer than ``max_s`` without a pause is cut at its quietest
    20 ms frame near ``max_s``.

    Returns:
        (start s, end s, voiced s) per chunk; the chunks tile the recording in order.
    """
    wav = np.asarray(wav).reshape(-1)
    duration = len(wav) / float(sr)
    regions = voiced_regions(wav, sr, min_gap_s=min_pause_s)
    if duration <= 0:
        return []
    # Candidate cuts: pause midpoints with the pause length as their strength.
    pauses = [(0.5 * (a[1] + b[0]), b[0] - a[1]) for a, b in zip(regions[:-1], regions[1:])]
    cuts: list[float] = []
    t0 = 0.0
    while duration - t0 > max_s:
        limit = t0 + max_s
        inside = [(m, p) for m, p in pauses if t0 < m <= limit]
        late = [(m, p) for m, p in inside if m >= t0 + 0.5 * max_s] or inside
        cut = max(late, key=lambda mp: mp[1])[0] if late else _quietest(wav, sr, t0 + 0.5 * max_s, limit)
        cuts.append(cut)
        t0 = cut
    edges = [0.0] + cuts + [duration]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        voiced = sum(max(0.0, min(b, r1) - max(a, r0)) for r0, r1 in regions)
        out.append((a, b, voiced))
    return out


def _quietest(wav: np.ndarray, sr: int, a: float, b: float, frame_s: float = 0.02) -> float:
    """Centre time (s) of the quietest ``frame_s`` frame in [a, b)."""
    hop = max(int(frame_s * sr), 1)
    seg = np.asarray(wav[int(a * sr):int(b * sr)], np.float64)
    n = len(seg) // hop
    if n == 0:
        return 0.5 * (a + b)
    energy = np.mean(seg[: n * hop].reshape(n, hop) ** 2, axis=1)  # (n,)
    return a + (int(np.argmin(energy)) + 0.5) * frame_s

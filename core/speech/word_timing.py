"""Word times estimated from the audio, for transcripts without timings (plain text).

The words are shared among the voiced regions of the recording (energy above a floor relative to
the loudest part), in proportion to their syllable counts, then each region's words are spread by
length. A forced aligner's TextGrid is better; this keeps plain text usable.
"""

from __future__ import annotations

import logging
import re

import numpy as np

from ...errors import TranscriptError

from .words import Word, normalize_word, spread_words

log = logging.getLogger(__name__)


def voiced_regions(wav: np.ndarray, sr: int, frame_s: float = 0.02, rel_db: float = -35.0,
                   min_gap_s: float = 0.25, min_len_s: float = 0.15) -> list[tuple[float, float]]:
    """Time ranges (seconds) where the clip is loud enough to be speech.

    Short-time RMS over non-overlapping ``frame_s`` frames; a frame is voiced when its level is
    above ``rel_db`` relative to the clip's loud level (95th percentile of frame dB), and also
    clearly above its noise floor (10th percentile + 6 dB) so that a noisy recording is not voiced
    everywhere. Gaps shorter than ``min_gap_s`` are bridged (stop closures, breaths inside a
    phrase); isolated blips shorter than ``min_len_s`` are dropped (clicks, lip smacks).
    """
    wav = np.asarray(wav).reshape(-1)
    hop = max(int(round(frame_s * sr)), 1)
    n = len(wav) // hop
    if n == 0:
        return []
    db = _frame_db(wav[: n * hop].reshape(n, hop))  # (n,)
    loud = np.percentile(db, 95)
    floor = np.percentile(db, 10)
    if loud - floor < 6.0 or loud < -80.0:  # flat level: silence or constant noise, nothing to find
        return []
    thresh = max(loud + rel_db, floor + 6.0)
    voiced = db > thresh
    # Runs of voiced frames -> [a, b) frame ranges.
    padded = np.concatenate([[False], voiced, [False]])
    change = np.flatnonzero(padded[1:] != padded[:-1])
    runs = [[int(a), int(b)] for a, b in zip(change[0::2], change[1::2])]
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and (a - merged[-1][1]) * frame_s < min_gap_s:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    return [(a * frame_s, b * frame_s) for a, b in merged if (b - a) * frame_s >= min_len_s]


_BLOCK_ROWS = 4096  # frames analysed at a time


def _frame_db(frames: np.ndarray, window: np.ndarray | None = None) -> np.ndarray:
    """(n, L) frames (a view of the recording), optionally times a (L,) window -> (n,) level in dB.

    In float64 and in blocks of rows: one float64 copy of all frames would be 2.5x a float64 copy
    of the recording (0.4 GB for 20 minutes with overlapping windows). Each row is reduced alone,
    so the blocks give exactly the values of one pass.
    """
    db = np.empty(len(frames))
    for a in range(0, len(frames), _BLOCK_ROWS):
        block = np.asarray(frames[a:a + _BLOCK_ROWS], np.float64)  # (<= _BLOCK_ROWS, L)
        if window is not None:
            block = block * window
        db[a:a + _BLOCK_ROWS] = 10.0 * np.log10(np.mean(block ** 2, axis=1) + 1e-12)
    return db


def syllable_nuclei(wav: np.ndarray, sr: int, regions: list[tuple[float, float]]) -> np.ndarray:
    """Times (seconds) of likely syllable nuclei: peaks of the smoothed short-time level.

    A peak counts when it is the maximum within +-50 ms, at least 4 dB above the lowest level
    within +-100 ms (a dip between syllables), and inside a voiced region. This follows the idea of
    de Jong & Wempe's syllable-nuclei speech-rate measure, in a few lines of numpy.

    Returns:
        (K,) float64 sorted times.
    """
    wav = np.asarray(wav).reshape(-1)
    hop, win = max(int(sr * 0.01), 1), max(int(sr * 0.025), 2)
    n = (len(wav) - win) // hop + 1
    if n < 3 or not regions:
        return np.zeros(0)
    frames = np.lib.stride_tricks.sliding_window_view(wav, win)[::hop][:n]  # (n, win) view of the recording
    db = _frame_db(frames, np.hanning(win))  # (n,)
    kernel = np.hanning(9)[1:-1]
    db = np.convolve(db, kernel / kernel.sum(), mode="same")
    pad = np.pad(db, 10, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(pad, 21)  # (n, 21): +-100 ms around each frame
    is_max = db >= windows[:, 5:16].max(axis=1)  # maximum within +-50 ms
    prominent = db - windows.min(axis=1) >= 4.0
    times = np.flatnonzero(is_max & prominent) * hop / sr + win / (2.0 * sr)
    keep = np.zeros(len(times), dtype=bool)
    for a, b in regions:
        keep |= (times >= a) & (times < b)
    times = times[keep]
    # Plateaus give several equal maxima a frame apart; keep one per 50 ms.
    if len(times):
        times = times[np.concatenate([[True], np.diff(times) > 0.05])]
    return times


def syllable_count(word: str) -> int:
    """Rough syllable count from spelling (vowel groups; digits count one each); at least 1."""
    w = normalize_word(word)
    digits = sum(c.isdigit() for c in w)
    letters = re.sub(r"[^a-z]", "", w)
    groups = len(re.findall(r"[aeiouy]+", letters))
    if letters.endswith("e") and not letters.endswith(("le", "ee", "ye")) and groups > 1:
        groups -= 1  # silent final e: "some", "there's" -> one syllable
    if not letters and not digits:
        groups = max(1, (len(w) + 1) // 3)  # non-Latin script: about one syllable per 3 characters
    return max(1, groups + digits)


def estimate_word_times(words: list[str], wav: np.ndarray | None, sr: int = 16000) -> list[Word]:
    """Give untimed words plausible times from the audio.

    1. Voiced regions from short-time RMS energy (:func:`voiced_regions`): pauses get no words.
    2. A "speech progress" clock over the voiced time: the count of syllable nuclei found so far
       (:func:`syllable_nuclei`), so fast and slow passages get their fair share of words. With
       too few nuclei the clock is plain voiced time instead.
    3. Words are laid along that clock by their estimated syllables; each word then belongs to the
       voiced region its midpoint falls in, and each region's words are spread over the region in
       proportion to (characters + 1), so no word straddles a pause.

    This is a coarse estimate (mean midpoint error 0.55 s on the MFA test clip, 0.7-1.1 s on
    minute-long BEAT2 clips); a forced aligner's
    TextGrid is better.

    Args:
        words: word tokens in spoken order.
        wav: (S,) waveform.
        sr: sample rate of ``wav``.
    """
    tokens = [w for w in words if normalize_word(w)]
    if not tokens:
        raise TranscriptError("The transcript has no words.",
                              "Type or load the words that are spoken in the audio.")
    if wav is None:
        raise TranscriptError("Plain text needs the audio to estimate word timings.",
                              "Pass the speech audio, or use a timed transcript (TextGrid, SRT, VTT, JSON).")
    wav = np.asarray(wav).reshape(-1)
    duration = len(wav) / float(sr)
    if duration <= 0:
        raise TranscriptError("The audio is empty, so word timings cannot be estimated.",
                              "Check the audio file, or use a timed transcript.")
    regions = voiced_regions(wav, sr)
    if not regions:
        log.warning("No speech found in the audio; spreading %d words evenly over %.2f s.",
                    len(tokens), duration)
        regions = [(0.0, duration)]
    nuclei = syllable_nuclei(wav, sr, regions)
    syllables = np.array([syllable_count(t) for t in tokens], dtype=np.float64)
    log.info("Plain text transcript: word timings for %d words were ESTIMATED from the audio "
             "(%d voiced regions, %d syllable nuclei); use a TextGrid/SRT/VTT/JSON for exact timings.",
             len(tokens), len(regions), len(nuclei))

    # Progress value at the start of each region, on the chosen clock.
    if len(nuclei) >= max(3, len(regions)):
        # 4 dB prominence was the best of 2-5 dB on the MFA corpus clip and four BEAT2 clips.
        per_region = np.array([max(np.sum((nuclei >= a) & (nuclei < b)), 1) for a, b in regions],
                              dtype=np.float64)
    else:
        per_region = np.array([b - a for a, b in regions])
    region_edges = np.concatenate([[0.0], np.cumsum(per_region)])
    cum = np.concatenate([[0.0], np.cumsum(syllables)]) / syllables.sum() * region_edges[-1]
    mids = 0.5 * (cum[:-1] + cum[1:])
    owner = np.clip(np.searchsorted(region_edges, mids, side="right") - 1, 0, len(regions) - 1)
    out: list[Word] = []
    for r, (a, b) in enumerate(regions):
        out.extend(spread_words([t for t, o in zip(tokens, owner) if o == r], a, b))
    return out

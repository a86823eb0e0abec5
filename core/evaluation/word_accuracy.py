"""How close timed words are to a reference transcript: word-start errors and word error rate.

Used by the alignment and recognition tests and scripts/bench_align.py. Words compare by their
normalised form (``words.normalize_word``), so case and punctuation do not count as errors.
"""

from __future__ import annotations

import difflib
from typing import Sequence

import numpy as np

from ..speech.words import Word, normalize_word


def start_errors(words: Sequence[Word], reference: Sequence[Word]) -> np.ndarray:
    """|start - reference start| in seconds for the words both lists share, matched in order
    (longest common subsequence blocks, as difflib finds them).

    Returns:
        (M,) float64, M <= min(len(words), len(reference)).
    """
    a = [normalize_word(w.text) for w in words]
    b = [normalize_word(w.text) for w in reference]
    blocks = difflib.SequenceMatcher(a=a, b=b, autojunk=False).get_matching_blocks()
    return np.array([abs(words[i + k].start - reference[j + k].start)
                     for i, j, n in blocks for k in range(n)], dtype=np.float64)


def summary(errors: np.ndarray) -> dict[str, float]:
    """Median and 90th percentile (ms) and the fractions within 50 and 100 ms of start errors (s)."""
    if len(errors) == 0:
        return {"median_ms": float("nan"), "p90_ms": float("nan"), "within_50": 0.0, "within_100": 0.0}
    return {"median_ms": float(np.median(errors) * 1000), "p90_ms": float(np.percentile(errors, 90) * 1000),
            "within_50": float(np.mean(errors <= 0.05)), "within_100": float(np.mean(errors <= 0.1))}


def word_error_rate(words: Sequence[str], reference: Sequence[str]) -> float:
    """(substitutions + insertions + deletions) / len(reference), on normalised words.

    Levenshtein distance over words, one row of the table at a time: O(len(words) * len(reference)).
    """
    hyp = [normalize_word(w) for w in words]
    ref = [normalize_word(w) for w in reference]
    if not ref:
        return float(len(hyp) > 0)
    row = np.arange(len(ref) + 1)  # (R+1,) distances from the empty hypothesis
    ref_arr = np.array(ref, dtype=object)
    for i, h in enumerate(hyp, 1):
        sub = row[:-1] + (ref_arr != h)  # (R,) substitute or match
        new = np.empty_like(row)
        new[0] = i
        best = np.minimum(row[1:] + 1, sub)  # h inserted, or substituted / matched
        for j in range(len(ref)):  # reference word j deleted depends on new[j]: a sequential pass
            new[j + 1] = min(best[j], new[j] + 1)
        row = new
    return float(row[-1] / len(ref))

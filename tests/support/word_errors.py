"""How far estimated word times are from a reference, by word midpoints (the estimate's own measure:
it spreads words over voiced time, so its starts alone say little). Word starts are measured by
core/evaluation/word_accuracy.py."""

from __future__ import annotations

import difflib

import numpy as np

from speech_gestures.core.speech.words import Word, normalize_word


def midpoint_errors(est: list[Word], ref: list[Word]) -> np.ndarray:
    """|midpoint - reference midpoint| (s) of the words both lists share, matched in order: (M,)."""
    a = [normalize_word(w.text) for w in est]
    b = [normalize_word(w.text) for w in ref]
    errs = []
    for blk in difflib.SequenceMatcher(a=a, b=b, autojunk=False).get_matching_blocks():
        for k in range(blk.size):
            e, r = est[blk.a + k], ref[blk.b + k]
            errs.append(abs((e.start + e.end) / 2 - (r.start + r.end) / 2))
    return np.array(errs)

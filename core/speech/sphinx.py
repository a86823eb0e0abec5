"""The pocketsphinx decoders shared by alignment and recognition: made once, fed one chunk at a time.

pocketsphinx's wheel ships the CMU en-us acoustic model, a language model and CMUdict, so nothing
is downloaded. It is imported only here and only when a decoder is first needed, so Blender-side
code that imports core/speech stays light. A decoder is not thread-safe: each is used under its lock.
A decoder's feature extractor adapts its noise estimate to what it hears, utterance after
utterance; :func:`restart` makes it anew, so one recording's times never depend on what was decoded
before it (the command line's ``align`` writes the times a Generate in another process uses).
"""

from __future__ import annotations

import re
import threading
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

FRAME_RATE = 100.0
"""pocketsphinx's feature frames per second (its default ``frate``)."""

_decoders: dict[str, Any] = {}
_locks: dict[str, threading.Lock] = {"align": threading.Lock(), "recognise": threading.Lock()}
_ALT_PRON = re.compile(r"\(\d+\)$")  # "the(2)": the second pronunciation of "the"


@dataclass(frozen=True)
class Segment:
    """One decoded word (or filler such as ``<sil>``) in seconds of the whole recording."""

    word: str
    start: float
    end: float


def decoder(kind: str):
    """The shared decoder: ``"align"`` (no language model) or ``"recognise"`` (en-us LM), and its lock.

    Returns:
        (pocketsphinx.Decoder, threading.Lock): hold the lock while using the decoder.
    """
    if kind not in _locks:
        raise ValueError(f"unknown decoder kind {kind!r}")
    with _locks[kind]:
        if kind not in _decoders:
            import pocketsphinx

            # FATAL: pocketsphinx logs every utterance to stderr otherwise. Alignment beams are
            # wider than the defaults (1e-48): a word said unlike its dictionary entry (a guessed
            # pronunciation, a disfluency) otherwise falls off the beam, and the only path left
            # skips it or calls the rest of the chunk silence. 1e-64 with the aligner's skip arcs
            # costs what 1e-80 without them did, and 1e-80 doubles the time; with 1e-48, 15 unsaid
            # words in 2_scott_0_2_2's text left 47 % of its words within 100 ms (81 % at 1e-64).
            # Recognition caps the HMMs searched per frame (default 30000) and skips the second,
            # flat-lexicon pass: several times faster for a slightly higher word error rate
            # (docs/performance.md, "Word alignment and recognition").
            args = ({"lm": None, "beam": 1e-64, "wbeam": 1e-44, "pbeam": 1e-64} if kind == "align"
                    else {"fwdflat": False, "maxhmmpf": 3000})
            _decoders[kind] = pocketsphinx.Decoder(loglevel="FATAL", **args)
    return _decoders[kind], _locks[kind]


def restart(kind: str) -> None:
    """Give decoder ``kind`` a new feature extractor (0.1 ms); call it holding its lock, at the start
    of a recording (its chunks then share the noise estimate, as one stream)."""
    _decoders[kind].reinit_feat()


def pcm16(wav: np.ndarray) -> bytes:
    """(S,) float waveform in [-1, 1] -> little-endian 16-bit PCM bytes, as pocketsphinx reads them."""
    return (np.clip(np.asarray(wav, np.float32), -1.0, 1.0) * 32767.0).astype("<i2").tobytes()


def decode(dec, wav: np.ndarray, t0: float) -> list[Segment]:
    """Run ``dec``'s active search over one chunk (``wav`` starting at ``t0`` s) as one utterance.

    Returns:
        the best path's segments, fillers included; [] when the search found no hypothesis.
    """
    dec.start_utt()
    dec.process_raw(pcm16(wav), full_utt=True)
    dec.end_utt()
    if dec.hyp() is None:
        return []
    return [Segment(_ALT_PRON.sub("", s.word), t0 + s.start_frame / FRAME_RATE,
                    t0 + (s.end_frame + 1) / FRAME_RATE) for s in dec.seg()]


def is_filler(word: str) -> bool:
    """Silence, sentence marks and noise words (``<sil>``, ``<s>``, ``[NOISE]``): no spoken word."""
    return word.startswith(("<", "["))


def spoken(segments: list[Segment]) -> Iterator[Segment]:
    """The segments that are words."""
    return (s for s in segments if not is_filler(s.word))

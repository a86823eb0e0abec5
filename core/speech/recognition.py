"""Speech recognition with pocketsphinx: timed words for a recording that came with no transcript.

The recording is cut at pauses (core/speech/pauses.py) and each chunk is decoded with the en-us
language model shipped in pocketsphinx's wheel; silences and noises are dropped. Accuracy is
that of a small offline recogniser (word error rate printed by tests/speech/test_recognition.py),
so its words are a starting point to edit, and their times are as good as the aligner's.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np

from ...errors import AudioError
from .pauses import speech_chunks
from .sphinx import decode, decoder, restart, spoken
from .words import TimedWords, Word

log = logging.getLogger(__name__)


def recognise(wav: np.ndarray, sr: int = 16000, warnings: list[str] | None = None,
              progress: Callable[[float], None] | None = None) -> TimedWords:
    """Words spoken in ``wav`` with their times (seconds), in order (source ``recognised``); empty
    when none were heard.

    Args:
        wav: (S,) float waveform at 16 kHz (the acoustic model's rate).
        sr: sample rate of ``wav``; must be 16000.
        warnings: if given, chunks that could not be decoded are reported here (else logged).
        progress: if given, called with the fraction of the recording decoded after each chunk
            (it may raise to stop, e.g. a cancelled request's CancelledError).

    Raises:
        AudioError: ``sr`` is not 16 kHz.
        ImportError: pocketsphinx is not installed.
    """
    if sr != 16000:
        raise AudioError(f"Speech recognition needs 16 kHz audio, got {sr} Hz.",
                         "Load the audio with load_audio(), which resamples to 16 kHz.")
    wav = np.asarray(wav).reshape(-1)
    dec, lock = decoder("recognise")
    out: list[Word] = []
    duration = len(wav) / sr
    with lock:
        restart("recognise")
        for t0, t1, voiced in speech_chunks(wav, sr):
            if progress is not None:
                progress(t0 / duration)
            if voiced <= 0:
                continue  # silence only: nothing to hear, and the decoder would invent words
            piece = wav[int(round(t0 * sr)):int(round(t1 * sr))]
            try:
                segments = decode(dec, piece, t0)
            except RuntimeError as e:
                message = f"Speech from {t0:.2f} s to {t1:.2f} s could not be recognised ({e})."
                if warnings is None:
                    log.warning("%s", message)
                else:
                    warnings.append(message)
                continue
            out.extend(Word(s.word, s.start, s.end) for s in spoken(segments))
    if progress is not None:
        progress(1.0)
    return TimedWords(out, "recognised")

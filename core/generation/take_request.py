"""One generate or reroll request from its speech to its takes: the steps the command line and the engine share.

:func:`read_speech` reads and checks what needs no model (the audio range, its size against the
memory budget, the transcript); :meth:`Speech.warnings` checks the words against a loaded model;
:func:`sample_takes` samples. The caller loads the model between the steps where it suits it (the
command line after the inputs, so a bad input fails before a model load; the engine first, from its
cache, so a bad speaker fails before a recording is decoded), gets the audio its own way (the
engine keeps recent recordings decoded) and writes its own files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import InputError
from ...sampling_settings import SamplingSettings
from ..speech.audio import SAMPLE_RATE, slice_audio
from ..speech.input_checks import check_words
from ..speech.transcript import load_transcript, parse_transcript_text
from ..speech.words import Word
from .callbacks import Cancelled, Progress
from .generator import GeneratedMotion, Generator
from .take_size import check_take_size


@dataclass(frozen=True)
class Speech:
    """The audio range a request animates and its words, read and size-checked."""

    wav: np.ndarray      # (S,) 16 kHz mono samples of the range; silence where it leaves the file
    words: list[Word]    # every word of the transcript, in range time (0 = the range's start)
    start: float         # the range's start in the file, seconds (< 0: a delayed sound)
    duration: float      # the range's length, seconds

    def warnings(self, generator: Generator) -> list[str]:
        """What of the words does not fit the audio or the model (shown, not fatal), checked on all
        of them: cut to the range first, words past its end would be dropped without a word."""
        return check_words(self.words, self.duration, generator.vocab)

    def words_in_range(self) -> list[Word]:
        """The words the range hears (range time)."""
        return [w for w in self.words if w.end > 0 and w.start < self.duration]


@dataclass(frozen=True)
class Reroll:
    """What a reroll resamples (see Generator.reroll)."""

    tokens: np.ndarray                  # (num_slots, D) the take's stored tokens
    slots: list[int]                    # the slots to resample
    frames: tuple[int, int] | None      # [first, end) output frames to return; None = the whole take


def read_speech(wav: np.ndarray, settings: SamplingSettings, fps: float, *, start: float = 0.0,
                end: float | None = None, num_frames: int | None = None, words: list[Word] | None = None,
                transcript: str | None = None, transcript_text: str | None = None,
                notes: list[str] | None = None) -> Speech:
    """The range [start, end) seconds (end None: the file's end) of ``wav`` (16 kHz mono, the whole
    file) and its words: ``words`` (file time) if given, else the ``transcript`` file, else
    ``transcript_text``, else none. Plain-text transcripts are timed on the whole file.

    ``notes``: where what the transcript reading dropped or repaired goes (None: logged).
    Raises InputError for an empty range and a take too large for the memory (checked before the
    slice is made: end 1e7 would ask numpy for 596 GiB), TranscriptError for a bad transcript.
    """
    end = len(wav) / SAMPLE_RATE if end is None else end
    if not start < end:
        raise InputError(f"The audio range {start:.2f}-{end:.2f} s is empty.", "Check the strip's trims.")
    check_take_size(end - start, settings.candidates, fps, num_frames)
    if words is None:
        if transcript:
            words = load_transcript(transcript, wav=wav, warnings=notes)
        elif transcript_text is not None:
            words = parse_transcript_text(transcript_text, wav=wav, warnings=notes)
        else:
            words = []
    # The range may start before the file (a delayed sound: Blender's sound offset) or end after
    # it (a strip longer than its sound): slice_audio pads those parts with silence.
    shifted = [Word(w.text, w.start - start, w.end - start) for w in words]
    return Speech(slice_audio(wav, start, end), shifted, start, end - start)


def sample_takes(generator: Generator, speech: Speech, settings: SamplingSettings, fps: float, *,
                 num_frames: int | None = None, reroll: Reroll | None = None, all_words: bool = False,
                 progress: Progress | None = None, cancelled: Cancelled | None = None) -> GeneratedMotion:
    """The takes of ``speech``: ``settings.candidates`` new ones, or the ``reroll`` of one.

    The generator hears the words in the range (``all_words``: every word, as the command line has
    always passed them; words past the audio's end still bound the transcript's span that the speech
    dynamics read, so dropping them would change its takes). ``progress`` / ``cancelled``: see
    Generator.generate.
    """
    words = speech.words if all_words else speech.words_in_range()
    common = dict(fps=fps, num_frames=num_frames, progress=progress, cancelled=cancelled)
    if reroll is not None:
        return generator.reroll(speech.wav, words, np.asarray(reroll.tokens), reroll.slots, settings,
                                frames=reroll.frames, **common)
    return generator.generate(speech.wav, words, settings, **common)

"""One generate or reroll request from its speech to its takes: the steps the command line and the engine share.

:func:`read_speech` reads and checks what needs no model (the audio range, its size against the
memory budget, the transcript); :meth:`Speech.warnings` checks the words against a loaded model;
:func:`sample_takes` samples. The caller loads the model between the steps where it suits it (the
command line after the inputs, so a bad input fails before a model load; the engine first, from its
cache, so a bad speaker fails before a recording is decoded), gets the audio its own way (the
engine keeps recent recordings decoded) and writes its own files.

:func:`timed_words` is where a request's words come from, for Generate as for the command line's
``align`` and ``transcribe``, so they write exactly the times Generate uses: the words given, a
transcript (plain text aligned to the whole recording), else the words recognised in it. Aligning
or recognising a minute takes seconds, so a caller may keep the results (the engine does, per
recording and transcript content: Generate after Transcribe, rerolls and a second Generate do not
align again).
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Hashable, Protocol

import numpy as np

from ...errors import InputError
from ...sampling_settings import SamplingSettings
from ..speech.audio import SAMPLE_RATE, slice_audio
from ..speech.input_checks import check_words
from ..speech.recognition import recognise as recognise_words
from ..speech.transcript import guess_kind, load_transcript, parse_transcript_text
from ..speech.words import TimedWords, Word
from .callbacks import Cancelled, Progress
from .generator import GeneratedMotion, Generator
from .take_size import check_take_size

log = logging.getLogger(__name__)

WordsProgress = Callable[[float, str], None]
"""``progress(fraction, message)`` of aligning or recognising (0..1); it may raise to stop."""
ALIGNING = "aligning the transcript to the audio"  # the progress messages of timed_words
RECOGNISING = "recognising the words"


class WordsCache(Protocol):
    """Where a caller keeps timed words between requests (core/engine/cache.py's LRUCache is one)."""

    def get(self, key: Hashable, default: Any = None) -> Any: ...

    def put(self, key: Hashable, value: Any, nbytes: int = 0) -> Any: ...


@dataclass(frozen=True)
class _Kept:
    """A cache entry: the words and the notes reading them gave (told again on every hit)."""

    words: TimedWords
    notes: tuple[str, ...]


@dataclass(frozen=True)
class Speech:
    """The audio range a request animates and its words, read and size-checked."""

    wav: np.ndarray      # (S,) 16 kHz mono samples of the range; silence where it leaves the file
    words: list[Word]    # every word of the transcript, in range time (0 = the range's start)
    start: float         # the range's start in the file, seconds (< 0: a delayed sound)
    duration: float      # the range's length, seconds
    word_source: str     # where the word times came from (words.WORD_SOURCES; "none": no words)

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
                transcript: str | None = None, transcript_text: str | None = None, recognise: bool = False,
                notes: list[str] | None = None, cache: WordsCache | None = None, audio_hash: str = "",
                progress: WordsProgress | None = None) -> Speech:
    """The range [start, end) seconds (end None: the file's end) of ``wav`` (16 kHz mono, the whole
    file) and its words, from :func:`timed_words` (which see for ``words`` .. ``progress``).

    ``notes``: where what the transcript reading dropped or repaired goes (None: logged).
    Raises InputError for an empty range and a take too large for the memory (checked before the
    slice is made: end 1e7 would ask numpy for 596 GiB, and before any alignment), TranscriptError
    for a bad transcript.
    """
    end = len(wav) / SAMPLE_RATE if end is None else end
    if not start < end:
        raise InputError(f"The audio range {start:.2f}-{end:.2f} s is empty.", "Check the strip's trims.")
    check_take_size(end - start, settings.candidates, fps, num_frames)
    timed = timed_words(wav, words=words, transcript=transcript, transcript_text=transcript_text,
                        recognise=recognise, notes=notes, cache=cache, audio_hash=audio_hash, progress=progress)
    # The range may start before the file (a delayed sound: Blender's sound offset) or end after
    # it (a strip longer than its sound): slice_audio pads those parts with silence.
    shifted = [Word(w.text, w.start - start, w.end - start) for w in timed]
    return Speech(slice_audio(wav, start, end), shifted, start, end - start, timed.source)


def timed_words(wav: np.ndarray, *, words: list[Word] | None = None, transcript: str | None = None,
                transcript_text: str | None = None, recognise: bool = False, notes: list[str] | None = None,
                cache: WordsCache | None = None, audio_hash: str = "",
                progress: WordsProgress | None = None) -> TimedWords:
    """The words of the recording ``wav`` (16 kHz mono, the whole file) in file time, from the first
    of: ``words`` as given (source ``textgrid``), the ``transcript`` file, ``transcript_text``
    (plain text aligned to the whole recording: ``aligned``, or ``estimated`` where it cannot be),
    the words recognised in the audio when ``recognise`` (``recognised``), else none (``none``).

    Args:
        notes: where what reading the words dropped, repaired or could not align goes (None: logged).
        cache: if given, a transcript's or the recognition's words are kept there, keyed by
            ``audio_hash`` (the recording's content hash) and the transcript's content
            (:func:`transcript_key`); a hit tells its notes again and calls no ``progress``.
        progress: called while aligning or recognising (``progress(fraction, message)``).

    Raises:
        TranscriptError: a bad transcript (core/speech/transcript.py).
    """
    if words is not None:
        return TimedWords(words, "textgrid" if words else "none")
    key = transcript_key(transcript=transcript, transcript_text=transcript_text, recognise=recognise)
    if key is None:
        return TimedWords([], "none")
    kept = cache.get((audio_hash, key)) if cache is not None else None
    if kept is None:
        found: list[str] = []
        read = _read_words(wav, transcript, transcript_text, found, progress)
        kept = _Kept(read, tuple(found))
        if cache is not None:
            cache.put((audio_hash, key), kept)
    for message in kept.notes:
        if notes is None:
            log.warning("%s", message)
        else:
            notes.append(message)
    return kept.words


def remember_text(cache: WordsCache, audio_hash: str, text: str, words: TimedWords,
                  notes: tuple[str, ...] = ()) -> None:
    """Keep ``words`` as what ``transcript_text=text`` gives on the recording ``audio_hash``: the text
    a transcription wrote is the recognised words, so a Generate with that text as it is needs no
    alignment (the recognised times are as good as the aligner's; core/speech/recognition.py)."""
    cache.put((audio_hash, transcript_key(transcript_text=text)), _Kept(words, tuple(notes)))


def transcript_key(*, transcript: str | None = None, transcript_text: str | None = None,
                   recognise: bool = False) -> tuple | None:
    """What the words of :func:`timed_words` depend on besides the recording, or None for no words.

    A file by its suffix (it decides the kind) and content; a text by its content, plain text by
    its words alone (its line breaks and spaces carry no times, so a re-wrapped text is the same
    text); recognition by nothing more. A file that cannot be read has a key of its path (reading
    it then raises the error that says why).
    """
    if transcript:
        try:
            data = Path(transcript).read_bytes()
        except OSError:
            return ("file", transcript)
        return ("file", Path(transcript).suffix.lower(), hashlib.sha1(data).hexdigest())
    if transcript_text is not None:
        body = " ".join(transcript_text.split()) if guess_kind(transcript_text) == "text" else transcript_text
        return ("text", hashlib.sha1(body.encode("utf-8", "surrogatepass")).hexdigest())
    return ("recognised",) if recognise else None


def _read_words(wav: np.ndarray, transcript: str | None, transcript_text: str | None, notes: list[str],
                progress: WordsProgress | None) -> TimedWords:
    """A transcript's words (a file before a text), else the words recognised in ``wav``."""

    def told(message: str) -> Callable[[float], None] | None:
        return None if progress is None else (lambda f: progress(f, message))

    if transcript:
        return load_transcript(transcript, wav=wav, warnings=notes, progress=told(ALIGNING))
    if transcript_text is not None:
        return parse_transcript_text(transcript_text, wav=wav, warnings=notes, progress=told(ALIGNING))
    try:
        return recognise_words(wav, warnings=notes, progress=told(RECOGNISING))
    except ImportError:
        notes.append("pocketsphinx is not installed, so the words cannot be recognised: generating from the "
                     "audio alone (pip install pocketsphinx into the engine's Python, or give a transcript).")
        return TimedWords([], "none")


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

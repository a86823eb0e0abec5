"""Parsing engine requests: one protocol line -> a typed request, or a typed error naming the field.

The engine serves whatever a client writes on its stdin, so this module takes *any* bytes: a line
that is not UTF-8, not JSON, not an object, or whose fields have the wrong types becomes an
``EngineError`` / ``InputError`` (sent back as an error event) and never an exception that could stop
the engine. Every field is checked here, before any work, so a bad ``fps`` fails in milliseconds
and not after the model has loaded. Field meanings: core/engine/protocol.py. Ranges: limits.py.
No numpy, no torch: cheap enough to run on the stdin thread.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...errors import EngineError, InputError
from ...limits import CONFIG_LIMITS, check
from ...sampling_settings import SamplingSettings
from ..speech.input_checks import MAX_WORD_CHARS, max_words
from ..speech.words import Word

COMMANDS = ("ping", "load", "generate", "reroll", "transcribe", "cancel", "shutdown")
MAX_TOKEN = int(CONFIG_LIMITS["codebook_size"][1])  # tokens are codes: 0 <= token < codebook size
MAX_LINE_BYTES = 64 << 20  # a 3 h clip's tokens and words are a few MB of JSON; more is no request
_DEVICES = ("cpu", "gpu", "cuda", "auto")
_VERSION_HINT = "The client and the engine may be different versions; see core/engine/protocol.py."


def parse_line(line: bytes) -> dict:
    """One request line -> its JSON object (``cmd`` a known command, ``id`` an integer).

    Raises EngineError for bytes that are not a JSON object; the error's ``request_id`` is the
    object's id when there was one, so the client waiting on it hears back.
    """
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as e:
        raise EngineError(f"A request line is not UTF-8 text (byte {e.start}).", _VERSION_HINT) from None
    try:
        obj = json.loads(text)
    except (ValueError, RecursionError):  # RecursionError: "[[[[..." nested thousands deep
        raise EngineError(f"A request line is not JSON: {_clip(text)}", _VERSION_HINT) from None
    if not isinstance(obj, dict):
        raise EngineError(f"A request must be a JSON object, not {type(obj).__name__}: {_clip(text)}", _VERSION_HINT)
    rid = obj.get("id", 0)
    if isinstance(rid, bool) or not isinstance(rid, int):
        # Echoed as it came, so a client that tagged its request with it still hears back.
        raise _for(EngineError(f"A request id must be an integer, not {_clip(json.dumps(rid))}.", _VERSION_HINT), rid)
    cmd = obj.get("cmd")
    if cmd not in COMMANDS:
        raise _for(EngineError(f"Unknown engine command {_clip(json.dumps(cmd))}.",
                               f"Commands: {', '.join(COMMANDS)}. " + _VERSION_HINT), rid)
    if cmd == "cancel":
        target = obj.get("target")
        if isinstance(target, bool) or not isinstance(target, int):
            raise _for(InputError(f"cancel needs the id of the request to cancel as 'target', not "
                                  f"{_clip(json.dumps(target))}.", "Send {\"cmd\": \"cancel\", \"target\": ID}."), rid)
    return obj


def request_id(err: Exception) -> Any:
    """The id of the request an error from :func:`parse_line` belongs to (0 when unknown)."""
    return getattr(err, "request_id", 0)


@dataclass(frozen=True)
class TakeRequest:
    """A generate or reroll request, every field checked and typed (see core/engine/protocol.py)."""

    model: str                          # model folder, "" = the bundled default
    device: str                         # "cpu" | "gpu" | "cuda" | "auto"
    audio: str                          # audio file
    start: float                        # seconds in the file (may be < 0: a delayed sound)
    end: float | None                   # seconds in the file; None = the file's end
    words: list[Word] | None            # file time ([]: no words); None = transcript / transcript_text,
                                        # else the words recognised in the audio
    transcript: str | None              # transcript file
    transcript_text: str | None         # transcript content
    settings: SamplingSettings
    fps: float
    num_frames: int | None              # None / 0 = the audio's length at fps
    out: str | None                     # .npz path; None = a temporary file
    tokens: list[list[int]] | None      # reroll: (num_slots, D) stored tokens
    slots: list[int] | None             # reroll: the slots to resample
    frames: tuple[int, int] | None      # reroll: [first, end) output frames to return


def model_and_device(req: dict) -> tuple[str, str]:
    """(model folder, "" = the bundled default; device) of a load, generate or reroll request."""
    return _text(req, "model", default=""), _choice(req, "device", _DEVICES, default="cpu")


def check_speaker(name: str | None, generator: Any) -> str | None:
    """The speaker a request's ``speaker`` field samples with ``generator`` (a loaded
    core.generation.generator.Generator: its ``speaker_name`` and ``speakers``), checked before any work: None /
    absent is the model's first (protocol 2 clients send none). An unknown name is an InputError
    naming the field and listing the model's speakers."""
    try:
        return generator.speaker_name(name)
    except InputError:
        known = ", ".join(generator.speakers) or "none (it was trained before speakers)"
        raise InputError(f"Request field 'speaker' names no speaker of this model: {_clip(json.dumps(name))}. "
                         f"The model's speakers: {known}.",
                         "Send one of them, or leave 'speaker' out (or null) for the model's first.") from None


def parse_take_request(req: dict, reroll: bool) -> TakeRequest:
    """Check every field of a generate / reroll request; InputError naming the first bad one."""
    words = req.get("words")
    model, device = model_and_device(req)
    return TakeRequest(
        model=model,
        device=device,
        audio=_text(req, "audio", default="", hint="Pick a sound strip or pass the audio file's path.") or _no_audio(),
        start=_number(req, "start", default=0.0),
        end=_number(req, "end", default=None),
        words=None if words is None else _words(words),
        transcript=_text(req, "transcript", default=None) or None,
        transcript_text=_text(req, "transcript_text", default=None),
        settings=SamplingSettings.from_mapping(req, **({"candidates": 1} if reroll else {})),
        fps=check("fps", req.get("fps", 30.0)),
        num_frames=_whole(req, "num_frames", lo=0, default=None),
        out=_out_path(req),
        tokens=_int_grid(req, "tokens") if reroll else None,
        slots=_int_list(req, "slots", min_len=1) if reroll else None,
        frames=_frames(req.get("frames")) if reroll else None,
    )


def parse_transcribe_request(req: dict) -> str:
    """The audio file of a transcribe request (its only field; InputError when it is missing)."""
    return _text(req, "audio", default="", hint="Pick a sound strip or pass the audio file's path.") or _no_audio()


# -- field parsers: each raises InputError naming its field ---------------------------------------

def _for(err: Exception, rid: Any) -> Exception:
    err.request_id = rid  # type: ignore[attr-defined]
    return err


def _clip(text: str, n: int = 80) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _bad(name: str, want: str, value: Any, hint: str = "") -> InputError:
    return InputError(f"Request field '{name}' must be {want}, not {_clip(json.dumps(value))}.",
                      hint or "See core/engine/protocol.py for the request fields.")


def _no_audio() -> str:
    raise InputError("No audio file given.", "Pick a sound strip or pass --audio.")


def _text(req: dict, name: str, default: Any, hint: str = "") -> Any:
    value = req.get(name)
    if value is None:
        return default
    if not isinstance(value, str) or "\0" in value:
        raise _bad(name, "a string", value, hint)
    return value


def _out_path(req: dict) -> str | None:
    """``out``: an absolute .npz path, or None (a temporary file). A relative path would land in the
    engine's working folder, which is not the client's (a fuzzed request once wrote a file there)."""
    value = _text(req, "out", default=None) or None
    if value is not None and not Path(value).is_absolute():
        raise _bad("out", "an absolute path", value, "Send the full path of the .npz the engine should write.")
    if value is not None and Path(value).is_dir():  # found now, not after the work
        raise _bad("out", "the path of a file to write (this is a folder)", value,
                   "Send the full path of the .npz the engine should write, inside that folder.")
    return value


def _choice(req: dict, name: str, choices: tuple[str, ...], default: str) -> str:
    value = req.get(name)
    if value is None or value == "":
        return default
    if value not in choices:
        raise _bad(name, "one of " + ", ".join(choices), value)
    return value


def _number(req: dict, name: str, default: float | None) -> float | None:
    value = req.get(name)
    if value is None:
        return default
    if not _finite(value):
        raise _bad(name, "a finite number of seconds", value)
    return float(value)


def _finite(value: Any) -> bool:
    """A JSON number that is a finite float (10**400 is a JSON integer but no float)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return abs(value) < 1e300 if isinstance(value, int) else math.isfinite(value)


def _as_int(value: Any) -> int | None:
    """A JSON integer (or a whole float, as JSON may carry one) as int; None for anything else."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return value
    if isinstance(value, float) and math.isfinite(value) and value.is_integer():
        return int(value)
    return None


def _whole(req: dict, name: str, lo: int, default: int | None) -> int | None:
    value = req.get(name)
    if value is None:
        return default
    n = _as_int(value)
    if n is None or n < lo:
        raise _bad(name, f"a whole number >= {lo}", value)
    return n


def _int_list(req: dict, name: str, min_len: int) -> list[int]:
    value = req.get(name)
    ints = [_as_int(v) for v in value] if isinstance(value, list) else None
    if ints is None or len(ints) < min_len or any(v is None or v < 0 for v in ints):
        raise _bad(name, f"a list of at least {min_len} whole numbers >= 0", value)
    return ints


def _int_grid(req: dict, name: str) -> list[list[int]]:
    value = req.get(name)
    rows = value if isinstance(value, list) and value else None
    grid = [[_as_int(v) for v in row] if isinstance(row, list) else None for row in rows or []]
    # Codes are below the codebook size (at most CONFIG_LIMITS' 65536, checked against the model
    # later); 2**70 would reach torch as an OverflowError.
    if not grid or any(r is None or len(r) != len(grid[0]) or not r
                       or any(v is None or not 0 <= v < MAX_TOKEN for v in r) for r in grid):
        raise _bad(name, f"the take's tokens: a non-empty list of equal-length lists of whole numbers from 0 "
                         f"to {MAX_TOKEN - 1}",
                   value, "Send the tokens the take was generated with (num_slots x depth).")
    return grid


def _frames(value: Any) -> tuple[int, int] | None:
    if value is None:
        return None
    pair = [_as_int(v) for v in value] if isinstance(value, list) and len(value) == 2 else None
    if pair is None or None in pair:
        raise _bad("frames", "[first, end]: two whole numbers", value)
    return pair[0], pair[1]


def _words(value: Any) -> list[Word]:
    if not isinstance(value, list):
        raise _bad("words", "a list of [text, start, end]", value)
    if len(value) > max_words(None):  # before any per-word work (docs/performance.md, "Request checks")
        raise InputError(f"Request field 'words' holds {len(value):,} words; the longest recording a request "
                         f"may cover holds at most about {max_words(None):,}.",
                         "Send the words of the audio range of the request only.")
    out = []
    for i, w in enumerate(value):
        ok = isinstance(w, list) and len(w) == 3 and isinstance(w[0], str) and len(w[0]) <= MAX_WORD_CHARS \
            and _finite(w[1]) and _finite(w[2])
        if not ok or w[2] < w[1]:
            raise _bad(f"words[{i}]", f"[text, start, end] with finite times in seconds, end >= start and "
                       f"a text of at most {MAX_WORD_CHARS} characters", w,
                       "Send each word as [text, start_seconds, end_seconds].")
        out.append(Word(w[0], float(w[1]), float(w[2])))
    return out

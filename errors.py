"""One exception hierarchy for the whole project.

User errors say what was wrong and what to do about it: ``str(err)`` is the message plus the hint,
so a CLI or a Blender ``report()`` can show it as it is.
"""

from __future__ import annotations


class SpeechGesturesError(Exception):
    """Base class. ``message`` says what was wrong, ``hint`` what to do."""

    def __init__(self, message: str, hint: str = "") -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return f"{self.message} {self.hint}".strip() if self.hint else self.message

    def to_dict(self) -> dict:
        """JSON-able form, as the engine process sends it."""
        return {"type": type(self).__name__, "message": self.message, "hint": self.hint}


class InputError(SpeechGesturesError):
    """An argument or option given by the user is invalid."""


class AudioError(SpeechGesturesError):
    """An audio file is missing, unreadable, empty or otherwise unusable."""


class TranscriptError(SpeechGesturesError):
    """A transcript is missing, unreadable or has no words."""


class MotionError(SpeechGesturesError):
    """A motion file is missing or not in a known SMPL-X layout."""


class DataError(SpeechGesturesError):
    """A training data folder has no usable (motion, audio, transcript) triplets."""


class ModelError(SpeechGesturesError):
    """A model folder or checkpoint is missing, incomplete or incompatible."""


class EngineError(SpeechGesturesError):
    """The engine process failed, crashed or answered something unexpected."""


class CancelledError(SpeechGesturesError):
    """The user cancelled a running request."""


ERROR_TYPES = {cls.__name__: cls for cls in (
    SpeechGesturesError, InputError, AudioError, TranscriptError, MotionError, DataError,
    ModelError, EngineError, CancelledError,
)}


def error_from_dict(d: dict) -> SpeechGesturesError:
    """Rebuild an error sent by the engine process (inverse of ``to_dict``)."""
    cls = ERROR_TYPES.get(d.get("type", ""), EngineError)
    return cls(d.get("message", "unknown engine error"), d.get("hint", ""))

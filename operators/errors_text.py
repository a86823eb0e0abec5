"""How an error reads in an operator's report (one line, with what to do)."""

from __future__ import annotations

from ..errors import SpeechGesturesError


def error_report(err: BaseException) -> str:
    """One report line for an error (our errors carry a hint; others are bugs: name the type)."""
    if isinstance(err, SpeechGesturesError):
        text = str(err)
        if "No module named" in err.message:
            # The engine's interpreter cannot import torch & co: say how to give it one.
            text = (f"{err.message} The engine Python lacks its packages: install the Speech Gestures build "
                    "with bundled wheels, or set Engine Python in the preferences to an environment with torch.")
        return text
    return f"Unexpected error: {type(err).__name__}: {err}"

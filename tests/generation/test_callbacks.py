"""core/generation/callbacks.py: the progress a request's work reports and the cancel it polls."""

from __future__ import annotations

import pytest

from speech_gestures.core.generation.callbacks import report, stop_if
from speech_gestures.errors import CancelledError


def test_stop_if_raises_once_the_caller_cancels() -> None:
    asked = []

    def cancelled() -> bool:
        asked.append(True)
        return len(asked) >= 2

    stop_if(None)  # no cancel to poll
    stop_if(cancelled)  # not yet
    with pytest.raises(CancelledError, match="Cancelled"):
        stop_if(cancelled)
    assert len(asked) == 2


def test_report_passes_fraction_and_message_and_lets_a_cancel_through() -> None:
    seen: list[tuple[float, str]] = []
    report(lambda f, m: seen.append((f, m)), 0.25, "sampling")
    report(None, 0.5, "nobody listens")
    assert seen == [(0.25, "sampling")]

    def stopping(frac: float, msg: str) -> None:
        raise CancelledError("Cancelled.", "")
    with pytest.raises(CancelledError):  # a progress callback may stop the work by raising
        report(stopping, 0.75, "decoding")

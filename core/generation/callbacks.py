"""The two callbacks a generation request's work talks to: progress it reports, a cancel it polls."""

from __future__ import annotations

from typing import Callable

from ...errors import CancelledError

Progress = Callable[[float, str], None]  # (fraction done, message); may raise CancelledError
Cancelled = Callable[[], bool]           # True once the caller wants the work stopped


def stop_if(cancelled: Cancelled | None) -> None:
    """CancelledError once the caller has asked to stop (polled between units of work)."""
    if cancelled is not None and cancelled():
        raise CancelledError("Cancelled.", "")


def report(progress: Progress | None, frac: float, msg: str) -> None:
    """Tell ``progress`` (when there is one) that ``frac`` of the work is done, doing ``msg``."""
    if progress:
        progress(frac, msg)

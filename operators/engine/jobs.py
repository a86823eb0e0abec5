"""Engine jobs: one request plus what to do with its result in the scene, and who runs it.

- :class:`EngineJob` is built by ``generate.py`` / ``reroll.py``; :class:`JobRunner` runs it either
  blocking (``execute()``, scripts, ``blender -b``) or step by step (the modal operators' timer).
- :func:`current_job` is the public, read-only view of the job a modal operator is running (what
  the sidebar draws); :func:`busy` says whether there is one.
- :func:`stop_all` releases running jobs and stops the engine (unregister, interpreter exit).
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from ...core.engine.client import EngineClient
from ...errors import EngineError, error_from_dict
from . import session

log = logging.getLogger(__name__)

_running: set["JobRunner"] = set()  # jobs driven by a modal operator right now


def stop_all() -> None:
    """Release every running job's UI, drop its request, and stop the engine process."""
    for runner in list(_running):
        # Disabling the extension unregisters the modal operator: Blender then frees it without
        # calling its cancel(), so its timer, progress cursor and status text are undone here.
        try:
            runner.release_ui()
            runner.cancel()
        except Exception:  # noqa: BLE001 - at exit the window manager may already be gone
            log.exception("releasing a running job failed")
    _running.clear()
    session.stop()


def busy() -> bool:
    """Whether a modal operator is waiting for the engine."""
    return current_job() is not None


@dataclass(frozen=True)
class JobStatus:
    """A snapshot of a running engine job, for drawing (copied, so draw code cannot change the job)."""

    kind: str        # engine command: "generate" | "reroll"
    title: str       # e.g. "Generating 4 takes"
    fraction: float  # 0..1, as the engine last reported
    message: str     # the engine's last progress message


def current_job() -> JobStatus | None:
    """What the job a modal operator waits for is doing, or None when the engine is idle (for the UI)."""
    runner = next((r for r in _running if not r.finished), None)
    if runner is None:
        return None
    return JobStatus(kind=runner.job.cmd, title=runner.job.title,
                     fraction=max(0.0, min(1.0, float(runner.fraction))), message=runner.message)


def tag_sidebar_redraw(window_manager: Any) -> int:
    """Ask every 3D Viewport's sidebar (UI region) to redraw; returns how many regions were tagged.

    Blender redraws a region only when something tags it; a running job changes no ID data, so the
    progress bar in the sidebar would stay frozen without this (the status bar redraws by itself).
    """
    count = 0
    for window in window_manager.windows:
        screen = window.screen
        if screen is None:
            continue
        for area in screen.areas:
            if area.type != "VIEW_3D":
                continue
            for region in area.regions:
                if region.type == "UI":
                    region.tag_redraw()
                    count += 1
    return count


def register() -> None:
    atexit.register(stop_all)


def unregister() -> None:
    atexit.unregister(stop_all)
    stop_all()


@dataclass
class EngineJob:
    """One engine request and how its result becomes Blender data.

    ``apply(result)`` runs only once the engine answered; it builds everything in the scene and
    returns the message to report. It must leave the scene as it was if it raises.
    """

    cmd: str                        # engine command: "generate" | "reroll"
    params: dict[str, Any]          # request parameters (JSON-able); ``out`` is set by the runner
    title: str                      # shown in the status bar, e.g. "Generating 4 takes"
    apply: Callable[[dict], str]    # result -> report message
    info: dict[str, Any] = field(default_factory=dict)  # anything the caller wants back (timings, counts)

    def report_level(self) -> set[str]:
        """{'WARNING'} when ``info["warning"]`` says something the artist should know, else {'INFO'}."""
        return {"WARNING"} if self.info.get("warning") else {"INFO"}

    def report_text(self, message: str) -> str:
        warning = self.info.get("warning")
        return f"{message}. {warning}" if warning else message


MAX_NOTES = 3  # engine notes shown in the report (the rest are counted): the status bar is one line


def _add_engine_notes(info: dict, notes: Any) -> None:
    """Put what the engine noticed about the inputs (``warnings``: words past the audio's end, words
    the aligner skipped, a stretch timed by the estimate) into the job's warning, so the artist sees
    it in the status bar and the Info editor as a command line user sees it in the log."""
    notes = [str(n) for n in notes if str(n).strip()] if isinstance(notes, list) else []
    if not notes:
        return
    text = " ".join(notes[:MAX_NOTES]) + (f" (and {len(notes) - MAX_NOTES} more)" if len(notes) > MAX_NOTES else "")
    info["warning"] = f"{info['warning']} {text}" if info.get("warning") else text


class JobRunner:
    """Runs an :class:`EngineJob` on the session's engine; the result's npz lives in a temp folder."""

    def __init__(self, job: EngineJob, client: EngineClient) -> None:
        self.job = job
        self.client = client
        self.rid: int | None = None
        self.fraction = 0.0
        self.message = "starting the engine"
        self.report = ""
        self.finished = False
        self.ui: tuple[Any, Any, Any] | None = None  # (window manager, timer, workspace) of the modal operator
        self._tmp = tempfile.mkdtemp(prefix="speech_gestures_")
        self.job.params["out"] = os.path.join(self._tmp, "result.npz")
        self.t0 = time.perf_counter()

    # -- blocking (execute) ---------------------------------------------------------------------
    def run_blocking(self, timeout: float | None = None) -> str:
        """Send, wait, apply; returns the report message. Raises our errors."""
        try:
            result = self.client.request(self.job.cmd, timeout=timeout, **self.job.params)
            return self._apply(result)
        finally:
            self._done()

    # -- stepwise (modal) -----------------------------------------------------------------------
    def start(self) -> None:
        try:
            self.rid = self.client.submit(self.job.cmd, **self.job.params)
        except BaseException:
            self._done()
            raise
        _running.add(self)

    def step(self) -> bool:
        """Handle the events that arrived; True once the result is applied. Raises on an error."""
        if self.finished:
            raise EngineError("This engine job was stopped (the extension was disabled or the engine stopped).",
                              "Run it again.")
        try:
            for ev in self.client.poll(self.rid):
                kind = ev.get("event")
                if kind == "progress":
                    self.fraction = float(ev.get("fraction", self.fraction))
                    self.message = str(ev.get("message", self.message))
                elif kind == "result":
                    self._apply(ev)
                    self._done()
                    return True
                elif kind == "error":
                    raise error_from_dict(ev.get("error", {}))
        except BaseException:
            self._done()
            raise
        return False

    def cancel(self) -> None:
        """Ask the engine to drop the request; its late answer is ignored."""
        if self.rid is not None and not self.finished:
            try:
                self.client.cancel(self.rid)
            except (OSError, ValueError):  # the engine is already gone: nothing to cancel
                pass
        self._done()

    def release_ui(self) -> None:
        """Remove the modal operator's timer, progress cursor and status text (once; later calls do nothing)."""
        ui, self.ui = self.ui, None
        if ui is not None:
            release_ui(*ui)

    # -- internals ------------------------------------------------------------------------------
    def _apply(self, result: dict) -> str:
        self.job.info["engine_s"] = round(time.perf_counter() - self.t0, 3)
        t = time.perf_counter()
        self.report = self.job.apply(result)
        self.job.info["apply_s"] = round(time.perf_counter() - t, 3)
        _add_engine_notes(self.job.info, result.get("warnings"))
        return self.report

    def _done(self) -> None:
        self.finished = True
        _running.discard(self)
        shutil.rmtree(self._tmp, ignore_errors=True)


def release_ui(wm: Any, timer: Any, workspace: Any) -> None:
    """Remove a modal operator's timer, progress cursor and status text, and redraw the sidebar."""
    if timer is not None:
        wm.event_timer_remove(timer)
    wm.progress_end()
    if workspace is not None:
        workspace.status_text_set(None)
    tag_sidebar_redraw(wm)  # the Generate button comes back in place of the progress bar

"""The Blender side of the engine: one engine process per Blender session, and the jobs it runs.

- :func:`get_client` returns the session's :class:`~..core.engine.EngineClient`, made on first use
  from the preferences (engine Python, bundled wheels) and remade when the engine Python changes.
  A crashed engine is reported as an EngineError on the request it was serving and restarts by
  itself on the next request; :func:`stop_client` runs on unregister and at interpreter exit.
- :class:`EngineJob` is one request plus what to do with its result in the scene (built by
  ``generate.py`` / ``reroll.py``); :class:`JobRunner` runs it either blocking (``execute()``,
  scripts, ``blender -b``) or step by step (the modal operators' timer).
- :class:`EngineJobOperator` is the shared invoke/modal/execute of the operators that run a job:
  status-bar and sidebar progress, Esc / right-click cancels, nothing in the scene changes until
  the result is there.
- :func:`current_job` is the public, read-only view of the job a modal operator is running (what
  the sidebar draws); :func:`busy` says whether there is one.

Nothing here imports torch: the engine is another process (DESIGN.md section 1).
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import bpy

from ..core.engine import EngineClient
from ..errors import CancelledError, EngineError, ModelError, SpeechGesturesError
from ..panels.preferences import get_preferences

log = logging.getLogger(__name__)

_client: EngineClient | None = None
_client_key: tuple | None = None  # (python, extra_paths) the client was made with
_running: set["JobRunner"] = set()  # jobs driven by a modal operator right now

TIMER_INTERVAL_S = 0.1  # how often a modal operator polls the engine


# ==== the engine process ==========================================================================

def wheels_site_packages() -> str | None:
    """Folder where Blender installed the extension wheels (torch CPU etc.), or None.

    Blender extracts the wheels of every extension's manifest into
    ``<user extensions>/.local/lib/pythonX.Y/site-packages`` and puts it on ``sys.path``
    (addon_utils ``_initialize_extensions_site_packages``; proved in tests/blender_scripts/install_check.py).
    """
    tail = os.path.join(".local", "lib", f"python{sys.version_info.major}.{sys.version_info.minor}", "site-packages")
    try:
        path = os.path.join(bpy.utils.user_resource("EXTENSIONS"), tail)
        if os.path.isdir(path):
            return path
    except (AttributeError, TypeError, ValueError):  # not a Blender that knows extensions
        pass
    # Fallback: the folder Blender itself put on sys.path (e.g. a system extensions repository).
    marker = os.sep + tail
    for entry in sys.path:
        entry = entry.rstrip(os.sep)
        if entry.endswith(marker) and os.sep + "extensions" + os.sep in entry and os.path.isdir(entry):
            return entry
    return None


def engine_python(context: bpy.types.Context | None = None) -> tuple[str, tuple[str, ...]]:
    """(interpreter, extra sys.path folders) the engine runs with, from the preferences.

    Blender's own Python gets the bundled wheels on its path; a Python the user named brings its
    own packages (a CUDA environment must not see Blender's CPU torch).
    """
    prefs = get_preferences(context)
    python = bpy.path.abspath(prefs.engine_python) if prefs is not None and prefs.engine_python else ""
    if python:
        return os.path.normpath(python), ()
    site = wheels_site_packages()
    return sys.executable, ((site,) if site else ())


def engine_params(context: bpy.types.Context | None = None) -> dict[str, str]:
    """``model`` and ``device`` request parameters from the preferences ("" model = bundled default)."""
    prefs = get_preferences(context)
    model = bpy.path.abspath(prefs.model_dir) if prefs is not None and prefs.model_dir else ""
    if model:
        model = os.path.normpath(model)
        if not os.path.isdir(model):
            raise ModelError(f"The model folder in the preferences does not exist: {model}.",
                             "Fix it in Edit > Preferences > Add-ons > Speech Gestures, "
                             "or clear it to use the bundled model.")
    device = (prefs.device if prefs is not None else "AUTO").lower()
    return {"model": model, "device": device}


def get_client(context: bpy.types.Context | None = None) -> EngineClient:
    """The session's engine client (its process starts on the first request)."""
    global _client, _client_key
    python, extra = engine_python(context)
    key = (python, extra)
    if _client is not None and _client_key != key:
        log.info("engine settings changed: restarting the engine with %s", python)
        _client.stop()
        _client = None
    if _client is None:
        _client = EngineClient(python=python, extra_paths=extra)
        _client_key = key
    return _client


def stop_client() -> None:
    """Stop the engine process (if any); the next request starts a new one."""
    global _client, _client_key
    for runner in list(_running):
        # Disabling the extension unregisters the modal operator: Blender then frees it without
        # calling its cancel(), so its timer, progress cursor and status text are undone here.
        try:
            runner.release_ui()
            runner.cancel()
        except Exception:  # noqa: BLE001 - at exit the window manager may already be gone
            log.exception("releasing a running job failed")
    _running.clear()
    if _client is not None:
        try:
            _client.stop()
        except Exception:  # shutting down: never let this raise into Blender's exit
            log.exception("stopping the engine failed")
    _client, _client_key = None, None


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
    atexit.register(stop_client)


def unregister() -> None:
    atexit.unregister(stop_client)
    stop_client()


# ==== jobs ========================================================================================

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
                    from ..errors import error_from_dict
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
            _release_ui(*ui)

    # -- internals ------------------------------------------------------------------------------
    def _apply(self, result: dict) -> str:
        self.job.info["engine_s"] = round(time.perf_counter() - self.t0, 3)
        t = time.perf_counter()
        self.report = self.job.apply(result)
        self.job.info["apply_s"] = round(time.perf_counter() - t, 3)
        return self.report

    def _done(self) -> None:
        self.finished = True
        _running.discard(self)
        shutil.rmtree(self._tmp, ignore_errors=True)


def _release_ui(wm: Any, timer: Any, workspace: Any) -> None:
    if timer is not None:
        wm.event_timer_remove(timer)
    wm.progress_end()
    if workspace is not None:
        workspace.status_text_set(None)
    tag_sidebar_redraw(wm)  # the Generate button comes back in place of the progress bar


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


# ==== the operator base ===========================================================================

class EngineJobOperator:
    """Mixin for operators that run an engine job: synchronous execute(), modal invoke().

    Subclasses implement ``prepare(context) -> EngineJob`` (validate everything and raise our
    errors; change nothing in the scene) and set ``bl_idname`` etc. as usual.
    """

    _runner: JobRunner | None = None
    _timer: Any = None

    def prepare(self, context: bpy.types.Context) -> EngineJob:  # pragma: no cover - abstract
        raise NotImplementedError

    @classmethod
    def engine_poll(cls, context: bpy.types.Context) -> bool:
        """Shared poll: Object or Pose mode, and no other job running (poll message says which)."""
        if context.mode not in {"OBJECT", "POSE"}:
            cls.poll_message_set("Switch to Object or Pose mode first")
            return False
        if busy():
            cls.poll_message_set("Speech Gestures is busy with another request; wait for it or press Esc")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            job = self.prepare(context)
            message = JobRunner(job, get_client(context)).run_blocking()
        except Exception as err:  # noqa: BLE001 - every failure becomes a report, never a traceback
            if not isinstance(err, SpeechGesturesError):
                log.exception("%s failed", self.bl_idname)
            self.report({"ERROR"}, error_report(err))
            return {"CANCELLED"}
        self.report(job.report_level(), job.report_text(message))
        return {"FINISHED"}

    def invoke(self, context: bpy.types.Context, event: Any) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)  # timers never fire in background mode
        try:
            job = self.prepare(context)
            runner = JobRunner(job, get_client(context))
            runner.start()
        except Exception as err:  # noqa: BLE001
            if not isinstance(err, SpeechGesturesError):
                log.exception("%s failed", self.bl_idname)
            self.report({"ERROR"}, error_report(err))
            return {"CANCELLED"}
        self._runner = runner
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_INTERVAL_S, window=context.window)
        wm.progress_begin(0, 100)
        runner.ui = (wm, self._timer, context.workspace)  # stop_client() undoes it if Blender drops us
        wm.modal_handler_add(self)
        self._show_status(context)
        return {"RUNNING_MODAL"}

    def modal(self, context: bpy.types.Context, event: Any) -> set[str]:
        runner = self._runner
        if event.type in {"ESC", "RIGHTMOUSE"} and event.value == "PRESS":
            runner.cancel()
            self._end(context)
            self.report({"WARNING"}, f"{runner.job.title}: cancelled, nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            done = runner.step()
        except CancelledError:
            self._end(context)
            self.report({"WARNING"}, f"{runner.job.title}: cancelled, nothing was changed")
            return {"CANCELLED"}
        except Exception as err:  # noqa: BLE001
            if not isinstance(err, SpeechGesturesError):
                log.exception("%s failed", self.bl_idname)
            self._end(context)
            self.report({"ERROR"}, error_report(err))
            return {"CANCELLED"}
        if not done:
            self._show_status(context)
            return {"PASS_THROUGH"}
        self._end(context)
        self.report(runner.job.report_level(), runner.job.report_text(runner.report))
        return {"FINISHED"}

    def cancel(self, context: bpy.types.Context) -> None:
        """Blender stops the modal operator (window closed, file loaded): drop the request."""
        if self._runner is not None:
            self._runner.cancel()
        self._end(context)

    def _show_status(self, context: bpy.types.Context) -> None:
        r = self._runner
        pct = int(round(100 * max(0.0, min(1.0, r.fraction))))
        context.window_manager.progress_update(pct)
        if context.workspace is not None:
            context.workspace.status_text_set(f"{r.job.title}: {r.message} ({pct}%)   Esc: cancel")
        tag_sidebar_redraw(context.window_manager)

    def _end(self, context: bpy.types.Context) -> None:
        runner = self._runner
        ui = runner.ui if runner is not None else None
        if ui is None:
            ui = (context.window_manager, self._timer, context.workspace)
        if runner is not None:
            runner.ui = None
        _release_ui(*ui)
        self._timer = None

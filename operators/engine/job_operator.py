"""The operator base for engine jobs: a synchronous execute() and a modal invoke().

Status-bar and sidebar progress, Esc / right-click cancels, nothing in the scene changes until the
result is there. Background mode (``blender -b``, where timers never fire) runs ``execute()``.
"""

from __future__ import annotations

from typing import Any

import bpy

from ...errors import CancelledError
from . import session
from . import jobs
from .jobs import EngineJob, JobRunner, busy, release_ui
from ..reporting import ReportingOperator

TIMER_INTERVAL_S = 0.1  # how often a modal operator polls the engine


class EngineJobOperator(ReportingOperator):
    """Mixin for operators that run an engine job: synchronous execute(), modal invoke().

    Subclasses implement ``prepare(context) -> EngineJob`` (validate everything and raise our
    errors; change nothing in the scene) and set ``bl_idname`` etc. as usual.
    """

    # Every failure becomes a report, never a traceback (one not ours is logged with its traceback).
    reported_errors = (Exception,)

    _runner: JobRunner | None = None
    _timer: Any = None

    def prepare(self, context: bpy.types.Context) -> EngineJob:  # pragma: no cover - abstract
        raise NotImplementedError

    @classmethod
    def engine_poll(cls, context: bpy.types.Context) -> bool:
        """Shared poll: a scene, Object or Pose mode, and no other job running (poll message says which)."""
        if context.scene is None:
            cls.poll_message_set("No scene")
            return False
        if context.mode not in {"OBJECT", "POSE"}:
            cls.poll_message_set("Switch to Object or Pose mode first")
            return False
        if busy():
            cls.poll_message_set("Speech Gestures is busy with another request; wait for it or press Esc")
            return False
        return True

    def run(self, context: bpy.types.Context) -> set[str]:
        job = self.prepare(context)
        message = JobRunner(job, session.client(context)).run_blocking()
        self.report(job.report_level(), job.report_text(message))
        return {"FINISHED"}

    def invoke(self, context: bpy.types.Context, event: Any) -> set[str]:
        if bpy.app.background or context.window is None:
            return self.execute(context)  # timers never fire in background mode
        try:
            job = self.prepare(context)
            runner = JobRunner(job, session.client(context))
            runner.start()
        except Exception as err:  # noqa: BLE001
            return self.cancel_with(err)
        self._runner = runner
        wm = context.window_manager
        self._timer = wm.event_timer_add(TIMER_INTERVAL_S, window=context.window)
        wm.progress_begin(0, 100)
        runner.ui = (wm, self._timer, context.workspace)  # jobs.stop_all() undoes it if Blender drops us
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
            self._end(context)
            return self.cancel_with(err)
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
        jobs.tag_sidebar_redraw(context.window_manager)

    def _end(self, context: bpy.types.Context) -> None:
        runner = self._runner
        ui = runner.ui if runner is not None else None
        if ui is None:
            ui = (context.window_manager, self._timer, context.workspace)
        if runner is not None:
            runner.ui = None
        release_ui(*ui)
        self._timer = None

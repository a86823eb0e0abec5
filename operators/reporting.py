"""What our operators share: execute() turning our errors into one ERROR report, the armature poll.

An operator class lists :class:`ReportingOperator` (or :class:`ArmatureOperator`) before
``bpy.types.Operator`` and implements ``run(context)`` instead of ``execute``: whatever it raises of
:attr:`ReportingOperator.reported_errors` cancels the operator with the report
``errors_text.error_report`` words. A shared leaf of operators/: it imports no sub-package.
"""

from __future__ import annotations

import logging
from typing import Any

import bpy

from ..errors import SpeechGesturesError
from .errors_text import error_report

log = logging.getLogger(__name__)


def active_armature(context: bpy.types.Context) -> Any | None:
    """The active object when it is an armature, else None."""
    obj = context.active_object
    return obj if obj is not None and obj.type == "ARMATURE" else None


class ReportingOperator:
    """Mixin: ``execute`` runs :meth:`run`; an error of ours becomes an ERROR report and CANCELLED."""

    # What execute() reports instead of raising; others are bugs and reach Blender as tracebacks.
    reported_errors: tuple[type[BaseException], ...] = (SpeechGesturesError,)

    def run(self, context: bpy.types.Context) -> set[str]:  # pragma: no cover - abstract
        """The operator's work and its success report; raise our errors to cancel."""
        raise NotImplementedError

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            return self.run(context)
        except self.reported_errors as err:
            return self.cancel_with(err)

    def cancel_with(self, err: BaseException) -> set[str]:
        """Report ``err`` as one ERROR line (logging the traceback of one not ours) and cancel."""
        if not isinstance(err, SpeechGesturesError):
            log.exception("%s failed", getattr(self, "bl_idname", type(self).__name__), exc_info=err)
        self.report({"ERROR"}, error_report(err))
        return {"CANCELLED"}


class ArmatureOperator(ReportingOperator):
    """A :class:`ReportingOperator` on the active armature: its poll needs one, saying
    :attr:`no_armature` otherwise (subclasses add their own checks after :meth:`armature_poll`)."""

    no_armature = "Select the character's armature first"

    @classmethod
    def armature_poll(cls, context: bpy.types.Context) -> bool:
        if active_armature(context) is None:
            cls.poll_message_set(cls.no_armature)
            return False
        return True

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return cls.armature_poll(context)

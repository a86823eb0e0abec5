"""Operators on the takes of the active armature: play another take, delete one, jump to a slot.

The logic is in plain functions (``use_take``, ``delete_take``) so scripts and tests call exactly
what the operators call; the operator classes read their properties, call them and report.
"""

from __future__ import annotations

from typing import Any

import bpy
from bpy.props import IntProperty, StringProperty

from ...errors import InputError
from . import layers, rotation_modes
from . import store
from .actions import assign_action
from ..reporting import ArmatureOperator, ReportingOperator


def use_take(obj: Any, index: int = 1, action_name: str = "") -> Any:
    """Assign take ``index`` (1-based among the active take's generation) or the take named
    ``action_name`` to ``obj``; returns it."""
    if not store.list_takes(obj):
        raise InputError(f"{obj.name!r} has no Speech Gestures takes.", "Generate takes first.")
    act = _pick_take(obj, index, action_name, zero_is_playing=False)
    previous = obj.animation_data.action
    assign_action(obj, act)
    layers.resume_stack(obj, previous)  # back from a baked action: the layered stack plays again
    return act


def _pick_take(obj: Any, index: int, action_name: str, zero_is_playing: bool = True) -> Any:
    """The take named ``action_name``, else take ``index`` (1-based) of the active generation, or
    for ``index`` 0 (when ``zero_is_playing``) the playing take; InputError saying what exists otherwise."""
    if action_name:
        act = next((a for a in store.list_takes(obj) if a.name == action_name), None)
        if act is None:
            raise InputError(f"{action_name!r} is not a take of {obj.name!r}.", "Pick one from the take list.")
        return act
    if index == 0 and zero_is_playing:
        act = store.active_take(obj)
        if act is None:
            raise InputError(f"{obj.name!r} plays no take.", "Pick the take to delete by its number.")
        return act
    gen = store.generation_takes(obj)
    if not 1 <= index <= len(gen):
        raise InputError(f"Take {index} does not exist; this generation has takes 1..{len(gen)}.", "")
    return gen[index - 1]


def delete_take(obj: Any, index: int = 0, action_name: str = "") -> str:
    """Remove a take (``index`` 1-based among the active take's generation, 0 = the active take, or
    by ``action_name``). If it was playing, another take of its generation plays, else none. With
    the rig's last take, what layering and the takes' rotation modes changed is put back.
    Returns the removed action's name."""
    act = _pick_take(obj, index, action_name)
    # How the takes' bones were before our first keys, read before this take's record goes.
    original = rotation_modes.recorded(obj)  # (operators/takes/rotation_modes.py)
    playing = store.active_take(obj) == act
    # .get: a take whose tags lost keys can still be deleted (it is what one does with it).
    siblings = store.generation_takes(obj, store.take_info(act)["generation"])
    rest = [a for a in siblings if a != act]
    name = act.name
    if playing:
        if rest:
            # The next take of the generation, or the previous one when the last was deleted.
            pos = siblings.index(act)
            assign_action(obj, rest[min(pos, len(rest) - 1)])
        else:
            obj.animation_data.action = None
    bpy.data.actions.remove(act)
    left = store.list_takes(obj)
    if left:
        # The takes left carry the whole record on (a newer generation may have keyed more bones).
        rotation_modes.remember(left, original)
    else:
        # The last take is gone: the artist's action plays again as before Generate (operators/takes/layers.py).
        if layers.remove_stack(obj) is None and obj.animation_data is not None:
            obj.animation_data.action_influence = 1.0
        # Its bones get their own rotation modes and values back, unless a baked action of ours still
        # plays quaternion keys on them (then they stay; see rotation_modes.quaternions_still_needed).
        if not rotation_modes.quaternions_still_needed(obj):
            rotation_modes.restore(obj, original)
    return name


class TakeOperator(ArmatureOperator):
    """Shared poll and run of the operators that act on one take of the active armature.

    Subclasses declare ``index`` and ``action`` properties and implement ``act_on(obj) -> str``
    (the INFO report; raise our errors to cancel with an ERROR report).
    """

    no_armature = "Make the armature with the takes active"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not cls.armature_poll(context):
            return False
        obj = context.active_object
        if not store.list_takes(obj):
            cls.poll_message_set(f"{obj.name} has no Speech Gestures takes; generate some first")
            return False
        return True

    def act_on(self, obj: Any) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    def run(self, context: bpy.types.Context) -> set[str]:
        self.report({"INFO"}, self.act_on(context.active_object))
        return {"FINISHED"}


class SPEECH_GESTURES_OT_use_candidate(TakeOperator, bpy.types.Operator):
    """Play another take of the same generation on the active armature"""

    bl_idname = "speech_gestures.use_candidate"
    bl_label = "Use Take"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Take", description="Take number within its generation (1 = first)", default=1,
                       soft_min=1, soft_max=64)  # soft: Blender clamps to a hard range, and take 1 is no answer to -5
    action: StringProperty(name="Action", description="Name of the take's Action (overrides the number)", default="")

    def act_on(self, obj: Any) -> str:
        return f"Playing {use_take(obj, self.index, self.action).name!r}"


class SPEECH_GESTURES_OT_delete_take(TakeOperator, bpy.types.Operator):
    """Delete a take's Action (if it was playing, another take of its generation plays)"""

    bl_idname = "speech_gestures.delete_take"
    bl_label = "Delete Take"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Take", description="Take number within the active generation (0 = the playing take)",
                       default=0, soft_min=0, soft_max=64)  # soft: a clamped -5 would delete the playing take
    action: StringProperty(name="Action", description="Name of the take's Action (overrides the number)", default="")

    def act_on(self, obj: Any) -> str:
        return f"Deleted {delete_take(obj, self.index, self.action)!r}"


class SPEECH_GESTURES_OT_jump_to_slot(ReportingOperator, bpy.types.Operator):
    """Move the playhead to the first frame of a token slot of the playing take"""

    bl_idname = "speech_gestures.jump_to_slot"
    bl_label = "Jump to Slot"
    # Moving the playhead is navigation, not an edit: like Blender's own frame operators, no undo step.
    bl_options = {"REGISTER"}

    slot: IntProperty(name="Slot", description="Slot number (0.2 s each, from the strip's first frame)",
                      default=0, soft_min=0)  # soft: an out-of-range slot is refused by slot_frame_range, not clamped

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.active_object
        if obj is None or store.active_take(obj) is None:
            cls.poll_message_set("The active object plays no Speech Gestures take")
            return False
        return True

    def run(self, context: bpy.types.Context) -> set[str]:
        take = store.active_take(context.active_object)
        first, _end = store.slot_frame_range(store.TakeTags.read(take), self.slot)
        context.scene.frame_set(first)
        return {"FINISHED"}

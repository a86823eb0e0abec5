"""Layering takes over the artist's animation through the NLA.

When Generate finds the rig playing an action of the artist's, that action moves, untouched, into
an NLA track of ours (:data:`BASE_TRACK`, on top of the rig's own tracks) and the take becomes the
active action above it, blending in REPLACE mode with the take influence. The NLA evaluates per
channel, so joints the take does not key (outside its body mask) show the artist's animation and
joints it keys show the take. Picking another take or rerolling only changes the active action, so
the stack stays. When the rig's last take is deleted, :func:`remove_stack` puts everything back as
it was: the artist's action active again (its slot, blend type, influence and extrapolation) and
our track gone.

The strip plays the action at its own frames (scale 1, no repeat), over the action's range
widened to the scene's and the take's, so it evaluates as the action did when active. Blender 4.4+
(slotted actions) also needs the strip's ``action_slot``: the slot the rig played.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from . import store
from .actions import SLOTTED, assign_action
from ...errors import InputError

BASE_TRACK = "Speech Gestures: artist's action"
# Custom property group of an action made by Bake to Action (operators/takes/bake.py): the take and base it
# merged and the take influence it was baked at. Not a take (no tokens), so takes.is_take() is False.
BAKED_TAG = "speech_gestures_bake"


class PlayState(NamedTuple):
    """How a rig's active action plays over what is under it."""

    blend_type: str
    extrapolation: str
    influence: float


def play_state(obj: Any) -> PlayState | None:
    """How the rig's active action plays: (blend type, extrapolation, influence); None without
    animation data."""
    adt = getattr(obj, "animation_data", None)
    return None if adt is None else PlayState(adt.action_blend_type, adt.action_extrapolation, adt.action_influence)


def set_play_state(obj: Any, state: PlayState | None) -> None:
    """Play the rig's active action as ``state`` says (:func:`play_state`; None: leave it)."""
    adt = getattr(obj, "animation_data", None)
    if state is not None and adt is not None:
        adt.action_blend_type, adt.action_extrapolation, adt.action_influence = \
            state.blend_type, state.extrapolation, float(state.influence)


def base_track(obj: Any) -> Any | None:
    """Our NLA track holding the artist's action under the takes, or None."""
    adt = getattr(obj, "animation_data", None)
    if adt is None:
        return None
    return next((t for t in adt.nla_tracks if t.name == BASE_TRACK), None)


def base_action(obj: Any) -> Any | None:
    """The artist's action playing under the takes (None: no stack)."""
    track = base_track(obj)
    return track.strips[0].action if track is not None and len(track.strips) else None


def check_layerable(obj: Any) -> None:
    adt = getattr(obj, "animation_data", None)
    if adt is not None and adt.use_tweak_mode:
        raise InputError(f"{obj.name!r} is in NLA tweak mode.", "Leave tweak mode (Tab in the NLA editor) first.")


def push_base(obj: Any, frames: tuple[int, int]) -> Any | None:
    """Move the artist's playing action into our base track (replacing an older base); returns the
    new track, or None when there was nothing to push (no action, or a take playing)."""
    adt = obj.animation_data
    action = adt.action if adt is not None else None
    if action is None or store.is_take(action):
        return None
    check_layerable(obj)
    old = base_track(obj)
    if old is not None:
        adt.nla_tracks.remove(old)
    lo, hi = action.frame_range
    lo, hi = int(min(lo, frames[0])), int(max(hi, frames[1], lo + 1))
    track = adt.nla_tracks.new()
    track.name = BASE_TRACK
    strip = track.strips.new(action.name, lo, action)
    if SLOTTED and adt.action_slot is not None and strip.action_slot != adt.action_slot:
        strip.action_slot = adt.action_slot
    strip.action_frame_start = lo
    strip.action_frame_end = hi
    strip.frame_start = lo
    strip.frame_end = hi
    strip.scale, strip.repeat = 1.0, 1.0
    # The strip remembers how the action played, for remove_stack.
    strip.blend_type, strip.extrapolation, strip.influence = play_state(obj)
    return track


def play_take_on_top(obj: Any, influence: float) -> None:
    set_play_state(obj, PlayState("REPLACE", "HOLD", influence))


def resume_stack(obj: Any, previous: Any) -> None:
    """After a take was assigned in place of ``previous``: if ``previous`` was a baked action, play
    the stack again as before the bake (our base track unmuted, the take influence it was baked at)."""
    baked = previous.get(BAKED_TAG) if previous is not None else None
    if baked is None:
        return
    track = base_track(obj)
    if track is not None:
        track.mute = False
    play_take_on_top(obj, float(baked.get("influence", 1.0)))


def drop_track(obj: Any, track: Any) -> None:
    """Remove ``track`` (one :func:`push_base` made) without restoring anything (rollback)."""
    obj.animation_data.nla_tracks.remove(track)


def remove_stack(obj: Any) -> Any | None:
    """Undo the layering: the artist's action plays again as it did, our track is removed. Returns
    that action (None when there was no stack)."""
    track = base_track(obj)
    if track is None:
        return None
    adt = obj.animation_data
    strip = track.strips[0] if len(track.strips) else None
    action = strip.action if strip is not None else None
    slot = strip.action_slot if SLOTTED and strip is not None else None
    state = PlayState(strip.blend_type, strip.extrapolation, strip.influence) if strip is not None else None
    adt.nla_tracks.remove(track)
    if action is not None and adt.action is None:  # (an action the artist picked since stays)
        assign_action(obj, action)
        if slot is not None and adt.action_slot != slot:
            adt.action_slot = slot
        set_play_state(obj, state)
    return action

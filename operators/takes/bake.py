"""Bake to Action: merge what the rig plays (the artist's action under the take) into one new action.

The stack is the one operators/takes/layers.py builds: our NLA track with the artist's action (the
*base*), and the take as the active action on top in REPLACE mode at the take influence. Blender's
NLA evaluates it channel by channel (one channel = one F-curve's data path and array index), so
that is how it is merged here, straight from the F-curves, with no frame_set / visual keying:

- a channel only the base animates: the base (its keys copied as they are when that reproduces it
  exactly, else its values on every frame);
- a channel the take animates (the take's body mask: only those bones have curves): ``lower * (1 - w)
  + take * w`` per component, with ``w`` the take influence and ``lower`` the base's value, or the
  property's default (RNA default, e.g. the identity quaternion) when the base does not animate it:
  exactly what the NLA's REPLACE blend gives (checked against the evaluated pose in the tests). For a
  quaternion bone this is the per-component mix Blender does, not a slerp.

:func:`evaluate_stack` is that merge for any frames (export uses it for the joints outside a take's
mask); :func:`bake_stack` writes it into a new action on every frame of the stack's range (bulk keys),
mutes our base track and plays the new action alone. The artist's action, its keys and the takes are
not changed: picking a take again (operators/takes/take_operators.py) unmutes the base track, so the artist can go
back. Other NLA tracks of the artist's own keep playing underneath as before; the merge does not
include them, so it is exact unless one of them animates a channel that only the take keys and the
take influence is below 1 (the bake then blends that channel from its default, not from that track).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import bpy
import numpy as np

from ...errors import InputError
from . import layers
from . import store
from .actions import (SLOTTED, assign_action, bone_data_path, copy_channel, copyable, fcurve_channels, fcurve_values, new_action, write_channel)
from .take_operators import TakeOperator

Key = tuple[str, int]  # (data path, array index): one NLA channel


@dataclass
class _Layer:
    """One action of the stack and how the NLA plays it."""

    action: Any
    channels: dict[Key, Any]  # its F-curves for the rig
    influence: float
    start: float = -np.inf    # scene frames over which it plays ...
    end: float = np.inf
    hold_before: bool = True  # ... and whether it holds its first / last value outside them
    hold_after: bool = True
    offset: float = 0.0       # action frame = scene frame + offset (a strip's time mapping, scale 1)

    def values(self, key: Key, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(values (N,), playing (N,) bool) of channel ``key`` at scene ``frames``."""
        playing = np.ones(len(frames), dtype=bool)
        if not self.hold_before:
            playing &= frames >= self.start
        if not self.hold_after:
            playing &= frames <= self.end
        t = np.clip(frames, self.start, self.end) + self.offset
        return fcurve_values(self.channels[key], t), playing

    @property
    def plain(self) -> bool:
        """Whether the action plays as itself (full influence, its own frames): its curves can be copied."""
        return self.influence == 1.0 and self.offset == 0.0


def _stack(obj: Any) -> tuple[_Layer | None, _Layer]:
    """(base, take) of the rig's stack; base None when nothing plays under the take. InputError when
    no take plays or the stack is not one the merge reproduces."""
    take = store.active_take(obj)
    if take is None:
        raise InputError(f"{obj.name!r} plays no Speech Gestures take.",
                         "Generate takes, or pick one in the Takes list, then bake.")
    layers.check_layerable(obj)
    adt = obj.animation_data
    if adt.action_blend_type != "REPLACE":
        raise InputError(f"The take plays in {adt.action_blend_type.title()} blend mode.",
                         "Set the blend back to Replace (NLA editor, the action's Blending) to bake.")
    lo, hi = take.frame_range
    # Blender applies the action influence only when it evaluates the NLA (the rig has a track and
    # the NLA is on); an action playing alone plays at full influence whatever the slider says.
    influence = float(adt.action_influence) if len(adt.nla_tracks) and adt.use_nla else 1.0
    top = _Layer(take, fcurve_channels(take, obj), influence, float(lo), float(hi),
                 hold_before=adt.action_extrapolation == "HOLD", hold_after=adt.action_extrapolation != "NOTHING")
    track = layers.base_track(obj)
    strip = track.strips[0] if track is not None and len(track.strips) else None
    if strip is None or track.mute or strip.mute or strip.action is None:
        return None, top
    if strip.blend_type != "REPLACE" or abs(strip.scale - 1.0) > 1e-9 or abs(strip.repeat - 1.0) > 1e-9:
        raise InputError(f"The NLA strip of {strip.action.name!r} under the take was changed (blend, scale or repeat).",
                         "Set it back to Replace, scale 1, repeat 1 to bake, or bake in the NLA editor.")
    slot = strip.action_slot if SLOTTED else obj
    influence = float(strip.influence) if strip.use_animated_influence else 1.0
    base = _Layer(strip.action, fcurve_channels(strip.action, slot) if slot is not None else {}, influence,
                  float(strip.frame_start), float(strip.frame_end),
                  hold_before=strip.extrapolation == "HOLD", hold_after=strip.extrapolation != "NOTHING",
                  offset=float(strip.action_frame_start - strip.frame_start))
    return base, top


def _default(obj: Any, key: Key) -> float:
    """The RNA default of channel ``key`` of ``obj``: what the NLA blends from where nothing below plays."""
    path, index = key
    owner_path, _, prop = path.rpartition(".")
    try:
        owner = obj.path_resolve(owner_path) if owner_path else obj
        rna = owner.bl_rna.properties[prop]
        return float(rna.default_array[index] if getattr(rna, "is_array", False) else rna.default)
    except (KeyError, ValueError, TypeError, IndexError, AttributeError):
        return 0.0  # custom properties and paths that no longer resolve


def _current(obj: Any, key: Key) -> float:
    """The channel's present value (what the pose shows for a channel nothing animates)."""
    path, index = key
    try:
        value = obj.path_resolve(path)
        return float(value[index] if hasattr(value, "__len__") else value)
    except (ValueError, TypeError, IndexError):
        return _default(obj, key)


def evaluate_stack(obj: Any, frames: Sequence[float], keys: Iterable[Key] | None = None,
                   with_take: bool = True) -> dict[Key, np.ndarray]:
    """The stack's value (N,) of each channel at scene ``frames`` (N,), as Blender's NLA evaluates it.

    ``keys``: the channels wanted (default: every channel the base or the take animates; one that
    neither animates gets its present value). ``with_take`` False: the base alone, as it is under the
    take (what a pelvis weight shift is put on top of)."""
    frames = np.asarray(frames, dtype=np.float64)
    base, top = _stack(obj)
    if keys is None:
        keys = set(top.channels) | (set(base.channels) if base is not None else set())
    out = {}
    for key in keys:
        in_base = base is not None and key in base.channels
        in_top = with_take and key in top.channels
        if not in_base and not in_top:
            out[key] = np.full(len(frames), _current(obj, key))
            continue
        lower = np.full(len(frames), _default(obj, key))
        if in_base:
            v, playing = base.values(key, frames)
            lower = np.where(playing, lower * (1.0 - base.influence) + v * base.influence, lower)
        if in_top:
            v, playing = top.values(key, frames)
            lower = np.where(playing, lower * (1.0 - top.influence) + v * top.influence, lower)
        out[key] = lower
    return out


def stack_bone_quats(obj: Any, bones: Sequence[str], frames: Sequence[float], with_take: bool = True,
                     modes: Mapping[str, str] | None = None) -> np.ndarray:
    """The evaluated local rotations (N, B, 4) wxyz of pose ``bones`` at ``frames``, in each bone's
    rotation mode (quaternion channels as Blender mixes them, not normalised; Euler and axis-angle
    converted). ``modes``: the mode to read a bone in instead (bone name -> mode), e.g. the artist's
    own under a take (``with_take`` False) that switched the bone to QUATERNION (operators/takes/rotation_modes.py)."""
    from mathutils import Euler  # Blender's own conversion, so every Euler order is as Blender means it

    frames = np.asarray(frames, dtype=np.float64)
    out = np.zeros((len(frames), len(bones), 4))
    for b, name in enumerate(bones):
        pb = obj.pose.bones[name]
        mode = (modes or {}).get(name, pb.rotation_mode)
        prop = {"QUATERNION": "rotation_quaternion", "AXIS_ANGLE": "rotation_axis_angle"}.get(mode, "rotation_euler")
        path = bone_data_path(name).rsplit(".", 1)[0] + "." + prop
        size = 3 if prop == "rotation_euler" else 4
        values = evaluate_stack(obj, frames, [(path, i) for i in range(size)], with_take)
        v = np.stack([values[path, i] for i in range(size)], axis=1)  # (N, size)
        if mode == "QUATERNION":
            out[:, b] = v
        elif mode == "AXIS_ANGLE":
            axis = v[:, 1:] / np.maximum(np.linalg.norm(v[:, 1:], axis=1, keepdims=True), 1e-12)
            out[:, b, 0] = np.cos(v[:, 0] / 2)
            out[:, b, 1:] = axis * np.sin(v[:, 0] / 2)[:, None]
        else:
            out[:, b] = [tuple(Euler(tuple(e), mode).to_quaternion()) for e in v]
    return out


def _group(key: Key, *fcs: Any) -> str:
    """The F-curve group of a channel: the bone's name for pose bones (as Blender keys them), else
    the source curve's group."""
    path = key[0]
    if path.startswith('pose.bones["'):
        return path[len('pose.bones["'):].split('"]', 1)[0].replace('\\"', '"').replace("\\\\", "\\")
    for fc in fcs:
        if fc is not None and fc.group is not None:
            return fc.group.name
    return "Object Transforms"


def bake_stack(obj: Any) -> Any:
    """Merge the rig's stack into one new action, key every frame of its range, and play it alone.

    Returns the new action (kept with a fake user, as takes are). The base track is muted (not
    removed: picking a take again unmutes it);
    the take and the artist's action are not changed. On any error nothing in the scene changes."""
    base, top = _stack(obj)
    ranges = [top.action.frame_range]
    tags = store.TakeTags.read(top.action)
    ranges.append((tags.frame_start, tags.last_frame))
    if base is not None:
        ranges.append((base.start, base.end))
    lo, hi = int(np.floor(min(r[0] for r in ranges))), int(np.ceil(max(r[1] for r in ranges)))
    frames = np.arange(lo, hi + 1, dtype=np.float64)  # (N,)
    # Channels only the base animates, with curves that play as they are: copied key by key (the
    # artist's legs stay editable); every other channel: its merged value on every frame.
    copied = {k: fc for k, fc in (base.channels.items() if base is not None else ())
              if k not in top.channels and base.plain and fc.extrapolation == "CONSTANT" and copyable(fc)}
    values = evaluate_stack(obj, frames, [k for k in (set(top.channels) | set(base.channels if base else ()))
                                          if k not in copied])
    adt = obj.animation_data
    name = f"{top.action.name} baked" + (f" over {base.action.name}" if base is not None else "")
    baked = new_action(name, obj)
    track = layers.base_track(obj)
    # What the rollback puts back.
    old_action, old_slot, old_state = adt.action, adt.action_slot if SLOTTED else None, layers.play_state(obj)
    old_mute = track.mute if track is not None else None
    try:
        for key, fc in copied.items():
            copy_channel(fc, baked, obj, _group(key, fc))
        for key in sorted(values):
            write_channel(baked, obj, key[0], key[1], _group(key, top.channels.get(key),
                                                          base.channels.get(key) if base else None),
                          frames, values[key])
        # The slider's value (not the effective influence), so going back restores what the artist set.
        baked[layers.BAKED_TAG] = {"take": top.action.name, "base": base.action.name if base is not None else "",
                                   "influence": old_state.influence, "frames": [lo, hi]}
        # Picking a take later leaves the bake without a user; Blender would drop it on save.
        baked.use_fake_user = True
        if track is not None:
            track.mute = True
        assign_action(obj, baked)
        layers.set_play_state(obj, layers.PlayState("REPLACE", "HOLD", 1.0))
    except BaseException:
        if track is not None:
            track.mute = old_mute
        assign_action(obj, old_action)
        if SLOTTED and old_slot is not None and adt.action_slot != old_slot:
            adt.action_slot = old_slot
        layers.set_play_state(obj, old_state)
        bpy.data.actions.remove(baked)
        raise
    return baked


class SPEECH_GESTURES_OT_bake_to_action(TakeOperator, bpy.types.Operator):
    """Merge the playing take and the animation under it into one new action, played alone (the takes stay)"""

    bl_idname = "speech_gestures.bake_to_action"
    bl_label = "Bake to Action"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not super().poll(context):
            return False
        if store.active_take(context.active_object) is None:
            cls.poll_message_set("The active armature plays no Speech Gestures take; pick one in the Takes list")
            return False
        return True

    def act_on(self, obj: Any) -> str:
        take = store.active_take(obj)
        baked = bake_stack(obj)
        lo, hi = baked[layers.BAKED_TAG]["frames"]
        return (f"Baked {getattr(take, 'name', '')!r} into {baked.name!r} (frames {lo}-{hi}), playing it alone; "
                "pick a take to go back to the layered takes")


classes = (SPEECH_GESTURES_OT_bake_to_action,)

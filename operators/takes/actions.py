"""One small adapter over Blender's two Action APIs.

- Legacy (4.2 and older): F-curves live directly on ``action.fcurves``; an object plays an action
  through ``obj.animation_data.action``.
- Slotted / layered (4.4+; 5.0 removed ``Action.fcurves``): an action has ``slots`` (one per animated
  data-block), ``layers`` -> ``strips`` (a KEYFRAME strip) -> ``channelbag(slot)`` -> ``fcurves``.
  An object plays an action through ``animation_data.action`` *and* ``animation_data.action_slot``.

Keys are always written in bulk (``keyframe_points.add`` + ``foreach_set``), never one
``keyframe_insert`` per frame (that is ~300x slower, docs/performance.md, "Blender").

Quaternions are (w, x, y, z), the order of ``pose.bones[...].rotation_quaternion``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import bpy
import numpy as np

from ...errors import InputError, MotionError

SLOTTED = hasattr(bpy.types, "ActionSlot")  # 4.4+
_LINEAR = 1  # Keyframe.interpolation enum: CONSTANT=0, LINEAR=1, BEZIER=2
_AUTO_CLAMPED = 4  # Keyframe.handle_*_type enum: FREE, ALIGNED, VECTOR, AUTO, AUTO_CLAMPED (the default)
_EPS = 1e-4  # frames; keys this close to a splice boundary count as inside it


def _get_channelbag(action: Any, slot: Any) -> Any | None:
    try:
        from bpy_extras.anim_utils import action_get_channelbag_for_slot
    except ImportError:  # 4.4 before the helper existed
        action_get_channelbag_for_slot = None
    if action_get_channelbag_for_slot is not None:
        return action_get_channelbag_for_slot(action, slot)
    for layer in action.layers:
        for strip in layer.strips:
            bag = strip.channelbag(slot)
            if bag is not None:
                return bag
    return None


def _ensure_channelbag(action: Any, slot: Any) -> Any:
    layer = action.layers[0] if len(action.layers) else action.layers.new("Layer")
    strip = layer.strips[0] if len(layer.strips) else layer.strips.new(type="KEYFRAME")
    return strip.channelbag(slot, ensure=True)


def _slot_for(action: Any, obj_or_slot: Any, create: bool) -> Any | None:
    """The slot of ``action`` that animates ``obj_or_slot`` (an Object or already an ActionSlot)."""
    if isinstance(obj_or_slot, bpy.types.ActionSlot):
        return obj_or_slot
    obj = obj_or_slot
    adt = obj.animation_data
    if adt is not None and adt.action == action and adt.action_slot is not None:
        return adt.action_slot
    for slot in action.slots:
        if slot.identifier == "OB" + obj.name:
            return slot
    objects = [s for s in action.slots if s.target_id_type in {"OBJECT", "UNSPECIFIED"}]
    if len(objects) == 1:
        return objects[0]
    if not create:
        return None
    return action.slots.new(id_type="OBJECT", name=obj.name)


def new_action(name: str, obj: Any) -> Any:
    """A new, empty action ready to animate ``obj`` (with a slot and a keyframe strip on 4.4+)."""
    action = bpy.data.actions.new(name)
    if SLOTTED:
        slot = action.slots.new(id_type="OBJECT", name=obj.name)
        _ensure_channelbag(action, slot)
    return action


def assign_action(obj: Any, action: Any) -> None:
    """Make ``obj`` play ``action`` (and, on 4.4+, its slot for ``obj``)."""
    adt = obj.animation_data or obj.animation_data_create()
    adt.action = action
    if SLOTTED:
        slot = _slot_for(action, obj, create=True)
        if adt.action_slot != slot:
            adt.action_slot = slot


def action_fcurves(action: Any, obj_or_slot: Any, ensure: bool = True) -> Any | None:
    """The F-curve collection of ``action`` for ``obj_or_slot`` (Object or ActionSlot).

    Legacy API: ``action.fcurves``. Slotted API: the channelbag's ``fcurves`` (created with its slot,
    layer and strip when ``ensure``; else None when the action has no keys for that object).
    Both collections have ``new``/``find``/``remove``; the new-curve group argument differs
    (``action_group`` vs ``group_name``), see :func:`_fcurve_ensure`.
    """
    if not SLOTTED:
        return action.fcurves
    slot = _slot_for(action, obj_or_slot, create=ensure)
    if slot is None:
        return None
    bag = _ensure_channelbag(action, slot) if ensure else _get_channelbag(action, slot)
    return None if bag is None else bag.fcurves


def _fcurve_ensure(fcurves: Any, data_path: str, index: int, group: str) -> Any:
    fc = fcurves.find(data_path, index=index)
    if fc is not None:
        return fc
    if SLOTTED:
        return fcurves.new(data_path, index=index, group_name=group)
    return fcurves.new(data_path, index=index, action_group=group)


def bone_data_path(bone_name: str) -> str:
    """``pose.bones["name"].rotation_quaternion`` with the name escaped."""
    return f'pose.bones["{bpy.utils.escape_identifier(bone_name)}"].rotation_quaternion'


def _check(frames: np.ndarray, quats: np.ndarray, bone_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    frames = np.asarray(frames, dtype=np.float64).reshape(-1)
    quats = np.asarray(quats, dtype=np.float64)
    if quats.shape != (len(frames), len(bone_names), 4):
        raise InputError(f"Expected quaternions of shape ({len(frames)}, {len(bone_names)}, 4), got {quats.shape}.",
                         "Pass (N,) frames and (N, B, 4) wxyz quaternions for B bone names.")
    if len(frames) > 1 and np.any(np.diff(frames) <= 0):
        raise InputError("Key frames must be strictly increasing.", "Sort the frames and remove duplicates.")
    return frames, quats


def _set_keys(fc: Any, co: np.ndarray, interpolation: np.ndarray | None = None,
              extra: dict[str, np.ndarray] | None = None) -> None:
    """Replace all keys of ``fc`` with ``co`` (K, 2) in one add + foreach_set."""
    kp = fc.keyframe_points
    kp.clear()
    kp.add(len(co))
    kp.foreach_set("co", np.ascontiguousarray(co, dtype=np.float32).reshape(-1))
    if interpolation is None:
        interpolation = np.full(len(co), _LINEAR, dtype=np.int32)
    kp.foreach_set("interpolation", np.ascontiguousarray(interpolation, dtype=np.int32))
    for name, values in (extra or {}).items():
        kp.foreach_set(name, np.ascontiguousarray(values).reshape(-1))
    fc.update()  # sort + recompute auto handles


def _get_keys(fc: Any) -> dict[str, np.ndarray]:
    """All per-key state that a splice must carry through unchanged, read with foreach_get."""
    kp = fc.keyframe_points
    n = len(kp)
    out = {}
    for name, width, dtype in (("co", 2, np.float32), ("handle_left", 2, np.float32), ("handle_right", 2, np.float32),
                               ("interpolation", 1, np.int32), ("handle_left_type", 1, np.int32),
                               ("handle_right_type", 1, np.int32), ("easing", 1, np.int32), ("type", 1, np.int32)):
        buf = np.empty(n * width, dtype=dtype)
        kp.foreach_get(name, buf)
        out[name] = buf.reshape(n, width) if width > 1 else buf
    return out


def write_bone_quaternions(action: Any, obj: Any, bone_names: Sequence[str], frames: np.ndarray,
                           quats: np.ndarray, original: dict[str, BoneRotation] | None = None) -> None:
    """Key ``rotation_quaternion`` of each bone: frames (N,), quats (N, B, 4) wxyz.

    Replaces any keys those F-curves had; one ``keyframe_points.add(N)`` per F-curve, LINEAR
    interpolation (the data is dense, Bezier overshoot would distort it). Sets the pose bones'
    ``rotation_mode`` to QUATERNION so the keys take effect; ``original`` (bone name ->
    :class:`BoneRotation`) gets each bone's rotation as it was before these keys, unless it already
    holds the bone (keyed earlier: the record keeps the first, the artist's own).
    """
    frames, quats = _check(frames, quats, bone_names)
    fcurves = action_fcurves(action, obj, ensure=True)
    co = np.empty((len(frames), 2), dtype=np.float64)
    co[:, 0] = frames
    for b, name in enumerate(bone_names):
        _use_quaternions(obj, name, original)
        for i in range(4):
            co[:, 1] = quats[:, b, i]
            _set_keys(_fcurve_ensure(fcurves, bone_data_path(name), i, name), co)


def splice_bone_quaternions(action: Any, obj: Any, bone_names: Sequence[str], frames: np.ndarray,
                            quats: np.ndarray, original: dict[str, BoneRotation] | None = None) -> None:
    """Replace the keys within ``[frames[0], frames[-1]]`` by ``quats`` (N, B, 4), keep all others.

    Keys outside the range come back with identical ``co``, interpolation, handle types and
    keyframe type (read with foreach_get, written back as they were); only auto handles of the two
    keys next to the range may be recomputed, since their neighbours changed. Used by rerolls.
    ``original``: as for :func:`write_bone_quaternions`.
    """
    frames, quats = _check(frames, quats, bone_names)
    if not len(frames):
        return
    lo, hi = frames[0] - _EPS, frames[-1] + _EPS
    fcurves = action_fcurves(action, obj, ensure=True)
    for b, name in enumerate(bone_names):
        _use_quaternions(obj, name, original)
        for i in range(4):
            fc = _fcurve_ensure(fcurves, bone_data_path(name), i, name)
            old = _get_keys(fc)
            keep = (old["co"][:, 0] < lo) | (old["co"][:, 0] > hi)  # (K,)
            new_co = np.stack([frames, quats[:, b, i]], axis=1).astype(np.float32)  # (N, 2)
            # Concatenate kept + new keys, then order by frame (kept keys keep their relative order).
            co = np.concatenate([old["co"][keep], new_co])
            order = np.argsort(co[:, 0], kind="stable")
            n_new = len(new_co)

            def merged(key: str, fill: Any) -> np.ndarray:
                new = np.broadcast_to(np.asarray(fill, dtype=old[key].dtype), (n_new,) + old[key].shape[1:])
                return np.concatenate([old[key][keep], new])[order]

            extra = {
                "handle_left_type": merged("handle_left_type", _AUTO_CLAMPED),
                "handle_right_type": merged("handle_right_type", _AUTO_CLAMPED),
                "easing": merged("easing", 0),
                "type": merged("type", 0),
                "handle_left": merged("handle_left", 0.0),
                "handle_right": merged("handle_right", 0.0),
            }
            # New keys get their position as handles; fc.update() recomputes auto ones.
            is_new = np.concatenate([np.zeros(int(keep.sum()), bool), np.ones(n_new, bool)])[order]
            co_sorted = co[order]
            extra["handle_left"][is_new] = co_sorted[is_new]
            extra["handle_right"][is_new] = co_sorted[is_new]
            _set_keys(fc, co_sorted, merged("interpolation", _LINEAR), extra)


def read_bone_quaternions(action: Any, obj: Any, bone_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Keys of the bones' ``rotation_quaternion``: frames (N,) float64, quats (N, B, 4) wxyz float64.

    ``frames`` is the sorted union of all key frames; a channel keyed on other frames, or missing
    (identity component), is evaluated there. Raises MotionError if none of the bones is keyed.
    """
    fcurves = action_fcurves(action, obj, ensure=False)
    curves: dict[tuple[int, int], Any] = {}
    keys: dict[tuple[int, int], np.ndarray] = {}
    if fcurves is not None:
        for b, name in enumerate(bone_names):
            for i in range(4):
                fc = fcurves.find(bone_data_path(name), index=i)
                if fc is not None and len(fc.keyframe_points):
                    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
                    fc.keyframe_points.foreach_get("co", co)
                    curves[b, i], keys[b, i] = fc, co.reshape(-1, 2)
    if not keys:
        raise MotionError(f"Action {action.name!r} has no rotation keys for these bones on {obj.name!r}.",
                          "Generate a take first, or pick the armature the action was made for.")
    frames = np.unique(np.concatenate([k[:, 0] for k in keys.values()])).astype(np.float64)
    quats = np.zeros((len(frames), len(bone_names), 4), dtype=np.float64)
    quats[..., 0] = 1.0  # a missing channel is the identity's component
    for (b, i), co in keys.items():
        if len(co) == len(frames) and np.array_equal(co[:, 0], frames.astype(np.float32)):
            quats[:, b, i] = co[:, 1]
        else:
            fc = curves[b, i]
            quats[:, b, i] = [fc.evaluate(f) for f in frames]
    return frames, quats


@dataclass(frozen=True)
class BoneRotation:
    """A pose bone's rotation mode and its three rotation properties, as they were before one of our
    takes first keyed the bone (and switched it to QUATERNION). All three values: Blender converts
    them on a mode change (the setter overwrites the new mode's property from the old one), so putting
    the mode back alone would not give back the artist's own values; and the quaternion of a bone
    nothing else animates keeps the take's last evaluated pose once the take is gone
    (operators/takes/rotation_modes.py restores them)."""

    mode: str                               # "XYZ" ... "ZYX" or "AXIS_ANGLE"
    quaternion: tuple[float, float, float, float]   # rotation_quaternion (w, x, y, z)
    euler: tuple[float, float, float]               # rotation_euler
    axis_angle: tuple[float, float, float, float]   # rotation_axis_angle (angle, x, y, z)

    @classmethod
    def of(cls, pb: Any) -> "BoneRotation":
        return cls(str(pb.rotation_mode), tuple(float(v) for v in pb.rotation_quaternion),
                   tuple(float(v) for v in pb.rotation_euler), tuple(float(v) for v in pb.rotation_axis_angle))

    def apply(self, pb: Any) -> None:
        """Put ``pb`` back: the mode first (it converts), then every value as it was."""
        pb.rotation_mode = self.mode
        pb.rotation_quaternion = self.quaternion
        pb.rotation_euler = self.euler
        pb.rotation_axis_angle = self.axis_angle


def _use_quaternions(obj: Any, bone_name: str, original: dict[str, BoneRotation] | None = None) -> None:
    pb = obj.pose.bones.get(bone_name) if getattr(obj, "pose", None) is not None else None
    if pb is None:
        return
    if original is not None and bone_name not in original:
        original[bone_name] = BoneRotation.of(pb)  # before the switch below converts the values
    if pb.rotation_mode != "QUATERNION":
        pb.rotation_mode = "QUATERNION"


# ---- any channel (the bake of operators/takes/bake.py) ----------------------------------------------


def fcurve_channels(action: Any, obj_or_slot: Any) -> dict[tuple[str, int], Any]:
    """Every F-curve of ``action`` for ``obj_or_slot`` (Object or ActionSlot), by (data path, index)."""
    fcurves = action_fcurves(action, obj_or_slot, ensure=False)
    return {} if fcurves is None else {(fc.data_path, fc.array_index): fc for fc in fcurves}


def fcurve_values(fc: Any, frames: np.ndarray) -> np.ndarray:
    """(N,) float64 values of ``fc`` at ``frames`` (its keys, interpolation, extrapolation and modifiers)."""
    return np.fromiter((fc.evaluate(float(f)) for f in frames), dtype=np.float64, count=len(frames))


def write_channel(action: Any, obj: Any, data_path: str, index: int, group: str, frames: np.ndarray,
                  values: np.ndarray) -> Any:
    """Key one channel of ``action`` for ``obj``: ``values`` (N,) on ``frames`` (N,), LINEAR, replacing
    any keys; one ``keyframe_points.add`` + ``foreach_set``. Returns the F-curve."""
    fc = _fcurve_ensure(action_fcurves(action, obj, ensure=True), data_path, index, group)
    _set_keys(fc, np.stack([np.asarray(frames, np.float64), np.asarray(values, np.float64)], axis=1))
    return fc


def copy_channel(src: Any, action: Any, obj: Any, group: str) -> Any:
    """Copy the keys of F-curve ``src`` (co, handles, interpolation, easing, key type) and its
    extrapolation into the same channel of ``action`` for ``obj``, in bulk. ``src`` must have no
    modifiers (they are not copied). Returns the new F-curve."""
    fc = _fcurve_ensure(action_fcurves(action, obj, ensure=True), src.data_path, src.array_index, group)
    keys = _get_keys(src)
    co, interpolation = keys.pop("co"), keys.pop("interpolation")
    _set_keys(fc, co, interpolation, keys)
    fc.extrapolation = src.extrapolation
    return fc


def copyable(fc: Any) -> bool:
    """Whether :func:`copy_channel` reproduces ``fc`` exactly: no modifiers, and only CONSTANT, LINEAR
    or BEZIER keys (the easing curves' back / amplitude / period are not copied)."""
    if len(fc.modifiers):
        return False
    interpolation = np.empty(len(fc.keyframe_points), dtype=np.int32)
    fc.keyframe_points.foreach_get("interpolation", interpolation)
    return bool(np.all(interpolation <= 2))

"""Export the active take of an armature (SMPL-X or any mapped rig) as FBX, BVH or SMPL-X motion (.npz, BEAT2 layout).

The logic is :func:`export_take`, shared by the ``speech_gestures.export`` operator (a thin shell
with a file browser) and the batch command line (``operators/batch_command.py``). Errors are raised
as the project's exceptions and reported by the operator.

- FBX: Blender's exporter on the armature and its mannequin only, the animation baked over the
  take's frames (not the scene range), no leaf bones (they would add 55 bones nobody animates).
- BVH: Blender's exporter over the take's frames.
- NPZ: the rig's pose over the take's frames as it plays (the take over the artist's action under
  it, so joints outside the take's body mask are the artist's, not the identity), the rest correction
  of ``smplx_to_bone_quats`` (operators/rig/armature.py) undone, so the file holds SMPL-X local rotations whatever the
  rig's bone orientations; at the scene rate. On a
  retargeted rig (operators/rig/target.py) the retargeting is undone (exact for joints mapped one to
  one; a joint the rig lacks comes back as the identity).

Everything the exporters need changed in the scene (frame range, selection, active object, the
assigned action) is put back as it was, also when an exporter fails.
"""

from __future__ import annotations

import logging
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import bpy
import numpy as np
from bpy.props import EnumProperty, StringProperty

from ..errors import InputError, MotionError
from ..core.motion.clip import Motion, save_motion
from ..core.motion.rotations import quat_normalize
from . import sequencer
from .reporting import ReportingOperator
from .rig.target import rig_target
from .takes import store
from .takes.bake import stack_bone_quats

log = logging.getLogger(__name__)

FORMATS = {
    # id: (file extension, label, description)
    "FBX": (".fbx", "FBX", "Armature + mannequin with the take baked (game engines, other DCCs)"),
    "BVH": (".bvh", "BVH", "Skeleton and its rotations as BioVision motion capture"),
    "NPZ": (".npz", "SMPL-X (.npz)", "SMPL-X axis-angle poses in the BEAT2/AMASS layout, at the scene rate"),
}


# -- the take to export -----------------------------------------------------------------------


def resolve_armature(obj: Any) -> Any | None:
    """The armature meant by ``obj``: itself, or the armature parent of a mesh (the mannequin)."""
    if obj is None:
        return None
    if obj.type == "ARMATURE":
        return obj
    parent = obj.parent
    if parent is not None and parent.type == "ARMATURE":
        return parent
    return None


def take_frame_range(action: Any) -> tuple[int, int]:
    """(first, last) scene frame keyed by a take, both inclusive (``frame_start + num_frames - 1``)."""
    tags = store.TakeTags.read(action)  # MotionError naming the action when it is no (complete) take
    return tags.frame_start, tags.last_frame


def _require_take(obj: Any) -> tuple[Any, Any]:
    arm = resolve_armature(obj)
    if arm is None:
        raise InputError(f"{getattr(obj, 'name', None)!r} is not an armature.",
                         "Select the SMPL-X armature whose take you want to export.")
    action = store.active_take(arm)
    if action is None:
        raise InputError(f"Armature {arm.name!r} has no generated take assigned.",
                         "Generate takes first (Gestures tab > Generate), or pick one in the Takes list.")
    return arm, action


# -- writing ----------------------------------------------------------------------------------


def _check_target(filepath: str | os.PathLike, fmt: str) -> Path:
    """The absolute output path with the format's extension; InputError when it cannot be written."""
    if fmt not in FORMATS:
        raise InputError(f"Unknown export format {fmt!r}.", f"Use one of {', '.join(FORMATS)}.")
    if not str(filepath):
        raise InputError("No export file path given.", "Choose where the file should be written.")
    ext = FORMATS[fmt][0]
    path = Path(bpy.path.abspath(str(filepath)))
    if path.suffix.lower() != ext:
        path = path.with_name(path.name + ext)
    if path.is_dir():
        raise InputError(f"Export path {str(path)!r} is a folder.", "Give a file name.")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"Cannot create the folder {str(path.parent)!r}: {err.strerror or err}.",
                         "Choose a folder you can write to.") from err
    if not os.access(path.parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise InputError(f"Cannot write {str(path)!r}: permission denied.", "Choose a folder you can write to.")
    return path


@contextmanager
def _scene_state(context: Any) -> Iterator[None]:
    """Put the frame range, current frame, selection and active object back after an export."""
    scene = context.scene
    view_layer = context.view_layer
    saved = (scene.frame_start, scene.frame_end, scene.frame_current)
    active = view_layer.objects.active
    selected = [o for o in view_layer.objects if o.select_get()]
    try:
        yield
    finally:
        scene.frame_start, scene.frame_end = saved[0], saved[1]
        scene.frame_set(saved[2])
        for o in view_layer.objects:
            o.select_set(o in selected)
        view_layer.objects.active = active


def _mannequins(arm: Any) -> list:
    """Meshes deformed by ``arm`` among its children (the mannequin, or a user's skinned body)."""
    return [c for c in arm.children if c.type == "MESH"
            and any(m.type == "ARMATURE" and m.object == arm for m in c.modifiers)]


def _select_only(context: Any, objects: list) -> None:
    view_layer = context.view_layer
    for o in view_layer.objects:
        o.select_set(False)
    for o in objects:
        if view_layer.objects.get(o.name) is None:
            raise InputError(f"Object {o.name!r} is not in the view layer {view_layer.name!r}.",
                             "Include its collection in the view layer (and un-hide it) before exporting.")
        o.select_set(True)
    view_layer.objects.active = objects[0]


def _run_exporter(op: Any, path: Path, **kwargs: Any) -> None:
    try:
        ret = op(filepath=str(path), **kwargs)
    except RuntimeError as err:  # exporters raise on I/O errors and report() errors
        raise InputError(f"Blender's exporter failed writing {str(path)!r}: {str(err).strip()}",
                         "Check the path and the armature, then try again.") from err
    if "FINISHED" not in ret:
        raise InputError(f"Blender's exporter did not finish writing {str(path)!r} ({', '.join(ret)}).",
                         "Check the messages in the Info editor.")


def _export_fbx(context: Any, arm: Any, path: Path, first: int, last: int) -> None:
    _select_only(context, [arm, *_mannequins(arm)])
    scene = context.scene
    scene.frame_start, scene.frame_end = first, last  # the exporter bakes over the scene range
    _run_exporter(
        bpy.ops.export_scene.fbx, path,
        use_selection=True, object_types={"ARMATURE", "MESH"},
        add_leaf_bones=False,
        bake_anim=True,
        # Only the take being played: not every action of the file as its own stack, not the NLA.
        bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False,
        bake_anim_force_startend_keying=True,
        bake_anim_simplify_factor=0.0,  # one key per frame: the take is already dense
        bake_anim_step=1.0,
        use_armature_deform_only=False,
    )


def _export_bvh(context: Any, arm: Any, path: Path, first: int, last: int) -> None:
    _select_only(context, [arm])  # the BVH exporter writes the active armature
    _run_exporter(bpy.ops.export_anim.bvh, path, frame_start=first, frame_end=last, rotate_mode="NATIVE")


def take_motion(context: Any, arm: Any, action: Any) -> Motion:
    """The rig's body rotations over the take's frames as SMPL-X ``Motion`` (poses (N, 55, 3)) at the scene rate.

    One pose per frame of the take's range, as the rig plays it (operators/takes/bake.py evaluate_stack): the
    take's joints at the take influence over what is under them, and the joints outside its body
    mask as the artist's action under the take moves them (or their pose, when nothing animates
    them), as the FBX and BVH exports bake them. Joints other than the 21 body joints (root, jaw,
    eyes, hands) and the translation are zero, as the model generates none of them.
    """
    target = rig_target(arm, detect_missing=False)
    if store.active_take(arm) != action:
        raise InputError(f"{action.name!r} is not the take {arm.name!r} plays.", "Pick it in the Takes list first.")
    first, last = take_frame_range(action)
    grid = np.arange(first, last + 1, dtype=np.float64)  # (N,)
    if len(grid) == 0:
        raise MotionError(f"Take {action.name!r} has no frames.", "Generate the take again.")
    # The F-curves evaluated on every frame: an artist who deleted or moved keys still gets one pose
    # per frame (interpolated as Blender does, held before the first and after the last key).
    bone_q = stack_bone_quats(arm, target.bones, grid)  # (N, B, 4)
    q = quat_normalize(target.to_smplx(quat_normalize(bone_q)))  # (N, 21, 4); a retargeted rig's is approximate
    # betas / gender / model as the engine writes its own .npz takes.
    return Motion.from_body_quats(q, sequencer.scene_fps(context.scene))


def export_take(context: Any, obj: Any, filepath: str | os.PathLike, fmt: str) -> Path:
    """Write the take assigned to ``obj`` (an armature, or its mannequin) to ``filepath`` as ``fmt``.

    ``fmt`` is "FBX", "BVH" or "NPZ" (any case); the extension is appended when missing. Returns the
    path written. Raises InputError (no take, unwritable path, exporter failure) or MotionError.
    """
    fmt = str(fmt).upper()
    arm, action = _require_take(obj)
    path = _check_target(filepath, fmt)
    first, last = take_frame_range(action)
    if fmt == "NPZ":
        save_motion(path, take_motion(context, arm, action))
    else:
        if context.mode not in {"OBJECT", "POSE"}:
            # Blender's exporters read the armature's data, which Edit mode holds back until it is left.
            raise InputError(f"Cannot export in {context.mode.replace('_', ' ').title()} mode.",
                             "Switch to Object or Pose mode first.")
        with _scene_state(context):
            (_export_fbx if fmt == "FBX" else _export_bvh)(context, arm, path, first, last)
    log.info("Exported take %s of %s (frames %d-%d) to %s", action.name, arm.name, first, last, path)
    return path


# -- operator ---------------------------------------------------------------------------------


class SPEECH_GESTURES_OT_export(ReportingOperator, bpy.types.Operator):
    """Export the active armature's assigned take as FBX, BVH or SMPL-X motion"""

    bl_idname = "speech_gestures.export"
    bl_label = "Export Take"
    bl_options = {"REGISTER"}

    filepath: StringProperty(
        name="File Path",
        description="Where to write the take",
        subtype="FILE_PATH",
        default="",
        options={"SKIP_SAVE"},
    )
    filter_glob: StringProperty(default="*.fbx;*.bvh;*.npz", options={"HIDDEN"})
    check_existing: bpy.props.BoolProperty(
        name="Check Existing", description="Warn before overwriting a file", default=True, options={"HIDDEN"},
    )
    format: EnumProperty(
        name="Format",
        description="File format of the export",
        items=[(k, label, desc) for k, (_ext, label, desc) in FORMATS.items()],
        default="FBX",
    )

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        arm = resolve_armature(context.active_object)
        if arm is None:
            cls.poll_message_set("Select an armature (or its mannequin) first")
            return False
        if store.active_take(arm) is None:
            cls.poll_message_set("The active armature has no generated take assigned")
            return False
        if context.mode not in {"OBJECT", "POSE"}:
            cls.poll_message_set("Switch to Object or Pose mode first")
            return False
        return True

    def check(self, context: bpy.types.Context) -> bool:
        # Keep the file browser's extension in step with the format (as ExportHelper does).
        ext = FORMATS[self.format][0]
        root, old = os.path.splitext(self.filepath)
        if self.filepath and old.lower() != ext:
            known = {e for e, _l, _d in FORMATS.values()}
            self.filepath = (root if old.lower() in known else self.filepath) + ext
            return True
        return False

    def invoke(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        if not self.filepath:
            arm = resolve_armature(context.active_object)
            folder = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else ""
            name = bpy.path.clean_name(store.active_take(arm).name) + FORMATS[self.format][0]
            self.filepath = os.path.join(folder, name) if folder else name
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def run(self, context: bpy.types.Context) -> set[str]:
        path = export_take(context, context.active_object, self.filepath, self.format)
        self.report({"INFO"}, f"Exported {path.name}")
        return {"FINISHED"}


classes = (SPEECH_GESTURES_OT_export,)

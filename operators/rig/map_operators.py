"""The bone map operators on the active armature: Map Bones, Save / Load Bone Map, Apply Bone Map Preset.

Thin shells: the work is operators/rig/map_detection.py's and operators/rig/map_files.py's; the
panel (panels/sidebar.py) draws the map and these buttons.
"""

from __future__ import annotations

import os
from typing import Any

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ...core.motion.hand_pose import FINGER_JOINT_NAMES
from ...core.motion.skeleton import BODY_JOINT_NAMES
from ...core.rig.bone_map_file import preset, presets
from ..reporting import ArmatureOperator
from .map_detection import map_bones
from .map_files import applied_report, apply_map, load_bone_map, save_bone_map
from .target import rig_target


class _RigMapOperator(ArmatureOperator):
    """Shared poll of the operators on the active armature's bone map: an armature, not in Edit mode."""

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not cls.armature_poll(context):
            return False
        if context.mode == "EDIT_ARMATURE":
            cls.poll_message_set("Leave Edit mode first")
            return False
        return True


class SPEECH_GESTURES_OT_map_bones(_RigMapOperator, bpy.types.Operator):
    """Detect which bone of the active armature plays each SMPL-X joint (SMPL-X, Mixamo, Rigify, .L/.R, _l/_r, Unreal, Unity names) and store the map on the armature"""

    bl_idname = "speech_gestures.map_bones"
    bl_label = "Map Bones"
    bl_options = {"REGISTER", "UNDO"}

    def run(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        bones, scheme = map_bones(obj)
        target = rig_target(obj)
        body = sum(1 for j in ("pelvis",) + BODY_JOINT_NAMES if j in bones)
        fingers = sum(1 for j in FINGER_JOINT_NAMES if j in bones)
        notes = "; ".join(target.notes())
        self.report({"INFO"}, f"{obj.name}: {scheme} names, {body} of 22 body joints and {fingers} finger joints "
                              f"mapped{'. ' + notes if notes else ''}")
        return {"FINISHED"}


class SPEECH_GESTURES_OT_save_bone_map(_RigMapOperator, bpy.types.Operator, ExportHelper):
    """Save the active armature's bone map as a JSON file, to load on other rigs with the same bone names"""

    bl_idname = "speech_gestures.save_bone_map"
    bl_label = "Save Bone Map"
    bl_options = {"REGISTER"}  # writes a file, changes nothing in the scene

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"}, maxlen=255)

    def invoke(self, context: bpy.types.Context, event: Any) -> set[str]:
        if not self.filepath:  # beside the .blend, named after the armature
            folder = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else ""
            self.filepath = os.path.join(folder, bpy.path.clean_name(context.active_object.name) + "_bone_map.json")
        return ExportHelper.invoke(self, context, event)

    def run(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        path, bone_map = save_bone_map(obj, self.filepath)
        self.report({"INFO"}, f"Saved the bone map of {obj.name} ({len(bone_map.joints)} joints, "
                              f"{bone_map.scheme}) to {path}")
        return {"FINISHED"}


class SPEECH_GESTURES_OT_load_bone_map(_RigMapOperator, bpy.types.Operator, ImportHelper):
    """Apply a saved bone map (JSON) to the active armature; bones it lacks are reported and left unmapped"""

    bl_idname = "speech_gestures.load_bone_map"
    bl_label = "Load Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"}, maxlen=255)

    def run(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        found, missing = load_bone_map(obj, self.filepath)
        self.report(*applied_report(obj, found, missing, os.path.basename(self.filepath)))
        return {"FINISHED"}


# Built once from the bundled files (tests/rig/test_bone_map_file.py checks them): Blender keeps the strings.
_PRESET_ITEMS = [(pid, p.name, p.description) for pid, p in presets().items()]


class SPEECH_GESTURES_OT_apply_bone_map_preset(_RigMapOperator, bpy.types.Operator):
    """Map the active armature's bones by a naming scheme's standard names; bones the rig lacks are reported"""

    bl_idname = "speech_gestures.apply_bone_map_preset"
    bl_label = "Apply Bone Map Preset"
    bl_options = {"REGISTER", "UNDO"}

    preset: EnumProperty(name="Preset", description="Naming scheme whose standard bone names the rig uses",
                         items=_PRESET_ITEMS)

    def run(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        chosen = preset(self.preset)
        found, missing = apply_map(obj, chosen)
        self.report(*applied_report(obj, found, missing, f"the {chosen.name} preset"))
        return {"FINISHED"}


classes = (SPEECH_GESTURES_OT_map_bones, SPEECH_GESTURES_OT_save_bone_map, SPEECH_GESTURES_OT_load_bone_map,
           SPEECH_GESTURES_OT_apply_bone_map_preset)

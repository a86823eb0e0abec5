"""The "Add SMPL-X Armature" operator (the rig itself is built by operators/rig/armature.py)."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, StringProperty

from ..reporting import ReportingOperator
from .armature import build_smplx_armature


class SPEECH_GESTURES_OT_add_armature(ReportingOperator, bpy.types.Operator):
    """Add an SMPL-X armature (with a simple mannequin mesh) at the 3D cursor"""

    bl_idname = "speech_gestures.add_armature"
    bl_label = "Add SMPL-X Armature"
    bl_options = {"REGISTER", "UNDO"}

    name: StringProperty(name="Name", description="Name of the new armature object", default="SMPLX")
    mannequin: BoolProperty(name="Mannequin", description="Add a box mannequin that follows the bones",
                                      default=True)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.scene is None or context.view_layer is None:
            cls.poll_message_set("No scene to add to")
            return False
        if context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object mode first")
            return False
        return True

    def run(self, context: bpy.types.Context) -> set[str]:
        obj = build_smplx_armature(context, self.name or "SMPLX", mannequin=self.mannequin)
        obj.location = context.scene.cursor.location
        for other in context.view_layer.objects:
            if other.select_get():
                other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"Added {obj.name!r}")
        return {"FINISHED"}

"""Add-on preferences: which Python runs the engine, which model it loads, on which device, with
how many CPU threads.

These are per-user settings (stored in Blender's preferences, not in the .blend), so a file made on
a machine with a CUDA environment still opens and generates on a laptop that only has the CPU wheels.
"""

from __future__ import annotations

import os
import sys

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty

# Blender looks preferences up by the add-on's module name, which for an extension is
# `bl_ext.<repo>.speech_gestures` and for a plain import `speech_gestures`: the parent of this package.
ADDON_PACKAGE = __package__.rpartition(".")[0]


class SpeechGesturesPreferences(bpy.types.AddonPreferences):
    """Engine settings shown under Edit > Preferences > Add-ons > Speech Gestures."""

    bl_idname = ADDON_PACKAGE

    engine_python: StringProperty(
        name="Engine Python",
        description=(
            "Python interpreter that runs the generation engine (for example one with CUDA torch). "
            "Empty: Blender's own Python with the extension's bundled wheels"
        ),
        default="",
        subtype="FILE_PATH",
    )
    model_dir: StringProperty(
        name="Model Folder",
        description="Folder of a trained model (config, weights, vocabulary). Empty: the bundled default model",
        default="",
        subtype="DIR_PATH",
    )
    device: EnumProperty(
        name="Device",
        description="Where the engine runs the network",
        items=(
            ("AUTO", "Auto", "CUDA when the engine's torch has a GPU, otherwise the CPU"),
            ("CPU", "CPU", "Always the CPU"),
            ("CUDA", "CUDA", "An NVIDIA GPU; falls back to the CPU (with a warning in the engine log) if its torch has none"),
        ),
        default="AUTO",
    )
    engine_threads: IntProperty(
        name="Engine Threads",
        description=(
            "CPU threads the engine generates with. 1 never slows Blender or other programs down; "
            "more make generation faster on an otherwise idle machine (beat search most), and much "
            "slower on a busy one"
        ),
        default=1, min=1, max=max(1, os.cpu_count() or 1),
    )

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False

        col = layout.column()
        col.prop(self, "engine_python")
        # Say what an empty field means right where it is left empty.
        if not self.engine_python:
            col.label(text=f"Using Blender's Python: {default_engine_python()}", icon="INFO")
        col.prop(self, "model_dir")
        if not self.model_dir:
            col.label(text="Using the bundled default model", icon="INFO")
        user = user_models_dir()
        if user:
            col.label(text=f"Keep your own models in: {user}", icon="FILE_FOLDER")
        col.prop(self, "device")
        col.prop(self, "engine_threads")


def user_models_dir() -> str:
    """Where a user's trained models belong: the extension's user folder (kept across updates).

    Empty when this runs as a legacy add-on, which has no extension user folder. Drawing must not
    create folders, so this only names it.
    """
    try:
        return bpy.utils.extension_path_user(ADDON_PACKAGE, path="models", create=False)
    except (ValueError, AttributeError):
        return ""


def default_engine_python() -> str:
    """Interpreter used when the preference is empty: the one running Blender (or the bpy module)."""
    return sys.executable


def get_preferences(context: bpy.types.Context | None = None) -> SpeechGesturesPreferences | None:
    """This add-on's preferences, or None when it is not enabled (e.g. imported without registering)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon is not None else None

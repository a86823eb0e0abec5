"""The "Gestures" tab of the 3D Viewport sidebar: source, sampling, Generate, takes, token slots.

Draw code only reads: the scene settings, the active armature's take tags and the running engine
job's progress (``jobs.current_job()``, a snapshot; the modal operator tags the sidebar
for redraw on each timer tick so the bar moves). It never calls the engine, never writes ID data (Blender forbids it in draw) and
keeps per-redraw work to a few look-ups (the take list reads each Action's tags once).

Lists:
- Takes: ``bpy.data.actions`` filtered to the active armature's takes (``operators/takes/store.py``
  ``list_takes``, in its order); the highlighted row is the take being played.
- Slots: a UIList needs a Blender collection, and slots are a computed grid. The take keys every
  frame, so the list runs over the keyframe points of one of the take's F-curves and keeps the
  first key of each slot; each row is a ``jump_to_slot`` button, the slot under the playhead is
  highlighted.

The list indices live in a small UI-state group on the window manager (not saved in the .blend):
both are computed (getters), so the highlight always shows the playing take / the playhead's slot.
"""

from __future__ import annotations

from typing import Any

import bpy
import numpy as np
from bpy.props import IntProperty, PointerProperty

from ..operators.takes import actions, layers
from ..operators.rig import linked
from ..operators.rig.map_storage import stored_map
from ..operators.reporting import active_armature
from ..operators.engine import jobs, model_info
from ..operators import sequencer
from ..operators.takes import store
from ..errors import SpeechGesturesError
from ..core.motion.skeleton import BODY_JOINT_NAMES

CATEGORY = "Gestures"
_SLOT_LIST_ROWS = 6


# ==== helpers (read only, cheap) ==================================================================

def _key_curve(action: Any, obj: Any) -> Any | None:
    """One F-curve of the take with a key per frame (the first body joint's w channel found)."""
    fcurves = actions.action_fcurves(action, obj, ensure=False)
    if fcurves is None:
        return None
    pose = obj.pose.bones
    for joint in BODY_JOINT_NAMES:
        # Pose bones may carry a prefix (official add-on rigs); the exact name is the common case.
        name = joint if joint in pose else next((pb.name for pb in pose if pb.name.lower().endswith(joint)), None)
        if name is None:
            continue
        fc = fcurves.find(actions.bone_data_path(name), index=0)
        if fc is not None and len(fc.keyframe_points):
            return fc
    for name in (stored_map(obj) or {}).values():  # a retargeted rig: its mapped bones
        fc = fcurves.find(actions.bone_data_path(name), index=0)
        if fc is not None and len(fc.keyframe_points) > 2:
            return fc
    return None


def playing_take(obj: Any | None) -> tuple[Any | None, dict | None]:
    """(the take ``obj`` plays, its tags) ; tags None when they lack keys (damaged or another
    version's take: drawing must not raise), take None when nothing of ours plays."""
    take = store.active_take(obj) if obj is not None else None
    if take is None:
        return None, None
    try:
        return take, store.TakeTags.read(take)
    except SpeechGesturesError:
        return take, None


def _sound_strip_collection(scene: Any) -> tuple[Any, str] | None:
    ed = scene.sequence_editor
    return None if ed is None else (ed, sequencer.strip_collection_name(ed))


# ==== UI state ====================================================================================

def _get_take_index(self: Any) -> int:
    obj = active_armature(bpy.context)
    take = store.active_take(obj) if obj is not None else None
    return bpy.data.actions.find(take.name) if take is not None else -1


def _get_slot_index(self: Any) -> int:
    """Index (in the key curve) of the first key of the slot under the playhead, -1 outside."""
    ctx = bpy.context
    obj = active_armature(ctx)
    take, tags = playing_take(obj)
    if tags is None:
        return -1
    slot = store.slot_at_frame(tags, ctx.scene.frame_current)
    if slot is None:
        return -1
    first, end = store.slot_frame_range(tags, slot)
    fc = _key_curve(take, obj)
    if fc is None or first == end:
        return -1
    frames = _key_frames(fc)
    i = int(np.searchsorted(frames, first - 1e-3))
    return i if i < len(frames) and abs(frames[i] - first) < 1e-3 else -1


def _set_ignored(self: Any, value: int) -> None:
    # The rows' own buttons act (use / delete / jump); a click elsewhere on a row changes nothing.
    pass


def _key_frames(fc: Any) -> np.ndarray:
    co = np.empty(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co[0::2]


class SpeechGesturesUIState(bpy.types.PropertyGroup):
    """Sidebar list state (session only): which row is highlighted is computed, never stored."""

    take_index: IntProperty(
        name="Take", description="Row of the take being played", get=_get_take_index, set=_set_ignored,
        options={"SKIP_SAVE"},
    )
    slot_index: IntProperty(
        name="Slot", description="Row of the slot under the playhead", get=_get_slot_index, set=_set_ignored,
        options={"SKIP_SAVE"},
    )


# ==== lists =======================================================================================

class SPEECH_GESTURES_UL_takes(bpy.types.UIList):
    """The active armature's takes; use and delete buttons per row"""

    bl_idname = "SPEECH_GESTURES_UL_takes"

    def filter_items(self, context: bpy.types.Context, data: Any, propname: str) -> tuple[list[int], list[int]]:
        items = getattr(data, propname)
        obj = active_armature(context)
        ordered = store.list_takes(obj, items) if obj is not None else []
        rank = {a.name: i for i, a in enumerate(ordered)}
        flags = [self.bitflag_filter_item if a.name in rank else 0 for a in items]
        if self.filter_name:
            needle = self.filter_name.lower()
            flags = [f if needle in a.name.lower() else 0 for f, a in zip(flags, items)]
        # Untouched rows keep their place after the takes (they are filtered out anyway).
        order_keys = [rank.get(a.name, len(rank) + i) for i, a in enumerate(items)]
        new_order = [0] * len(items)
        for pos, idx in enumerate(sorted(range(len(items)), key=order_keys.__getitem__)):
            new_order[idx] = pos
        return flags, new_order

    def draw_item(self, context: bpy.types.Context, layout: bpy.types.UILayout, data: Any, item: Any,
                  icon: int, active_data: Any, active_propname: str, index: int = 0) -> None:
        tags = store.take_info(item)
        obj = active_armature(context)
        playing = obj is not None and store.active_take(obj) == item
        row = layout.row(align=True)
        row.label(text=item.name, icon="PLAY" if playing else "ACTION")
        sub = row.row(align=True)
        sub.alignment = "RIGHT"
        info = f"seed {'?' if tags['seed'] is None else tags['seed']}"
        if tags["rerolls"]:
            info += f", {tags['rerolls']} reroll{'s' if tags['rerolls'] > 1 else ''}"
        sub.label(text=info)
        use = sub.operator("speech_gestures.use_candidate", text="", icon="CHECKMARK", emboss=not playing,
                           depress=playing)
        use.action = item.name
        sub.operator("speech_gestures.delete_take", text="", icon="X").action = item.name


class SPEECH_GESTURES_UL_slots(bpy.types.UIList):
    """Token slots of the playing take (one row per slot); a click moves the playhead there"""

    bl_idname = "SPEECH_GESTURES_UL_slots"

    def filter_items(self, context: bpy.types.Context, data: Any, propname: str) -> tuple[list[int], list[int]]:
        points = getattr(data, propname)
        _take, tags = playing_take(active_armature(context))
        flags = np.zeros(len(points), np.int64)
        if tags is not None and len(points):
            co = np.empty(2 * len(points), np.float32)
            points.foreach_get("co", co)
            frames = co[0::2]
            # A key is a row when it sits on its slot's first frame (slot_frame_range's first).
            firsts = np.array([store.slot_frame_range(tags, s)[0] for s in range(store.slot_count(tags))], np.float64)
            idx = np.searchsorted(frames, firsts - 1e-3)
            ok = idx < len(frames)
            ok[ok] &= np.abs(frames[idx[ok]] - firsts[ok]) < 1e-3
            flags[idx[ok]] = self.bitflag_filter_item
        return flags.tolist(), []

    def draw_item(self, context: bpy.types.Context, layout: bpy.types.UILayout, data: Any, item: Any,
                  icon: int, active_data: Any, active_propname: str, index: int = 0) -> None:
        _take, tags = playing_take(active_armature(context))
        if tags is None:
            return
        slot = store.slot_at_frame(tags, item.co[0])
        if slot is None:
            return
        t0, t1 = store.slot_time_range(tags, slot)
        words = " ".join(store.words_in_slot(tags, slot))
        op = layout.operator("speech_gestures.jump_to_slot", text=f"{slot:3d}  {t0:6.1f}-{t1:.1f} s  {words}",
                             emboss=False, icon="NONE")
        op.slot = slot


class SPEECH_GESTURES_UL_bone_map(bpy.types.UIList):
    """Rows of the armature's bone map: SMPL-X joint -> bone picker; unmapped joints marked."""

    bl_idname = "SPEECH_GESTURES_UL_bone_map"

    def draw_item(self, context: bpy.types.Context, layout: bpy.types.UILayout, data: Any, item: Any,
                  icon: int, active_data: Any, active_propname: str, index: int = 0, flt_flag: int = 0) -> None:
        arm = item.id_data
        ok = bool(item.bone) and item.bone in arm.bones
        row = layout.split(factor=0.42)
        row.label(text=item.joint, icon="CHECKMARK" if ok else ("ERROR" if item.bone else "BLANK1"))
        row.prop_search(item, "bone", arm, "bones", text="")


# ==== panels ======================================================================================

class _GesturesPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = CATEGORY


def _settings_layout(panel: Any, context: bpy.types.Context) -> tuple[Any, Any]:
    """(the panel's layout set up for property rows, the scene's Speech Gestures settings)."""
    layout = panel.layout
    layout.use_property_split = True
    layout.use_property_decorate = False
    return layout, context.scene.speech_gestures


class VIEW3D_PT_speech_gestures(_GesturesPanel, bpy.types.Panel):
    """Speech-driven gestures for the active armature (SMPL-X or any mapped humanoid rig)"""

    bl_idname = "VIEW3D_PT_speech_gestures"
    bl_label = "Speech Gestures"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return context.scene is not None and hasattr(context.scene, "speech_gestures")

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = active_armature(context)
        if obj is None:
            active = context.active_object
            if active is not None and active.parent is not None and active.parent.type == "ARMATURE":
                layout.label(text=f"Make the armature {active.parent.name!r} active", icon="INFO")
            else:
                layout.label(text="No armature is active", icon="INFO")
            layout.operator("speech_gestures.add_armature", icon="ARMATURE_DATA")
            return
        layout.label(text=obj.name, icon="ARMATURE_DATA")


def _draw_map_files(layout: Any, editable: bool) -> None:
    """Presets and saved bone maps: apply a preset or load a file (when the map can be stored), save."""
    row = layout.row(align=True)
    if editable:
        row.operator_menu_enum("speech_gestures.apply_bone_map_preset", "preset", text="Apply Preset",
                               icon="PRESET")
        row.operator("speech_gestures.load_bone_map", text="Load", icon="FILE_FOLDER")
    row.operator("speech_gestures.save_bone_map", text="Save", icon="FILE_TICK")


class VIEW3D_PT_speech_gestures_rig(_GesturesPanel, bpy.types.Panel):
    """Which bone plays each SMPL-X joint (any rig: Mixamo, Rigify, game-engine or your own)"""

    bl_idname = "VIEW3D_PT_speech_gestures_rig"
    bl_label = "Rig"
    bl_parent_id = "VIEW3D_PT_speech_gestures"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = active_armature(context)
        return obj is not None and hasattr(obj.data, "speech_gestures")

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = active_armature(context)
        settings = obj.data.speech_gestures
        local = linked.map_is_local(obj)
        if not local:
            layout.label(text="Bones linked from another file:", icon="LINKED")
            layout.label(text="its bone map is used; none there: detected", icon="BLANK1")
        if not len(settings.joints):
            if local:
                layout.label(text="No bone map yet: Generate detects one", icon="INFO")
                layout.operator("speech_gestures.map_bones", icon="BONE_DATA")
            _draw_map_files(layout, local)
            return
        layout.label(text=f"Bone map: {settings.scheme or 'Manual'}", icon="BONE_DATA")
        if local:
            layout.operator("speech_gestures.map_bones", text="Detect Again", icon="FILE_REFRESH")
        _draw_map_files(layout, local)
        layout.template_list("SPEECH_GESTURES_UL_bone_map", "", settings, "joints", settings, "active_index", rows=8)
        mapped = {row.joint for row in settings.joints if row.bone}
        missing = [j for j in BODY_JOINT_NAMES if j not in mapped]
        col = layout.column(align=True)
        arms = [j for j in ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow") if j in missing]
        if arms:
            col.label(text="Needed: " + ", ".join(arms), icon="ERROR")
        elif missing:
            col.label(text="No bone for " + ", ".join(missing), icon="INFO")
            col.label(text="Folded into the mapped joints around them", icon="BLANK1")
        if settings.scheme == "Rigify":
            col.label(text="Keys the FK controls; limbs switched to FK", icon="INFO")
        bad = [row.joint for row in settings.joints if row.bone and row.bone not in obj.data.bones]
        if bad:
            col.label(text="Unknown bones for " + ", ".join(bad), icon="ERROR")


class VIEW3D_PT_speech_gestures_source(_GesturesPanel, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_speech_gestures_source"
    bl_label = "Source"
    bl_parent_id = "VIEW3D_PT_speech_gestures"

    def draw(self, context: bpy.types.Context) -> None:
        layout, settings = _settings_layout(self, context)
        coll = _sound_strip_collection(context.scene)
        if coll is not None:
            layout.prop_search(settings, "strip", coll[0], coll[1], icon="SOUND")
            strip = getattr(coll[0], coll[1]).get(settings.strip) if settings.strip else None
            if strip is not None and strip.type != "SOUND":
                layout.label(text=f"{strip.name!r} is not a sound strip", icon="ERROR")
        else:
            layout.prop(settings, "strip", icon="SOUND")
            layout.label(text="Add the speech in the Video Sequencer", icon="INFO")
        if not settings.strip:
            layout.label(text="Empty: the selected or only sound strip", icon="BLANK1")
        row = layout.row(align=True)
        if not settings.transcript or settings.transcript in bpy.data.texts:
            row.prop_search(settings, "transcript", bpy.data, "texts", icon="TEXT")
        else:
            row.prop(settings, "transcript", icon="FILE_TEXT")
        row.operator("speech_gestures.pick_transcript_file", text="", icon="FILEBROWSER")
        if not settings.transcript:
            layout.label(text="Empty: a Text or file named like the audio, else the words heard", icon="BLANK1")
            layout.prop(settings, "recognise_words")
        # Recognised words into a Text to correct; Generate then aligns the corrected text.
        layout.operator("speech_gestures.transcribe", text="Transcribe", icon="REC")


class VIEW3D_PT_speech_gestures_sampling(_GesturesPanel, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_speech_gestures_sampling"
    bl_label = "Sampling"
    bl_parent_id = "VIEW3D_PT_speech_gestures"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context: bpy.types.Context) -> None:
        layout, settings = _settings_layout(self, context)
        col = layout.column(align=True)
        col.prop(settings, "candidates")
        col.prop(settings, "top_k")
        col.prop(settings, "temperature")
        col.prop(settings, "seed")
        layout.prop(settings, "guidance", slider=True)
        layout.prop(settings, "beat_choices")
        layout.prop(settings, "speech_gain")
        # Speaker (style): a menu only for a model with several; while the engine has not said
        # which speakers the model has, a button asks it (draw code never calls the engine).
        speakers = model_info.known_speakers(context)
        if speakers is None and model_info.current_model(context) is not None:
            layout.operator("speech_gestures.load_model", text="Load Model (Speakers)", icon="FILE_REFRESH")
        elif speakers is not None and len(speakers) > 1:
            layout.prop(settings, "speaker_menu")


class VIEW3D_PT_speech_gestures_body(_GesturesPanel, bpy.types.Panel):
    """Which joints the takes key, and how they sit over the rig's own animation."""

    bl_idname = "VIEW3D_PT_speech_gestures_body"
    bl_label = "Body Mask"
    bl_parent_id = "VIEW3D_PT_speech_gestures"

    def draw(self, context: bpy.types.Context) -> None:
        layout, settings = _settings_layout(self, context)
        layout.prop(settings, "mask", text="Mask")
        if settings.mask == "CUSTOM":
            grid = layout.grid_flow(columns=2, even_columns=True, align=True)
            for i, joint in enumerate(BODY_JOINT_NAMES):
                grid.prop(settings, "custom_joints", index=i, text=joint.replace("_", " ").title(), toggle=True)
        layout.prop(settings, "influence", slider=True)
        layout.prop(settings, "weight_shift")


class VIEW3D_PT_speech_gestures_generate(_GesturesPanel, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_speech_gestures_generate"
    bl_label = "Generate"
    bl_parent_id = "VIEW3D_PT_speech_gestures"
    bl_options = {"HIDE_HEADER"}

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        job = jobs.current_job()
        if job is not None:
            layout.progress(factor=job.fraction, type="BAR", text=f"{job.title}: {job.message} ({job.fraction:.0%})")
            layout.label(text="Esc cancels", icon="CANCEL")
            return
        n = context.scene.speech_gestures.candidates
        row = layout.row()
        row.scale_y = 1.4
        row.operator("speech_gestures.generate", text=f"Generate {n} Take{'s' if n > 1 else ''}", icon="PLAY_SOUND")


class VIEW3D_PT_speech_gestures_takes(_GesturesPanel, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_speech_gestures_takes"
    bl_label = "Takes"
    bl_parent_id = "VIEW3D_PT_speech_gestures"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return active_armature(context) is not None

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        ui = context.window_manager.speech_gestures_ui
        layout.template_list("SPEECH_GESTURES_UL_takes", "", bpy.data, "actions", ui, "take_index", rows=3)
        obj = active_armature(context)
        if store.active_take(obj) is None:
            layout.label(text="No take playing" if store.list_takes(obj) else "No takes yet: Generate", icon="INFO")
            return
        under = layers.base_action(obj)
        if under is not None:
            layout.label(text=f"Over {under.name}", icon="NLA")
        layout.prop(obj.animation_data, "action_influence", text="Take Influence", slider=True)
        row = layout.row(align=True)
        row.operator("speech_gestures.export", icon="EXPORT")
        row.operator("speech_gestures.bake_to_action", icon="ACTION")


class VIEW3D_PT_speech_gestures_slots(_GesturesPanel, bpy.types.Panel):
    bl_idname = "VIEW3D_PT_speech_gestures_slots"
    bl_label = "Slots"
    bl_parent_id = "VIEW3D_PT_speech_gestures"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = active_armature(context)
        return obj is not None and store.active_take(obj) is not None

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = active_armature(context)
        take, tags = playing_take(obj)
        if tags is None:
            layout.label(text=f"{take.name!r} lacks Speech Gestures tags", icon="ERROR")
            layout.label(text="Generate new takes to reroll its slots", icon="BLANK1")
            return
        slot = store.slot_at_frame(tags, context.scene.frame_current)
        box = layout.box()
        if slot is None:
            box.label(text="The playhead is outside the take", icon="INFO")
        else:
            t0, t1 = store.slot_time_range(tags, slot)
            first, end = store.slot_frame_range(tags, slot)
            box.label(text=f"Slot {slot} of {store.slot_count(tags)}", icon="KEYFRAME_HLT")
            box.label(text=f"{t0:.2f}-{t1:.2f} s, frames {first}-{max(first, end - 1)}")
            words = " ".join(store.words_in_slot(tags, slot))
            box.label(text=words or "(no words)", icon="TEXT" if words else "BLANK1")
        row = layout.row()
        row.scale_y = 1.2
        row.operator("speech_gestures.reroll_slot", icon="FILE_REFRESH").slot = -1
        fc = _key_curve(take, obj)
        if fc is not None:
            ui = context.window_manager.speech_gestures_ui
            layout.template_list("SPEECH_GESTURES_UL_slots", "", fc, "keyframe_points", ui, "slot_index",
                                 rows=_SLOT_LIST_ROWS)


classes = (
    SpeechGesturesUIState,
    SPEECH_GESTURES_UL_takes,
    SPEECH_GESTURES_UL_slots,
    SPEECH_GESTURES_UL_bone_map,
    VIEW3D_PT_speech_gestures,
    VIEW3D_PT_speech_gestures_rig,
    VIEW3D_PT_speech_gestures_source,
    VIEW3D_PT_speech_gestures_sampling,
    VIEW3D_PT_speech_gestures_body,
    VIEW3D_PT_speech_gestures_generate,
    VIEW3D_PT_speech_gestures_takes,
    VIEW3D_PT_speech_gestures_slots,
)


def register_properties() -> None:
    """The UI-state pointer on the window manager (after ``classes`` are registered)."""
    bpy.types.WindowManager.speech_gestures_ui = PointerProperty(
        type=SpeechGesturesUIState, name="Speech Gestures UI", description="Sidebar list state of Speech Gestures",
    )


def unregister_properties() -> None:
    del bpy.types.WindowManager.speech_gestures_ui

"""The sidebar: its classes register, its lists filter and highlight real data, every panel's draw
code runs against the real UILayout API in each state the sidebar can be in, and disabling the
extension unregisters all of it (and the batch command)."""

from __future__ import annotations

import types

import addon_utils
import bpy
import pytest

from blender_support import SilentEngine, clear_scene, synthetic_take

PANELS = ["VIEW3D_PT_speech_gestures", "VIEW3D_PT_speech_gestures_source", "VIEW3D_PT_speech_gestures_sampling",
          "VIEW3D_PT_speech_gestures_body",
          "VIEW3D_PT_speech_gestures_generate", "VIEW3D_PT_speech_gestures_takes",
          "VIEW3D_PT_speech_gestures_slots", "SPEECH_GESTURES_UL_takes", "SPEECH_GESTURES_UL_slots"]


def filter_flags(ul, data, prop: str) -> list:
    fake = types.SimpleNamespace(bitflag_filter_item=1 << 30, filter_name="")
    flags, _order = ul.filter_items(fake, bpy.context, data, prop)
    return flags


def test_registration(ext) -> None:
    missing = [n for n in PANELS if not hasattr(bpy.types, n)]
    assert not missing, f"not registered: {missing}"
    for cls in ext.sidebar.classes:
        assert cls.is_registered, cls
    panel = bpy.types.VIEW3D_PT_speech_gestures
    assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("VIEW_3D", "UI", "Gestures")
    assert hasattr(bpy.types.WindowManager, "speech_gestures_ui")
    assert hasattr(bpy.ops.speech_gestures, "export")
    assert ext.batch_command._handle is not None, "CLI command not registered"


def test_panel_lists(ext) -> None:
    """The sidebar's list filters and computed highlights on real data (drawing needs a window)."""
    scene = clear_scene()
    bpy.ops.speech_gestures.add_armature()
    arm = bpy.context.active_object
    assert bpy.types.VIEW3D_PT_speech_gestures.poll(bpy.context)
    assert bpy.types.VIEW3D_PT_speech_gestures_takes.poll(bpy.context)
    assert not bpy.types.VIEW3D_PT_speech_gestures_slots.poll(bpy.context), "slots shown without a take"
    bpy.data.actions.new("artist's own action")
    act, _q = synthetic_take(ext, arm, 5, 60)
    sb = ext.sidebar
    flags = filter_flags(sb.SPEECH_GESTURES_UL_takes, bpy.data, "actions")
    shown = [a.name for a, f in zip(bpy.data.actions, flags) if f]
    assert shown == [act.name], shown
    ui = bpy.context.window_manager.speech_gestures_ui
    assert ui.take_index == bpy.data.actions.find(act.name)
    fc = sb._key_curve(act, arm)
    assert fc is not None and len(fc.keyframe_points) == 60
    flags = filter_flags(sb.SPEECH_GESTURES_UL_slots, fc, "keyframe_points")
    rows = [i for i, f in enumerate(flags) if f]
    tags = ext.store.TakeTags.read(act)
    assert len(rows) == tags.num_slots == 12, (len(rows), tags.num_slots)
    assert rows[:3] == [0, 5, 10], rows[:3]  # 25 fps: a slot every 5 frames from the take's first key
    scene.frame_set(5 + 12)  # slot 2 (frames 15..19 relative 10..14)
    assert ui.slot_index == 10, ui.slot_index
    scene.frame_set(1)  # before the take
    assert ui.slot_index == -1
    assert bpy.types.VIEW3D_PT_speech_gestures_slots.poll(bpy.context)
    bpy.ops.speech_gestures.jump_to_slot(slot=3)
    assert scene.frame_current == 5 + 15


class CheckedLayout:
    """Stands in for ``UILayout`` in a panel's ``draw`` (background mode has no UI): every call must
    name a real UILayout function with real parameters, icons must exist, and the properties,
    collections and operators it names must exist. Records what was drawn."""

    _functions = None

    def __init__(self, log: list) -> None:
        object.__setattr__(self, "_log", log)
        if CheckedLayout._functions is None:
            CheckedLayout._functions = bpy.types.UILayout.bl_rna.functions
            CheckedLayout._icons = set(bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys())
            CheckedLayout._attrs = set(bpy.types.UILayout.bl_rna.properties.keys())

    def __setattr__(self, name: str, value) -> None:
        assert name in self._attrs, f"UILayout has no attribute {name!r}"

    def __getattr__(self, name: str):
        assert name in self._functions, f"UILayout has no function {name!r}"
        params = self._functions[name].parameters

        def call(*args, **kwargs):
            names = [p.identifier for p in params]
            assert len(args) <= len(names), (name, args)
            bound = dict(zip(names, args), **kwargs)
            unknown = set(bound) - set(names)
            assert not unknown, f"UILayout.{name} has no parameter(s) {unknown}"
            if "icon" in bound:
                assert bound["icon"] in self._icons, f"unknown icon {bound['icon']!r}"
            for data_key, prop_key in (("data", "property"), ("search_data", "search_property"),
                                       ("dataptr", "propname"), ("active_dataptr", "active_propname")):
                if data_key in bound:
                    data, prop = bound[data_key], bound[prop_key]
                    assert prop in data.bl_rna.properties, f"{data!r} has no property {prop!r}"
            self._log.append((name, bound.get("text", bound.get("property", bound.get("operator")))))
            if name == "operator":
                rna = getattr(getattr(bpy.ops, bound["operator"].split(".")[0]), bound["operator"].split(".")[1])
                return CheckedOperatorProps(rna.get_rna_type())
            if name in {"row", "column", "box", "split", "column_flow", "grid_flow"}:
                return CheckedLayout(self._log)
            return None

        return call


class CheckedOperatorProps:
    def __init__(self, rna) -> None:
        object.__setattr__(self, "_rna", rna)

    def __setattr__(self, name: str, value) -> None:
        assert name in self._rna.properties, f"{self._rna.identifier} has no property {name!r}"


def _draw_all(panels) -> list:
    drawn: list = []
    for cls in panels:
        if hasattr(cls, "poll") and not cls.poll(bpy.context):
            continue
        cls.draw(types.SimpleNamespace(layout=CheckedLayout(drawn)), bpy.context)
    return drawn


def test_panel_draw(ext) -> None:
    """Every panel's draw code, in each state the sidebar can be in, against the real UILayout API."""
    sb = ext.sidebar
    panels = [c for c in sb.classes if issubclass(c, bpy.types.Panel)]
    lists = [sb.SPEECH_GESTURES_UL_takes, sb.SPEECH_GESTURES_UL_slots]
    scene = clear_scene()
    drawn = _draw_all(panels)
    assert ("operator", "speech_gestures.add_armature") in drawn, drawn
    bpy.ops.speech_gestures.add_armature()
    arm = bpy.context.active_object
    drawn = _draw_all(panels)
    assert ("operator", "speech_gestures.add_armature") not in drawn
    assert {("prop", "beat_choices"), ("prop", "speech_gain")} <= set(drawn), drawn  # the Sampling panel's controls
    assert any(kind == "operator" and "Generate" in str(text) for kind, text in drawn) or \
        ("operator", "speech_gestures.generate") in drawn, drawn
    act, _q = synthetic_take(ext, arm, 1, 30)
    scene.frame_set(7)
    drawn = _draw_all(panels)
    labels = [t for k, t in drawn if k == "label"]
    assert any(str(t).startswith("Slot 1 of") for t in labels), labels
    assert ("operator", "speech_gestures.reroll_slot") in drawn
    assert ("template_list", None) in drawn or any(k == "template_list" for k, _ in drawn)
    # The UIList rows, drawn for each item the filter keeps.
    rows: list = []
    for ul, data, prop in ((lists[0], bpy.data, "actions"), (lists[1], sb._key_curve(act, arm), "keyframe_points")):
        fake = types.SimpleNamespace(bitflag_filter_item=1 << 30, filter_name="")
        flags, _ = ul.filter_items(fake, bpy.context, data, prop)
        for item, flag in zip(getattr(data, prop), flags):
            if flag:
                ul.draw_item(fake, bpy.context, CheckedLayout(rows), data, item, 0, None, "", 0)
    jumps = [t for k, t in rows if k == "operator"]
    assert any("hello" in str(t) for t in jumps), jumps[:4]
    # A Generate in progress (a real job runner on an engine that never answers): the progress bar
    # instead of the button, from the public snapshot current_job().
    runner = ext.jobs.JobRunner(ext.jobs.EngineJob("generate", {}, "Generating 3 takes", lambda result: ""), SilentEngine())
    runner.start()
    try:
        runner.fraction, runner.message = 0.4, "sampling tokens"
        assert ext.jobs.current_job() == ext.jobs.JobStatus("generate", "Generating 3 takes", 0.4, "sampling tokens")
        drawn = _draw_all([sb.VIEW3D_PT_speech_gestures_generate])
    finally:
        runner.cancel()
    assert drawn[0][0] == "progress" and "40%" in drawn[0][1], drawn
    assert ext.jobs.current_job() is None
    drawn = _draw_all([sb.VIEW3D_PT_speech_gestures_generate])
    assert drawn and drawn[-1][0] == "operator", drawn  # the Generate button is back
    # A transcript file path is shown as a path, not as a (red) Text search.
    scene.speech_gestures.transcript = "/some/file.TextGrid"
    drawn = _draw_all([sb.VIEW3D_PT_speech_gestures_source])
    assert ("prop", "transcript") in drawn and ("prop_search", "transcript") not in drawn, drawn
    assert ("operator", "Transcribe") in drawn, drawn  # the words heard, into a Text to correct
    # A playing take whose tags lost keys (edited by hand, or another version's): every panel and
    # list still draws and says so, the highlight is off, Jump refuses with a report, Delete works.
    store = ext.store
    damaged, _q = synthetic_take(ext, arm, 1, 30)
    for key in ("num_slots", "generation"):
        del damaged[store.TAG][key]
    drawn = _draw_all(panels)
    assert any("lacks Speech Gestures tags" in str(t) for k, t in drawn if k == "label"), drawn
    assert bpy.context.window_manager.speech_gestures_ui.slot_index == -1
    fake = types.SimpleNamespace(bitflag_filter_item=1 << 30, filter_name="")
    fc = sb._key_curve(damaged, arm)
    flags, _ = lists[1].filter_items(fake, bpy.context, fc, "keyframe_points")
    assert not any(flags), "slot rows for a take without a slot grid"
    lists[1].draw_item(fake, bpy.context, CheckedLayout([]), fc, fc.keyframe_points[0], 0, None, "", 0)
    with pytest.raises(RuntimeError, match="lack num_slots"):  # the operator's ERROR report
        bpy.ops.speech_gestures.jump_to_slot(slot=1)
    name = damaged.name
    assert bpy.ops.speech_gestures.delete_take() == {"FINISHED"}
    assert name not in bpy.data.actions and store.active_take(arm) is None


@pytest.mark.disables_extension
def test_disable_unregisters_sidebar_and_command(ext) -> None:
    ext.jobs.stop_all()
    addon_utils.disable(ext.name, default_set=True)
    left = [n for n in ("VIEW3D_PT_speech_gestures", "SPEECH_GESTURES_UL_takes", "SPEECH_GESTURES_UL_slots")
            if hasattr(bpy.types, n)]
    if hasattr(bpy.types.WindowManager, "speech_gestures_ui"):
        left.append("WindowManager.speech_gestures_ui")
    if ext.batch_command._handle is not None:
        left.append("cli command handle")
    left += [f"ops.{op}" for op in dir(bpy.ops.speech_gestures)]
    assert not left, f"left after disable: {left}"


def test_speaker_menu(ext, speaker_model, tiny_model) -> None:
    """The Sampling panel's Speaker menu: listed from the engine's model info for a multi-speaker
    model, hidden for a single-speaker one; until the engine has said, a Load Model button asks it."""
    mi, sb = ext.model_info, ext.sidebar
    clear_scene()
    settings = bpy.context.scene.speech_gestures
    panel = [sb.VIEW3D_PT_speech_gestures_sampling]
    mi.forget()
    ext.prefs.model_dir = str(speaker_model)
    drawn = _draw_all(panel)
    assert ("operator", "Load Model (Speakers)") in drawn and ("prop", "speaker_menu") not in drawn, drawn
    assert settings.speaker_menu == "DEFAULT" and mi.request_speaker(bpy.context, settings) is None
    ret = bpy.ops.speech_gestures.load_model()
    assert ret == {"FINISHED"}, ret
    names = ["2_scott", "4_lawrence", "6_carla"]
    assert mi.known_speakers(bpy.context) == names
    drawn = _draw_all(panel)
    assert ("prop", "speaker_menu") in drawn and ("operator", "Load Model (Speakers)") not in drawn, drawn
    assert [item[0] for item in mi.speaker_items(settings, bpy.context)] == names
    # The menu's first entry is the model's default; choosing one stores its name (saved in the .blend).
    assert settings.speaker_menu == "2_scott" and mi.request_speaker(bpy.context, settings) == "2_scott"
    settings.speaker_menu = "6_carla"
    assert settings.speaker == "6_carla" and mi.request_speaker(bpy.context, settings) == "6_carla"
    with pytest.raises(TypeError, match="4_lawrence"):  # Blender lists the menu's items
        settings.speaker_menu = "9_nobody"
    # A single-speaker model: after its model info arrives, neither a menu nor the button.
    ext.prefs.model_dir = str(tiny_model)
    assert ("operator", "Load Model (Speakers)") in _draw_all(panel)
    assert bpy.ops.speech_gestures.load_model() == {"FINISHED"}
    assert mi.known_speakers(bpy.context) == ["2_scott"]
    drawn = _draw_all(panel)
    assert not any(text in ("speaker_menu", "Load Model (Speakers)") for _, text in drawn), drawn
    # The stored choice stays for when the multi-speaker model comes back, but is not sent to this one.
    assert settings.speaker == "6_carla" and mi.request_speaker(bpy.context, settings) is None
    ext.prefs.model_dir = str(speaker_model)
    assert settings.speaker_menu == "6_carla"

"""Real-Blender checks of export (FBX/BVH/NPZ), the batch command and the sidebar's registration.

Run by tests/test_blender_export_cli.py as
``<bpy venv python> export_cli_check.py ZIP MODEL_DIR TEXTGRID WORK_DIR`` with
``BLENDER_USER_RESOURCES`` set to an empty folder (tests/blender_harness.py does that). The zip is
installed and enabled like a user would; then every check builds its scene from nothing. Prints one
line ``SPEECH_GESTURES_RESULT {json}`` (per check: "ok" + measurements, "skipped: why", or the
failure) and exits 1 if a check failed.

The batch command generating for real needs a sound strip: ``cli_generate[fixture]`` takes it from
tests/fixtures/speech_strips_42.blend (every version), ``cli_generate[created]`` makes it with
``new_sound`` (skipped, saying so, on builds without Audaspace: the PyPI bpy 4.2 wheel).
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import io
import json
import sys
import time
import types
from pathlib import Path

from check_common import (CREATED, FIXTURE, REPO, StripSource, choose_engine_python, emit_result, exit_after,
                          report_failures, require_empty_user_folder, run_check, strip_collection)

FPS = 25

checks: dict[str, dict] = {}


def _load_build_script():
    spec = importlib.util.spec_from_file_location("build_extension", REPO / "scripts" / "build_extension.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ---------------------------------------------------------------------------------- scene helpers

def fresh_scene():
    """Empty the current scene (objects, actions, texts, strips) without reloading preferences.

    ``read_factory_settings`` would also reset the preferences, i.e. disable the extension.
    """
    scene = bpy.context.scene
    for coll in (bpy.data.objects, bpy.data.actions, bpy.data.texts, bpy.data.armatures, bpy.data.meshes):
        for block in list(coll):
            coll.remove(block)
    if scene.sequence_editor is not None:
        scene.sequence_editor_clear()
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end, scene.frame_current = 1, 250, 1
    return scene


def rolled_armature():
    """An SMPL-X armature whose body bones are rolled, so the rest correction is not the identity."""
    arm = ext.operators.rig.build_smplx_armature(bpy.context, "Rolled")
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for i, joint in enumerate(BODY_JOINT_NAMES):
        arm.data.edit_bones[joint].roll = 0.3 + 0.1 * i
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm


def synthetic_take(arm, frame_start: int, num_frames: int, seed: int = 0):
    """A tagged take of smooth random SMPL-X body rotations, keyed and assigned like Generate does.

    Returns (action, SMPL-X local quaternions (N, 21, 4)).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames)[:, None, None] / FPS  # (N, 1, 1)
    amp, freq, phase = rng.uniform(0.1, 0.6, (1, 21, 3)), rng.uniform(0.3, 1.5, (1, 21, 3)), rng.uniform(0, 6, (1, 21, 3))
    aa = amp * np.sin(2 * np.pi * freq * t + phase)  # (N, 21, 3)
    q = aa_to_quat(aa)
    names = [ext.operators.rig.find_smplx_bones(arm)[j].name for j in BODY_JOINT_NAMES]
    act = ext.operators.actions.new_action(f"{arm.name} take 1", arm)
    frames = frame_start + np.arange(num_frames, dtype=np.float64)
    ext.operators.actions.write_bone_quaternions(
        act, arm, names, frames, ext.operators.rig.smplx_to_bone_quats(arm, names, q))
    num_slots = int(np.ceil(num_frames / FPS / 0.2))
    tk = _legacy()["operators.takes"]
    tk.write_tags(act, tk.build_tags(
        candidate=1, seed=seed, model="synthetic", tokens=np.zeros((num_slots, 4), np.int64), generation="g0",
        armature=arm.name, strip="Speech", audio="/nonexistent.wav", audio_hash="0", sound_start=0.0,
        sound_end=num_frames / FPS, frame_start=frame_start, fps=FPS, num_frames=num_frames, top_k=10,
        temperature=1.0, words=[["hello", 0.0, 0.5], ["world", 0.6, 1.0]]))
    ext.operators.actions.assign_action(arm, act)
    return act, q


def bind_core() -> None:
    """The package's Blender-free helpers, from the installed extension (no sys.path changes)."""
    global load_motion, aa_to_quat, quat_to_matrix, BODY_JOINT_NAMES, InputError
    load_motion = importlib.import_module(MODULE + ".core.motion").load_motion
    rot = importlib.import_module(MODULE + ".core.rotations")
    aa_to_quat, quat_to_matrix = rot.aa_to_quat, rot.quat_to_matrix
    BODY_JOINT_NAMES = importlib.import_module(MODULE + ".core.skeleton").BODY_JOINT_NAMES
    InputError = importlib.import_module(MODULE + ".errors").InputError


# ---------------------------------------------------------------------------------- checks

def check_registration() -> dict:
    names = ["VIEW3D_PT_speech_gestures", "VIEW3D_PT_speech_gestures_source", "VIEW3D_PT_speech_gestures_sampling",
             "VIEW3D_PT_speech_gestures_generate", "VIEW3D_PT_speech_gestures_takes",
             "VIEW3D_PT_speech_gestures_slots", "SPEECH_GESTURES_UL_takes", "SPEECH_GESTURES_UL_slots"]
    missing = [n for n in names if not hasattr(bpy.types, n)]
    assert not missing, f"not registered: {missing}"
    for cls in ext.panels.sidebar.classes:
        assert cls.is_registered, cls
    panel = bpy.types.VIEW3D_PT_speech_gestures
    assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("VIEW_3D", "UI", "Gestures")
    assert hasattr(bpy.types.WindowManager, "speech_gestures_ui")
    assert hasattr(bpy.ops.speech_gestures, "export")
    assert ext.operators.cli_command._handle is not None, "CLI command not registered"
    return {"panels": names}


def check_export_formats(work: Path) -> dict:
    scene = fresh_scene()
    arm = rolled_armature()
    corr = ext.operators.rig.rest_correction(arm, BODY_JOINT_NAMES)
    assert not np.allclose(corr, [1, 0, 0, 0], atol=1e-3), "the rolled rig should need a rest correction"
    first, n = 11, 40
    action, q = synthetic_take(arm, first, n)
    bpy.context.view_layer.objects.active = arm
    frame_range_before = (scene.frame_start, scene.frame_end, scene.frame_current)
    info: dict = {"take_frames": [first, first + n - 1]}
    exp = ext.operators.export

    # --- NPZ: SMPL-X local rotations = the keys with the rest correction undone.
    npz = work / "take.npz"
    assert bpy.ops.speech_gestures.export(filepath=str(npz), format="NPZ") == {"FINISHED"}
    motion = load_motion(npz)
    assert motion.poses.shape == (n, 55, 3), motion.poses.shape
    assert motion.fps == FPS, motion.fps
    got = quat_to_matrix(aa_to_quat(motion.poses[:, 1:22].astype(np.float64)))
    want = quat_to_matrix(q)
    err_vs_source = float(np.abs(got - want).max())
    names = [b.name for b in (ext.operators.rig.find_smplx_bones(arm)[j] for j in BODY_JOINT_NAMES)]
    _frames, keys = ext.operators.actions.read_bone_quaternions(action, arm, names)
    from_keys = quat_to_matrix(exp.bone_to_smplx_quats(arm, names, keys))
    err_vs_keys = float(np.abs(got - from_keys).max())
    info["npz_max_err_vs_source"], info["npz_max_err_vs_keys"] = err_vs_source, err_vs_keys
    assert err_vs_keys < 1e-4 and err_vs_source < 1e-4, info
    assert np.all(motion.poses[:, 0] == 0) and np.all(motion.poses[:, 22:] == 0)
    # The raw keys are *not* the SMPL-X rotations on this rig: the correction did something.
    assert float(np.abs(quat_to_matrix(keys) - want).max()) > 1e-2

    # --- FBX: armature + mannequin, every bone, baked over the take only.
    fbx = work / "take.fbx"
    assert bpy.ops.speech_gestures.export(filepath=str(fbx), format="FBX") == {"FINISHED"}
    assert (scene.frame_start, scene.frame_end, scene.frame_current) == frame_range_before, "scene range not restored"
    assert bpy.context.view_layer.objects.active == arm
    before = set(bpy.data.objects)
    # anim_offset: the importer shifts keys by +1 frame by default.
    bpy.ops.import_scene.fbx(filepath=str(fbx), anim_offset=0.0)
    new = [o for o in bpy.data.objects if o not in before]
    arms = [o for o in new if o.type == "ARMATURE"]
    assert len(arms) == 1 and any(o.type == "MESH" for o in new), [(o.name, o.type) for o in new]
    imported = arms[0]
    info["fbx_bones"] = [len(imported.data.bones), len(arm.data.bones)]
    assert len(imported.data.bones) == len(arm.data.bones), info["fbx_bones"]
    act = imported.animation_data.action
    info["fbx_frame_range"] = [float(v) for v in act.frame_range]
    assert tuple(round(v) for v in act.frame_range) == (first, first + n - 1), info["fbx_frame_range"]
    for o in new:
        bpy.data.objects.remove(o)

    # --- BVH: the take's frames.
    bvh = work / "take.bvh"
    bpy.context.view_layer.objects.active = arm
    assert bpy.ops.speech_gestures.export(filepath=str(bvh), format="BVH") == {"FINISHED"}
    header = [ln for ln in bvh.read_text().splitlines() if ln.startswith("Frames:")]
    assert header and int(header[0].split()[1]) == n, header
    before = set(bpy.data.objects)
    bpy.ops.import_anim.bvh(filepath=str(bvh), frame_start=1, update_scene_fps=False, update_scene_duration=False)
    new = [o for o in bpy.data.objects if o not in before]
    assert len(new) == 1 and new[0].type == "ARMATURE"
    r = new[0].animation_data.action.frame_range
    info["bvh_frames"] = int(round(r[1] - r[0])) + 1
    assert info["bvh_frames"] == n, info
    info["bvh_bones"] = len(new[0].data.bones)
    assert info["bvh_bones"] == len(arm.data.bones)
    bpy.data.objects.remove(new[0])
    info["sizes"] = {p.suffix: p.stat().st_size for p in (npz, fbx, bvh)}

    # --- the extension is appended when missing
    path = exp.export_take(bpy.context, arm, work / "noext", "npz")
    assert path.name == "noext.npz" and path.is_file()
    # the mannequin counts as its armature
    mannequin = next(c for c in arm.children if c.type == "MESH")
    assert exp.export_take(bpy.context, mannequin, work / "via_mesh.bvh", "BVH").is_file()

    # An artist deleted the keys of one frame: the NPZ still has one pose per frame, interpolated there.
    for fc in ext.operators.actions.action_fcurves(action, arm, ensure=False):
        fc.keyframe_points.remove(fc.keyframe_points[5])
    gap = load_motion(exp.export_take(bpy.context, arm, work / "gap.npz", "NPZ"))
    assert gap.poses.shape == (n, 55, 3)
    got = quat_to_matrix(aa_to_quat(gap.poses[:, 1:22].astype(np.float64)))
    info["gap_err"] = [float(np.abs(got[5] - want[5]).max()), float(np.abs(np.delete(got - want, 5, 0)).max())]
    # Midpoint slerp of the smooth test motion is off by ~amp * (2 pi f dt)^2 / 8 (< 0.05); holding would be ~0.2.
    assert info["gap_err"][0] < 5e-2 and info["gap_err"][1] < 1e-4, info["gap_err"]
    return info


def check_export_errors(work: Path) -> dict:
    fresh_scene()
    bpy.ops.speech_gestures.add_armature()
    arm = bpy.context.active_object
    exp = ext.operators.export
    info = {}
    # No take: the function raises, the operator is disabled (poll says why).
    try:
        exp.export_take(bpy.context, arm, work / "x.fbx", "FBX")
        raise AssertionError("exporting without a take did not fail")
    except InputError as err:
        info["no_take"] = str(err)
        assert "no generated take" in str(err)
    assert not bpy.ops.speech_gestures.export.poll()
    # Unwritable path: a folder below a plain file cannot exist (fails even for root).
    synthetic_take(arm, 1, 10)
    blocker = work / "blocker"
    blocker.write_text("x")
    bad = blocker / "sub" / "take.npz"
    try:
        ret = bpy.ops.speech_gestures.export(filepath=str(bad), format="NPZ")
        raise AssertionError(f"export to {bad} returned {ret}")
    except RuntimeError as err:  # background mode: an ERROR report raises, the operator CANCELLED
        info["unwritable"] = str(err).strip()
        assert "Cannot create the folder" in str(err), err
    assert not bad.exists()
    try:
        exp.export_take(bpy.context, arm, work / "x.abc", "ABC")
        raise AssertionError("unknown format accepted")
    except InputError as err:
        assert "Unknown export format" in str(err)
    return info


def check_panel_lists() -> dict:
    """The sidebar's list filters and computed highlights on real data (drawing needs a window)."""
    scene = fresh_scene()
    bpy.ops.speech_gestures.add_armature()
    arm = bpy.context.active_object
    assert bpy.types.VIEW3D_PT_speech_gestures.poll(bpy.context)
    assert bpy.types.VIEW3D_PT_speech_gestures_takes.poll(bpy.context)
    assert not bpy.types.VIEW3D_PT_speech_gestures_slots.poll(bpy.context), "slots shown without a take"
    bpy.data.actions.new("artist's own action")
    act, _q = synthetic_take(arm, 5, 60)
    sb = ext.panels.sidebar
    fake = types.SimpleNamespace(bitflag_filter_item=1 << 30, filter_name="")
    flags, _order = sb.SPEECH_GESTURES_UL_takes.filter_items(fake, bpy.context, bpy.data, "actions")
    shown = [a.name for a, f in zip(bpy.data.actions, flags) if f]
    assert shown == [act.name], shown
    ui = bpy.context.window_manager.speech_gestures_ui
    assert ui.take_index == bpy.data.actions.find(act.name)
    fc = sb._key_curve(act, arm)
    assert fc is not None and len(fc.keyframe_points) == 60
    flags, _ = sb.SPEECH_GESTURES_UL_slots.filter_items(fake, bpy.context, fc, "keyframe_points")
    rows = [i for i, f in enumerate(flags) if f]
    tags = _legacy()["operators.takes"].read_tags(act)
    assert len(rows) == tags["num_slots"] == 12, (len(rows), tags["num_slots"])
    assert rows[:3] == [0, 5, 10], rows[:3]  # 25 fps: a slot every 5 frames from the take's first key
    scene.frame_set(5 + 12)  # slot 2 (frames 15..19 relative 10..14)
    assert ui.slot_index == 10, ui.slot_index
    scene.frame_set(1)  # before the take
    assert ui.slot_index == -1
    assert bpy.types.VIEW3D_PT_speech_gestures_slots.poll(bpy.context)
    bpy.ops.speech_gestures.jump_to_slot(slot=3)
    assert scene.frame_current == 5 + 15
    return {"slot_rows": len(rows)}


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


class _SilentEngine:
    """Stands in for the engine client: takes the request, never answers, accepts the cancel."""

    def submit(self, cmd: str, **params) -> int:
        return 1

    def poll(self, rid: int) -> list:
        return []

    def cancel(self, rid: int) -> None:
        pass


def check_panel_draw() -> dict:
    """Every panel's draw code, in each state the sidebar can be in, against the real UILayout API."""
    sb = ext.panels.sidebar
    panels = [c for c in sb.classes if issubclass(c, bpy.types.Panel)]
    lists = [sb.SPEECH_GESTURES_UL_takes, sb.SPEECH_GESTURES_UL_slots]
    info = {}
    scene = fresh_scene()
    drawn = _draw_all(panels)
    assert ("operator", "speech_gestures.add_armature") in drawn, drawn
    info["no_armature"] = len(drawn)
    bpy.ops.speech_gestures.add_armature()
    arm = bpy.context.active_object
    drawn = _draw_all(panels)
    assert ("operator", "speech_gestures.add_armature") not in drawn
    assert any(kind == "operator" and "Generate" in str(text) for kind, text in drawn) or \
        ("operator", "speech_gestures.generate") in drawn, drawn
    info["armature"] = len(drawn)
    act, _q = synthetic_take(arm, 1, 30)
    scene.frame_set(7)
    drawn = _draw_all(panels)
    labels = [t for k, t in drawn if k == "label"]
    assert any(str(t).startswith("Slot 1 of") for t in labels), labels
    assert ("operator", "speech_gestures.reroll_slot") in drawn
    assert ("template_list", None) in drawn or any(k == "template_list" for k, _ in drawn)
    info["take"] = len(drawn)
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
    info["list_rows"] = len(rows)
    # A Generate in progress (a real job runner on an engine that never answers): the progress bar
    # instead of the button, from the public snapshot current_job().
    ec = _legacy()["operators.engine_client"]
    runner = ec.JobRunner(ec.EngineJob("generate", {}, "Generating 3 takes", lambda result: ""), _SilentEngine())
    runner.start()
    try:
        runner.fraction, runner.message = 0.4, "sampling tokens"
        assert ec.current_job() == ec.JobStatus("generate", "Generating 3 takes", 0.4, "sampling tokens")
        drawn = _draw_all([sb.VIEW3D_PT_speech_gestures_generate])
    finally:
        runner.cancel()
    assert drawn[0][0] == "progress" and "40%" in drawn[0][1], drawn
    assert ec.current_job() is None
    drawn = _draw_all([sb.VIEW3D_PT_speech_gestures_generate])
    assert drawn and drawn[-1][0] == "operator", drawn  # the Generate button is back
    # A transcript file path is shown as a path, not as a (red) Text search.
    scene.speech_gestures.transcript = "/some/file.TextGrid"
    drawn = _draw_all([sb.VIEW3D_PT_speech_gestures_source])
    assert ("prop", "transcript") in drawn and ("prop_search", "transcript") not in drawn, drawn
    # A playing take whose tags lost keys (edited by hand, or another version's): every panel and
    # list still draws and says so, the highlight is off, Jump refuses with a report, Delete works.
    tk = _legacy()["operators.takes"]
    damaged, _q = synthetic_take(arm, 1, 30)
    for key in ("num_slots", "generation"):
        del damaged[tk.TAG][key]
    drawn = _draw_all(panels)
    assert any("lacks Speech Gestures tags" in str(t) for k, t in drawn if k == "label"), drawn
    assert bpy.context.window_manager.speech_gestures_ui.slot_index == -1
    fake = types.SimpleNamespace(bitflag_filter_item=1 << 30, filter_name="")
    fc = sb._key_curve(damaged, arm)
    flags, _ = lists[1].filter_items(fake, bpy.context, fc, "keyframe_points")
    assert not any(flags), "slot rows for a take without a slot grid"
    lists[1].draw_item(fake, bpy.context, CheckedLayout([]), fc, fc.keyframe_points[0], 0, None, "", 0)
    try:
        bpy.ops.speech_gestures.jump_to_slot(slot=1)
        raise AssertionError("jump_to_slot on a take without num_slots must refuse")
    except RuntimeError as err:  # the operator's ERROR report
        assert "lack num_slots" in str(err), err
    name = damaged.name
    assert bpy.ops.speech_gestures.delete_take() == {"FINISHED"}
    assert name not in bpy.data.actions and tk.active_take(arm) is None
    return info


def _cli(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = ext.operators.cli_command.run_cli(argv)
    return rc, out.getvalue(), err.getvalue()


def check_cli_bad_args(work: Path) -> dict:
    info = {}
    rc, _out, err = _cli(["--blend", str(work / "missing.blend"), "--out", str(work / "o")])
    info["missing_blend"] = [rc, err.strip()]
    assert rc == 1 and "Blend file not found" in err and "missing.blend" in err, info
    rc, _out, err = _cli(["--blend", str(work / "missing.blend")])
    info["no_out"] = [rc, err.strip().splitlines()[-1]]
    assert rc == 2 and "--out" in err and "required" in err, info
    rc, _out, err = _cli(["--blend", "x.blend", "--out", "o", "--format", "obj"])
    assert rc == 2 and "invalid choice" in err, err
    rc, out, _err = _cli(["--help"])
    assert rc == 0 and "--candidates" in out
    return info


def _scene_blend(work: Path, name: str, src: StripSource | None, textgrid: str) -> Path:
    """A .blend in ``work`` with a transcript Text and an SMPL-X armature; with the sound strip of
    ``src`` at FPS (audio copied into ``work``), or without a sound strip when ``src`` is None."""
    work.mkdir(parents=True, exist_ok=True)
    if src is None:
        scene = fresh_scene()
    else:
        scene, _strip = src.open(FPS, work)
    text = bpy.data.texts.new("words.TextGrid")
    text.from_string(Path(textgrid).read_text(encoding="utf-8"))
    scene.speech_gestures.transcript = text.name
    bpy.ops.speech_gestures.add_armature()
    path = work / name
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def check_cli_errors(work: Path, textgrid: str) -> dict:
    """Errors from the file itself: no sound strip, unknown armature, out-of-range options."""
    blend = _scene_blend(work, "nosound.blend", None, textgrid)
    info = {}
    rc, _out, err = _cli(["--blend", str(blend), "--out", str(work / "o1")])
    info["no_strip"] = [rc, err.strip()]
    assert rc == 1 and "no sound strip" in err, info
    rc, _out, err = _cli(["--blend", str(blend), "--out", str(work / "o1"), "--armature", "Nobody"])
    assert rc == 1 and "No object named 'Nobody'" in err, err
    rc, _out, err = _cli(["--blend", str(blend), "--out", str(work / "o1"), "--candidates", "99"])
    assert rc == 1 and "--candidates 99 is out of range" in err, err
    rc, _out, err = _cli(["--blend", str(blend), "--out", str(work / "o1"), "--transcript", "missing.TextGrid"])
    assert rc == 1 and "Transcript file not found" in err, err
    assert not (work / "o1").exists() or not any((work / "o1").iterdir())
    return info


def check_cli_generate(work: Path, model: str, src: StripSource, textgrid: str) -> dict:
    work = work / f"cli_{src.label}"
    blend = _scene_blend(work, "talk.blend", src, textgrid)
    scene_name = bpy.context.scene.name  # the file's active scene: the command's default
    out = work / "cli_out"
    saved = work / "talk_takes.blend"
    t = time.perf_counter()
    rc, stdout, err = _cli(["--blend", str(blend), "--out", str(out), "--candidates", "2", "--seed", "3",
                            "--format", "npz", "--model", model, "--save", str(saved)])
    info = {"first_run_s": round(time.perf_counter() - t, 2)}
    assert rc == 0, f"rc {rc}\n{err}\n{stdout}"
    summary = json.loads(next(ln for ln in stdout.splitlines() if ln.startswith("SPEECH_GESTURES_CLI "))
                         .split(" ", 1)[1])
    files = sorted(p.name for p in out.iterdir())
    info["files"] = files
    assert files == ["SMPLX_take_1.npz", "SMPLX_take_2.npz"], files
    assert summary["scene"] == scene_name == bpy.context.scene.name, (summary["scene"], scene_name)
    sounds = [st for st in strip_collection(bpy.context.scene) if st.type == "SOUND"]
    assert len(sounds) == 1 and sounds[0].frame_final_start == src.first_frame, sounds
    n = sounds[0].frame_final_duration
    info["frames"] = [sounds[0].frame_final_start, sounds[0].frame_final_end - 1]
    for f in files:
        m = load_motion(out / f)
        assert m.poses.shape == (n, 55, 3) and m.fps == FPS, (f, m.poses.shape, m.fps)
        assert np.abs(m.poses[:, 1:22]).max() > 0  # the model moved the body
    assert saved.is_file() and summary["saved"] == str(saved)
    assert bpy.context.preferences.addons[MODULE].preferences.model_dir == "", "--model changed the preferences"
    # The saved file has the takes; a second run on it exports only the new generation's takes.
    out2 = work / "cli_out2"
    t = time.perf_counter()
    rc, stdout, err = _cli(["--blend", str(saved), "--out", str(out2), "--candidates", "1", "--armature", "SMPLX",
                            "--format", "bvh", "--model", model])
    info["second_run_s"] = round(time.perf_counter() - t, 2)
    assert rc == 0, f"rc {rc}\n{err}\n{stdout}"
    files2 = sorted(p.name for p in out2.iterdir())
    info["files2"] = files2
    assert len(files2) == 1 and files2[0].endswith(".bvh"), files2
    new = _legacy()["operators.takes"].generation_takes(bpy.data.objects["SMPLX"])
    assert len(new) == 1 and files2[0] == bpy.path.clean_name(new[0].name) + ".bvh", (files2, new)
    # Both takes of the first run survived the save (the unassigned one too), plus the new one.
    info["takes_in_file"] = len(_legacy()["operators.takes"].list_takes(bpy.data.objects["SMPLX"]))
    assert info["takes_in_file"] == 3, info
    return info


def check_unregister() -> dict:
    import addon_utils

    addon_utils.disable(MODULE, default_set=True)
    left = [n for n in ("VIEW3D_PT_speech_gestures", "SPEECH_GESTURES_UL_takes", "SPEECH_GESTURES_UL_slots")
            if hasattr(bpy.types, n)]
    if hasattr(bpy.types.WindowManager, "speech_gestures_ui"):
        left.append("WindowManager.speech_gestures_ui")
    if sys.modules[MODULE + ".operators.cli_command"]._handle is not None:
        left.append("cli command handle")
    left += [f"ops.{op}" for op in dir(bpy.ops.speech_gestures)]
    assert not left, f"left after disable: {left}"
    return {}


def main(zip_path: str, model: str, textgrid: str, work: str) -> int:
    work_dir = Path(work)
    work_dir.mkdir(parents=True, exist_ok=True)
    global MODULE, ext
    MODULE = _load_build_script().install_extension(zip_path)
    ext = importlib.import_module(MODULE)
    bind_core()
    facts = {"blender": bpy.app.version_string,
             "engine_python": choose_engine_python(bpy.context.preferences.addons[MODULE].preferences)}
    run_check(checks, "registration", check_registration)
    run_check(checks, "export_formats", check_export_formats, work_dir)
    run_check(checks, "export_errors", check_export_errors, work_dir)
    run_check(checks, "panel_lists", check_panel_lists)
    run_check(checks, "panel_draw", check_panel_draw)
    run_check(checks, "cli_bad_args", check_cli_bad_args, work_dir)
    run_check(checks, "cli_errors", check_cli_errors, work_dir, textgrid)
    for src in (FIXTURE, CREATED):
        run_check(checks, f"cli_generate[{src.label}]", check_cli_generate, work_dir, model, src, textgrid)
    _legacy()["operators.engine_client"].stop_client()
    run_check(checks, "unregister", check_unregister)
    emit_result({"facts": facts, "checks": checks})
    return report_failures(checks)


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.stderr.write(f"usage: {sys.argv[0]} ZIP MODEL_DIR TEXTGRID WORK_DIR\n")
        sys.exit(2)
    require_empty_user_folder("export_cli_check")
    import bpy  # after the user folder is checked: Blender reads it at start-up
    import numpy as np

    MODULE = ""
    ext = None
    exit_after(lambda: main(*sys.argv[1:]))


def _legacy() -> dict:
    """Old internal names on the restructured extension (check_common.legacy_modules)."""
    from check_common import MODULE, legacy_modules
    return legacy_modules(MODULE)

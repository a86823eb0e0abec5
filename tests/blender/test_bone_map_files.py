"""Saved bone maps and presets (issue 11): save a rig's map as JSON, load it on another rig with the
same bone names, apply a bundled preset; bad files are refused with the rig's map unchanged.

The saved map is tested on a rig whose bone names no detection knows (``jnt_00`` ...), mapped by
hand: only the loaded file can make its copy work, and the copy must then move exactly as the
original does.
"""

from __future__ import annotations

import json
from pathlib import Path

import bpy
import numpy as np

from blender_support import rig_snapshot, run_op
from test_rigs import SEED, generate_on, make_active, mixamo_armature, scene_with_strip


def _numbered_rig(ext):
    """A Mixamo-shaped rig with its bones renamed ``jnt_NN`` (no naming scheme), mapped by hand
    through the map's rows as the panel does; returns (armature, its map)."""
    arm, _ = mixamo_armature(ext, prefix="", name="Numbered")
    detected, _scheme = ext.map_detection.detect(arm)
    renamed = {b.name: f"jnt_{i:02d}" for i, b in enumerate(arm.data.bones)}
    for bone in list(arm.data.bones):
        bone.name = renamed[bone.name]
    make_active(arm)
    bpy.ops.object.mode_set(mode="EDIT")
    for i, eb in enumerate(arm.data.edit_bones):  # rolled bones, as a rigger leaves them
        eb.roll = 0.15 * (i % 7)
    bpy.ops.object.mode_set(mode="OBJECT")
    arm.pose.bones["jnt_01"].constraints.new("LIMIT_SCALE")  # the artist's; must stay
    ret, out = run_op(bpy.ops.speech_gestures.map_bones)
    assert ret == {"CANCELLED"} and "left_shoulder" in out, out  # nothing recognised
    mapping = {j: renamed[b] for j, b in detected.items()}
    for row in arm.data.speech_gestures.joints:
        row.bone = mapping.get(row.joint, "")
    assert ext.map_storage.stored_map(arm) == mapping
    return arm, mapping


def _copy(arm, name: str):
    """A second character with the same bones (its own armature data), elsewhere in the scene, no map."""
    copy = arm.copy()
    copy.data = arm.data.copy()
    copy.name = name
    copy.location.x += 2.0
    bpy.context.scene.collection.objects.link(copy)
    copy.data.speech_gestures.joints.clear()
    copy.data.speech_gestures.scheme = ""
    return copy


def _pose_matrices(arm, names, frames) -> np.ndarray:
    """(F, B, 4, 4) evaluated armature-space pose matrices of ``names``."""
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        out.append([np.array(arm.pose.bones[n].matrix) for n in names])
    return np.array(out)


def test_saved_bone_map_on_a_copy_moves_the_same(ext, tmp_path: Path) -> None:
    scene_with_strip(tmp_path)
    arm, mapping = _numbered_rig(ext)
    path = tmp_path / "numbered_map.json"
    ret, out = run_op(bpy.ops.speech_gestures.save_bone_map, filepath=str(path))
    assert ret == {"FINISHED"}, out
    doc = json.loads(path.read_text())
    assert doc["format"] == "speech_gestures.bone_map" and doc["version"] == 1 and doc["scheme"] == "Manual"
    assert doc["joints"] == mapping and doc["armature"] == "Numbered"

    copy = _copy(arm, "Stunt Double")
    make_active(copy)
    ret, out = run_op(bpy.ops.speech_gestures.load_bone_map, filepath=str(path))
    assert ret == {"FINISHED"} and "Warning:" not in out, out
    assert ext.map_storage.stored_map(copy) == mapping and copy.data.speech_gestures.scheme == "Manual"

    rig = rig_snapshot(copy)
    take_a, tags_a, _ = generate_on(ext, arm, tmp_path)
    take_b, tags_b, _ = generate_on(ext, copy, tmp_path)
    assert (tags_a.seed, tags_b.seed) == (SEED, SEED)
    names = sorted(set(mapping.values()))
    frames = tags_a.frame_start + np.arange(0, tags_a.num_frames, 6)
    a, b = _pose_matrices(arm, names, frames), _pose_matrices(copy, names, frames)
    assert np.abs(a - np.eye(4)).max() > 0.05  # the take moves the rig: the comparison means something
    np.testing.assert_allclose(b, a, atol=1e-4)  # float32 keys; translations in centimetres
    # Rest pose, rolls and constraints of the rig are its own, also after its take is deleted.
    assert rig_snapshot(copy) == rig
    make_active(copy)
    assert run_op(bpy.ops.speech_gestures.delete_take)[0] == {"FINISHED"}
    assert rig_snapshot(copy) == rig and copy.animation_data.action is None


def test_a_map_with_bones_the_rig_lacks_is_reported(ext, tmp_path: Path) -> None:
    scene_with_strip(tmp_path)
    arm, mapping = _numbered_rig(ext)
    good = tmp_path / "map.json"
    assert run_op(bpy.ops.speech_gestures.save_bone_map, filepath=str(good))[0] == {"FINISHED"}
    doc = json.loads(good.read_text())
    doc["joints"]["left_wrist"] = "Hand_from_another_rig"
    odd = tmp_path / "other_rig.json"
    odd.write_text(json.dumps(doc))
    copy = _copy(arm, "Copy")
    make_active(copy)
    ret, out = run_op(bpy.ops.speech_gestures.load_bone_map, filepath=str(odd))
    assert ret == {"FINISHED"} and out.startswith("Warning:") and "bones not found: Hand_from_another_rig" in out, out
    stored = ext.map_storage.stored_map(copy)
    assert "left_wrist" not in stored and stored["left_elbow"] == mapping["left_elbow"]

    # Missing, damaged and foreign files: an ERROR saying what is wrong, the stored map unchanged.
    (tmp_path / "damaged.json").write_text(good.read_text()[:40])
    (tmp_path / "foreign.json").write_text(json.dumps({"bones": {"head": "jnt_05"}}))
    for name, message in (("nope.json", "does not exist"), ("damaged.json", "damaged: not valid JSON"),
                          ("foreign.json", "not a Speech Gestures bone map")):
        ret, out = run_op(bpy.ops.speech_gestures.load_bone_map, filepath=str(tmp_path / name))
        assert ret == {"CANCELLED"} and message in out, (name, out)
        assert ext.map_storage.stored_map(copy) == stored, name
    # Saving where no file can go: an ERROR, no file.
    ret, out = run_op(bpy.ops.speech_gestures.save_bone_map, filepath=str(tmp_path / "missing" / "map.json"))
    assert ret == {"CANCELLED"} and "does not exist" in out, out


def test_presets(ext, tmp_path: Path) -> None:
    """A preset maps by a scheme's standard names (behind the rig's prefix) as detection does, and
    reports what the rig lacks; a preset for other names changes nothing; the panel lists them."""
    from test_sidebar import _draw_all

    scene_with_strip(tmp_path)
    shipped = sorted(p.stem for p in (ext.root / "core" / "rig" / "bone_map_presets").glob("*.json"))
    assert shipped == sorted(ext.bone_map_file.presets()) and {"mixamo", "smplx", "rigify", "unity"} <= set(shipped)
    arm, _ = mixamo_armature(ext, prefix="mixamorig1:", name="Hero")
    detected, _ = ext.map_detection.detect(arm)
    arm.data.bones["mixamorig1:LeftHandPinky3"].name = "Pinky_tip_custom"
    make_active(arm)
    ret, out = run_op(bpy.ops.speech_gestures.apply_bone_map_preset, preset="mixamo")
    assert ret == {"FINISHED"} and "bones not found: mixamorig1:LeftHandPinky3" in out, out
    detected.pop("left_pinky3")
    assert ext.map_storage.stored_map(arm) == detected and arm.data.speech_gestures.scheme == "Humanoid"
    ret, out = run_op(bpy.ops.speech_gestures.apply_bone_map_preset, preset="unreal_ue4")
    assert ret == {"CANCELLED"} and "None of the bones" in out, out
    assert ext.map_storage.stored_map(arm) == detected

    drawn = _draw_all([ext.sidebar.VIEW3D_PT_speech_gestures_rig])
    assert ("operator_menu_enum", "Apply Preset") in drawn, drawn
    assert {("operator", "Load"), ("operator", "Save")} <= set(drawn), drawn

    # The SMPL-X preset on an SMPL-X armature: the exact (not retargeted) path.
    assert bpy.ops.speech_gestures.add_armature(name="SMPLX") == {"FINISHED"}
    smplx = bpy.context.active_object
    ret, out = run_op(bpy.ops.speech_gestures.apply_bone_map_preset, preset="smplx")
    assert ret == {"FINISHED"} and "Warning:" not in out, out
    assert smplx.data.speech_gestures.scheme == "SMPL-X" and not ext.target.rig_target(smplx).retargeted


def test_file_browser_from_the_ui(ext, tmp_path: Path) -> None:
    """From the UI both open Blender's file browser (ExportHelper / ImportHelper) on .json files;
    Save suggests a name after the armature, beside the .blend. Headless Blender has no file
    browser (INVOKE_DEFAULT runs execute), so Save's invoke runs with a window manager that records
    the browser it would open."""
    import types

    from bpy_extras.io_utils import ExportHelper, ImportHelper

    ops = ext.map_operators
    save, load = ops.SPEECH_GESTURES_OT_save_bone_map, ops.SPEECH_GESTURES_OT_load_bone_map
    assert issubclass(save, ExportHelper) and issubclass(load, ImportHelper)
    for op in (bpy.ops.speech_gestures.save_bone_map, bpy.ops.speech_gestures.load_bone_map):
        props = op.get_rna_type().properties
        assert props["filter_glob"].default == "*.json" and "filepath" in props
    assert save.filename_ext == load.filename_ext == ".json"
    scene_with_strip(tmp_path)
    arm, _ = mixamo_armature(ext, name="Hero Rig")
    opened: list = []
    context = types.SimpleNamespace(active_object=arm, blend_data=bpy.data,
                                    window_manager=types.SimpleNamespace(fileselect_add=opened.append))
    op = types.SimpleNamespace(filepath="", filename_ext=".json")
    assert save.invoke(op, context, None) == {"RUNNING_MODAL"} and opened == [op]
    assert Path(op.filepath) == tmp_path / "Hero_Rig_bone_map.json"

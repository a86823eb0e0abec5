"""Linked and library-override rigs, and the artist's rig data left alone (issue 11).

The character is written to its own .blend (``bpy.data.libraries.write``): an SMPL-X armature with
its mannequin, a constraint, and the artist's own action keying the legs; the shot file links its
collection and makes a library override (``override_hierarchy_create``, what Object > Library
Override > Make does). Generate, reroll, export, save and reload, reroll again and delete must work on
the override as on a local rig, while the linked library data (object, armature, action) stays as the
library has it, and the rig's rest pose, rolls, constraints and modifiers never change.
"""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
import pytest

from blender_support import FIXTURE, TEXTGRID, artist_keys, rig_snapshot, run_op
from test_rigs import SEED, engine_take, make_active, mixamo_armature

CHARACTER = "Character"


def _smplx_hero(ext):
    """Our SMPL-X armature ``Hero`` with its mannequin."""
    assert bpy.ops.speech_gestures.add_armature(name="Hero") == {"FINISHED"}
    arm = bpy.context.active_object
    assert any(c.type == "MESH" for c in arm.children)
    return arm, "root", [f"{s}_knee" for s in ("left", "right")]


def _mixamo_hero(ext):
    """A Mixamo-named armature ``Hero`` (no stored bone map: detected in the shot file)."""
    arm, _ = mixamo_armature(ext, name="Hero")
    return arm, "mixamorig:Hips", ["mixamorig:LeftLeg", "mixamorig:RightLeg"]


def character_library(ext, tmp_path: Path, make_rig=_smplx_hero) -> Path:
    """The shot's scene with its sound strip, and ``character.blend`` beside it holding the
    collection ``Character``: the armature ``Hero`` ``make_rig`` builds, a constraint, the artist's
    action keying its legs."""
    scene, strip = FIXTURE.open(25, tmp_path)
    audio = Path(bpy.path.abspath(strip.sound.filepath))
    audio.with_suffix(".TextGrid").write_bytes(TEXTGRID.read_bytes())
    coll = bpy.data.collections.new(CHARACTER)
    scene.collection.children.link(coll)
    layer_coll = bpy.context.view_layer.layer_collection.children[CHARACTER]
    bpy.context.view_layer.active_layer_collection = layer_coll
    arm, root, legs = make_rig(ext)
    for obj in [arm, *arm.children]:
        if coll not in obj.users_collection:
            coll.objects.link(obj)
            scene.collection.objects.unlink(obj)
    limit = arm.pose.bones[root].constraints.new("LIMIT_ROTATION")  # no limit ticked: changes nothing
    limit.name = "Artist's limit"
    for f, angle in ((1, 0.0), (40, 0.4), (80, 0.0)):
        for name in legs:
            arm.pose.bones[name].rotation_mode = "QUATERNION"
            arm.pose.bones[name].rotation_quaternion = (np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0)
            arm.pose.bones[name].keyframe_insert("rotation_quaternion", frame=f)
    arm.animation_data.action.name = "Idle legs"
    path = tmp_path / "character.blend"
    bpy.data.libraries.write(str(path), {coll}, fake_user=True)
    # The shot file has the character only through the library from here on.
    blocks = [(bpy.data.objects, o) for o in coll.all_objects]
    blocks += [(bpy.data.armatures, arm.data), (bpy.data.actions, arm.animation_data.action)]
    blocks += [(bpy.data.meshes, o.data) for o in coll.all_objects if o.type == "MESH"]
    for owner, block in blocks:
        owner.remove(block)
    bpy.data.collections.remove(coll)
    assert "Hero" not in bpy.data.objects and not bpy.data.actions
    return path


def link_character(path: Path):
    with bpy.data.libraries.load(str(path), link=True) as (_src, dst):
        dst.collections = [CHARACTER]
    coll = dst.collections[0]
    bpy.context.scene.collection.children.link(coll)
    return coll


def _override(coll, editable: bool = True):
    scene, view_layer = bpy.context.scene, bpy.context.view_layer
    override = coll.override_hierarchy_create(scene, view_layer, do_fully_editable=editable)
    assert override.library is None and override in list(scene.collection.children)
    arm = next(o for o in override.all_objects if o.type == "ARMATURE")
    assert arm.library is None and arm.override_library is not None, (arm, arm.library)
    return arm


def _library_state(ext, arm) -> dict:
    """What the library holds for the character, read from the linked data the override refers to."""
    ref = arm.override_library.reference
    action = ref.animation_data.action
    return {"ref_anim": (ref.animation_data.action.name, len(ref.animation_data.nla_tracks)),
            "pose": {pb.name: (pb.rotation_mode, tuple(pb.rotation_quaternion)) for pb in ref.pose.bones},
            "map_rows": len(ref.data.speech_gestures.joints),
            "action": (action.library is not None, action.use_fake_user, artist_keys(ref)),
            "rig": rig_snapshot(ref)}


def test_override_generates_rerolls_and_exports_like_a_local_rig(ext, tmp_path: Path) -> None:
    path = character_library(ext, tmp_path)
    library_bytes = path.read_bytes()
    arm = _override(link_character(path))
    walk = arm.animation_data.action
    assert walk.library is not None  # the artist's action comes from the library
    library = _library_state(ext, arm)
    rig = rig_snapshot(arm)
    make_active(arm)

    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=SEED)
    assert ret == {"FINISHED"}, out
    take = arm.animation_data.action
    assert ext.store.is_take(take) and take.library is None and take.override_library is None
    assert ext.layers.base_action(arm) == walk  # layered over the linked action, which is not copied
    tags = ext.store.TakeTags.read(take)
    # The take's keys are the engine's SMPL-X take, as on a local SMPL-X armature.
    keyed = [ext.skeleton.BODY_JOINT_NAMES[i] for i in range(21) if ext.skeleton.BODY_JOINT_NAMES[i] in tags.joints]
    _frames, got = ext.actions.read_bone_quaternions(take, arm, keyed)
    ref = engine_take(ext, tags, tmp_path)[:, [ext.skeleton.BODY_JOINT_NAMES.index(j) for j in keyed]]
    np.testing.assert_allclose(np.abs((got * ref).sum(-1)), 1.0, atol=1e-5)

    bpy.context.scene.frame_set(ext.store.slot_frame_range(tags, 8)[0])
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)
    assert ret == {"FINISHED"}, out
    npz = ext.export.export_take(bpy.context, arm, tmp_path / "take.npz", "NPZ")
    with np.load(npz) as data:
        assert data["poses"].shape == (tags.num_frames, 165) and np.abs(data["poses"][:, 3:66]).max() > 0.05
    fbx = ext.export.export_take(bpy.context, arm, tmp_path / "take.fbx", "FBX")
    assert fbx.stat().st_size > 10_000 and arm.animation_data.action == take

    # Saved and reloaded, the override still plays its take over the linked action; reroll again.
    shot = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(shot))
    # The batch command on the shot file picks the override, not the linked object it stands in for
    # (both are in the scene: override_hierarchy_create leaves the linked collection there).
    assert {o.library is None for o in bpy.context.scene.objects if o.name == "Hero"} == {True, False}
    assert ext.batch_command.run_cli(["--blend", str(shot), "--out", str(tmp_path / "batch"), "--candidates", "1",
                                    "--format", "npz"]) == 0
    assert len(list((tmp_path / "batch").glob("*.npz"))) == 1
    bpy.ops.wm.open_mainfile(filepath=str(shot))
    arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE" and o.library is None)
    assert arm.override_library is not None and ext.store.is_take(arm.animation_data.action)
    assert ext.layers.base_action(arm).library is not None
    make_active(arm)
    bpy.context.scene.frame_set(ext.store.slot_frame_range(tags, 12)[0])
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)
    assert ret == {"FINISHED"}, out
    assert ext.store.TakeTags.read(arm.animation_data.action).rerolls == 2  # the first survived the reload

    # Deleting the takes puts the linked action back; the library data and the rig are as they were.
    while ext.store.list_takes(arm):
        ret, out = run_op(bpy.ops.speech_gestures.delete_take)
        assert ret == {"FINISHED"}, out
    assert arm.animation_data.action.name == "Idle legs" and arm.animation_data.action.library is not None
    assert len(arm.animation_data.nla_tracks) == 0
    assert _library_state(ext, arm) == library
    assert rig_snapshot(arm) == rig
    assert path.read_bytes() == library_bytes


def test_linked_rig_without_override_is_refused(ext, tmp_path: Path) -> None:
    from test_sidebar import _draw_all

    path = character_library(ext, tmp_path)
    coll = link_character(path)
    arm = coll.all_objects["Hero"]
    assert arm.library is not None and arm.override_library is None
    make_active(arm)
    actions_before = set(bpy.data.actions)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    assert ret == {"CANCELLED"} and "is linked from character.blend" in out, out
    assert "Object > Library Override > Make" in out, out
    assert set(bpy.data.actions) == actions_before and len(arm.animation_data.nla_tracks) == 0
    assert arm.animation_data.action.name == "Idle legs"
    # Its bone map lives in the library too: editing it here is refused, saving it works.
    ret, out = run_op(bpy.ops.speech_gestures.apply_bone_map_preset, preset="smplx")
    assert ret == {"CANCELLED"} and "linked from character.blend" in out, out
    assert len(arm.data.speech_gestures.joints) == 0
    ret, out = run_op(bpy.ops.speech_gestures.save_bone_map, filepath=str(tmp_path / "hero.json"))
    assert ret == {"FINISHED"} and (tmp_path / "hero.json").is_file(), out
    drawn = _draw_all([ext.sidebar.VIEW3D_PT_speech_gestures_rig])
    assert ("label", "Bones linked from another file:") in drawn and ("operator", "Save") in drawn, drawn
    assert ("operator_menu_enum", "Apply Preset") not in drawn and ("operator", "Load") not in drawn, drawn


@pytest.mark.parametrize("how", ["system override", "made editable"])
def test_system_override_needs_making_editable(ext, tmp_path: Path, how: str) -> None:
    """An override the UI does not let the artist edit is refused until made editable (Object >
    Library Override > Make on it, as the message says)."""
    arm = _override(link_character(character_library(ext, tmp_path)), editable=False)
    assert arm.override_library.is_system_override
    make_active(arm)
    if how == "made editable":
        assert bpy.ops.object.make_override_library() == {"FINISHED"}
        assert not arm.override_library.is_system_override
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1)
    if how == "system override":
        assert ret == {"CANCELLED"} and "not editable" in out and "Library Override > Make" in out, out
        assert not any(ext.store.is_take(a) for a in bpy.data.actions)
    else:
        assert ret == {"FINISHED"}, out


def test_override_of_a_rig_mapped_by_detection(ext, tmp_path: Path) -> None:
    """A Mixamo-named character without a stored map: the map is detected on the override each time
    and never written into the linked armature data; generate and reroll work."""
    arm = _override(link_character(character_library(ext, tmp_path, _mixamo_hero)))
    assert arm.data.library is not None and len(arm.data.speech_gestures.joints) == 0
    rig = rig_snapshot(arm)
    make_active(arm)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=SEED)
    assert ret == {"FINISHED"}, out
    take = arm.animation_data.action
    assert ext.store.is_take(take) and ext.target.rig_target(arm).retargeted
    fcurves = ext.actions.action_fcurves(take, arm, ensure=False)
    assert fcurves.find(ext.actions.bone_data_path("mixamorig:LeftForeArm"), index=0) is not None
    bpy.context.scene.frame_set(ext.store.slot_frame_range(ext.store.TakeTags.read(take), 5)[0])
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)
    assert ret == {"FINISHED"}, out
    assert len(arm.data.speech_gestures.joints) == 0  # nothing stored on the linked armature
    # Weight shifts find the pelvis in the detected map too (it is not stored on a linked rig).
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=SEED, weight_shift=True)
    assert ret == {"FINISHED"}, out
    shifted = arm.animation_data.action
    assert ext.store.TakeTags.read(shifted).weight_shift
    assert ext.actions.action_fcurves(shifted, arm, ensure=False).find(
        ext.actions.bone_data_path("mixamorig:Hips"), index=0) is not None
    assert len(arm.data.speech_gestures.joints) == 0
    ret, out = run_op(bpy.ops.speech_gestures.map_bones)
    assert ret == {"CANCELLED"} and "linked from character.blend" in out and "Map the bones in" in out, out
    assert rig_snapshot(arm) == rig
    # The batch command with the override named (a linked object of the same name is in the scene).
    shot = tmp_path / "shot.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(shot))
    assert ext.batch_command.run_cli(["--blend", str(shot), "--out", str(tmp_path / "batch"), "--armature", "Hero",
                                    "--candidates", "1", "--format", "npz"]) == 0
    assert len(list((tmp_path / "batch").glob("*.npz"))) == 1

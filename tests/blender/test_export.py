"""Export of a take (FBX / BVH / NPZ), each format written and read back: FBX and BVH with
Blender's own importers, NPZ with core.motion.clip.load_motion, compared with the take's SMPL-X
rotations on a rig that needs a rest correction. No engine: the take is synthetic."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
import pytest

from blender_support import clear_scene, synthetic_take

FPS = 25


def rolled_armature(ext):
    """An SMPL-X armature whose body bones are rolled, so the rest correction is not the identity."""
    arm = ext.armature.build_smplx_armature(bpy.context, "Rolled")
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for i, joint in enumerate(ext.skeleton.BODY_JOINT_NAMES):
        arm.data.edit_bones[joint].roll = 0.3 + 0.1 * i
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm


def test_export_formats(ext, tmp_path: Path, record_property) -> None:
    load_motion, exp = ext.clip.load_motion, ext.export
    aa_to_quat, quat_to_matrix = ext.rotations.aa_to_quat, ext.rotations.quat_to_matrix
    body = ext.skeleton.BODY_JOINT_NAMES
    scene = clear_scene(FPS)
    arm = rolled_armature(ext)
    corr = ext.armature.rest_correction(arm, body)
    assert not np.allclose(corr, [1, 0, 0, 0], atol=1e-3), "the rolled rig should need a rest correction"
    first, n = 11, 40
    action, q = synthetic_take(ext, arm, first, n, fps=FPS)
    bpy.context.view_layer.objects.active = arm
    frame_range_before = (scene.frame_start, scene.frame_end, scene.frame_current)

    # --- NPZ: SMPL-X local rotations = the keys with the rest correction undone.
    npz = tmp_path / "take.npz"
    assert bpy.ops.speech_gestures.export(filepath=str(npz), format="NPZ") == {"FINISHED"}
    motion = load_motion(npz)
    assert motion.poses.shape == (n, 55, 3), motion.poses.shape
    assert motion.fps == FPS, motion.fps
    got = quat_to_matrix(aa_to_quat(motion.poses[:, 1:22].astype(np.float64)))
    want = quat_to_matrix(q)
    err_vs_source = float(np.abs(got - want).max())
    names = [b.name for b in (ext.armature.find_smplx_bones(arm)[j] for j in body)]
    _frames, keys = ext.actions.read_bone_quaternions(action, arm, names)
    from_keys = quat_to_matrix(ext.armature.bone_to_smplx_quats(arm, names, keys))
    err_vs_keys = float(np.abs(got - from_keys).max())
    assert err_vs_keys < 1e-4 and err_vs_source < 1e-4, (err_vs_keys, err_vs_source)
    assert np.all(motion.poses[:, 0] == 0) and np.all(motion.poses[:, 22:] == 0)
    # The raw keys are *not* the SMPL-X rotations on this rig: the correction did something.
    assert float(np.abs(quat_to_matrix(keys) - want).max()) > 1e-2

    # --- FBX: armature + mannequin, every bone (root + 55 SMPL-X joints, no leaf bones), baked over the take only.
    fbx = tmp_path / "take.fbx"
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
    assert len(imported.data.bones) == len(arm.data.bones) == 56, (len(imported.data.bones), len(arm.data.bones))
    act = imported.animation_data.action
    fbx_range = [float(v) for v in act.frame_range]
    assert tuple(round(v) for v in act.frame_range) == (first, first + n - 1), fbx_range
    assert fbx_range == [float(first), float(first + n - 1)], fbx_range
    for o in new:
        bpy.data.objects.remove(o)

    # --- BVH: the take's frames.
    bvh = tmp_path / "take.bvh"
    bpy.context.view_layer.objects.active = arm
    assert bpy.ops.speech_gestures.export(filepath=str(bvh), format="BVH") == {"FINISHED"}
    header = [ln for ln in bvh.read_text().splitlines() if ln.startswith("Frames:")]
    assert header and int(header[0].split()[1]) == n, header
    before = set(bpy.data.objects)
    bpy.ops.import_anim.bvh(filepath=str(bvh), frame_start=1, update_scene_fps=False, update_scene_duration=False)
    new = [o for o in bpy.data.objects if o not in before]
    assert len(new) == 1 and new[0].type == "ARMATURE"
    r = new[0].animation_data.action.frame_range
    bvh_frames = int(round(r[1] - r[0])) + 1
    assert bvh_frames == n, bvh_frames
    assert len(new[0].data.bones) == len(arm.data.bones)
    bpy.data.objects.remove(new[0])
    record_property("sizes", {p.suffix: p.stat().st_size for p in (npz, fbx, bvh)})

    # --- the extension is appended when missing
    path = exp.export_take(bpy.context, arm, tmp_path / "noext", "npz")
    assert path.name == "noext.npz" and path.is_file()
    # the mannequin counts as its armature
    mannequin = next(c for c in arm.children if c.type == "MESH")
    assert exp.export_take(bpy.context, mannequin, tmp_path / "via_mesh.bvh", "BVH").is_file()

    # An artist deleted the keys of one frame: the NPZ still has one pose per frame, interpolated there.
    for fc in ext.actions.action_fcurves(action, arm, ensure=False):
        fc.keyframe_points.remove(fc.keyframe_points[5])
    gap = load_motion(exp.export_take(bpy.context, arm, tmp_path / "gap.npz", "NPZ"))
    assert gap.poses.shape == (n, 55, 3)
    got = quat_to_matrix(aa_to_quat(gap.poses[:, 1:22].astype(np.float64)))
    gap_err = [float(np.abs(got[5] - want[5]).max()), float(np.abs(np.delete(got - want, 5, 0)).max())]
    # Midpoint slerp of the smooth test motion is off by ~amp * (2 pi f dt)^2 / 8 (< 0.05); holding would be ~0.2.
    assert gap_err[0] < 5e-2 and gap_err[1] < 1e-4, gap_err


def test_export_errors(ext, tmp_path: Path) -> None:
    exp, InputError = ext.export, ext.errors.InputError
    clear_scene(FPS)
    bpy.ops.speech_gestures.add_armature()
    arm = bpy.context.active_object
    # No take: the function raises, the operator is disabled (poll says why).
    with pytest.raises(InputError, match="no generated take"):
        exp.export_take(bpy.context, arm, tmp_path / "x.fbx", "FBX")
    assert not bpy.ops.speech_gestures.export.poll()
    # Unwritable path: a folder below a plain file cannot exist (fails even for root).
    synthetic_take(ext, arm, 1, 10, fps=FPS)
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    bad = blocker / "sub" / "take.npz"
    # Background mode: an ERROR report raises, the operator CANCELLED.
    with pytest.raises(RuntimeError, match="Cannot create the folder"):
        bpy.ops.speech_gestures.export(filepath=str(bad), format="NPZ")
    assert not bad.exists()
    with pytest.raises(InputError, match="Unknown export format"):
        exp.export_take(bpy.context, arm, tmp_path / "x.abc", "ABC")

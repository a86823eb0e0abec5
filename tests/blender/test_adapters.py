"""The Blender adapters (sound strips, actions, rigs) of the installed extension, in real Blender.

Every test starts from an empty file (``read_homefile(use_empty=True)``: the preferences, and so
the enabled extension, stay). Sound strips made here need Audaspace: on Blender 4.2's PyPI wheel
those tests are skipped, saying so (tests/blender/test_generate.py covers 4.2 with strips read
from a file).
"""

from __future__ import annotations

import math
import struct

import bpy
import numpy as np
import pytest

from blender_support import skip_without_audaspace

RX90 = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float64)  # +90 deg about X: y-up -> z-up


@pytest.fixture
def wav(shared_data) -> str:
    return str(shared_data / "beat2" / "2_scott_0_1_1.wav")


def fresh_scene(fps: int = 24):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = fps
    scene.render.fps_base = 1.0
    return scene


def wav_seconds(path: str) -> float:
    """Duration of a RIFF wav from its header (the stdlib ``wave`` refuses float wavs)."""
    data = open(path, "rb").read()
    pos, rate, block, size = 12, 0, 0, 0
    while pos + 8 <= len(data):
        chunk, length = data[pos:pos + 4], struct.unpack("<I", data[pos + 4:pos + 8])[0]
        if chunk == b"fmt ":
            rate, block = struct.unpack("<I", data[pos + 12:pos + 16])[0], struct.unpack("<H", data[pos + 20:pos + 22])[0]
        elif chunk == b"data":
            size = length
        pos += 8 + length + (length & 1)
    return size / block / rate


# ---------------------------------------------------------------- sequencer

def add_sound(sequencer, scene, name: str, path: str, channel: int, start: int):
    try:
        return sequencer.top_level_strips(scene).new_sound(name, path, channel, start)
    except RuntimeError as err:
        skip_without_audaspace(err, "the adapters' frame arithmetic ran on an image strip (test_sequencer_api)")


def test_sequencer_api(ext, record_property) -> None:
    sequencer, errors = ext.sequencer, ext.errors
    scene = fresh_scene()
    ed = scene.sequence_editor_create()
    record_property("sequencer_collections", sorted(a for a in ("strips", "strips_all", "sequences", "sequences_all")
                                                    if hasattr(ed, a)))
    assert sequencer.scene_strips(scene) == []
    scene.render.fps, scene.render.fps_base = 30, 1.001
    assert abs(sequencer.scene_fps(scene) - 30 / 1.001) < 1e-5  # fps_base is a float32
    # A content strip with real trims (image sequence of 100 frames): the frame arithmetic,
    # checked on every build, with or without audio.
    img = bpy.data.images.new("px", 4, 4)
    img.filepath_raw = bpy.app.tempdir + "px.png"
    img.file_format = "PNG"
    img.save()
    strip = sequencer.top_level_strips(scene).new_image("img", img.filepath_raw, 2, 37)
    for _ in range(99):
        strip.elements.append("px.png")
    strip.frame_offset_start, strip.frame_offset_end = 10, 20
    first, end, t0, t1 = sequencer.strip_times(strip, 25.0)
    assert (first, end) == (47, 117), (first, end)
    assert (strip.frame_final_start, strip.frame_final_end) == (37 + 10, 37 + 100 - 20)
    assert abs(t0 - 10 / 25) < 1e-9 and abs(t1 - 80 / 25) < 1e-9, (t0, t1)
    assert [s.name for s in sequencer.scene_strips(scene)] == ["img"]
    with pytest.raises(errors.InputError, match="no sound strip"):
        sequencer.find_sound_strip(scene)


def mixdown_lag(scene, r, wav: str) -> float:
    """Where in the file Blender's own mixdown of the visible range starts (seconds), by matching."""
    import aud

    scene.frame_start, scene.frame_end = r.frame_start, r.frame_start + int(2 * r.fps)
    path = bpy.app.tempdir + "mix.wav"
    bpy.ops.sound.mixdown(filepath=path, container="WAV", codec="PCM", format="F32", mixrate=16000)
    mix = aud.Sound(path).data()[:, 0]
    src = aud.Sound(wav).resample(16000, False).data()[:, 0]
    n = 16000  # match one second
    lags = np.arange(max(0, int((r.sound_start - 0.5) * 16000)), int((r.sound_start + 0.5) * 16000), 8)
    err = [np.abs(mix[:n] - src[lag:lag + n]).mean() for lag in lags]
    return float(lags[int(np.argmin(err))] / 16000)


@pytest.mark.parametrize("fps", [24, 25])
def test_strip_range(ext, wav: str, fps: int, record_property) -> None:
    sequencer = ext.sequencer
    scene = fresh_scene(fps)  # fps before adding: a strip's length in frames is fixed when added
    strip = add_sound(sequencer, scene, "speech", wav, 1, 37)
    seconds = wav_seconds(wav)
    assert abs(strip.frame_duration - seconds * fps) <= 1.0, (strip.frame_duration, seconds * fps)
    strip.frame_offset_start, strip.frame_offset_end = 10, 20
    r = sequencer.strip_range(scene, sequencer.find_sound_strip(scene))
    n = strip.frame_duration
    assert (r.frame_start, r.frame_end) == (47, 37 + n - 20), (r.frame_start, r.frame_end)
    assert r.num_frames == n - 30 and r.fps == float(fps)
    assert abs(r.sound_start - 10 / fps) < 1e-9 and abs(r.sound_end - (n - 20) / fps) < 1e-9, r
    assert r.filepath == wav
    assert abs(r.frame_to_sound_time(r.frame_end) - r.sound_end) < 1e-9
    if fps == 25:
        assert (r.frame_start, r.sound_start) == (47, 0.4)
    if hasattr(strip, "sound_offset"):  # 4.3+: positive offset delays the sound
        strip.sound_offset = 0.3
        r2 = sequencer.strip_range(scene, strip)
        assert abs(r2.sound_start - (10 / fps - 0.3)) < 1e-6 and abs(r2.sound_end - ((n - 20) / fps - 0.3)) < 1e-6
        lag = mixdown_lag(scene, r2, wav)
        record_property("mixdown_lag_s", lag)
        assert abs(lag - r2.sound_start) < 0.01, (lag, r2.sound_start)


def test_find_sound_strip(ext, wav: str) -> None:
    sequencer, errors = ext.sequencer, ext.errors
    scene = fresh_scene(25)
    a = add_sound(sequencer, scene, "alpha", wav, 1, 1)
    assert sequencer.find_sound_strip(scene) == a  # the only one
    b = add_sound(sequencer, scene, "beta", wav, 2, 100)
    a.select = b.select = False
    with pytest.raises(errors.InputError) as err:  # two unselected strips
        sequencer.find_sound_strip(scene)
    assert "'alpha'" in str(err.value) and "'beta'" in str(err.value), str(err.value)
    b.select = True
    assert sequencer.find_sound_strip(scene) == b
    assert sequencer.find_sound_strip(scene, "alpha") == a
    with pytest.raises(errors.InputError) as err:  # unknown name
        sequencer.find_sound_strip(scene, "gamma")
    assert "gamma" in str(err.value) and "'alpha'" in str(err.value)
    # Packed into the .blend and no file on disk: the engine cannot read it, say so.
    b.sound.pack()
    b.sound.filepath = "/nonexistent/speech.wav"
    with pytest.raises(errors.AudioError, match="packed"):
        sequencer.strip_range(scene, b)
    a.sound.filepath = "/nonexistent/speech.wav"
    with pytest.raises(errors.AudioError, match="not found"):
        sequencer.strip_range(scene, a)


# ---------------------------------------------------------------- actions

def fcurve_arrays(actions, action, obj, names) -> dict:
    fcurves = actions.action_fcurves(action, obj, ensure=False)
    out = {}
    for name in names:
        for i in range(4):
            fc = fcurves.find(actions.bone_data_path(name), index=i)
            kp = fc.keyframe_points
            co = np.empty(2 * len(kp), np.float32)
            kp.foreach_get("co", co)
            ip = np.empty(len(kp), np.int32)
            kp.foreach_get("interpolation", ip)
            out[name, i] = (co.reshape(-1, 2), ip)
    return out


def test_actions(ext, record_property) -> None:
    actions, armature = ext.actions, ext.armature
    quat_normalize = ext.rotations.quat_normalize
    scene = fresh_scene(25)
    arm = armature.build_smplx_armature(bpy.context, "Rig", mannequin=False)
    names = list(ext.skeleton.BODY_JOINT_NAMES)
    rng = np.random.default_rng(0)
    frames = np.arange(1, 201, dtype=np.float64)
    quats = quat_normalize(rng.normal(size=(200, 21, 4)))
    act = actions.new_action("take", arm)
    actions.write_bone_quaternions(act, arm, names, frames, quats)
    actions.assign_action(arm, act)
    f2, q2 = actions.read_bone_quaternions(act, arm, names)
    assert np.array_equal(f2, frames)
    assert np.array_equal(q2, quats.astype(np.float32).astype(np.float64)), np.abs(q2 - quats).max()
    arrays = fcurve_arrays(actions, act, arm, names)
    assert len(arrays) == 84 and all(len(co) == 200 and (ip == 1).all() for co, ip in arrays.values())
    # The object really plays it (slot assigned on 4.4+): the pose at frame 50 is the key.
    scene.frame_set(50)
    got = np.array([arm.pose.bones[n].rotation_quaternion for n in names])
    assert np.abs(got - quats[49]).max() < 1e-6, np.abs(got - quats[49]).max()
    # Slotted (layered) actions from 4.4 on; 4.2 has only the legacy API (docs/design.md, "Blender versions").
    slotted = actions.SLOTTED
    assert slotted == (bpy.app.version[:2] != (4, 2)) and hasattr(act, "fcurves") == (not slotted)
    if slotted:
        record_property("slot_identifier", act.slots[0].identifier)
        record_property("assigned_slot", arm.animation_data.action_slot.identifier)

    # Splice frames 80..95 on a half-frame grid: 16 keys replaced, 15 inserted; the rest untouched.
    before = fcurve_arrays(actions, act, arm, names)
    sf = np.arange(80, 95.5, 0.5)
    sq = quat_normalize(rng.normal(size=(len(sf), 21, 4)))
    actions.splice_bone_quaternions(act, arm, names, sf, sq)
    after = fcurve_arrays(actions, act, arm, names)
    for (name, i), (co, ip) in after.items():
        b = names.index(name)
        co0, ip0 = before[name, i]
        out0 = (co0[:, 0] < 80) | (co0[:, 0] > 95)
        out1 = (co[:, 0] < 80) | (co[:, 0] > 95)
        assert np.array_equal(co[out1], co0[out0]) and np.array_equal(ip[out1], ip0[out0])  # bitwise
        assert np.array_equal(co[~out1], np.stack([sf, sq[:, b, i]], 1).astype(np.float32))
        assert len(co) == 200 - 16 + len(sf)
    f3, q3 = actions.read_bone_quaternions(act, arm, names)
    assert len(f3) == 200 - 16 + len(sf) and np.array_equal(q3[np.isin(f3, sf)], sq.astype(np.float32))
    scene.frame_set(60)
    got = np.array([arm.pose.bones[n].rotation_quaternion for n in names])
    assert np.abs(got - quats[59]).max() < 1e-6

    # A second action for the same object, assigned later, does not touch the first one's keys.
    act2 = actions.new_action("take2", arm)
    actions.write_bone_quaternions(act2, arm, names[:2], frames[:10], quats[:10, :2])
    actions.assign_action(arm, act2)
    assert arm.animation_data.action == act2
    assert all(np.array_equal(fcurve_arrays(actions, act, arm, names)[k][0], v[0]) for k, v in after.items())


# ---------------------------------------------------------------- rig

def pose_rig(arm, bone_names, quats_bone) -> None:
    for name, q in zip(bone_names, quats_bone):
        pb = arm.pose.bones[name]
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = q
    bpy.context.view_layer.update()


def world_heads(arm, joint_names) -> np.ndarray:
    mw = arm.matrix_world
    return np.array([mw @ arm.pose.bones[n].head for n in joint_names])


def world_rots(arm, joint_names) -> np.ndarray:
    mw = arm.matrix_world
    out = []
    for n in joint_names:
        m = np.array((mw @ arm.pose.bones[n].matrix).to_3x3())
        out.append(m / np.linalg.norm(m, axis=0, keepdims=True))
    return np.array(out)


def build_other_rig(sk, name: str, heads: np.ndarray, direction, object_rot_x: float):
    """A rig with SMPL-X names and joints but another rest orientation per bone (roll varies too)."""
    arm_data = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm_data)
    bpy.context.scene.collection.objects.link(obj)
    obj.rotation_euler = (object_rot_x, 0, 0)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    d = np.asarray(direction, dtype=np.float64)
    d = 0.05 * d / np.linalg.norm(d)
    edit = []
    for j, joint in enumerate(sk.SMPLX_JOINT_NAMES):
        eb = arm_data.edit_bones.new(joint)
        eb.head = tuple(heads[j])
        eb.tail = tuple(heads[j] + d)
        eb.roll = 0.37 * j
        if sk.SMPLX_PARENTS[j] >= 0:
            eb.parent = edit[sk.SMPLX_PARENTS[j]]
        edit.append(eb)
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def test_rig(ext, record_property) -> None:
    armature, sk, rot = ext.armature, ext.skeleton, ext.rotations
    names, rest_joints = sk.SMPLX_JOINT_NAMES, sk.REST_JOINTS
    left_elbow, left_wrist = names.index("left_elbow"), names.index("left_wrist")

    def fk_world(aa: np.ndarray, location) -> np.ndarray:
        """core FK of a (55, 3) axis-angle pose, mapped into Blender world by the object's transform."""
        p = sk.forward_kinematics(rot.aa_to_matrix(aa), rest_joints)  # (55, 3) SMPL frame
        return p @ RX90.T + np.asarray(location)

    fresh_scene()
    arm = armature.build_smplx_armature(bpy.context, "SMPLX")
    bones = arm.data.bones
    assert len(bones) == 56 and set(bones.keys()) == set(names) | {"root"}
    for j, name in enumerate(names):
        want = "root" if sk.SMPLX_PARENTS[j] < 0 else names[sk.SMPLX_PARENTS[j]]
        assert bones[name].parent.name == want, (name, bones[name].parent.name, want)
        assert np.allclose(np.array(bones[name].head_local), rest_joints[j], atol=1e-6)
    rot_err = max(np.abs(np.array(b.matrix_local.to_3x3()) - np.eye(3)).max() for b in bones)
    assert rot_err < 1e-6, rot_err
    corr = armature.rest_correction(arm, names)
    assert np.abs(corr - [1, 0, 0, 0]).max() < 1e-6
    assert all(pb.rotation_mode == "QUATERNION" for pb in arm.pose.bones)

    mesh = next(o for o in bpy.data.objects if o.type == "MESH")
    nverts = len(mesh.data.vertices)
    assert mesh.parent == arm and 0 < nverts < 5000 and mesh.modifiers[0].object == arm
    weights = [[(mesh.vertex_groups[g.group].name, g.weight) for g in v.groups] for v in mesh.data.vertices]
    assert all(len(w) == 1 and w[0][1] == 1.0 and w[0][0] in bones for w in weights)

    # Elbow only: the wrist swings around the elbow exactly as core FK says.
    aa = np.zeros((55, 3))
    aa[left_elbow] = [0.2, -1.1, 0.4]
    pose_rig(arm, names, rot.aa_to_quat(aa))
    wrist = np.array(arm.matrix_world @ arm.pose.bones["left_wrist"].head)
    want = fk_world(aa, arm.location)[left_wrist]
    assert np.abs(wrist - want).max() < 1e-4, (wrist, want)
    assert np.abs(wrist - fk_world(np.zeros((55, 3)), arm.location)[left_wrist]).max() > 0.05  # it moved

    # A random full pose: every joint.
    rng = np.random.default_rng(1)
    aa = rng.normal(scale=0.5, size=(55, 3))
    q = rot.aa_to_quat(aa)
    pose_rig(arm, names, q)
    heads = world_heads(arm, names)
    fk_err = float(np.abs(heads - fk_world(aa, arm.location)).max())
    assert fk_err < 1e-4, fk_err
    rots = world_rots(arm, names)

    # Centimetre rig (object scale 0.01, bones x100): same quaternions, same world motion.
    cm = armature.build_smplx_armature(bpy.context, "SMPLX_cm", centimetres=True)
    assert max(np.abs(np.array(b.matrix_local.to_3x3()) - np.eye(3)).max() for b in cm.data.bones) < 1e-6
    assert np.allclose(np.array(cm.data.bones["left_wrist"].head_local), 100 * rest_joints[left_wrist], atol=1e-4)
    pose_rig(cm, names, armature.smplx_to_bone_quats(cm, names, q[None])[0])
    cm_err = float(np.abs(world_heads(cm, names) - heads).max())
    assert cm_err < 1e-4, cm_err

    # Bones pointing +Z in armature space with assorted rolls: rest_correction restores the motion.
    odd = build_other_rig(sk, "Odd", rest_joints, direction=(0, 0, 1), object_rot_x=math.pi / 2)
    corr = armature.rest_correction(odd, names)
    assert np.abs(corr - [1, 0, 0, 0]).max() > 0.1  # not identity, so the check below means something
    pose_rig(odd, names, armature.smplx_to_bone_quats(odd, names, q[None])[0])
    odd_err = float(np.abs(world_heads(odd, names) - heads).max())
    assert odd_err < 1e-4, odd_err
    # ... and the bones turn the same: world rotation x rest^-1 equals the SMPL-style rig's.
    rest = np.array([np.array(odd.data.bones[n].matrix_local.to_3x3()) for n in names])
    assert np.abs(world_rots(odd, names) @ np.transpose(rest, (0, 2, 1)) - rots).max() < 1e-4
    # Uncorrected, it would be wrong.
    pose_rig(odd, names, q)
    assert np.abs(world_heads(odd, names) - heads).max() > 0.01

    # A z-up armature space (joints already in Blender axes, object not rotated).
    zup = build_other_rig(sk, "Zup", rest_joints @ RX90.T, direction=(0, 1, 1), object_rot_x=0.0)
    a = rot.matrix_to_quat(RX90)
    pose_rig(zup, names, armature.smplx_to_bone_quats(zup, names, q[None], smpl_to_armature=a)[0])
    zup_err = float(np.abs(world_heads(zup, names) - heads).max())
    assert zup_err < 1e-4, zup_err
    for key, value in (("fk_err", fk_err), ("cm_err", cm_err), ("odd_err", odd_err), ("zup_err", zup_err)):
        record_property(key, value)


def test_find_bones(ext) -> None:
    armature, names = ext.armature, ext.skeleton.SMPLX_JOINT_NAMES
    fresh_scene()
    arm = armature.build_smplx_armature(bpy.context, "SMPLX-neutral", mannequin=False)
    found = armature.find_smplx_bones(arm)
    assert len(found) == 55 and found["left_eye_smplhf"].name == "left_eye_smplhf"
    # Prefixed names, plain eye names, one hand removed: still found, missing ones reported.
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    for eb in list(arm.data.edit_bones):
        if eb.name.startswith("right_thumb"):
            arm.data.edit_bones.remove(eb)
        elif eb.name != "root":
            eb.name = "SMPLX-neutral_" + eb.name.replace("_smplhf", "")
    bpy.ops.object.mode_set(mode="OBJECT")
    found = armature.find_smplx_bones(arm)
    assert found["pelvis"].name == "SMPLX-neutral_pelvis" and found["left_eye_smplhf"].name == "SMPLX-neutral_left_eye"
    missing = [j for j in names if j not in found]
    assert missing == ["right_thumb1", "right_thumb2", "right_thumb3"], missing
    with pytest.raises(ext.errors.InputError, match="right_thumb1"):  # missing required joints
        armature.find_smplx_bones(arm, required=names)

"""Real-Blender checks of the Blender adapters: operators/sequencer.py, actions.py, rig.py.

Run by tests/test_blender_adapters.py as ``<bpy venv python> adapters_check.py WAV`` with
``speech_gestures`` importable (PYTHONPATH). bpy can be imported once per process, so every check
builds its own fresh scene with ``read_factory_settings(use_empty=True)``. Prints one line
``SPEECH_GESTURES_RESULT {json}`` (per check: "ok", "skipped: why" or the failure, plus the API
facts found) and exits 1 if any check failed.
"""

from __future__ import annotations

import json
import math
import sys
import traceback
import struct

import bpy
import numpy as np

from speech_gestures.errors import AudioError, InputError
from speech_gestures.core.rotations import aa_to_matrix, aa_to_quat, matrix_to_quat, quat_normalize
from speech_gestures.core.skeleton import BODY_JOINT_NAMES, REST_JOINTS, SMPLX_JOINT_NAMES, SMPLX_PARENTS, \
    forward_kinematics
from speech_gestures.operators import actions, rig, sequencer

RESULT_PREFIX = "SPEECH_GESTURES_RESULT "
facts: dict = {"blender": bpy.app.version_string}


class Skip(Exception):
    pass


def fresh_scene(fps: int = 24):
    bpy.ops.wm.read_factory_settings(use_empty=True)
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

def add_sound(scene, name: str, path: str, channel: int, start: int):
    try:
        return sequencer.top_level_strips(scene).new_sound(name, path, channel, start)
    except RuntimeError as err:
        if "Audaspace" in str(err):
            raise Skip(f"this bpy build has no audio ({str(err).strip()})") from err
        raise


def check_sequencer_api() -> None:
    scene = fresh_scene()
    ed = scene.sequence_editor_create()
    facts["sequencer_collections"] = sorted(a for a in ("strips", "strips_all", "sequences", "sequences_all")
                                            if hasattr(ed, a))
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
    try:
        sequencer.find_sound_strip(scene)
        raise AssertionError("no sound strip must raise InputError")
    except InputError as err:
        assert "no sound strip" in str(err)
    facts["image_strip_trim"] = {"frame_start": strip.frame_start, "frame_final_start": strip.frame_final_start,
                                 "frame_final_end": strip.frame_final_end, "frame_duration": strip.frame_duration}


def check_strip_range(wav: str, fps: int) -> dict:
    scene = fresh_scene(fps)  # fps before adding: a strip's length in frames is fixed when added
    strip = add_sound(scene, "speech", wav, 1, 37)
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
    out = {"frame_duration": n, "frame_start": r.frame_start, "frame_end": r.frame_end,
           "sound_start": r.sound_start, "sound_end": r.sound_end, "sound_offset_attr": hasattr(strip, "sound_offset")}
    if hasattr(strip, "sound_offset"):  # 4.3+: positive offset delays the sound
        strip.sound_offset = 0.3
        r2 = sequencer.strip_range(scene, strip)
        assert abs(r2.sound_start - (10 / fps - 0.3)) < 1e-6 and abs(r2.sound_end - ((n - 20) / fps - 0.3)) < 1e-6
        out["mixdown_lag_s"] = mixdown_lag(scene, r2, wav)
        assert abs(out["mixdown_lag_s"] - r2.sound_start) < 0.01, (out["mixdown_lag_s"], r2.sound_start)
    return out


def mixdown_lag(scene, r, wav: str) -> float:
    """Where in the file Blender's own mixdown of the visible range starts (seconds), by matching."""
    try:
        import aud
    except ImportError as err:
        raise Skip("no aud module") from err
    scene.frame_start, scene.frame_end = r.frame_start, r.frame_start + int(2 * r.fps)
    path = bpy.app.tempdir + "mix.wav"
    bpy.ops.sound.mixdown(filepath=path, container="WAV", codec="PCM", format="F32", mixrate=16000)
    mix = aud.Sound(path).data()[:, 0]
    src = aud.Sound(wav).resample(16000, False).data()[:, 0]
    n = 16000  # match one second
    lags = np.arange(max(0, int((r.sound_start - 0.5) * 16000)), int((r.sound_start + 0.5) * 16000), 8)
    err = [np.abs(mix[:n] - src[lag:lag + n]).mean() for lag in lags]
    return float(lags[int(np.argmin(err))] / 16000)


def check_find_sound_strip(wav: str) -> None:
    scene = fresh_scene(25)
    a = add_sound(scene, "alpha", wav, 1, 1)
    assert sequencer.find_sound_strip(scene) == a  # the only one
    b = add_sound(scene, "beta", wav, 2, 100)
    a.select = b.select = False
    try:
        sequencer.find_sound_strip(scene)
        raise AssertionError("two unselected strips must raise")
    except InputError as err:
        assert "'alpha'" in str(err) and "'beta'" in str(err), str(err)
    b.select = True
    assert sequencer.find_sound_strip(scene) == b
    assert sequencer.find_sound_strip(scene, "alpha") == a
    try:
        sequencer.find_sound_strip(scene, "gamma")
        raise AssertionError("unknown name must raise")
    except InputError as err:
        assert "gamma" in str(err) and "'alpha'" in str(err)
    # Packed into the .blend and no file on disk: the engine cannot read it, say so.
    b.sound.pack()
    b.sound.filepath = "/nonexistent/speech.wav"
    try:
        sequencer.strip_range(scene, b)
        raise AssertionError("packed sound without a file must raise AudioError")
    except AudioError as err:
        assert "packed" in str(err)
    a.sound.filepath = "/nonexistent/speech.wav"
    try:
        sequencer.strip_range(scene, a)
        raise AssertionError("missing file must raise AudioError")
    except AudioError as err:
        assert "not found" in str(err)


# ---------------------------------------------------------------- actions

def random_quats(rng, shape) -> np.ndarray:
    return quat_normalize(rng.normal(size=shape + (4,)))


def fcurve_arrays(action, obj, names) -> dict:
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


def check_actions() -> dict:
    scene = fresh_scene(25)
    arm = rig.build_smplx_armature(bpy.context, "Rig", mannequin=False)
    names = list(BODY_JOINT_NAMES)
    rng = np.random.default_rng(0)
    frames = np.arange(1, 201, dtype=np.float64)
    quats = random_quats(rng, (200, 21))
    act = actions.new_action("take", arm)
    actions.write_bone_quaternions(act, arm, names, frames, quats)
    actions.assign_action(arm, act)
    f2, q2 = actions.read_bone_quaternions(act, arm, names)
    assert np.array_equal(f2, frames)
    assert np.array_equal(q2, quats.astype(np.float32).astype(np.float64)), np.abs(q2 - quats).max()
    arrays = fcurve_arrays(act, arm, names)
    assert len(arrays) == 84 and all(len(co) == 200 and (ip == 1).all() for co, ip in arrays.values())
    # The object really plays it (slot assigned on 4.4+): the pose at frame 50 is the key.
    scene.frame_set(50)
    got = np.array([arm.pose.bones[n].rotation_quaternion for n in names])
    assert np.abs(got - quats[49]).max() < 1e-6, np.abs(got - quats[49]).max()
    out = {"slotted": actions.SLOTTED, "legacy_fcurves_attr": hasattr(act, "fcurves")}
    if actions.SLOTTED:
        out["slot_identifier"] = act.slots[0].identifier
        out["assigned_slot"] = arm.animation_data.action_slot.identifier
        out["layers"] = len(act.layers)

    # Splice frames 80..95 on a half-frame grid: 16 keys replaced, 15 inserted; the rest untouched.
    before = fcurve_arrays(act, arm, names)
    sf = np.arange(80, 95.5, 0.5)
    sq = random_quats(rng, (len(sf), 21))
    actions.splice_bone_quaternions(act, arm, names, sf, sq)
    after = fcurve_arrays(act, arm, names)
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
    assert all(np.array_equal(fcurve_arrays(act, arm, names)[k][0], v[0]) for k, v in after.items())
    return out


# ---------------------------------------------------------------- rig

LEFT_ELBOW, LEFT_WRIST = SMPLX_JOINT_NAMES.index("left_elbow"), SMPLX_JOINT_NAMES.index("left_wrist")
RX90 = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float64)  # +90 deg about X: y-up -> z-up


def pose_rig(arm, bone_names, quats_bone) -> None:
    for name, q in zip(bone_names, quats_bone):
        pb = arm.pose.bones[name]
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = q
    bpy.context.view_layer.update()


def world_heads(arm) -> np.ndarray:
    mw = arm.matrix_world
    return np.array([mw @ arm.pose.bones[n].head for n in SMPLX_JOINT_NAMES])


def world_rots(arm) -> np.ndarray:
    mw = arm.matrix_world
    out = []
    for n in SMPLX_JOINT_NAMES:
        m = np.array((mw @ arm.pose.bones[n].matrix).to_3x3())
        out.append(m / np.linalg.norm(m, axis=0, keepdims=True))
    return np.array(out)


def fk_world(aa: np.ndarray, location) -> np.ndarray:
    """core FK of a (55, 3) axis-angle pose, mapped into Blender world by the object's transform."""
    p = forward_kinematics(aa_to_matrix(aa), REST_JOINTS)  # (55, 3) SMPL frame
    return p @ RX90.T + np.asarray(location)


def check_rig() -> dict:
    fresh_scene()
    arm = rig.build_smplx_armature(bpy.context, "SMPLX")
    bones = arm.data.bones
    assert len(bones) == 56 and set(bones.keys()) == set(SMPLX_JOINT_NAMES) | {"root"}
    for j, name in enumerate(SMPLX_JOINT_NAMES):
        want = "root" if SMPLX_PARENTS[j] < 0 else SMPLX_JOINT_NAMES[SMPLX_PARENTS[j]]
        assert bones[name].parent.name == want, (name, bones[name].parent.name, want)
        assert np.allclose(np.array(bones[name].head_local), REST_JOINTS[j], atol=1e-6)
    rot_err = max(np.abs(np.array(b.matrix_local.to_3x3()) - np.eye(3)).max() for b in bones)
    assert rot_err < 1e-6, rot_err
    corr = rig.rest_correction(arm, SMPLX_JOINT_NAMES)
    assert np.abs(corr - [1, 0, 0, 0]).max() < 1e-6
    assert all(pb.rotation_mode == "QUATERNION" for pb in arm.pose.bones)

    mesh = next(o for o in bpy.data.objects if o.type == "MESH")
    nverts = len(mesh.data.vertices)
    assert mesh.parent == arm and 0 < nverts < 5000 and mesh.modifiers[0].object == arm
    weights = [[(mesh.vertex_groups[g.group].name, g.weight) for g in v.groups] for v in mesh.data.vertices]
    assert all(len(w) == 1 and w[0][1] == 1.0 and w[0][0] in bones for w in weights)

    # Elbow only: the wrist swings around the elbow exactly as core FK says.
    aa = np.zeros((55, 3))
    aa[LEFT_ELBOW] = [0.2, -1.1, 0.4]
    pose_rig(arm, SMPLX_JOINT_NAMES, aa_to_quat(aa))
    wrist = np.array(arm.matrix_world @ arm.pose.bones["left_wrist"].head)
    want = fk_world(aa, arm.location)[LEFT_WRIST]
    assert np.abs(wrist - want).max() < 1e-4, (wrist, want)
    assert np.abs(wrist - fk_world(np.zeros((55, 3)), arm.location)[LEFT_WRIST]).max() > 0.05  # it moved

    # A random full pose: every joint.
    rng = np.random.default_rng(1)
    aa = rng.normal(scale=0.5, size=(55, 3))
    q = aa_to_quat(aa)
    pose_rig(arm, SMPLX_JOINT_NAMES, q)
    heads = world_heads(arm)
    fk_err = float(np.abs(heads - fk_world(aa, arm.location)).max())
    assert fk_err < 1e-4, fk_err
    rots = world_rots(arm)

    # Centimetre rig (object scale 0.01, bones x100): same quaternions, same world motion.
    cm = rig.build_smplx_armature(bpy.context, "SMPLX_cm", centimetres=True)
    assert max(np.abs(np.array(b.matrix_local.to_3x3()) - np.eye(3)).max() for b in cm.data.bones) < 1e-6
    assert np.allclose(np.array(cm.data.bones["left_wrist"].head_local), 100 * REST_JOINTS[LEFT_WRIST], atol=1e-4)
    pose_rig(cm, SMPLX_JOINT_NAMES, rig.smplx_to_bone_quats(cm, SMPLX_JOINT_NAMES, q[None])[0])
    cm_err = float(np.abs(world_heads(cm) - heads).max())
    assert cm_err < 1e-4, cm_err

    # Bones pointing +Z in armature space with assorted rolls: rest_correction restores the motion.
    odd = build_other_rig("Odd", REST_JOINTS, direction=(0, 0, 1), object_rot_x=math.pi / 2)
    corr = rig.rest_correction(odd, SMPLX_JOINT_NAMES)
    assert np.abs(corr - [1, 0, 0, 0]).max() > 0.1  # not identity, so the check below means something
    pose_rig(odd, SMPLX_JOINT_NAMES, rig.smplx_to_bone_quats(odd, SMPLX_JOINT_NAMES, q[None])[0])
    odd_err = float(np.abs(world_heads(odd) - heads).max())
    assert odd_err < 1e-4, odd_err
    # ... and the bones turn the same: world rotation x rest^-1 equals the SMPL-style rig's.
    rest = np.array([np.array(odd.data.bones[n].matrix_local.to_3x3()) for n in SMPLX_JOINT_NAMES])
    assert np.abs(world_rots(odd) @ np.transpose(rest, (0, 2, 1)) - rots).max() < 1e-4
    # Uncorrected, it would be wrong.
    pose_rig(odd, SMPLX_JOINT_NAMES, q)
    assert np.abs(world_heads(odd) - heads).max() > 0.01

    # A z-up armature space (joints already in Blender axes, object not rotated).
    zup = build_other_rig("Zup", REST_JOINTS @ RX90.T, direction=(0, 1, 1), object_rot_x=0.0)
    a = matrix_to_quat(RX90)
    pose_rig(zup, SMPLX_JOINT_NAMES, rig.smplx_to_bone_quats(zup, SMPLX_JOINT_NAMES, q[None], smpl_to_armature=a)[0])
    zup_err = float(np.abs(world_heads(zup) - heads).max())
    assert zup_err < 1e-4, zup_err
    return {"verts": nverts, "fk_err": fk_err, "cm_err": cm_err, "odd_err": odd_err, "zup_err": zup_err}


def build_other_rig(name: str, heads: np.ndarray, direction, object_rot_x: float):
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
    for j, joint in enumerate(SMPLX_JOINT_NAMES):
        eb = arm_data.edit_bones.new(joint)
        eb.head = tuple(heads[j])
        eb.tail = tuple(heads[j] + d)
        eb.roll = 0.37 * j
        if SMPLX_PARENTS[j] >= 0:
            eb.parent = edit[SMPLX_PARENTS[j]]
        edit.append(eb)
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def check_find_bones() -> dict:
    fresh_scene()
    arm = rig.build_smplx_armature(bpy.context, "SMPLX-neutral", mannequin=False)
    found = rig.find_smplx_bones(arm)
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
    found = rig.find_smplx_bones(arm)
    assert found["pelvis"].name == "SMPLX-neutral_pelvis" and found["left_eye_smplhf"].name == "SMPLX-neutral_left_eye"
    missing = [j for j in SMPLX_JOINT_NAMES if j not in found]
    assert missing == ["right_thumb1", "right_thumb2", "right_thumb3"], missing
    try:
        rig.find_smplx_bones(arm, required=SMPLX_JOINT_NAMES)
        raise AssertionError("missing required joints must raise")
    except InputError as err:
        assert "right_thumb1" in str(err)
    return {"missing": missing}


def main(wav: str) -> int:
    checks = {
        "sequencer_api": check_sequencer_api,
        "strip_range_24fps": lambda: check_strip_range(wav, 24),
        "strip_range_25fps": lambda: check_strip_range(wav, 25),
        "find_sound_strip": lambda: check_find_sound_strip(wav),
        "actions": check_actions,
        "rig": check_rig,
        "find_bones": check_find_bones,
    }
    results, failed = {}, False
    for name, fn in checks.items():
        try:
            info = fn()
            results[name] = {"status": "ok", **(info or {})}
        except Skip as why:
            results[name] = {"status": f"skipped: {why}"}
        except Exception:  # report every check, not only the first failure
            failed = True
            results[name] = {"status": "failed", "error": traceback.format_exc(limit=6)}
    # The Blender side must never pull in torch (DESIGN.md section 1); torch is installed in .venv.
    facts["torch_imported"] = "torch" in sys.modules
    if facts["torch_imported"]:
        failed = True
        results["no_torch"] = {"status": "failed", "error": "importing/using the adapters imported torch"}
    print(RESULT_PREFIX + json.dumps({"facts": facts, "checks": results}, default=float))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1] if len(sys.argv) > 1 else "/work/shared/data/beat2/2_scott_0_1_1.wav"))

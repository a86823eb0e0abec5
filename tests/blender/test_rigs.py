"""Any rig: takes on Mixamo-named, Rigify and real third-party rigs, with the same gesture.

Rigs: a Mixamo-named armature built here (Mixamo's terms forbid storing its characters: T-pose,
centimetre scale, Y-up armature space, every bone along one axis as glTF/FBX imports make them; one
variant facing +Y), a Rigify rig generated here, and the real characters of ``../shared/data/rigs``
imported with the glTF importer's default options (``bpy.ops.import_scene.gltf(filepath=...)``):
RobotExpressive (detected), RiggedFigure and CesiumMan (mapped by hand through the map's properties).

Quality check (issue 7): generate with a seed, ask the engine for the same request's SMPL-X take,
and compare the world directions of upper arms, forearms, spine (spine1 -> neck) and head
(neck -> head) frame by frame, each in its character's body frame (left = from the right to the
left upper-arm joint at rest, up = world up): mean angle <= 10 deg (head 15), arm motion range
0.6-1.6x the SMPL-X take's. The measured joints are the bones that deform the mesh (Rigify's DEF
bones), evaluated by Blender, not the retargeting's own numbers.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import bpy
import numpy as np
import pytest

from blender_support import FIXTURE, TEXTGRID, run_op

RIGS = Path(__file__).resolve().parents[3] / "shared" / "data" / "rigs"
SEED = 5
LIMITS = {"upper_arm": 10.0, "forearm": 10.0, "spine": 10.0, "head": 15.0}


def scene_with_strip(tmp_path: Path):
    scene, strip = FIXTURE.open(25, tmp_path)
    audio = Path(bpy.path.abspath(strip.sound.filepath))
    shutil.copy(TEXTGRID, audio.with_suffix(".TextGrid"))
    return scene, strip


def make_active(obj) -> None:
    vl = bpy.context.view_layer
    for o in vl.objects:
        o.select_set(False)
    obj.select_set(True)
    vl.objects.active = obj


# ---------------------------------------------------------------- rigs

def mixamo_armature(ext, prefix: str = "mixamorig:", facing_plus_y: bool = False, name: str = "Mixamo"):
    """A Mixamo-named T-pose armature: centimetres (object scale 0.01), Y-up armature space
    (object +90 deg about X), every bone pointing +Y in armature space with zero roll."""
    rest = np.asarray(ext.skeleton.REST_JOINTS, np.float64) * 1.08  # other proportions than SMPL-X's
    idx = {n: i for i, n in enumerate(ext.skeleton.SMPLX_JOINT_NAMES)}
    pos = {"Hips": rest[idx["pelvis"]], "Spine": rest[idx["spine1"]], "Spine1": rest[idx["spine2"]],
           "Spine2": rest[idx["spine3"]] + (0, 0.03, 0), "Neck": rest[idx["neck"]], "Head": rest[idx["head"]],
           "HeadTop_End": rest[idx["head"]] + (0, 0.2, 0)}
    edges = [("Hips", None), ("Spine", "Hips"), ("Spine1", "Spine"), ("Spine2", "Spine1"), ("Neck", "Spine2"),
             ("Head", "Neck"), ("HeadTop_End", "Head")]
    for side, s in (("Left", "left"), ("Right", "right")):
        sh = rest[idx[f"{s}_shoulder"]]
        for mix, smpl in (("Shoulder", "collar"), ("Arm", "shoulder"), ("ForeArm", "elbow"), ("Hand", "wrist"),
                          ("UpLeg", "hip"), ("Leg", "knee"), ("Foot", "ankle"), ("ToeBase", "foot")):
            p = rest[idx[f"{s}_{smpl}"]].copy()
            if smpl in ("elbow", "wrist"):
                p[1] = sh[1]  # a true T-pose: horizontal arms
            pos[side + mix] = p
        pos[side + "Toe_End"] = pos[side + "ToeBase"] + (0, 0, 0.06)
        edges += [(side + "Shoulder", "Spine2"), (side + "Arm", side + "Shoulder"), (side + "ForeArm", side + "Arm"),
                  (side + "Hand", side + "ForeArm"), (side + "UpLeg", "Hips"), (side + "Leg", side + "UpLeg"),
                  (side + "Foot", side + "Leg"), (side + "ToeBase", side + "Foot"), (side + "Toe_End", side + "ToeBase")]
        for f in ("Index", "Middle", "Ring", "Pinky", "Thumb"):
            smpl_f = {"Pinky": "pinky"}.get(f, f.lower())
            for k in (1, 2, 3):
                p = rest[idx[f"{s}_{smpl_f}{k}"]].copy()
                p[1] += sh[1] - rest[idx[f"{s}_wrist"]][1]
                pos[f"{side}Hand{f}{k}"] = p
                edges.append((f"{side}Hand{f}{k}", side + "Hand" if k == 1 else f"{side}Hand{f}{k - 1}"))
            pos[f"{side}Hand{f}4"] = pos[f"{side}Hand{f}3"] + (pos[f"{side}Hand{f}3"] - pos[f"{side}Hand{f}2"])
            edges.append((f"{side}Hand{f}4", f"{side}Hand{f}3"))
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    obj.rotation_euler = (math.pi / 2, 0.0, math.pi if facing_plus_y else 0.0)
    obj.scale = (0.01, 0.01, 0.01)
    obj.location = (0.4, -0.3, 0.0)
    make_active(obj)
    bpy.ops.object.mode_set(mode="EDIT")
    made = {}
    for bone, parent in edges:
        eb = arm.edit_bones.new(prefix + bone)
        head = np.asarray(pos[bone]) * 100.0
        eb.head = tuple(head)
        eb.tail = tuple(head + (0.0, 8.0, 0.0))  # every bone along +Y, as imports make them
        eb.roll = 0.0
        if parent:
            eb.parent = made[parent]
        made[bone] = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    measure = {"left_shoulder": "LeftArm", "right_shoulder": "RightArm", "left_elbow": "LeftForeArm",
               "right_elbow": "RightForeArm", "left_wrist": "LeftHand", "right_wrist": "RightHand",
               "spine1": "Spine", "neck": "Neck", "head": "Head"}
    return obj, {j: prefix + b for j, b in measure.items()}


def import_glb(name: str):
    path = RIGS / name
    if not path.is_file():
        pytest.skip(f"rig not found: {path}")
    before = set(bpy.data.objects)
    ret = bpy.ops.import_scene.gltf(filepath=str(path))  # the importer's default options
    assert ret == {"FINISHED"}, ret
    arm = next(o for o in bpy.data.objects if o not in before and o.type == "ARMATURE")
    arm.animation_data.action = None  # imports come with an animation assigned
    for pb in arm.pose.bones:  # ... which left its last pose behind
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
        pb.location = (0.0, 0.0, 0.0)
        pb.scale = (1.0, 1.0, 1.0)
    return arm


@pytest.fixture
def rigify():
    """Rigify enabled for one test, and everything it registered (its own classes and the generated
    rig's UI script) gone afterwards, so the extension's install tests see only the extension."""
    import addon_utils

    if bpy.app.version < (4, 3, 0):
        # Measured: after pose.rigify_generate the PyPI bpy 4.2 module segfaults when the Python
        # process exits (all tests passed; disabling Rigify or emptying the file first does not
        # help), which fails the whole run. Rigify is tested on 5.0.
        pytest.skip("bpy 4.2 crashes at interpreter exit after generating a Rigify rig")
    before = set(dir(bpy.types))
    addon_utils.enable("rigify", default_set=True)
    yield
    addon_utils.disable("rigify", default_set=True)
    for name in sorted(set(dir(bpy.types)) - before):
        cls = getattr(bpy.types, name, None)
        if cls is not None and getattr(cls, "is_registered", False):
            bpy.utils.unregister_class(cls)


def rigify_rig():
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    ret = bpy.ops.pose.rigify_generate()
    assert ret == {"FINISHED"}, ret
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o != meta)
    meta.hide_set(True)
    measure = {"left_shoulder": "DEF-upper_arm.L", "right_shoulder": "DEF-upper_arm.R",
               "left_elbow": "DEF-forearm.L", "right_elbow": "DEF-forearm.R", "left_wrist": "DEF-hand.L",
               "right_wrist": "DEF-hand.R", "spine1": "DEF-spine.001", "neck": "DEF-spine.004",
               "head": "DEF-spine.006"}
    return rig, measure


ROBOT_MEASURE = {"left_shoulder": "UpperArm.L", "right_shoulder": "UpperArm.R", "left_elbow": "LowerArm.L",
                 "right_elbow": "LowerArm.R", "left_wrist": "Palm2.L", "right_wrist": "Palm2.R",
                 "spine1": "Abdomen", "neck": "Neck", "head": "Head"}


def manual_map(prefix_arm: dict[str, str]) -> dict[str, str]:
    return prefix_arm


RIGGED_FIGURE_MAP = {
    "pelvis": "torso_joint_1", "spine1": "torso_joint_2", "spine3": "torso_joint_3", "neck": "neck_joint_1",
    "head": "neck_joint_2", "left_shoulder": "arm_joint_L_1", "left_elbow": "arm_joint_L_2",
    "left_wrist": "arm_joint_L_3", "right_shoulder": "arm_joint_R_1", "right_elbow": "arm_joint_R_2",
    "right_wrist": "arm_joint_R_3", "left_hip": "leg_joint_L_1", "left_knee": "leg_joint_L_2",
    "left_ankle": "leg_joint_L_3", "left_foot": "leg_joint_L_5", "right_hip": "leg_joint_R_1",
    "right_knee": "leg_joint_R_2", "right_ankle": "leg_joint_R_3", "right_foot": "leg_joint_R_5"}
CESIUM_MAN_MAP = {
    "pelvis": "Skeleton_torso_joint_1", "spine1": "Skeleton_torso_joint_2", "spine3": "torso_joint_3",
    "neck": "Skeleton_neck_joint_1", "head": "Skeleton_neck_joint_2", "left_shoulder": "Skeleton_arm_joint_L__4_",
    "left_elbow": "Skeleton_arm_joint_L__3_", "left_wrist": "Skeleton_arm_joint_L__2_",
    "right_shoulder": "Skeleton_arm_joint_R", "right_elbow": "Skeleton_arm_joint_R__2_",
    "right_wrist": "Skeleton_arm_joint_R__3_", "left_hip": "leg_joint_L_1", "left_knee": "leg_joint_L_2",
    "left_ankle": "leg_joint_L_3", "left_foot": "leg_joint_L_5", "right_hip": "leg_joint_R_1",
    "right_knee": "leg_joint_R_2", "right_ankle": "leg_joint_R_3", "right_foot": "leg_joint_R_5"}


# ---------------------------------------------------------------- measuring

def engine_take(ext, tags, tmp_path: Path) -> np.ndarray:
    """The engine's SMPL-X take (N, 21, 4) for the take's own request (what an SMPL-X armature gets)."""
    out = tmp_path / f"ref_{tags.seed}.npz"
    params = dict(ext.session.engine_params(), audio=tags.audio, start=tags.sound_start, end=tags.sound_end,
                  words=tags.word_list(), candidates=1, top_k=tags.top_k, temperature=tags.temperature,
                  seed=tags.seed, guidance=tags.guidance, fps=tags.fps, num_frames=tags.num_frames, out=str(out))
    res = ext.session.client().request("generate", **params)
    with np.load(res["npz"]) as data:
        return data["quats"][0].astype(np.float64)


def segment_directions(ext, arm, measure: dict[str, str], frames) -> dict[str, np.ndarray]:
    """Directions (F, S, 3) of the measured segments as Blender evaluates the rig, in its body frame."""
    rt = ext.retarget
    mw = arm.matrix_world
    rest = {j: np.array(mw @ arm.data.bones[b].head_local) for j, b in measure.items()}
    frame = rt.body_frame(rest["left_shoulder"] - rest["right_shoulder"], np.array([0.0, 0.0, 1.0]))
    out = {k: [] for k in rt.MEASURED_SEGMENTS}
    scene = bpy.context.scene
    for f in frames:
        scene.frame_set(int(f))
        pos = {j: np.array(arm.matrix_world @ arm.pose.bones[b].head) for j, b in measure.items()}
        for k, segs in rt.MEASURED_SEGMENTS.items():
            out[k].append([(pos[b] - pos[a]) @ frame for a, b in segs])
    return {k: np.array(v) for k, v in out.items()}


def quality(ext, arm, measure: dict[str, str], ref: np.ndarray, tags, step: int = 4) -> dict[str, float]:
    """Mean angle (deg) per measured segment between the rig and the SMPL-X take, and the arms'
    motion range ratio."""
    rt = ext.retarget
    rel = np.arange(0, tags.num_frames, step)
    got = segment_directions(ext, arm, measure, tags.frame_start + rel)
    want = rt.smplx_segment_directions(ref[rel])
    res = {k: float(rt.angle_deg(got[k], want[k]).mean()) for k in want}
    arms_got = np.concatenate([got["upper_arm"], got["forearm"]], axis=1)
    arms_want = np.concatenate([want["upper_arm"], want["forearm"]], axis=1)
    res["smplx_arm_range_deg"] = rt.motion_range(arms_want)
    res["arm_range"] = rt.motion_range(arms_got) / res["smplx_arm_range_deg"]
    return res


def check_quality(q: dict[str, float], label: str, record_property) -> None:
    record_property(label, {k: round(v, 2) for k, v in q.items()})
    print(label, {k: round(v, 2) for k, v in q.items()})
    for k, limit in LIMITS.items():
        assert q[k] <= limit, (label, k, q)
    assert 0.6 <= q["arm_range"] <= 1.6, (label, q)
    assert q["smplx_arm_range_deg"] > 2.0, q  # the take moves its arms: the check means something


def generate_on(ext, arm, tmp_path: Path):
    make_active(arm)
    ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=1, seed=SEED)
    assert ret == {"FINISHED"}, out
    take = arm.animation_data.action
    tags = ext.store.TakeTags.read(take)
    return take, tags, out


# ---------------------------------------------------------------- tests

def test_mixamo_named_rigs_generate_with_no_manual_step(ext, tmp_path: Path, record_property) -> None:
    """Two Mixamo-named armatures (cm, Y-up, facing -Y / +Y, two prefixes): detected on Generate, the
    map stored on the armature, same gesture as the SMPL-X take; the artist's action untouched."""
    scene_with_strip(tmp_path)
    ref = None
    for prefix, plus_y in (("mixamorig:", False), ("mixamorig1:", True)):
        arm, measure = mixamo_armature(ext, prefix, plus_y, name=f"Mixamo{'PlusY' if plus_y else ''}")
        own = ext.actions.new_action("artist walk", arm)
        ext.actions.write_bone_quaternions(own, arm, [prefix + "Head"], np.array([1.0, 9.0]),
                                           np.array([[[1.0, 0, 0, 0]], [[0.9, 0.1, 0, 0]]]))
        ext.actions.assign_action(arm, own)
        own_keys = ext.actions.read_bone_quaternions(own, arm, [prefix + "Head"])
        take, tags, out = generate_on(ext, arm, tmp_path)
        assert take != own and ext.store.is_take(take)
        assert own.use_fake_user  # kept, and never modified
        again = ext.actions.read_bone_quaternions(own, arm, [prefix + "Head"])
        assert all(np.array_equal(a, b) for a, b in zip(own_keys, again))
        stored = ext.map_storage.stored_map(arm)
        assert stored["left_shoulder"] == prefix + "LeftArm" and arm.data.speech_gestures.scheme == "Humanoid"
        if ref is None:
            ref = engine_take(ext, tags, tmp_path)
        check_quality(quality(ext, arm, measure, ref, tags), f"mixamo_{'plus_y' if plus_y else 'minus_y'}",
                      record_property)
        # the relaxed hand: finger keys held over the take
        fc = ext.actions.action_fcurves(take, arm, ensure=False)
        assert fc.find(ext.actions.bone_data_path(prefix + "LeftHandIndex2"), index=0) is not None


def test_robot_expressive_detected(ext, tmp_path: Path, record_property) -> None:
    scene_with_strip(tmp_path)
    arm = import_glb("RobotExpressive.glb")
    ret, out = run_op(bpy.ops.speech_gestures.map_bones) if make_active(arm) is None else (None, "")
    assert ret == {"FINISHED"}, out
    stored = ext.map_storage.stored_map(arm)
    assert (stored["left_shoulder"], stored["left_elbow"], stored["left_wrist"]) == ("UpperArm.L", "LowerArm.L",
                                                                                      "Palm2.L")
    assert "spine2" not in stored and "folded" in out, out
    take, tags, _ = generate_on(ext, arm, tmp_path)
    ref = engine_take(ext, tags, tmp_path)
    check_quality(quality(ext, arm, ROBOT_MEASURE, ref, tags), "robot_expressive", record_property)


def test_rigify_rig_fk_controls(ext, rigify, tmp_path: Path, record_property) -> None:
    """A generated Rigify rig: keyed on its FK controls, limbs switched to FK through its own
    properties; measured on the DEF bones that deform the mesh."""
    scene_with_strip(tmp_path)
    rig, measure = rigify_rig()
    take, tags, _ = generate_on(ext, rig, tmp_path)
    assert rig.data.speech_gestures.scheme == "Rigify"
    assert rig.pose.bones["upper_arm_parent.L"]["IK_FK"] == 1.0 and rig.pose.bones["thigh_parent.R"]["IK_FK"] == 1.0
    keyed = set(ext.target.rig_target(rig).bones)
    assert {"upper_arm_fk.L", "forearm_fk.R", "spine_fk.003", "head"} <= keyed
    assert not any(b.startswith("DEF-") for b in keyed)
    ref = engine_take(ext, tags, tmp_path)
    check_quality(quality(ext, rig, measure, ref, tags), "rigify", record_property)


@pytest.mark.parametrize("glb, mapping", [("RiggedFigure.glb", RIGGED_FIGURE_MAP), ("CesiumMan.glb", CESIUM_MAN_MAP)],
                         ids=["rigged_figure", "cesium_man"])
def test_manual_mapping_through_properties(ext, tmp_path: Path, record_property, glb: str, mapping: dict) -> None:
    """COLLADA-style names: Map Bones says what it could not find and leaves rows to fill; the
    rows set through their properties (as the panel does) make Generate work, as accurately."""
    scene_with_strip(tmp_path)
    arm = import_glb(glb)
    make_active(arm)
    ret, out = run_op(bpy.ops.speech_gestures.map_bones)
    assert ret == {"CANCELLED"} and "left_shoulder" in out, out
    settings = arm.data.speech_gestures
    assert len(settings.joints) == len(ext.bone_names.MAP_JOINTS)
    for row in settings.joints:
        row.bone = mapping.get(row.joint, "")
    assert settings.scheme == "Manual"
    take, tags, _ = generate_on(ext, arm, tmp_path)
    measure = {j: mapping[j] for j in ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist",
                                       "right_wrist", "spine1", "neck", "head")}
    ref = engine_take(ext, tags, tmp_path)
    check_quality(quality(ext, arm, measure, ref, tags), glb.split(".")[0], record_property)


def _world_dirs(arm, names_by_joint: dict[str, str], frames) -> np.ndarray:
    """World directions (F, 4, 3) of both upper arms and forearms as Blender evaluates ``arm``."""
    out = []
    for f in frames:
        bpy.context.scene.frame_set(int(f))
        p = {j: np.array(arm.matrix_world @ arm.pose.bones[b].head) for j, b in names_by_joint.items()}
        out.append([p[b] - p[a] for a, b in (("left_shoulder", "left_elbow"), ("right_shoulder", "right_elbow"),
                                             ("left_elbow", "left_wrist"), ("right_elbow", "right_wrist"))])
    return np.array(out)


def test_reroll_reload_and_fbx_on_a_retargeted_rig(ext, tmp_path: Path, record_property) -> None:
    """Reroll on a Mixamo-named rig: only the slot and its cross-fade change; the map survives save
    and reload and a second reroll works; the FBX of the take re-imports with the same motion."""
    scene, _ = scene_with_strip(tmp_path)
    arm, measure = mixamo_armature(ext)
    take, tags0, _ = generate_on(ext, arm, tmp_path)
    target = ext.target.rig_target(arm)
    bones = [target.bones[i] for i in target.masked(target.bones, tags0.joints)]  # the UPPER mask's bones
    assert tags0.mask == "UPPER" and 8 <= len(bones) < len(target.bones), bones
    assert not any("Leg" in b or "Foot" in b for b in bones), bones
    slot = 10
    a, b = ext.store.slot_frame_range(tags0, slot)
    scene.frame_set(a + 1)

    def keys():
        fcurves = ext.actions.action_fcurves(take, arm, ensure=False)
        out = {}
        for name in bones:
            for i in range(4):
                fc = fcurves.find(ext.actions.bone_data_path(name), index=i)
                co = np.empty(2 * len(fc.keyframe_points), np.float32)
                fc.keyframe_points.foreach_get("co", co)
                out[name, i] = co.reshape(-1, 2)
        return out

    before = keys()
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)
    assert ret == {"FINISHED"}, out
    after = keys()
    lo, hi = a - 0.3 * 25, (b - 1) + 0.3 * 25
    changed = 0
    for k, c0 in before.items():
        c1 = after[k]
        assert np.array_equal(c0[:, 0], c1[:, 0]), k
        outside = (c0[:, 0] < lo - 1e-3) | (c0[:, 0] > hi + 1e-3)
        assert np.array_equal(c0[outside], c1[outside]), k  # bitwise untouched
        changed += int(np.any(c0[~outside, 1] != c1[~outside, 1]))
    assert changed > 0

    blend = tmp_path / "retargeted.blend"
    arm_name = arm.name
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    arm = bpy.data.objects[arm_name]
    assert ext.map_storage.stored_map(arm)["left_elbow"] == "mixamorig:LeftForeArm"
    make_active(arm)
    bpy.context.scene.frame_set(ext.store.slot_frame_range(tags0, 14)[0])
    ret, out = run_op(bpy.ops.speech_gestures.reroll_slot)
    assert ret == {"FINISHED"}, out
    assert ext.store.TakeTags.read(arm.animation_data.action).rerolls == 2

    fbx = ext.export.export_take(bpy.context, arm, tmp_path / "take.fbx", "FBX")
    frames = tags0.frame_start + np.arange(0, tags0.num_frames, 25)
    want = _world_dirs(arm, measure, frames)
    before_objs = set(bpy.data.objects)
    # anim_offset: the importer shifts keys by +1 frame by default.
    assert bpy.ops.import_scene.fbx(filepath=str(fbx), anim_offset=0.0) == {"FINISHED"}
    imported = next(o for o in bpy.data.objects if o not in before_objs and o.type == "ARMATURE")
    got = _world_dirs(imported, measure, frames)
    err = float(ext.retarget.angle_deg(got, want).max())
    record_property("fbx_roundtrip_max_deg", round(err, 3))
    assert err < 1.0, err


def test_cli_armature_option_on_a_mapped_rig(ext, tmp_path: Path) -> None:
    """``--armature NAME`` runs the batch command on a Mixamo-named rig (detected on the way)."""
    scene_with_strip(tmp_path)
    arm, _ = mixamo_armature(ext, name="Hero")
    ext.map_detection.map_bones(arm)
    blend = tmp_path / "hero.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    out = tmp_path / "takes"
    rc = ext.batch_command.run_cli(["--blend", str(blend), "--out", str(out), "--armature", "Hero",
                                  "--candidates", "1", "--format", "npz"])
    assert rc == 0
    files = list(out.glob("*.npz"))
    assert len(files) == 1
    with np.load(files[0]) as data:
        poses = data["poses"]
    assert poses.shape[1] == 165 and np.abs(poses[:, 3:66]).max() > 0.05  # body motion came back as SMPL-X


def test_rig_panel_shows_and_edits_the_map(ext, tmp_path: Path) -> None:
    """The Rig panel: Map Bones before a map exists; then the scheme, the joint -> bone rows (a bone
    picker each, unmapped and unknown bones marked) and what is folded."""
    import types

    from test_sidebar import CheckedLayout, _draw_all

    sb = ext.sidebar
    scene_with_strip(tmp_path)
    arm, _ = mixamo_armature(ext, prefix="")
    drawn = _draw_all([sb.VIEW3D_PT_speech_gestures_rig])
    assert ("operator", "speech_gestures.map_bones") in drawn, drawn
    ret, out = run_op(bpy.ops.speech_gestures.map_bones)
    assert ret == {"FINISHED"} and "Humanoid" in out, out
    settings = arm.data.speech_gestures
    next(r for r in settings.joints if r.joint == "spine2").bone = ""  # by hand: a folded joint
    next(r for r in settings.joints if r.joint == "jaw" or r.joint == "left_pinky3").bone = "Nope"
    drawn = _draw_all([sb.VIEW3D_PT_speech_gestures_rig])
    labels = [str(t) for k, t in drawn if k == "label"]
    assert "Bone map: Manual" in labels and any("No bone for spine2" in t for t in labels), labels
    assert any("Unknown bones for left_pinky3" in t for t in labels), labels
    rows: list = []
    fake = types.SimpleNamespace()
    for row in settings.joints:
        sb.SPEECH_GESTURES_UL_bone_map.draw_item(fake, bpy.context, CheckedLayout(rows), settings, row, 0, None, "", 0)
    assert sum(1 for k, _ in rows if k == "prop_search") == len(ext.bone_names.MAP_JOINTS)
    # an unknown bone is reported by name when the map is used, not skipped
    with pytest.raises(Exception, match="Nope"):
        ext.target.rig_target(arm)


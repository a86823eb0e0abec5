"""core/rig/bone_names.py: bone map detection from names and the bone tree."""

from speech_gestures.core.rig.bone_names import detect_bone_map, split_side


def tree(edges):
    """[(name, parent name or None)] -> (names, parents)."""
    names = [n for n, _ in edges]
    return names, [names.index(p) if p else -1 for _, p in edges]


def mixamo(prefix="mixamorig:", fingers=True):
    e = [("Hips", None), ("Spine", "Hips"), ("Spine1", "Spine"), ("Spine2", "Spine1"), ("Neck", "Spine2"),
         ("Head", "Neck"), ("HeadTop_End", "Head")]
    for s in ("Left", "Right"):
        e += [(f"{s}Shoulder", "Spine2"), (f"{s}Arm", f"{s}Shoulder"), (f"{s}ForeArm", f"{s}Arm"),
              (f"{s}Hand", f"{s}ForeArm"), (f"{s}UpLeg", "Hips"), (f"{s}Leg", f"{s}UpLeg"),
              (f"{s}Foot", f"{s}Leg"), (f"{s}ToeBase", f"{s}Foot"), (f"{s}Toe_End", f"{s}ToeBase")]
        if fingers:
            for f in ("Thumb", "Index", "Middle", "Ring", "Pinky"):
                for k in range(1, 5):
                    e.append((f"{s}Hand{f}{k}", f"{s}Hand" if k == 1 else f"{s}Hand{f}{k - 1}"))
    return [(prefix + n, prefix + p if p else None) for n, p in e]


def test_split_side():
    assert split_side("LeftForeArm") == ("left", "forearm")
    assert split_side("UpperArm.L") == ("left", "upperarm")
    assert split_side("upperarm_r") == ("right", "upperarm")
    assert split_side("L_Elbow") == ("left", "elbow")
    assert split_side("spine_01") == ("", "spine01")


def test_mixamo_any_prefix():
    for prefix in ("mixamorig:", "mixamorig1:", "Ch07_", ""):
        d = detect_bone_map(*tree(mixamo(prefix)))
        b = d.bones
        assert b["left_shoulder"] == prefix + "LeftArm" and b["left_collar"] == prefix + "LeftShoulder"
        assert b["left_elbow"] == prefix + "LeftForeArm" and b["right_wrist"] == prefix + "RightHand"
        assert b["left_hip"] == prefix + "LeftUpLeg" and b["left_knee"] == prefix + "LeftLeg"
        assert (b["spine1"], b["spine2"], b["spine3"]) == tuple(prefix + n for n in ("Spine", "Spine1", "Spine2"))
        assert b["left_index3"] == prefix + "LeftHandIndex3" and "left_index4" not in b
        assert b["left_foot"] == prefix + "LeftToeBase" and b["pelvis"] == prefix + "Hips"
        assert len(b) == 22 + 30


def test_unreal_five_bone_spine():
    e = [("root", None), ("pelvis", "root")] + [(f"spine_0{k}", "pelvis" if k == 1 else f"spine_0{k - 1}")
                                                  for k in range(1, 6)]
    e += [("neck_01", "spine_05"), ("neck_02", "neck_01"), ("head", "neck_02")]
    for s in "lr":
        e += [(f"clavicle_{s}", "spine_05"), (f"upperarm_{s}", f"clavicle_{s}"), (f"lowerarm_{s}", f"upperarm_{s}"),
              (f"hand_{s}", f"lowerarm_{s}"), (f"thigh_{s}", "pelvis"), (f"calf_{s}", f"thigh_{s}"),
              (f"foot_{s}", f"calf_{s}"), (f"ball_{s}", f"foot_{s}"), (f"upperarm_twist_01_{s}", f"upperarm_{s}")]
    b = detect_bone_map(*tree(e)).bones
    assert (b["spine1"], b["spine2"], b["spine3"]) == ("spine_01", "spine_03", "spine_05")
    assert (b["neck"], b["head"]) == ("neck_01", "head")
    assert (b["left_collar"], b["left_shoulder"], b["left_elbow"], b["right_knee"]) == (
        "clavicle_l", "upperarm_l", "lowerarm_l", "calf_r")


def test_robot_style_no_hand_bone():
    e = [("Bone", None), ("Body", "Bone"), ("Hips", "Body"), ("Abdomen", "Hips"), ("Torso", "Abdomen"),
         ("Neck", "Torso"), ("Head", "Neck")]
    for s in "LR":
        e += [(f"Shoulder.{s}", "Torso"), (f"UpperArm.{s}", f"Shoulder.{s}"), (f"LowerArm.{s}", f"UpperArm.{s}"),
              (f"Palm1.{s}", f"LowerArm.{s}"), (f"Palm2.{s}", f"LowerArm.{s}"), (f"Middle1.{s}", f"Palm2.{s}"),
              (f"Index.{s}", f"Palm1.{s}"), (f"UpperLeg.{s}", "Body"), (f"LowerLeg.{s}", f"UpperLeg.{s}"),
              (f"Foot.{s}", "Bone")]
    b = detect_bone_map(*tree(e)).bones
    assert b["left_wrist"] == "Palm2.L" and b["left_index1"] == "Index.L" and b["left_middle1"] == "Middle1.L"
    assert (b["spine1"], b["spine3"], b["pelvis"]) == ("Abdomen", "Torso", "Hips") and "spine2" not in b
    assert b["left_collar"] == "Shoulder.L" and b["left_hip"] == "UpperLeg.L" and b["right_ankle"] == "Foot.R"


def test_rigify_fk_controls():
    names = ["root", "torso", "spine_fk.002", "spine_fk.003", "neck", "head", "DEF-spine"]
    for s in "LR":
        names += [f"shoulder.{s}", f"upper_arm_fk.{s}", f"forearm_fk.{s}", f"hand_fk.{s}", f"thigh_fk.{s}",
                  f"shin_fk.{s}", f"foot_fk.{s}", f"DEF-upper_arm.{s}", f"upper_arm_ik.{s}"]
    d = detect_bone_map(names, [-1] + [0] * (len(names) - 1))
    assert d.scheme == "Rigify"
    assert d.bones["left_shoulder"] == "upper_arm_fk.L" and d.bones["spine3"] == "spine_fk.003"


def test_joint_style_names():
    e = [("Pelvis", None), ("Spine", "Pelvis"), ("Neck", "Spine"), ("Head", "Neck")]
    for s in "LR":
        e += [(f"{s}_Shoulder", "Spine"), (f"{s}_Elbow", f"{s}_Shoulder"), (f"{s}_Wrist", f"{s}_Elbow"),
              (f"{s}_Hip", "Pelvis"), (f"{s}_Knee", f"{s}_Hip"), (f"{s}_Ankle", f"{s}_Knee")]
    b = detect_bone_map(*tree(e)).bones
    assert (b["left_shoulder"], b["left_elbow"], b["left_wrist"]) == ("L_Shoulder", "L_Elbow", "L_Wrist")
    assert b["right_hip"] == "R_Hip" and b["spine3"] == "Spine"

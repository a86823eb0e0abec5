"""core/rig/bone_map_file.py: saved bone maps (JSON) and the bundled presets."""

import json
import os

import pytest

from speech_gestures.core.rig.bone_map_file import (FORMAT, PRESETS_DIR, BoneMapFile, match_bones, preset, presets, read_bone_map_file, save_bone_map_file, shared_prefix)
from speech_gestures.core.rig.bone_names import MAP_JOINTS, detect_bone_map
from speech_gestures.core.motion.skeleton import SMPLX_JOINT_NAMES, SMPLX_PARENTS
from speech_gestures.errors import InputError

HERO = BoneMapFile(joints={"pelvis": "mixamorig:Hips", "left_elbow": "mixamorig:LeftForeArm",
                           "left_shoulder": "mixamorig:LeftArm"}, scheme="Humanoid", armature="Hero")


def test_round_trip_in_map_joint_order(tmp_path):
    path = save_bone_map_file(tmp_path / "hero", HERO)
    assert path == tmp_path / "hero.json"  # the suffix is added
    doc = json.loads(path.read_text())
    assert doc["format"] == FORMAT and doc["version"] == 1 and doc["scheme"] == "Humanoid"
    assert list(doc["joints"]) == ["pelvis", "left_shoulder", "left_elbow"]  # MAP_JOINTS order
    assert read_bone_map_file(path) == HERO
    assert os.listdir(tmp_path) == ["hero.json"]  # no staging file left behind


def test_overwrite_is_atomic_and_bad_targets_are_refused(tmp_path):
    path = save_bone_map_file(tmp_path / "map.json", HERO)
    other = BoneMapFile(joints={"head": "Head"}, scheme="Manual")
    save_bone_map_file(path, other)
    assert read_bone_map_file(path) == other
    with pytest.raises(InputError, match="is a folder"):
        save_bone_map_file(tmp_path, HERO)
    with pytest.raises(InputError, match="does not exist"):
        save_bone_map_file(tmp_path / "nope" / "map.json", HERO)
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        save_bone_map_file(ro / "map.json", HERO)
        ro.chmod(0o500)
        try:
            with pytest.raises(InputError, match="Could not write the bone map"):
                save_bone_map_file(ro / "map.json", other)
            assert read_bone_map_file(ro / "map.json") == HERO  # the old file is whole
        finally:
            ro.chmod(0o700)


@pytest.mark.parametrize("text, message", [
    ("{not json", "damaged: not valid JSON"),
    ("[1, 2]", "not a Speech Gestures bone map"),
    (json.dumps({"format": "other", "joints": {}}), "not a Speech Gestures bone map"),
    (json.dumps({"format": FORMAT, "version": 7, "joints": {"head": "Head"}}), "newer Speech Gestures"),
    (json.dumps({"format": FORMAT, "version": "1", "joints": {"head": "Head"}}), "no valid format version"),
    (json.dumps({"format": FORMAT, "version": 1, "joints": {}}), "maps no joint"),
    (json.dumps({"format": FORMAT, "version": 1, "joints": {"tail": "Tail"}}), "joints SMPL-X does not have: tail"),
    (json.dumps({"format": FORMAT, "version": 1, "joints": {"head": ""}}), "no bone name for head"),
    (json.dumps({"format": FORMAT, "version": 1, "joints": {"head": 3}}), "no bone name for head"),
], ids=["json", "list", "format", "newer", "version", "empty", "unknown", "blank", "number"])
def test_damaged_and_foreign_files(tmp_path, text, message):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as err:
        read_bone_map_file(path)
    assert err.value.hint  # says what to do


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_bone_map_file(tmp_path / "nope.json")
    with pytest.raises(InputError, match="is a folder"):
        read_bone_map_file(tmp_path)
    (tmp_path / "latin1.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(InputError, match="Could not read"):
        read_bone_map_file(tmp_path / "latin1.json")


def test_prefix_matching():
    bones = ["mixamorig1:Hips", "mixamorig1:LeftForeArm", "mixamorig1:LeftArm", "Camera_target"]
    m = BoneMapFile(joints={"pelvis": "Hips", "left_elbow": "LeftForeArm", "left_shoulder": "LeftArm",
                            "head": "Head"}, scheme="Humanoid", any_prefix=True)
    assert shared_prefix(list(m.joints.values()), bones) == "mixamorig1:"
    found, missing = match_bones(m, bones)
    assert found == {"pelvis": "mixamorig1:Hips", "left_elbow": "mixamorig1:LeftForeArm",
                     "left_shoulder": "mixamorig1:LeftArm"}
    assert missing == ["mixamorig1:Head"]
    # A saved map matches names exactly: another prefix finds nothing.
    assert match_bones(HERO, bones) == ({}, ["mixamorig:Hips", "mixamorig:LeftArm", "mixamorig:LeftForeArm"])
    # Names as they are win over a prefix that finds no more of them.
    assert shared_prefix(["Hips", "Head"], ["Hips", "Head", "x_Hips"]) == ""


def _tree_of(joints: dict[str, str], prefix: str) -> tuple[list[str], list[int]]:
    """A rig with exactly the map's bones, each parented to the bone of its nearest mapped SMPL-X ancestor."""
    names = [prefix + joints[j] for j in MAP_JOINTS if j in joints]
    index = {j: i for i, j in enumerate(j for j in MAP_JOINTS if j in joints)}
    parents = []
    for j in (j for j in MAP_JOINTS if j in joints):
        p = SMPLX_PARENTS[SMPLX_JOINT_NAMES.index(j)]
        while p >= 0 and SMPLX_JOINT_NAMES[p] not in index:
            p = SMPLX_PARENTS[p]
        parents.append(index[SMPLX_JOINT_NAMES[p]] if p >= 0 else -1)
    return names, parents


def test_presets_are_what_detection_finds():
    """Each bundled preset maps a rig with its bones exactly as detection does (one truth); the
    SMPL-X one is the joint names themselves (operators/rig/armature.py finds those)."""
    found = presets()
    assert set(found) == {p.stem for p in PRESETS_DIR.glob("*.json")} and len(found) >= 7
    for pid, p in found.items():
        assert p.name and p.description, pid
        assert {"left_shoulder", "right_shoulder", "left_elbow", "right_elbow"} <= set(p.joints), pid
        if pid == "smplx":
            assert p.scheme == "SMPL-X" and p.joints == {j: j for j in MAP_JOINTS}
            continue
        prefix = {"biped": "Bip01 ", "mixamo": "mixamorig:"}.get(pid, "")
        d = detect_bone_map(*_tree_of(p.joints, prefix))
        assert d.scheme == p.scheme, pid
        assert d.bones == {j: prefix + b for j, b in p.joints.items()}, pid
        names, _ = _tree_of(p.joints, prefix)
        assert match_bones(p, names) == (d.bones, []), pid
    with pytest.raises(InputError, match="no bone map preset 'nope'"):
        preset("nope")


# ---- issue 19: nothing blocks, nothing recurses, messages stay short, one bone per joint ----------

def test_a_fifo_is_refused_without_reading_it(tmp_path):
    fifo = tmp_path / "map.json"
    os.mkfifo(fifo)  # reading it would block until someone writes to it
    with pytest.raises(InputError, match="not a regular file"):
        read_bone_map_file(fifo)


def test_json_nested_100000_deep_is_a_damaged_file_not_a_recursion_error(tmp_path):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(InputError, match="damaged: not valid JSON"):
        read_bone_map_file(path)


def test_a_million_unknown_joints_give_a_short_message(tmp_path):
    path = tmp_path / "many.json"
    joints = {f"joint_{i}": "Bone" for i in range(1_000_000)}
    path.write_text(json.dumps({"format": FORMAT, "version": 1, "joints": joints}))
    with pytest.raises(InputError, match="larger than 1 MB"):
        read_bone_map_file(path)
    from speech_gestures.core.rig.bone_map_file import parse_bone_map

    with pytest.raises(InputError, match=r"\.\.\. and 999,990 more") as err:
        parse_bone_map({"format": FORMAT, "version": 1, "joints": joints}, "many.json")
    assert len(err.value.message) < 1000


def test_two_joints_may_not_share_a_bone(tmp_path):
    path = tmp_path / "one_bone.json"
    path.write_text(json.dumps({"format": FORMAT, "version": 1,
                                "joints": {"pelvis": "Hips", "head": "Hips", "left_elbow": "Hips"}}))
    with pytest.raises(InputError, match="3 joints the same bone 'Hips' \\(pelvis, head, left_elbow\\)") as err:
        read_bone_map_file(path)
    assert "folded" in err.value.hint


@pytest.mark.skipif(not os.path.isdir("/sys/kernel"), reason="no read-only /sys/kernel here")
def test_saving_into_a_read_only_place_is_an_input_error():
    """/sys is read-only even for root (the test machine runs as root, so chmod proves nothing)."""
    try:
        open("/sys/kernel/sg_probe.json", "wb").close()
        pytest.skip("/sys/kernel is writable here")
    except OSError:
        pass
    with pytest.raises(InputError, match="Could not write the bone map"):
        save_bone_map_file("/sys/kernel/map.json", HERO)

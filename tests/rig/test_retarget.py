"""core/rig/retarget.py: world-direction retargeting on synthetic targets built from the SMPL-X skeleton
(random bone axes and rolls, object rotation and scale, facing +Y or -Y, an A-pose, folded joints)."""

import numpy as np
import pytest

from speech_gestures.core.rig import retarget as rt
from speech_gestures.core.motion.rotations import aa_to_matrix, aa_to_quat
from speech_gestures.core.motion.skeleton import REST_JOINTS, SMPLX_JOINT_NAMES, SMPLX_PARENTS
from speech_gestures.errors import InputError

IDX = {n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}
Y_UP_TO_Z_UP = aa_to_matrix(np.array([np.pi / 2, 0.0, 0.0]))  # SMPL y-up -> Blender z-up, facing -Y


def take(n=40, seed=0, amp=0.5):
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None, None] / 20.0
    a, f, ph = rng.uniform(0.1, amp, (1, 21, 3)), rng.uniform(0.2, 1.2, (1, 21, 3)), rng.uniform(0, 6, (1, 21, 3))
    return aa_to_quat(a * np.sin(2 * np.pi * f * t + ph))  # (N, 21, 4)


def target(facing_plus_y=False, scale=1.0, a_pose_deg=0.0, drop=(), seed=1, prefix="t_"):
    """An SMPL-X-shaped skeleton in Blender world space with random bone orientations."""
    rng = np.random.default_rng(seed)
    rest = np.asarray(REST_JOINTS, np.float64).copy()
    if a_pose_deg:
        for side, sign in (("left", -1.0), ("right", 1.0)):
            pivot = rest[IDX[f"{side}_shoulder"]]
            rot = aa_to_matrix(np.array([0.0, 0.0, sign * np.radians(a_pose_deg)]))  # about forward (z)
            arm = [i for i, n in enumerate(SMPLX_JOINT_NAMES) if n.startswith(side) and
                   (n.endswith(("elbow", "wrist")) or i >= 25)]
            rest[arm] = (rest[arm] - pivot) @ rot.T + pivot
    obj = Y_UP_TO_Z_UP
    if facing_plus_y:
        obj = aa_to_matrix(np.array([0.0, 0.0, np.pi])) @ obj
    heads = (rest * scale) @ obj.T + np.array([0.3, -2.0, 0.1])
    keep = [i for i, n in enumerate(SMPLX_JOINT_NAMES) if n not in drop]
    parents = []
    for i in keep:
        p = SMPLX_PARENTS[i]
        while p >= 0 and SMPLX_JOINT_NAMES[p] in drop:
            p = SMPLX_PARENTS[p]
        parents.append(keep.index(p) if p >= 0 else -1)
    rots = aa_to_matrix(rng.normal(0, 1.5, (len(keep), 3)))
    skel = rt.TargetSkeleton(names=tuple(prefix + SMPLX_JOINT_NAMES[i] for i in keep), parents=tuple(parents),
                             rest_rot=rots, heads=heads[keep])
    bone_map = {SMPLX_JOINT_NAMES[i]: prefix + SMPLX_JOINT_NAMES[i] for i in keep}
    return skel, bone_map


def directions(skel, plan, quats):
    """Measured segments of the posed target, in its body frame (SMPL frame axes)."""
    pos = rt.pose_target(skel, plan.bones, plan.to_bones(quats))  # (N, B, 3)
    idx = {n: i for i, n in enumerate(skel.names)}
    out = {}
    for k, segs in rt.MEASURED_SEGMENTS.items():
        d = np.stack([pos[:, idx["t_" + b]] - pos[:, idx["t_" + a]] for a, b in segs], axis=1)
        out[k] = d @ plan.frame  # world -> body frame: B^T d
    return out


@pytest.mark.parametrize("facing_plus_y", [False, True])
@pytest.mark.parametrize("a_pose", [0.0, 30.0])
def test_directions_match_whatever_rest_axes_facing_scale(facing_plus_y, a_pose):
    skel, bone_map = target(facing_plus_y, scale=100.0, a_pose_deg=a_pose)
    plan = rt.RetargetPlan.build(bone_map, skel)
    q = take()
    got = directions(skel, plan, q)
    want = rt.smplx_segment_directions(q)
    for k in want:
        assert rt.angle_deg(got[k], want[k]).max() < 1e-4, k


def test_rest_pose_becomes_the_smplx_rest_directions():
    """An A-pose target keyed with the identity take stands in SMPL-X's T-pose directions."""
    skel, bone_map = target(a_pose_deg=28.0)
    plan = rt.RetargetPlan.build(bone_map, skel)
    ident = np.tile([1.0, 0.0, 0.0, 0.0], (1, 21, 1))
    got = directions(skel, plan, ident)
    want = rt.smplx_segment_directions(ident)
    assert rt.angle_deg(got["upper_arm"], want["upper_arm"]).max() < 1e-4
    # and the pelvis (unanimated by the model) keeps its rest orientation
    i = plan.bones.index("t_pelvis")
    assert plan.joint_of[i] == -1
    np.testing.assert_allclose(plan.to_bones(ident)[0, i], [1, 0, 0, 0], atol=1e-9)


def test_folded_joints_keep_the_limbs_right():
    """No collars, a two-bone spine: arms stay exact, the spine close (segment lengths differ)."""
    skel, bone_map = target(drop=("left_collar", "right_collar", "spine2"), a_pose_deg=20.0)
    plan = rt.RetargetPlan.build(bone_map, skel)
    assert set(plan.folded) == {"left_collar", "right_collar", "spine2"}
    q = take(seed=3)
    got, want = directions(skel, plan, q), rt.smplx_segment_directions(q)
    assert rt.angle_deg(got["upper_arm"], want["upper_arm"]).max() < 1e-4
    assert rt.angle_deg(got["forearm"], want["forearm"]).max() < 1e-4
    assert rt.angle_deg(got["spine"], want["spine"]).mean() < 3.0


def test_unmapped_bones_between_follow_rigidly():
    """A bone left out of the map (here spine2) is keyed with the identity and said to follow."""
    skel, bone_map = target()
    bone_map["spine2"] = ""
    plan = rt.RetargetPlan.build(bone_map, skel)
    i = plan.bones.index("t_spine2")
    assert plan.joint_of[i] == -1 and ("t_spine2", "t_spine1") in plan.shared
    q = take(seed=4)
    np.testing.assert_allclose(np.abs(plan.to_bones(q)[:, i, 0]), 1.0, atol=1e-9)
    got, want = directions(skel, plan, q), rt.smplx_segment_directions(q)
    assert rt.angle_deg(got["forearm"], want["forearm"]).max() < 1e-4
    assert any("spine2" in line for line in plan.describe())


def test_inverse_gives_the_take_back():
    skel, bone_map = target(facing_plus_y=True, a_pose_deg=25.0)
    plan = rt.RetargetPlan.build(bone_map, skel)
    q = take(seed=5)
    back = plan.to_smplx(plan.to_bones(q))
    dots = np.abs(np.sum(back * q, axis=-1))
    assert dots.min() > 1 - 1e-8


def test_hand_bones_are_constant():
    skel, bone_map = target()
    plan = rt.RetargetPlan.build(bone_map, skel)
    hand = np.array(plan.hand)
    assert hand.sum() == 30
    out = plan.to_bones(take(seed=6))
    np.testing.assert_allclose(out[:, hand], np.broadcast_to(out[:1, hand], out[:, hand].shape), atol=1e-9)


def test_bad_maps_say_what_is_wrong():
    skel, bone_map = target()
    with pytest.raises(InputError, match="left_elbow"):
        rt.RetargetPlan.build({k: v for k, v in bone_map.items() if k != "left_elbow"}, skel)
    with pytest.raises(InputError, match="does not have"):
        rt.RetargetPlan.build({**bone_map, "head": "nope"}, skel)
    with pytest.raises(InputError, match="both"):
        rt.RetargetPlan.build({**bone_map, "head": bone_map["neck"]}, skel)

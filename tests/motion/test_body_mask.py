"""Body masks (core/motion/body_mask.py): the named joint sets and custom ones."""

import pytest

from speech_gestures.core.motion.body_mask import MASKS, hands_in, mask_joints
from speech_gestures.core.motion.skeleton import BODY_JOINT_NAMES
from speech_gestures.errors import InputError


def test_named_masks() -> None:
    assert mask_joints("FULL") == BODY_JOINT_NAMES
    upper = set(mask_joints("UPPER"))
    assert upper == {"spine1", "spine2", "spine3", "neck", "head", "left_collar", "right_collar", "left_shoulder",
                     "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist"}
    assert set(mask_joints("arms")) == upper - {"spine1", "spine2", "spine3", "neck", "head"}
    assert not any("hip" in j or "knee" in j or "ankle" in j or "foot" in j for j in upper)
    for joints in MASKS.values():  # skeleton order
        assert list(joints) == [j for j in BODY_JOINT_NAMES if j in joints]


def test_custom_mask() -> None:
    assert mask_joints("CUSTOM", ["head", "neck"]) == ("neck", "head")
    assert hands_in(("left_wrist", "neck")) == (True, False)
    with pytest.raises(InputError, match="no joint"):
        mask_joints("CUSTOM", [])
    with pytest.raises(InputError, match="unknown joints: tail"):
        mask_joints("CUSTOM", ["tail"])
    with pytest.raises(InputError, match="Unknown body mask"):
        mask_joints("LEGS")

"""Body masks: which SMPL-X body joints a take keys (no Blender needed).

``UPPER`` (the default for co-speech gestures): spine, chest, neck, head, collars, arms, hands.
``FULL``: every body joint (what takes keyed before masks existed). ``ARMS``: collars, arms, hands.
``CUSTOM``: a joint set chosen by the artist. Hands (the finger bones) follow their wrist.
The pelvis (root) is never keyed from a mask: root motion stays the artist's.
"""

from __future__ import annotations

from typing import Iterable

from ...errors import InputError
from .skeleton import BODY_JOINT_NAMES

_ARMS = ("left_collar", "right_collar", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
         "left_wrist", "right_wrist")
MASKS: dict[str, tuple[str, ...]] = {
    "UPPER": tuple(j for j in BODY_JOINT_NAMES if j in ("spine1", "spine2", "spine3", "neck", "head") + _ARMS),
    "FULL": BODY_JOINT_NAMES,
    "ARMS": tuple(j for j in BODY_JOINT_NAMES if j in _ARMS),
}
DEFAULT_MASK = "UPPER"
CUSTOM = "CUSTOM"
MASK_NAMES: tuple[str, ...] = ("UPPER", "FULL", "ARMS", CUSTOM)


def mask_joints(mask: str, custom: Iterable[str] = ()) -> tuple[str, ...]:
    """The body joints of ``mask``, in BODY_JOINT_NAMES order; ``custom`` names them for CUSTOM.
    InputError for an unknown mask, unknown joint names or an empty custom set."""
    mask = str(mask).upper()
    if mask in MASKS:
        return MASKS[mask]
    if mask != CUSTOM:
        raise InputError(f"Unknown body mask {mask!r}.", f"Use one of {', '.join(MASK_NAMES)}.")
    chosen = set(custom)
    unknown = sorted(chosen - set(BODY_JOINT_NAMES))
    if unknown:
        raise InputError(f"The custom body mask names unknown joints: {', '.join(unknown)}.",
                         "Use SMPL-X body joint names (spine1, left_shoulder, ...).")
    if not chosen:
        raise InputError("The custom body mask has no joint.", "Tick at least one joint in the Body Mask list.")
    return tuple(j for j in BODY_JOINT_NAMES if j in chosen)


def hands_in(joints: Iterable[str]) -> tuple[bool, bool]:
    """(left, right): whether the fingers of each hand are keyed (they follow their wrist)."""
    js = set(joints)
    return "left_wrist" in js, "right_wrist" in js

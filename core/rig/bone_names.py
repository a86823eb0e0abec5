"""Detect which bone of a humanoid armature plays which SMPL-X joint, from bone names and the tree.

Recognised (a Rigify rig is recognised by its FK controls first):

- ``Rigify``: the rig ``rigify_generate`` makes; its FK controls (``upper_arm_fk.L``, ``forearm_fk.L``,
  ``hand_fk.L``, ``thigh_fk.L``, ``shin_fk.L``, ``foot_fk.L``, ``toe_fk.L``, ``spine_fk.002`` /
  ``.003``, ``neck``, ``head``). Its DEF and ORG bones follow them through constraints once the limbs
  are switched to FK (the adapter does that through Rigify's own properties). The collars are left
  out (folded into the upper arms): the arm chain hangs off ``ORG-shoulder``, which follows the
  ``shoulder`` control through a constraint, not through the bone tree the retargeting walks.
- ``Humanoid``: Mixamo (``mixamorig:`` or any common prefix: ``Hips``, ``Spine``, ``Spine1``,
  ``LeftArm``, ``LeftForeArm``, ``LeftUpLeg``, ``LeftLeg``, ``LeftHandIndex1``), Blender-style
  ``.L/.R`` (``UpperArm.L``), ``_l/_r`` and Unreal (``upperarm_l``, ``lowerarm_l``, ``clavicle_l``,
  ``spine_01``, ``thigh_l``, ``calf_l``, ``ball_l``), Unity (``LeftUpperArm``, ``Chest``), ``L_``/``R_``
  and 3ds Max Biped (``Bip01 L UpperArm``) names. The spine is found from the tree: the bones between
  the pelvis and the neck, spread over SMPL-X's three spine joints (first, middle, last).

Names are compared without case, separators or a prefix shared by every bone.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Sequence

from ..motion.hand_pose import FINGER_JOINT_NAMES
from ..motion.skeleton import BODY_JOINT_NAMES

# The rows of a bone map: the joints a take keys (pelvis, 21 body joints, 30 finger joints).
MAP_JOINTS: tuple[str, ...] = ("pelvis",) + BODY_JOINT_NAMES + FINGER_JOINT_NAMES

_FINGERS = {"thumb": "thumb", "index": "index", "middle": "middle", "ring": "ring", "pinky": "pinky",
            "little": "pinky", "pinkie": "pinky"}

# normalised base name (no side, no separators) -> SMPL-X joint suffix (side added later)
_SIDED = {
    "shoulder": "collar", "clavicle": "collar", "collar": "collar", "collarbone": "collar",
    "arm": "shoulder", "upperarm": "shoulder", "uparm": "shoulder", "humerus": "shoulder",
    "forearm": "elbow", "lowerarm": "elbow", "loarm": "elbow", "elbow": "elbow",
    "hand": "wrist", "wrist": "wrist",
    "upleg": "hip", "upperleg": "hip", "thigh": "hip", "hip": "hip", "femur": "hip",
    "leg": "knee", "lowerleg": "knee", "loleg": "knee", "calf": "knee", "shin": "knee", "knee": "knee",
    "foot": "ankle", "ankle": "ankle",
    "toebase": "foot", "toe": "foot", "toes": "foot", "toe0": "foot", "ball": "foot",
}
_PHALANX = {"proximal": 1, "intermediate": 2, "distal": 3}  # Unity's finger segments
_BIPED_FINGERS = ("thumb", "index", "middle", "ring", "pinky")  # Biped's Finger0 .. Finger4
_CENTRE = {"hips": "pelvis", "hip": "pelvis", "pelvis": "pelvis", "head": "head"}
_NECK = re.compile(r"^neck\d*$")

_RIGIFY = {
    "spine2": "spine_fk.002", "spine3": "spine_fk.003", "neck": "neck", "head": "head",
    **{f"{s}_{j}": f"{b}.{S}" for s, S in (("left", "L"), ("right", "R")) for j, b in (
        ("shoulder", "upper_arm_fk"), ("elbow", "forearm_fk"), ("wrist", "hand_fk"),
        ("hip", "thigh_fk"), ("knee", "shin_fk"), ("ankle", "foot_fk"), ("foot", "toe_fk"))},
}


@dataclass(frozen=True)
class Detected:
    """A detected bone map: SMPL-X joint name -> bone name, and which naming scheme it came from."""

    bones: dict[str, str]
    scheme: str


PREFIX_ENDS = ":_ |.-"  # a prefix shared by a rig's bones ends in one of these (``mixamorig:``, ``Bip01 ``, ``Ch07_``)


def _common_prefix(names: Sequence[str]) -> str:
    """A prefix every name shares, cut after a separator (``mixamorig:``, ``Bip01 ``, ``Character1_``)."""
    if len(names) < 2:
        return ""
    first = min(names)
    last = max(names)
    n = 0
    while n < min(len(first), len(last)) and first[n] == last[n]:
        n += 1
    prefix = first[:n]
    cut = max(prefix.rfind(c) for c in PREFIX_ENDS)
    return prefix[: cut + 1] if cut >= 0 else ""


def split_side(name: str) -> tuple[str, str]:
    """(side 'left' / 'right' / '', normalised base) of a bone name without its common prefix."""
    s = name.strip()
    side = ""
    low = s.lower()
    m = re.match(r"^(left|right)(?=[A-Z_.\- ]|$)", s, re.IGNORECASE) or re.match(r"^(left|right)", low)
    if m:
        side, low = m.group(1).lower(), low[m.end():]
    else:
        m = re.search(r"[._\- ](l|r|left|right)$", low)
        if m:
            side, low = ("left" if m.group(1).startswith("l") else "right"), low[: m.start()]
        else:
            m = re.match(r"^(l|r)[._\- ]", low)
            if m:
                side, low = ("left" if m.group(1) == "l" else "right"), low[m.end():]
    base = re.sub(r"[^a-z0-9]", "", low)
    return side, base


def _finger(base: str) -> tuple[str, int] | None:
    """(finger, 1..3) of a finger bone base name (``handindex1``, ``index``, ``index02``,
    ``indexproximal``, ``finger12``), else None."""
    m = re.match(r"^finger([0-4])([12])?$", base)  # Biped: Finger<finger><segment - 1>, no digit = segment 1
    if m:
        return _BIPED_FINGERS[int(m.group(1))], 1 + int(m.group(2) or 0)
    m = re.match(r"^(?:hand|finger|f)?(thumb|index|middle|ring|pinky|pinkie|little)(?:finger)?"
                 r"(?:0?(\d)|(proximal|intermediate|distal))?$", base)
    if not m:
        return None
    k = int(m.group(2)) if m.group(2) else _PHALANX.get(m.group(3) or "", 1)
    return (_FINGERS[m.group(1)], k) if 1 <= k <= 3 else None


def _depth(i: int, parents: Sequence[int]) -> int:
    d = 0
    while parents[i] >= 0:
        i, d = parents[i], d + 1
    return d


def _ancestors(i: int, parents: Sequence[int]) -> list[int]:
    out = []
    while parents[i] >= 0:
        i = parents[i]
        out.append(i)
    return out


def _rigify(names: Sequence[str]) -> dict[str, str]:
    have = set(names)
    if not {"upper_arm_fk.L", "forearm_fk.L", "upper_arm_fk.R", "forearm_fk.R"} <= have:
        return {}
    return {j: b for j, b in _RIGIFY.items() if b in have}


def _humanoid(names: Sequence[str], parents: Sequence[int]) -> dict[str, str]:
    prefix = _common_prefix(names)
    parsed = [split_side(n[len(prefix):]) for n in names]
    by_depth = sorted(range(len(names)), key=lambda i: _depth(i, parents))
    found: dict[str, int] = {}
    joint_style = any(base == "elbow" for _, base in parsed) and not any(
        base in {"arm", "upperarm", "uparm"} for _, base in parsed)
    for i in by_depth:  # shallowest first: a name's first bone wins
        side, base = parsed[i]
        joint = None
        if side:
            role = _SIDED.get(base)
            if role == "collar" and base == "shoulder" and joint_style:
                role = "shoulder"
            if role is not None:
                joint = f"{side}_{role}"
            else:
                fk = _finger(base)
                if fk is not None:
                    joint = f"{side}_{fk[0]}{fk[1]}"
        elif base in _CENTRE:
            joint = _CENTRE[base]
        if joint is not None and joint not in found:
            found[joint] = i
    # Hands without a hand bone (palms hanging off the forearm): the palm leading to the middle finger.
    for side in ("left", "right"):
        if f"{side}_wrist" in found or f"{side}_elbow" not in found:
            continue
        kids = [i for i in range(len(names)) if parents[i] == found[f"{side}_elbow"] and "palm" in parsed[i][1]]
        middle = found.get(f"{side}_middle1")
        kids.sort(key=lambda i: (middle is None or i not in _ancestors(middle, parents), names[i]))
        if kids:
            found[f"{side}_wrist"] = kids[0]
    # Neck: the shallowest neck-named ancestor of the head.
    head = found.get("head")
    if head is not None:
        necks = [a for a in _ancestors(head, parents) if _NECK.match(parsed[a][1])]
        if necks:
            found["neck"] = necks[-1]
        elif parents[head] >= 0:
            found["neck"] = parents[head]
    # Spine: the bones between the pelvis and the neck, over spine1 / spine2 / spine3.
    neck = found.get("neck")
    if neck is not None:
        up = _ancestors(neck, parents)
        pelvis = found.get("pelvis")
        if pelvis is None or pelvis not in up:
            thighs = [found[j] for j in ("left_hip", "right_hip") if j in found]
            common = [a for a in up if all(a in _ancestors(t, parents) for t in thighs)] if thighs else []
            pelvis = common[0] if common else None
            if pelvis is not None:
                found["pelvis"] = pelvis
        if pelvis is not None:
            chain = list(reversed(up[: up.index(pelvis)]))  # pelvis (exclusive) -> neck (exclusive)
            collars = [found[j] for j in ("left_collar", "right_collar", "left_shoulder", "right_shoulder")
                       if j in found]
            # spine3 is the bone the shoulders hang off (the chest), when it is in the chain
            chest = next((parents[c] for c in collars if parents[c] in chain), None)
            if chest is not None:
                chain = chain[: chain.index(chest) + 1]
            if len(chain) >= 3:
                found.update(spine1=chain[0], spine2=chain[len(chain) // 2], spine3=chain[-1])
            elif len(chain) == 2:
                found.update(spine1=chain[0], spine3=chain[1])
            elif len(chain) == 1:
                found.update(spine3=chain[0])
    return {j: names[i] for j, i in found.items()}


def detect_bone_map(names: Sequence[str], parents: Sequence[int]) -> Detected:
    """The best bone map for an armature's bone ``names`` with ``parents`` (index, -1 for roots)."""
    rigify = _rigify(names)
    if rigify:  # specific: its FK controls, never its ORG/DEF bones (nor its fingers, driven by MCH chains)
        return Detected(rigify, "Rigify")
    return Detected(_humanoid(names, parents), "Humanoid")

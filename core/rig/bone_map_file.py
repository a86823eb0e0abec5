"""Bone maps as files: a rig's saved map (JSON) and the bundled presets. No Blender here.

A saved map (format version 1, UTF-8 JSON)::

    {"format": "speech_gestures.bone_map", "version": 1, "scheme": "Humanoid", "armature": "Hero",
     "joints": {"pelvis": "mixamorig:Hips", "left_elbow": "mixamorig:LeftForeArm", ...}}

``joints`` maps SMPL-X joints (the rows of :data:`~.bone_names.MAP_JOINTS`) to bone names; joints
without a bone are left out. ``scheme`` is what the map was detected as (``SMPL-X``, ``Rigify``,
``Humanoid``) or ``Manual``; ``armature`` only says where it came from.

Presets (``bone_map_presets/*.json`` beside this module, shipped in the extension) are the same
format plus ``name`` (the menu label), ``description`` and ``"any_prefix": true``: they hold a naming
scheme's standard names, which a rig may carry behind a prefix all its bones share
(``mixamorig1:Hips``, ``Bip001 L Hand``). tests/rig/test_bone_map_file.py checks that each preset is
exactly what bone-name detection (core/rig/bone_names.py) finds on a rig with those bones.

The operators (operators/rig/map_storage.py, map_files.py) read and write the armature; this module only turns maps into
files and back, and matches a map's names against a rig's bone names.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from ...errors import InputError
from .bone_names import MAP_JOINTS, PREFIX_ENDS
from ..output_files import write_file_atomic

FORMAT = "speech_gestures.bone_map"
VERSION = 1  # the newest format this module reads and the one it writes
PRESETS_DIR = Path(__file__).with_name("bone_map_presets")
_PICK = "Pick a bone map saved with Save Bone Map (a .json file)."
MAX_BYTES = 1 << 20  # a map of every joint is ~3 kB: far larger files are not bone maps
_LISTED = 10  # names an error message lists before "... and N more"


@dataclass(frozen=True)
class BoneMapFile:
    """A bone map as stored in a file: SMPL-X joint -> bone name, and how it was made."""

    joints: dict[str, str]          # joint -> bone, mapped joints only, MAP_JOINTS order
    scheme: str                     # SMPL-X / Rigify / Humanoid / Manual
    armature: str = ""              # the armature it was saved from ('' for presets)
    name: str = ""                  # a preset's menu label
    description: str = ""           # a preset's tooltip
    any_prefix: bool = False        # names may sit behind a prefix shared by the rig's bones (presets)

    def to_json(self) -> str:
        doc = {"format": FORMAT, "version": VERSION, "scheme": self.scheme, "armature": self.armature,
               "joints": {j: self.joints[j] for j in MAP_JOINTS if self.joints.get(j)}}
        if self.name:
            doc.update(name=self.name, description=self.description, any_prefix=self.any_prefix)
        return json.dumps(doc, indent=1) + "\n"


def save_bone_map_file(path: str | os.PathLike, bone_map: BoneMapFile) -> Path:
    """Write ``bone_map`` to ``path`` (``.json`` added when it has another suffix), atomically: a
    reader sees the old file or the whole new one. Returns the path written; InputError when it
    cannot be written (a folder, a missing or read-only folder)."""
    path = Path(path).expanduser().absolute()
    if path.is_dir():
        raise InputError(f"{path} is a folder.", "Give the bone map a file name ending in .json.")
    if path.suffix.lower() != ".json":
        path = path.with_name(path.name + ".json")
    if not path.parent.is_dir():
        raise InputError(f"The folder {path.parent} does not exist.", "Pick an existing folder for the bone map.")
    data = bone_map.to_json().encode("utf-8")
    return write_file_atomic(path, lambda f: f.write(data), "the bone map")


def read_bone_map_file(path: str | os.PathLike) -> BoneMapFile:
    """The bone map in ``path``; InputError saying what is wrong with a missing, unreadable,
    damaged or foreign file, or one written by a newer version."""
    path = Path(path).expanduser()
    if path.is_dir():
        raise InputError(f"{path} is a folder, not a bone map file.", _PICK)
    if path.exists() and not path.is_file():  # a FIFO or a device would block Blender on the read
        raise InputError(f"{path} is not a regular file (a pipe or a device), not a bone map file.", _PICK)
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_BYTES + 1)
        if len(data) > MAX_BYTES:
            raise InputError(f"{path.name} is larger than {MAX_BYTES >> 20} MB: not a bone map file.", _PICK)
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise InputError(f"The bone map file {path} does not exist.", _PICK) from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"Could not read the bone map {path}: {getattr(err, 'strerror', None) or err}.",
                         _PICK) from None
    try:
        doc = json.loads(text)
    except (ValueError, RecursionError) as err:  # RecursionError: JSON nested 100,000 deep
        raise InputError(f"{path.name} is damaged: not valid JSON ({str(err)[:120] or 'nested too deeply'}).",
                         _PICK) from None
    return parse_bone_map(doc, path.name)


def _names(names: list[str]) -> str:
    """Up to _LISTED names (each cut to 40 characters), then how many more: a message of bounded size."""
    shown = ", ".join(n if len(n) <= 40 else n[:37] + "..." for n in names[:_LISTED])
    return shown + (f" ... and {len(names) - _LISTED:,} more" if len(names) > _LISTED else "")


def parse_bone_map(doc: object, where: str) -> BoneMapFile:
    """Check a decoded bone map document (``where`` names it in messages) and return it."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"{where} is not a Speech Gestures bone map (no \"format\": \"{FORMAT}\").", _PICK)
    version = doc.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise InputError(f"{where} has no valid format version ({version!r}).", _PICK)
    if version > VERSION:
        raise InputError(f"{where} was written by a newer Speech Gestures (bone map format {version}; this "
                         f"version reads up to {VERSION}).", "Update the extension, or save the map again here.")
    joints = doc.get("joints")
    if not isinstance(joints, dict) or not joints:
        raise InputError(f"{where} maps no joint (\"joints\" must be an object of SMPL-X joint: bone name).", _PICK)
    unknown = sorted(str(j) for j in joints if j not in MAP_JOINTS)
    if unknown:
        raise InputError(f"{where} names joints SMPL-X does not have: {_names(unknown)}.",
                         f"Use joint names such as {', '.join(MAP_JOINTS[:3])} (the pelvis, body and finger joints).")
    bad = sorted(j for j, b in joints.items() if not isinstance(b, str) or not b.strip())
    if bad:
        raise InputError(f"{where} gives no bone name for {_names(bad)}.",
                         "Give each joint a bone name, or leave the joint out.")
    by_bone: dict[str, list[str]] = {}
    for j in MAP_JOINTS:
        if j in joints:
            by_bone.setdefault(joints[j], []).append(j)
    shared = [(b, js) for b, js in by_bone.items() if len(js) > 1]
    if shared:
        bone, js = shared[0]
        raise InputError(f"{where} gives {len(js)} joints the same bone {bone[:40]!r} ({_names(js)})"
                         + (f", and {len(shared) - 1:,} other bone(s) as well" if len(shared) > 1 else "") + ".",
                         "Map each joint to a bone of its own; leave out a joint the rig has no bone for "
                         "(it is folded into its neighbours).")
    strings = {k: doc.get(k, "") for k in ("scheme", "armature", "name", "description")}
    if not all(isinstance(v, str) for v in strings.values()):
        raise InputError(f"{where}: scheme, armature, name and description must be text.", _PICK)
    return BoneMapFile(joints={j: joints[j] for j in MAP_JOINTS if j in joints}, scheme=strings["scheme"] or "Manual",
                       armature=strings["armature"], name=strings["name"], description=strings["description"],
                       any_prefix=bool(doc.get("any_prefix", False)))


@lru_cache(maxsize=1)
def presets() -> dict[str, BoneMapFile]:
    """The bundled presets by id (the file stem), in menu order (by label)."""
    found = {p.stem: read_bone_map_file(p) for p in sorted(PRESETS_DIR.glob("*.json"))}
    return dict(sorted(found.items(), key=lambda kv: kv[1].name.lower()))


def preset(preset_id: str) -> BoneMapFile:
    """One bundled preset; InputError naming the ones there are."""
    try:
        return presets()[preset_id]
    except KeyError:
        raise InputError(f"There is no bone map preset {preset_id!r}.",
                         f"Pick one of {', '.join(presets())}.") from None


def shared_prefix(wanted: list[str] | tuple[str, ...], bone_names: list[str] | tuple[str, ...]) -> str:
    """The prefix that, put before the ``wanted`` names, finds most of them among ``bone_names``
    ('' when none does better than the names as they are). A prefix ends in a separator."""
    have = set(bone_names)
    counts = {"": sum(1 for w in wanted if w in have)}
    for bone in have:
        for w in wanted:
            if len(bone) > len(w) and bone.endswith(w) and bone[-len(w) - 1] in PREFIX_ENDS:
                p = bone[: -len(w)]
                if p not in counts:
                    counts[p] = sum(1 for x in wanted if p + x in have)
    # most names found, then the shortest prefix (the names as they are win a tie)
    return min(counts, key=lambda p: (-counts[p], len(p), p))


def match_bones(bone_map: BoneMapFile, bone_names: list[str] | tuple[str, ...]) -> tuple[dict[str, str], list[str]]:
    """(joint -> bone of the rig, the map's bone names the rig lacks) for a rig with ``bone_names``:
    names as they are, or behind the rig's shared prefix for a map with ``any_prefix``."""
    names = list(bone_map.joints.values())
    prefix = shared_prefix(names, bone_names) if bone_map.any_prefix else ""
    have = set(bone_names)
    found, missing = {}, []
    for joint in (j for j in MAP_JOINTS if j in bone_map.joints):
        bone = bone_map.joints[joint]
        if prefix + bone in have:
            found[joint] = prefix + bone
        else:
            missing.append(prefix + bone)
    return found, missing

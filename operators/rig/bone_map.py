"""Any rig: the bone map stored on the armature, its detection, and takes converted for the rig.

The map lives on the Armature data block (``armature.speech_gestures``, saved with the .blend): one
row per SMPL-X joint (pelvis, the 21 body joints, 30 finger joints) naming the bone that plays it,
empty where the rig has none. ``bpy.ops.speech_gestures.map_bones()`` fills it from the bone names
(core/rig/bone_names.py); the panel edits it. ``save_bone_map`` / ``load_bone_map`` write it to a JSON
file and apply one to another rig with the same bone names, ``apply_bone_map_preset`` applies a
bundled naming scheme (core/rig/bone_map_file.py). On a linked armature the map is only read
(operators/rig/linked.py): one stored in the character's file is used, else one is detected each time.

:func:`rig_target` is what generate, reroll and export call: an SMPL-X armature (SMPL-X bone names,
bones along the SMPL-X axes, as ours and the official add-on's) keeps the exact per-bone change of
frame of operators/rig/armature.py; any other rig is retargeted by world-space directions (core/rig/retarget.py)
from the rest pose read here once: joint positions and world rest orientations through
``matrix_world`` (object transform, unit scale and facing included), never bone tails or rolls.

A generated Rigify rig is keyed on its FK controls; its limbs are switched to FK (and made to follow
their parents) through Rigify's own properties, since its DEF bones follow constraints.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from typing import Any

import bpy
import numpy as np
from bpy.props import CollectionProperty, EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ...core.rig.bone_map_file import (BoneMapFile, match_bones, preset, presets, read_bone_map_file, save_bone_map_file)
from ...core.rig.bone_names import MAP_JOINTS, detect_bone_map
from ...core.motion.hand_pose import FINGER_JOINT_NAMES
from ...core.rig.retarget import REQUIRED_JOINTS, RetargetPlan, TargetSkeleton
from ...core.motion.body_mask import hands_in
from ...core.motion.skeleton import BODY_JOINT_NAMES, SMPLX_JOINT_NAMES
from ...errors import InputError, SpeechGesturesError
from . import linked, armature as rig

log = logging.getLogger(__name__)

SMPLX_SCHEME = "SMPL-X"
MANUAL_SCHEME = "Manual"

# Rigify's own switches (pose bone custom properties of the generated rig), set for FK keying.
# 1 = FK; FK_limb_follow 0 keeps the FK arm in the chest's bone tree (measured: 1 isolates its rotation)
_RIGIFY_LIMB_PROPS = {"IK_FK": 1.0, "FK_limb_follow": 0.0}
_RIGIFY_LIMBS = ("upper_arm_parent.L", "upper_arm_parent.R", "thigh_parent.L", "thigh_parent.R")
_RIGIFY_TORSO_PROPS = {"neck_follow": 1.0, "head_follow": 1.0}  # neck and head follow the chest fully


_storing = False  # store_map writes rows: not an edit by hand


def _edited(row: Any, _context: Any = None) -> None:
    """A bone picked by hand: the map is the user's now (Manual)."""
    if _storing:
        return
    settings = getattr(row.id_data, "speech_gestures", None)
    if settings is not None and settings.scheme != MANUAL_SCHEME:
        settings.scheme = MANUAL_SCHEME


def _settings(obj: Any) -> Any | None:
    data = getattr(obj, "data", None)
    return getattr(data, "speech_gestures", None) if data is not None else None


class SpeechGesturesJointBone(bpy.types.PropertyGroup):
    """One row of a bone map: an SMPL-X joint and the bone that plays it."""

    joint: StringProperty(name="Joint", description="SMPL-X joint name", default="")
    bone: StringProperty(name="Bone", description="Bone of this armature that plays the joint (empty: none)",
                         default="", update=_edited)


class SpeechGesturesRigSettings(bpy.types.PropertyGroup):
    """Per-armature settings: the SMPL-X joint -> bone map (``armature.speech_gestures``)."""

    joints: CollectionProperty(type=SpeechGesturesJointBone, name="Bone Map",
                               description="Which bone plays each SMPL-X joint")
    active_index: IntProperty(name="Active Row", description="Selected row of the bone map", default=0, min=0)
    scheme: StringProperty(name="Detected As", description="Naming scheme the map was detected from, or Manual",
                           default="")


# ---------------------------------------------------------------- the stored map

def stored_map(obj: Any) -> dict[str, str] | None:
    """The armature's stored map (joint -> bone, mapped joints only), or None when it has none."""
    s = _settings(obj)
    if s is None or not len(s.joints):
        return None
    return {row.joint: row.bone for row in s.joints if row.bone}


def store_map(obj: Any, bones: dict[str, str], scheme: str) -> None:
    """Write ``bones`` (joint -> bone) as the armature's map: one row per joint of :data:`MAP_JOINTS`."""
    global _storing
    s = _settings(obj)
    s.joints.clear()
    _storing = True
    try:
        for joint in MAP_JOINTS:
            row = s.joints.add()
            row.joint = joint
            row.bone = bones.get(joint, "")
    finally:
        _storing = False
    s.scheme = scheme
    s.active_index = 0


def detect(obj: Any) -> tuple[dict[str, str], str]:
    """(joint -> bone, scheme) detected from the armature's bone names and tree."""
    _check_armature(obj)
    try:
        found = rig.find_smplx_bones(obj)
    except SpeechGesturesError:
        found = None
    if found is not None:
        return {j: pb.name for j, pb in found.items() if j in MAP_JOINTS}, SMPLX_SCHEME
    bones = list(obj.data.bones)
    index = {b.name: i for i, b in enumerate(bones)}
    names = [b.name for b in bones]
    parents = [index[b.parent.name] if b.parent is not None else -1 for b in bones]
    d = detect_bone_map(names, parents)
    return d.bones, d.scheme


def _check_armature(obj: Any) -> None:
    if obj is None or obj.type != "ARMATURE":
        raise InputError(f"{getattr(obj, 'name', None)!r} is not an armature.",
                         "Select the character's armature, or add one with 'Add SMPL-X Armature'.")


def _missing_arms(obj: Any, bones: dict[str, str], hint: str) -> InputError | None:
    missing = [j for j in REQUIRED_JOINTS if j not in bones]
    if not missing:
        return None
    return InputError(f"Could not recognise the bones of {obj.name!r} (no bone found for {', '.join(missing)}).", hint)


def map_bones(obj: Any) -> tuple[dict[str, str], str]:
    """Detect and store the armature's map (replacing any); switch a Rigify rig to FK. Raises
    InputError naming the missing arm joints when the names are not recognised, and when the
    armature data is linked (nothing is stored then)."""
    _check_armature(obj)
    linked.check_map_editable(obj)
    bones, scheme = detect(obj)
    err = _missing_arms(obj, bones, "Pick the bones in the Gestures panel's Bone Map (Rig), one per joint.")
    if err is not None:
        # Keep what was found as rows to complete by hand in the panel.
        store_map(obj, bones, MANUAL_SCHEME)
        raise err
    store_map(obj, bones, scheme)
    if scheme == "Rigify":
        use_rigify_fk(obj)
    return bones, scheme


def use_rigify_fk(obj: Any) -> list[str]:
    """Switch a generated Rigify rig's limbs to FK through its own properties; returns what was set."""
    changed = []
    for name, props in [(n, _RIGIFY_LIMB_PROPS) for n in _RIGIFY_LIMBS] + [("torso", _RIGIFY_TORSO_PROPS)]:
        pb = obj.pose.bones.get(name)
        if pb is None:
            continue
        for key, value in props.items():
            if key in pb.keys() and pb[key] != value:
                pb[key] = value
                changed.append(f"{name}[{key}]")
    if changed:
        obj.update_tag()
        log.info("Rigify rig %s switched to FK: %s", obj.name, ", ".join(changed))
    return changed


# ---------------------------------------------------------------- the rest pose and the converter

def target_skeleton(obj: Any) -> TargetSkeleton:
    """The armature's rest pose in world space (joint positions and world rest orientations)."""
    bones = list(obj.data.bones)
    index = {b.name: i for i, b in enumerate(bones)}
    world = np.array(obj.matrix_world, dtype=np.float64)  # (4, 4)
    local = np.empty((len(bones), 16), dtype=np.float32)
    bones_coll = obj.data.bones
    bones_coll.foreach_get("matrix_local", local.reshape(-1))
    # foreach_get flattens matrices column-major (Blender's Matrix memory order)
    local = local.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)
    mats = world[None] @ local  # (B, 4, 4)
    rot = mats[:, :3, :3]
    rot = rot / np.linalg.norm(rot, axis=1, keepdims=True)  # drop object / unit scale
    heads = mats[:, :3, 3]
    parents = tuple(index[b.parent.name] if b.parent is not None else -1 for b in bones)
    return TargetSkeleton(names=tuple(index), parents=parents, rest_rot=rot, heads=heads)


@dataclass
class RigTarget:
    """How takes land on one armature: its keyed body bones and the conversions both ways."""

    obj: Any
    bones: list[str]                 # keyed body bones, in the order of to_bones' output
    plan: RetargetPlan | None        # None: an SMPL-X armature (exact change of frame)
    scheme: str
    joint_bones: dict[str, str] = field(default_factory=dict)  # the map a plan was built from (joint -> bone);
                                     # stored or, on a linked rig, detected now (never stored there)

    @property
    def retargeted(self) -> bool:
        return self.plan is not None

    def to_bones(self, quats: np.ndarray) -> np.ndarray:
        """SMPL-X body rotations (N, 21, 4) -> ``rotation_quaternion`` of :attr:`bones` (N, B, 4)."""
        if self.plan is None:
            return rig.smplx_to_bone_quats(self.obj, self.bones, quats)
        return self.plan.to_bones(quats)[:, ~np.array(self.plan.hand)]

    def to_smplx(self, bone_quats: np.ndarray) -> np.ndarray:
        """Keys of :attr:`bones` (N, B, 4) -> SMPL-X body rotations (N, 21, 4)."""
        from ..export import bone_to_smplx_quats  # export imports this module

        if self.plan is None:
            return bone_to_smplx_quats(self.obj, self.bones, bone_quats)
        _hand_names, hand_q = self.finger_keys()
        hand_q = hand_q[0, 0]  # (F, 4)
        n = bone_quats.shape[0]
        full = np.empty((n, len(self.plan.bones), 4))
        body = ~np.array(self.plan.hand)
        full[:, body] = bone_quats
        full[:, ~body] = hand_q[None]
        return self.plan.to_smplx(full)

    def finger_keys(self, offsets_aa: np.ndarray | None = None) -> tuple[list[str], np.ndarray]:
        """(finger bone names, their rotation_quaternion (K, N, F, 4)).

        On an SMPL-X armature: the engine's finger offsets ``offsets_aa`` (K, N, 30, 3) on the
        relaxed hand (None: the relaxed hand, (1, 1, F, 4)). On a retargeted rig: its relaxed hand,
        constant (1, 1, F, 4) (finger motion is not retargeted yet)."""
        if self.plan is None:
            return rig.finger_bone_quats(self.obj, offsets_aa)
        hand = np.array(self.plan.hand)
        if not hand.any():
            return [], np.zeros((1, 1, 0, 4))
        q = self.plan.to_bones(np.tile([1.0, 0.0, 0.0, 0.0], (1, 21, 1)))[0, hand]
        return [b for b, h in zip(self.plan.bones, hand) if h], q[None, None]

    def notes(self) -> list[str]:
        return self.plan.describe() if self.plan is not None else []

    def joint_of_bone(self) -> dict[str, str]:
        """SMPL-X joint played by each keyed bone (body and fingers); a filler bone plays the joint
        of the mapped bone it follows, else of its nearest keyed ancestor ('' when neither)."""
        if self.plan is None:
            out = dict(zip(self.bones, BODY_JOINT_NAMES))
            out.update({name: FINGER_JOINT_NAMES[i] for i, name in rig.finger_bones(self.obj)})
            return out
        plan = self.plan
        names = [SMPLX_JOINT_NAMES[j] if j >= 0 else "" for j in plan.joint_of]
        shared = dict(plan.shared)
        index = {b: i for i, b in enumerate(plan.bones)}
        out = {}
        for i, bone in enumerate(plan.bones):
            k = index.get(shared.get(bone, ""), i)
            while not names[k] and plan.parent[k] >= 0:
                k = plan.parent[k]
            out[bone] = names[k]
        return out

    def masked(self, names: list[str], joints: tuple[str, ...]) -> np.ndarray:
        """Indices into ``names`` (keyed bones) of the bones a mask of body ``joints`` keys: bones of
        those joints, fingers with their wrist; the pelvis and unplaced fillers only for a full mask."""
        joints = set(joints)
        full = joints >= set(BODY_JOINT_NAMES)
        left, right = hands_in(joints)
        of = self.joint_of_bone()

        def keyed(joint: str) -> bool:
            if joint in FINGER_JOINT_NAMES:
                return left if joint.startswith("left_") else right
            return joint in joints or (full and joint in ("", "pelvis"))
        return np.array([i for i, n in enumerate(names) if keyed(of.get(n, ""))], dtype=np.int64)


def rig_target(obj: Any, detect_missing: bool = True) -> RigTarget:
    """The converter for ``obj``: its stored map, else an SMPL-X armature as it is, else a map
    detected now and stored (so Generate needs no manual step). InputError when nothing fits."""
    _check_armature(obj)
    bones = stored_map(obj)
    scheme = _settings(obj).scheme if bones is not None else ""
    if bones is None:
        try:
            found = rig.find_smplx_bones(obj)
        except SpeechGesturesError:
            found = None
        if found is not None:
            return RigTarget(obj, [found[j].name for j in BODY_JOINT_NAMES], None, SMPLX_SCHEME)
        if not linked.map_is_local(obj):
            # Linked bones and no map from their file: detected each time, never stored (linked.py).
            bones, scheme = detect(obj)
            err = _missing_arms(obj, bones, f"Map the bones in the file {obj.name!r} is linked from; the map is "
                                            "saved with the armature there.")
            if err is not None:
                raise err
        elif not detect_missing:
            raise InputError(f"Armature {obj.name!r} has no bone map.", "Run Map Bones in the Gestures panel.")
        else:
            bones, scheme = map_bones(obj)
            log.info("Mapped %d joints of %s (%s)", len(bones), obj.name, scheme)
    if scheme == SMPLX_SCHEME and all(bones.get(j) == n for j, n in _smplx_names(obj).items()):
        return RigTarget(obj, [bones[j] for j in BODY_JOINT_NAMES], None, SMPLX_SCHEME)
    if scheme == "Rigify":
        use_rigify_fk(obj)
    plan = RetargetPlan.build(bones, target_skeleton(obj))
    body = [b for b, h in zip(plan.bones, plan.hand) if not h]
    return RigTarget(obj, body, plan, scheme or MANUAL_SCHEME, dict(bones))


def _smplx_names(obj: Any) -> dict[str, str]:
    try:
        found = rig.find_smplx_bones(obj)
    except SpeechGesturesError:
        return {"pelvis": "\0"}  # never equal: not an SMPL-X armature
    return {j: found[j].name for j in BODY_JOINT_NAMES}


# ---------------------------------------------------------------- operators

class _RigMapOperator:
    """Shared poll of the operators on the active armature's bone map."""

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.active_object
        if obj is None or obj.type != "ARMATURE":
            cls.poll_message_set("Select the character's armature first")
            return False
        if context.mode == "EDIT_ARMATURE":
            cls.poll_message_set("Leave Edit mode first")
            return False
        return True


class SPEECH_GESTURES_OT_map_bones(_RigMapOperator, bpy.types.Operator):
    """Detect which bone of the active armature plays each SMPL-X joint (SMPL-X, Mixamo, Rigify, .L/.R, _l/_r, Unreal, Unity names) and store the map on the armature"""

    bl_idname = "speech_gestures.map_bones"
    bl_label = "Map Bones"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            bones, scheme = map_bones(obj)
            target = rig_target(obj)
        except SpeechGesturesError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        body = sum(1 for j in ("pelvis",) + BODY_JOINT_NAMES if j in bones)
        fingers = sum(1 for j in FINGER_JOINT_NAMES if j in bones)
        notes = "; ".join(target.notes())
        self.report({"INFO"}, f"{obj.name}: {scheme} names, {body} of 22 body joints and {fingers} finger joints "
                              f"mapped{'. ' + notes if notes else ''}")
        return {"FINISHED"}


# ---------------------------------------------------------------- saved maps and presets

def map_to_save(obj: Any) -> BoneMapFile:
    """The armature's map as a file holds it: the stored map, else the one detection finds (not
    stored: saving changes nothing in the scene). InputError when there is none."""
    _check_armature(obj)
    bones = stored_map(obj)
    if bones is not None:
        scheme = _settings(obj).scheme or MANUAL_SCHEME
    else:
        bones, scheme = detect(obj)
    if not bones:
        raise InputError(f"{obj.name!r} has no bone map to save.", "Map its bones first (Gestures panel > Rig).")
    return BoneMapFile(joints=bones, scheme=scheme, armature=obj.name)


def save_bone_map(obj: Any, filepath: str) -> tuple[str, BoneMapFile]:
    """Write ``obj``'s map (:func:`map_to_save`) to ``filepath`` (blend-relative ``//`` allowed)."""
    bone_map = map_to_save(obj)
    return str(save_bone_map_file(bpy.path.abspath(filepath), bone_map)), bone_map


def apply_map(obj: Any, bone_map: BoneMapFile) -> tuple[dict[str, str], list[str]]:
    """Store ``bone_map`` on ``obj`` as Map Bones would (a Rigify map switches the limbs to FK).

    Returns (joint -> bone stored, the map's bone names ``obj`` lacks). Nothing changes when the
    armature data is linked or none of the map's bones is there (InputError)."""
    _check_armature(obj)
    linked.check_map_editable(obj)
    found, missing = match_bones(bone_map, list(obj.data.bones.keys()))
    if not found:
        shown = ", ".join(missing[:4]) + (", ..." if len(missing) > 4 else "")
        raise InputError(f"None of the bones of this bone map is in {obj.name!r} (looked for {shown}).",
                         "Pick the map or preset made for this rig's bone names.")
    store_map(obj, found, bone_map.scheme or MANUAL_SCHEME)
    if bone_map.scheme == "Rigify":
        use_rigify_fk(obj)
    return found, missing


def load_bone_map(obj: Any, filepath: str) -> tuple[dict[str, str], list[str]]:
    """Apply the bone map file ``filepath`` to ``obj`` (:func:`apply_map`); a missing, damaged or
    foreign file raises InputError before anything changes."""
    _check_armature(obj)
    return apply_map(obj, read_bone_map_file(bpy.path.abspath(filepath)))


def applied_report(obj: Any, found: dict[str, str], missing: list[str], source: str) -> tuple[set[str], str]:
    """(report level, text) after a map was applied: WARNING naming what the rig lacks."""
    text = f"{obj.name}: {len(found)} joints mapped from {source}"
    arms = [j for j in REQUIRED_JOINTS if j not in found]
    if not missing and not arms:
        return {"INFO"}, text
    if missing:
        text += f"; bones not found: {', '.join(missing)}"
    if arms:
        text += f"; Generate needs bones for {', '.join(arms)} (pick them in the Bone Map list)"
    return {"WARNING"}, text


class SPEECH_GESTURES_OT_save_bone_map(_RigMapOperator, bpy.types.Operator, ExportHelper):
    """Save the active armature's bone map as a JSON file, to load on other rigs with the same bone names"""

    bl_idname = "speech_gestures.save_bone_map"
    bl_label = "Save Bone Map"
    bl_options = {"REGISTER"}  # writes a file, changes nothing in the scene

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"}, maxlen=255)

    def invoke(self, context: bpy.types.Context, event: Any) -> set[str]:
        if not self.filepath:  # beside the .blend, named after the armature
            folder = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else ""
            self.filepath = os.path.join(folder, bpy.path.clean_name(context.active_object.name) + "_bone_map.json")
        return ExportHelper.invoke(self, context, event)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            path, bone_map = save_bone_map(obj, self.filepath)
        except SpeechGesturesError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Saved the bone map of {obj.name} ({len(bone_map.joints)} joints, "
                              f"{bone_map.scheme}) to {path}")
        return {"FINISHED"}


class SPEECH_GESTURES_OT_load_bone_map(_RigMapOperator, bpy.types.Operator, ImportHelper):
    """Apply a saved bone map (JSON) to the active armature; bones it lacks are reported and left unmapped"""

    bl_idname = "speech_gestures.load_bone_map"
    bl_label = "Load Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"}, maxlen=255)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            found, missing = load_bone_map(obj, self.filepath)
        except SpeechGesturesError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.report(*applied_report(obj, found, missing, os.path.basename(self.filepath)))
        return {"FINISHED"}


# Built once from the bundled files (tests/rig/test_bone_map_file.py checks them): Blender keeps the strings.
_PRESET_ITEMS = [(pid, p.name, p.description) for pid, p in presets().items()]


class SPEECH_GESTURES_OT_apply_bone_map_preset(_RigMapOperator, bpy.types.Operator):
    """Map the active armature's bones by a naming scheme's standard names; bones the rig lacks are reported"""

    bl_idname = "speech_gestures.apply_bone_map_preset"
    bl_label = "Apply Bone Map Preset"
    bl_options = {"REGISTER", "UNDO"}

    preset: EnumProperty(name="Preset", description="Naming scheme whose standard bone names the rig uses",
                         items=_PRESET_ITEMS)

    def execute(self, context: bpy.types.Context) -> set[str]:
        obj = context.active_object
        try:
            chosen = preset(self.preset)
            found, missing = apply_map(obj, chosen)
        except SpeechGesturesError as err:
            self.report({"ERROR"}, str(err))
            return {"CANCELLED"}
        self.report(*applied_report(obj, found, missing, f"the {chosen.name} preset"))
        return {"FINISHED"}


classes = (SpeechGesturesJointBone, SpeechGesturesRigSettings, SPEECH_GESTURES_OT_map_bones,
           SPEECH_GESTURES_OT_save_bone_map, SPEECH_GESTURES_OT_load_bone_map, SPEECH_GESTURES_OT_apply_bone_map_preset)



def register_properties() -> None:
    bpy.types.Armature.speech_gestures = bpy.props.PointerProperty(
        type=SpeechGesturesRigSettings, name="Speech Gestures", description="Speech Gestures bone map of this armature")


def unregister_properties() -> None:
    del bpy.types.Armature.speech_gestures

"""Reroll one 0.2 s token slot of the playing take and splice it in with a cross-fade.

Everything the request needs comes from the take's tags (tokens, seed, audio range, words, fps,
frame count, sampling settings), so a reroll works after save and reload or an engine restart.
The engine resamples the slot's D tokens with all others locked, and returns only the slot's frames
plus ``fade`` seconds on each side (protocol 2's ``frames``: it samples one window and decodes the
one or two that cover them, so a reroll costs the same on any clip). Those frames are written back:
inside the fade the key is
``slerp(old, new, w)`` with ``w`` ramping 0 -> 1 towards the slot, and keys with ``w = 0`` are not
touched at all (the splice keeps them bitwise).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, replace
from typing import Any

import bpy
import numpy as np
from bpy.props import FloatProperty, IntProperty

from ..errors import AudioError, InputError, ModelError, MotionError, SpeechGesturesError
from ..core.motion.clip import key_positions, quats_at
from ..core.motion.rotations import quat_normalize, quat_slerp
from ..limits import LIMITS
from ..sampling_settings import SamplingSettings
from .engine import model_info
from .takes import rotation_modes, store
from .takes.actions import read_bone_quaternions, splice_bone_quaternions
from .engine.jobs import EngineJob
from .engine.result import load_result_npz, result_bone_quats, result_finger_offsets
from .generate import request_params
from .engine.job_operator import EngineJobOperator
from .reporting import ArmatureOperator
from .rig.linked import local_object
from .rig.target import rig_target
from .rig.pelvis import pelvis_keys
from .rig.armature import active_armature_or_error
from .sequencer import sound_strips, strip_range

log = logging.getLogger(__name__)

DEFAULT_FADE_S = 0.3
MAX_FADE_S = 0.5
_SEED_MOD = 2**31 - 1


def reroll_seed(tags: store.TakeTags) -> int:
    """A new seed for the next reroll of a take: from its seed, candidate and reroll count, so
    rerolls are reproducible and differ between takes and between successive rerolls."""
    seed, candidate, rerolls = tags.seed, tags.candidate, tags.rerolls
    return (seed * 1_000_003 + candidate * 7_919 + rerolls + 1) % _SEED_MOD


def strip_drift(scene: Any, tags: store.TakeTags) -> str:
    """Why the take no longer lines up with its sound strip ('' when it still does).

    A reroll always follows the take (its tags), never the strip: the strip may have been moved,
    trimmed or retimed, or the scene rate changed, since the take was generated. The operator
    warns with this so the artist is not surprised by motion that is off the sound.
    """
    strip = next((s for s in sound_strips(scene) if s.name == tags.strip), None)
    if strip is None:
        return ""  # another scene, or the strip was removed: nothing on the timeline to be off from
    first, last = tags.frame_start, tags.frame_start + tags.num_frames - 1
    try:
        strip_span = strip_range(scene, strip)
    except SpeechGesturesError as err:
        return f"The strip {strip.name!r} changed since this take was generated ({err.message})"
    if (strip_span.frame_start, strip_span.num_frames) == (first, tags.num_frames) and abs(strip_span.fps - tags.fps) < 1e-6 \
            and abs(strip_span.sound_start - tags.sound_start) < 1e-6:
        return ""
    return (f"The strip {strip.name!r} moved since this take was generated (take: frames {first}-{last} at "
            f"{tags.fps:g} fps; strip now: {strip_span.frame_start}-{strip_span.frame_end - 1} at {strip_span.fps:g} fps): the reroll "
            "follows the take, not the strip. Generate again to follow the strip")


@dataclass(frozen=True)
class RerollState:
    """What :func:`apply_reroll` needs from :func:`prepare_reroll` besides the engine's answer."""

    armature: str             # the armature object's name (looked up again: it may be gone by then)
    action: str               # the take's Action name
    bones: list[str]          # the keyed body bones when the request was made (rig_target(arm).bones)
    tags: store.TakeTags      # the take's tags as the request read them (a changed take is refused)
    slot: int                 # the slot resampled
    seed: int                 # the reroll's seed, for the report
    fade: float               # cross-fade seconds on each side of the slot
    span: tuple[int, int]     # take frames [first, end) the splice rewrites (splice_span)
    model: str                # the model folder the request named (model_info.remember)


def prepare_reroll(context: bpy.types.Context, *, slot: int = -1, seed: int = -1,
                   fade: float = DEFAULT_FADE_S) -> EngineJob:
    """Validate and build the reroll job for the active armature's playing take; changes nothing."""
    arm = active_armature_or_error(context)
    bones = rig_target(arm).bones  # the bones a take keys: SMPL-X body joints, else the (detected) map
    action = store.active_take(arm)
    if action is None:
        raise InputError(f"{arm.name!r} plays no Speech Gestures take.",
                         "Generate takes, or pick one with 'Use Take', before rerolling a slot.")
    tags = store.TakeTags.read(action)
    if slot < -1 or seed < -1:
        name, value, auto = ("slot", slot, "the slot under the playhead") if slot < -1 else ("seed", seed, "a new seed")
        raise InputError(f"There is no {name} {value}; only -1 stands for {auto}.", f"Give a {name} of 0 or more, or -1.")
    if slot == -1:
        frame = context.scene.frame_current
        slot = store.slot_at_frame(tags, frame)
        if slot is None:
            raise InputError(f"The playhead (frame {frame}) is outside the take (frames {tags.frame_start}-"
                             f"{tags.last_frame}).",
                             "Move the playhead onto the slot to reroll, or pick it in the slot list.")
    store.slot_frame_range(tags, slot)  # InputError when out of range
    audio = tags.audio
    if not os.path.isfile(audio):
        raise AudioError(f"The take's audio file is missing: {audio}.",
                         "Put the file back where it was (the take remembers its path), or generate again.")
    # Whether the file changed is checked on the engine's answer (it hashes the file it reads), so
    # the UI thread never reads a whole recording.
    fade = float(min(max(fade, 0.0), MAX_FADE_S))
    seed = reroll_seed(tags) if seed < 0 else int(seed)
    span = splice_span(tags, int(slot), fade)
    # The take's own speaker, whatever the Speaker menu shows now: a reroll continues the take.
    settings = SamplingSettings(candidates=1, top_k=tags.top_k, temperature=tags.temperature, seed=seed,
                                guidance=tags.guidance, beat_choices=tags.beat_choices,
                                speech_gain=tags.speech_gain, speaker=tags.speaker or None)
    params = request_params(context, audio=audio, start=tags.sound_start, end=tags.sound_end,
                            words={"words": tags.word_list()}, settings=settings, fps=tags.fps,
                            num_frames=tags.num_frames, tokens=tags.token_array().tolist(), slots=[int(slot)],
                            frames=list(span))
    state = RerollState(armature=arm.name, action=action.name, bones=bones, tags=tags, slot=int(slot), seed=seed,
                        fade=fade, span=span, model=params["model"])
    job = EngineJob("reroll", params, f"Rerolling slot {slot}", lambda result: apply_reroll(state, result))
    job.info["warning"] = strip_drift(context.scene, tags)
    return job


def splice_span(tags: store.TakeTags, slot: int, fade: float) -> tuple[int, int]:
    """Take frames ``[first, end)`` (0-based from the take's first key) that a reroll of ``slot``
    rewrites: the slot and ``fade`` seconds on each side (the keys with a cross-fade weight > 0)."""
    idx = np.flatnonzero(store.crossfade_weights(tags, slot, fade) > 0)
    if not len(idx):
        raise InputError(f"Slot {slot} holds no frame at {tags.fps:g} fps.", "Pick a neighbouring slot.")
    return int(idx[0]), int(idx[-1]) + 1


def splice_reroll(action: Any, arm: Any, bones: list[str], tags: store.TakeTags, slot: int, new_bone_quats: np.ndarray,
                  fade: float, original: dict | None = None) -> tuple[int, int]:
    """Write ``new_bone_quats`` (M, B, 4), the motion over :func:`splice_span`, over ``slot`` with a
    ``fade``-second cross-fade each side; ``original`` records how the bones were before a take
    first keyed them (operators/takes/actions.py write_bone_quaternions).

    Returns the spliced scene frames ``(first, last)`` (inclusive).
    """
    first, end = splice_span(tags, slot, fade)
    w = store.crossfade_weights(tags, slot, fade)[first:end]  # (M,) > 0
    new = np.asarray(new_bone_quats, dtype=np.float64)
    if new.shape[0] != end - first:
        raise MotionError(f"The rerolled motion has {new.shape[0]} frames, the splice needs {end - first}.",
                          "Reroll again.")
    frames = tags.frame_start + np.arange(first, end, dtype=np.float64)  # (M,) contiguous
    old_f, old_q = read_bone_quaternions(action, arm, bones)  # (K,), (K, B, 4)
    # Old rotation at each spliced frame: exactly the key where there is one.
    old = quat_normalize(quats_at(old_q, key_positions(old_f, frames)))  # (M, B, 4)
    weight = np.broadcast_to(w[:, None], new.shape[:2])  # (M, B)
    # slerp flips the new rotation into the old one's hemisphere, so the keys stay sign-continuous.
    splice_bone_quaternions(action, arm, bones, frames, quat_slerp(old, new, weight), original)
    return int(frames[0]), int(frames[-1])


def apply_reroll(state: RerollState, result: dict) -> str:
    """Splice the engine's new motion into the take and update its tokens and reroll count."""
    arm = local_object(state.armature)
    action = bpy.data.actions.get(state.action)
    if arm is None or action is None:
        raise InputError("The armature or take of this reroll is gone.", "Reroll again.")
    model_info.remember(state.model, result)
    try:
        tags = store.TakeTags.read(action)
    except MotionError:
        tags = None
    if tags is None or tags.tokens != state.tags.tokens:
        raise MotionError(f"{action.name!r} changed while its slot was rerolled.", "Reroll again.")
    if result.get("audio_hash") and result["audio_hash"] != tags.audio_hash:
        raise AudioError(f"The audio file {os.path.basename(tags.audio)} changed since this take was generated.",
                         "Restore the original recording, or generate new takes for the new one.")
    if result.get("model_id") and tags.model and result["model_id"] != tags.model:
        raise ModelError(f"This take was made with model {tags.model}, but the engine now loads "
                         f"{result['model_id']}; rerolling would mix two models.",
                         "Set the model folder in the preferences back to the take's model, or generate new takes.")
    first, end = state.span
    if int(result.get("first_frame", 0)) != first:
        raise MotionError(f"The engine returned frames from {result.get('first_frame')}, the splice starts at {first}.",
                          "The extension and engine versions may differ; restart Blender.")
    target = rig_target(arm)
    if target.bones != state.bones:
        raise InputError(f"The bone map of {arm.name!r} changed while the slot was rerolled.", "Reroll again.")
    bone_q, tokens = result_bone_quats(result, arm, state.bones, 1, end - first,
                                       (tags.num_slots, tags.depth),
                                       "The take's audio range or model changed; generate new takes.", target=target)
    # The take's body mask: only the bones it keys are spliced (the others play what is under it).
    keep = target.masked(state.bones, tags.joints)
    bones, new_q = [state.bones[i] for i in keep], bone_q[0][:, keep]  # (M, B, 4)
    offsets = result_finger_offsets(result, 1, end - first)
    if offsets is not None and not target.retargeted:  # the fingers follow the new arm motion too
        finger_names, finger_q = target.finger_keys(offsets)  # (1, M, F, 4)
        fkeep = target.masked(finger_names, tags.joints)
        finger_names, finger_q = [finger_names[i] for i in fkeep], finger_q[:, :, fkeep]
        if finger_names:
            bones, new_q = bones + finger_names, np.concatenate([new_q, finger_q[0]], axis=1)
    # A reroll keys the bones its take already keys, so the rig's record rarely grows; it does for a
    # take made before the record existed (its bones are recorded as they are now, already switched).
    original = rotation_modes.recorded(arm)
    if tags.weight_shift:  # the take's pelvis weight shifts follow the new torso motion too
        span_frames = tags.frame_start + np.arange(first, end, dtype=np.float64)
        bone, pelvis_q = pelvis_keys(target, load_result_npz(result)[0][0], span_frames, tags.fps,
                                     np.asarray(tags.weight_shift_center or (0.0, 0.0, 0.0)),
                                     {b: r.mode for b, r in original.items()})
        if bone in bones:
            new_q[:, bones.index(bone)] = pelvis_q
        else:
            bones, new_q = bones + [bone], np.concatenate([new_q, pelvis_q[:, None]], axis=1)
    first, last = splice_reroll(action, arm, bones, tags, state.slot, new_q, state.fade, original)
    replace(tags.rerolled(tokens[0]), bone_rotations=rotation_modes.to_tags(original)).write(action)
    return (f"Rerolled slot {state.slot} of {action.name!r} (seed {state.seed}); "
            f"frames {first}-{last} rewritten")


class SPEECH_GESTURES_OT_reroll_slot(EngineJobOperator, ArmatureOperator, bpy.types.Operator):
    """Resample one 0.2 s slot of the playing take, keeping the rest, and splice it in with a cross-fade"""

    bl_idname = "speech_gestures.reroll_slot"
    bl_label = "Reroll Slot"
    bl_options = {"REGISTER", "UNDO"}

    # Soft limits only: Blender clamps a value outside a hard range, so slot=-7 would reroll the
    # slot under the playhead and seed=-9 a derived seed; prepare_reroll refuses them instead.
    slot: IntProperty(name="Slot", description="Slot to resample (-1: the slot under the playhead)", default=-1,
                      soft_min=-1)
    seed: IntProperty(name="Seed", description="Random seed (-1: a new one derived from the take's seed)",
                      default=-1, soft_min=-1, soft_max=LIMITS["seed"][1])
    fade: FloatProperty(name="Cross-fade (s)",
                        description="Seconds on each side of the slot over which the new motion blends into the old",
                        default=DEFAULT_FADE_S, min=0.0, max=MAX_FADE_S)

    no_armature = "The active object plays no Speech Gestures take; generate or pick one first"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if not cls.armature_poll(context):
            return False
        if store.active_take(context.active_object) is None:
            cls.poll_message_set(cls.no_armature)
            return False
        return cls.engine_poll(context)

    def prepare(self, context: bpy.types.Context) -> EngineJob:
        return prepare_reroll(context, slot=self.slot, seed=self.seed, fade=self.fade)

"""Generate takes from a sound strip: the Generate operator and the functions it calls.

The logic is in plain functions (``prepare_generate``, ``request_params``, ``apply_generate``) so
scripts and tests can call exactly what the operator calls; the operator class only reads its
properties, calls them and reports.

Generate request (docs/engine-protocol.md, "generate and reroll"): audio = the strip's file, start / end = the file seconds the
strip's visible range plays, fps = the scene rate, num_frames = the visible frame count; output
frame ``i`` is keyed on scene frame ``frame_final_start + i``, so the keys cover exactly
``frame_final_start .. frame_final_end - 1``. Nothing in the scene changes until the result has
arrived; if writing it fails, the half-made actions are removed.
"""

from __future__ import annotations

import logging
import uuid
from dataclasses import dataclass
from typing import Any

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty

from ..core.motion.body_mask import DEFAULT_MASK, mask_joints as resolve_mask
from ..core.motion.weight_shift import torso_center
from ..errors import EngineError, InputError
from ..sampling_settings import SamplingSettings
from .takes import store
from .takes.actions import assign_action, new_action, write_bone_quaternions
from .engine.jobs import EngineJob
from .engine.result import load_result_npz, result_bone_quats, result_finger_offsets
from .engine.session import engine_params
from .engine.job_operator import EngineJobOperator
from .rig.linked import local_object
from .rig.target import rig_target
from .rig.pelvis import pelvis_bone, pelvis_keys
from .rig.armature import active_armature_or_error
from .takes import layers, rotation_modes
from .engine import model_info
from .properties import (custom_joint_names, influence_property, mask_property, recognise_words_property,
                         sampling_properties,
                         weight_shift_property)
from .sequencer import StripRange, find_sound_strip, strip_range
from .transcript_source import resolve_transcript

log = logging.getLogger(__name__)

# How the report words where the takes' word times came from (the engine's word_source).
_WORD_TIMING = {"aligned": ", words aligned to the audio", "estimated": ", word times estimated from the audio",
                "recognised": ", words recognised from the audio", "none": ", no words"}


def scene_setting(op: Any, context: bpy.types.Context, name: str) -> Any:
    """The operator's property when set by the caller, else the scene setting of the same name."""
    settings = getattr(context.scene, "speech_gestures", None)
    if op.properties.is_property_set(name) or settings is None:
        return getattr(op, name)
    return getattr(settings, name)


# ==== generate ====================================================================================

@dataclass(frozen=True)
class GenerateState:
    """What :func:`apply_generate` needs from :func:`prepare_generate` besides the request."""

    armature: str              # the armature object's name (looked up again: it may be gone by then)
    bones: list[str]           # the keyed body bones when the request was made (rig_target(arm).bones)
    strip_span: StripRange     # the strip's visible range the takes cover
    generation: str            # one id shared by this request's takes
    transcript: str            # where the words came from, for the report
    mask: str                  # body mask name, upper case (UPPER / FULL / ARMS / CUSTOM)
    joints: tuple[str, ...]    # the body joints the mask keys
    influence: float           # the takes' influence over what plays under them
    layer: bool                # keep the playing action under the takes (operators/takes/layers.py)
    weight_shift: bool         # also key the pelvis weight shifts (operators/rig/pelvis.py)


def prepare_generate(context: bpy.types.Context, *, strip: str = "", transcript: str = "", candidates: int = 4,
                     top_k: int = 10, temperature: float = 1.0, seed: int = 0,
                     guidance: float = SamplingSettings.guidance, beat_choices: int = SamplingSettings.beat_choices,
                     speech_gain: float = SamplingSettings.speech_gain, speaker: str | None = None,
                     recognise_words: bool = True, mask: str = DEFAULT_MASK, mask_joints: str = "",
                     influence: float = 1.0,
                     layer: bool = True, weight_shift: bool = False) -> EngineJob:
    """Validate the inputs and build the generate job; changes nothing in the scene.

    ``mask`` UPPER / FULL / ARMS / CUSTOM (``mask_joints``: comma-separated SMPL-X body joints) picks
    the joints keyed; ``layer`` keeps the rig's playing action underneath through the NLA
    (operators/takes/layers.py) with the take on top at ``influence``; ``weight_shift`` also keys the pelvis
    rotation with small weight shifts from the model (operators/rig/pelvis.py). ``speaker``: a speaker
    (style) of the model, None its first (the engine refuses a name the model does not know, listing
    its speakers). ``recognise_words`` off: with no transcript found, the audio alone (no recognition)."""
    scene = context.scene
    settings = SamplingSettings(candidates=candidates, top_k=top_k, temperature=temperature, seed=seed,
                                guidance=guidance, beat_choices=beat_choices, speech_gain=speech_gain,
                                speaker=speaker)
    arm = active_armature_or_error(context)
    joints = resolve_mask(mask, [j.strip() for j in mask_joints.split(",") if j.strip()])
    if layer:
        layers.check_layerable(arm)
    target = rig_target(arm)  # any rig: an SMPL-X armature as it is, else its (detected) bone map
    bone_names = target.bones
    if weight_shift:
        pelvis_bone(target)  # InputError now, before any work, when the rig has no pelvis bone
    strip_span = strip_range(scene, find_sound_strip(scene, strip))  # the file exists (AudioError otherwise)
    # A negative sound_start (a delayed sound) is fine: the engine pads the range with silence.
    words, source = resolve_transcript(transcript, strip_span.name, strip_span.filepath, recognise_words)
    params = request_params(context, audio=strip_span.filepath, start=strip_span.sound_start,
                            end=strip_span.sound_end, words=words, settings=settings, fps=strip_span.fps,
                            num_frames=strip_span.num_frames)
    state = GenerateState(armature=arm.name, bones=bone_names, strip_span=strip_span, generation=uuid.uuid4().hex,
                          transcript=source, mask=str(mask).upper(), joints=joints, influence=float(influence),
                          layer=bool(layer), weight_shift=bool(weight_shift))
    k = settings.candidates
    job = EngineJob("generate", params, f"Generating {k} take{'s' if k > 1 else ''}",
                    lambda result: apply_generate(state, params, result))
    job.info.update(state=state)
    return job


def request_params(context: bpy.types.Context | None, *, audio: str, start: float, end: float, words: dict,
                   settings: SamplingSettings, fps: float, num_frames: int, **extra: Any) -> dict:
    """The engine request shared by generate and reroll (docs/engine-protocol.md): model and device from
    the preferences, the audio range in file seconds, ``words`` (one of ``words`` / ``transcript`` /
    ``transcript_text``), sampling settings, output rate and length; ``extra`` adds e.g. tokens and slots."""
    return dict(engine_params(context), audio=audio, start=float(start), end=float(end), **settings.to_dict(),
                fps=float(fps), num_frames=int(num_frames), **words, **extra)


def apply_generate(state: GenerateState, params: dict, result: dict) -> str:
    """One new tagged Action per candidate, keyed on the strip's visible frames; the first assigned."""
    arm = local_object(state.armature)
    if arm is None or arm.type != "ARMATURE":
        raise InputError(f"The armature {state.armature!r} is gone.", "Generate again with an armature selected.")
    strip_span = state.strip_span
    target = rig_target(arm)
    bones = state.bones
    if target.bones != bones:
        raise InputError(f"The bone map of {arm.name!r} changed while the takes were generated.", "Generate again.")
    model_info.remember(params["model"], result)  # the Speaker menu follows the model the engine loaded
    k, n = params["candidates"], strip_span.num_frames
    bone_quats, tokens = result_bone_quats(result, arm, bones, k, n, None,
                                           "The extension and engine versions may differ.",
                                           target=target)  # (K, N, B, 4), (K, S, D)
    audio_hash = str(result.get("audio_hash") or "")
    if not audio_hash:
        raise EngineError("The engine did not say which audio it read (no audio_hash).",
                          "The extension and engine versions differ; restart Blender.")
    frames = strip_span.frame_start + np.arange(n, dtype=np.float64)
    previous = arm.animation_data.action if arm.animation_data is not None else None
    previous_state = layers.play_state(arm)
    # The body mask: only its joints' bones are keyed; the others keep what plays under the take.
    keep = target.masked(bones, state.joints)
    bones, bone_quats = [bones[i] for i in keep], bone_quats[:, :, keep]
    # Fingers: the engine's finger motion on the relaxed hand, or the relaxed hand held (core/motion/hand_pose.py).
    finger_names, finger_q = target.finger_keys(result_finger_offsets(result, k, n))  # (F,), (K|1, N|1, F, 4)
    fkeep = target.masked(finger_names, state.joints)
    finger_names, finger_q = [finger_names[i] for i in fkeep], finger_q[:, :, fkeep]
    smplx_q = load_result_npz(result)[0] if state.weight_shift else None  # (K, N, 21, 4)
    centers = [torso_center(q, strip_span.fps) for q in smplx_q] if smplx_q is not None else []
    made = []
    protect = False
    track = None
    # How the bones the takes key were before (their rotation modes and values, for deleting the takes):
    # the rig's earlier takes' record (the originals), then each bone these takes key first
    # (operators/takes/rotation_modes.py).
    inherited = rotation_modes.recorded(arm)
    original = dict(inherited)
    try:
        for c in range(k):
            act = new_action(f"{arm.name} take {c + 1}", arm)
            made.append(act)
            # Only one take can be assigned; the others would have no user and Blender drops
            # zero-user data-blocks on save (checked on 5.0.1), so every take keeps a fake user.
            act.use_fake_user = True
            write_bone_quaternions(act, arm, bones, frames, bone_quats[c], original)
            if finger_names and finger_q.shape[:2] == (k, n):
                write_bone_quaternions(act, arm, finger_names, frames, finger_q[c], original)
            elif finger_names:  # no finger motion: the relaxed hand, held over the take
                ends = frames[[0, -1]] if n > 1 else frames[:1]
                write_bone_quaternions(act, arm, finger_names, ends,
                                       np.broadcast_to(finger_q[0, 0], (len(ends), *finger_q.shape[2:])), original)
            store.TakeTags.build(
                candidate=c + 1, seed=int(result.get("seed", params["seed"])), model=str(result.get("model_id", "")),
                tokens=tokens[c], generation=state.generation, armature=arm.name, strip=strip_span.name,
                audio=strip_span.filepath, audio_hash=audio_hash, sound_start=strip_span.sound_start,
                sound_end=strip_span.sound_end, frame_start=strip_span.frame_start, fps=strip_span.fps, num_frames=n,
                top_k=params["top_k"], temperature=params["temperature"],
                guidance=float(result.get("guidance", 1.0)), beat_choices=params["beat_choices"],
                speech_gain=params["speech_gain"], speaker=str(result.get("speaker") or ""),
                words=result.get("words", []), word_source=str(result.get("word_source") or ""), mask=state.mask,
                mask_joints=tuple(state.joints), weight_shift=state.weight_shift,
                weight_shift_center=tuple(centers[c]) if state.weight_shift else ()).write(act)
        protect = (previous is not None and not store.is_take(previous) and previous.users <= 1
                   and not previous.use_fake_user and previous.library is None)  # never write linked data
        if protect:
            # The artist's action would lose its only user and vanish on save: keep it.
            previous.use_fake_user = True
        if state.layer:
            track = layers.push_base(arm, (strip_span.frame_start, strip_span.frame_end - 1))
        assign_action(arm, made[0])
        layers.play_take_on_top(arm, state.influence)
        if state.weight_shift:  # on top of what now plays under the takes (the stack is in place)
            for c, act in enumerate(made):
                bone, pelvis_q = pelvis_keys(target, smplx_q[c], frames, strip_span.fps, centers[c],
                                             {b: r.mode for b, r in original.items()})
                write_bone_quaternions(act, arm, [bone], frames, pelvis_q[:, None], original)
        rotation_modes.remember(made, original)
    except BaseException:
        if track is not None:
            layers.drop_track(arm, track)
        if arm.animation_data is not None and arm.animation_data.action != previous:
            if previous is not None:
                assign_action(arm, previous)
            else:
                arm.animation_data.action = None
        layers.set_play_state(arm, previous_state)
        if protect:
            previous.use_fake_user = False
        for act in made:
            bpy.data.actions.remove(act)
        # The bones this attempt keyed first go back (the earlier takes' bones stay: those still play).
        rotation_modes.restore(arm, {b: r for b, r in original.items() if b not in inherited})
        raise
    under = layers.base_action(arm) if state.layer else None
    timing = _WORD_TIMING.get(str(result.get("word_source") or ""), "")
    return (f"Generated {k} take{'s' if k > 1 else ''} on {arm.name!r} for frames {strip_span.frame_start}-"
            f"{strip_span.frame_end - 1} ({state.transcript}{timing}, {state.mask.lower()} body mask); playing "
            f"{made[0].name!r}" + (f" over {under.name!r}" if under is not None else ""))


class SPEECH_GESTURES_OT_generate(EngineJobOperator, bpy.types.Operator):
    """Generate gesture takes for the active armature (SMPL-X, or any mapped humanoid rig) from a sound strip and its transcript"""

    bl_idname = "speech_gestures.generate"
    bl_label = "Generate Gestures"
    bl_options = {"REGISTER", "UNDO"}

    strip: StringProperty(name="Sound Strip",
                          description="Sound strip to animate to (empty: the selected or only sound strip)",
                          default="")
    transcript: StringProperty(name="Transcript",
                               description=("Text data-block name or transcript file (TextGrid, text, SRT, WebVTT, "
                                            "JSON). Empty: a Text named like the strip or a file beside the audio, "
                                            "else the words recognised in the audio"),
                               default="")
    # Unset, each falls back to the scene setting of the same name (``scene_setting``).
    __annotations__.update(sampling_properties())  # candidates .. speech_gain, here in the property order
    speaker: StringProperty(name="Speaker",
                            description="Speaker (style) of a multi-speaker model (unset: the Sampling panel's "
                                        "Speaker menu; empty: the model's first)",
                            default="", options=set())
    mask: mask_property()
    mask_joints: StringProperty(name="Custom Joints",
                                description="Comma-separated SMPL-X body joints of a Custom mask (unset: the scene's)",
                                default="", options=set())
    influence: influence_property()
    weight_shift: weight_shift_property()
    recognise_words: recognise_words_property()
    layer: BoolProperty(name="Layer Over Animation",
                        description="Keep the rig's playing action underneath (NLA) and put the take on top",
                        default=True, options=set())

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return cls.engine_poll(context)

    def prepare(self, context: bpy.types.Context) -> EngineJob:
        values = {n: scene_setting(self, context, n) for n in ("strip", "transcript", "candidates", "top_k",
                                                               "temperature", "seed", "guidance", "beat_choices",
                                                               "speech_gain", "mask", "influence", "weight_shift",
                                                               "recognise_words")}
        settings = getattr(context.scene, "speech_gestures", None)
        if self.properties.is_property_set("speaker") or settings is None:
            values["speaker"] = self.speaker or None
        else:
            values["speaker"] = model_info.request_speaker(context, settings)
        if self.properties.is_property_set("mask_joints") or settings is None:
            values["mask_joints"] = self.mask_joints
        else:
            values["mask_joints"] = custom_joint_names(settings.custom_joints)
        return prepare_generate(context, layer=self.layer, **values)

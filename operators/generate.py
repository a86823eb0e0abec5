"""Generate takes from a sound strip, and the small operators around takes.

The logic is in plain functions (``find_armature``, ``resolve_transcript``, ``prepare_generate``,
``apply_generate``, ``use_take``, ``delete_take``) so scripts and tests can call exactly what the
operators call; the operator classes only read their properties, call them and report.

Generate request (contract "Engine"): audio = the strip's file, start / end = the file seconds the
strip's visible range plays, fps = the scene rate, num_frames = the visible frame count; output
frame ``i`` is keyed on scene frame ``frame_final_start + i``, so the keys cover exactly
``frame_final_start .. frame_final_end - 1``. Nothing in the scene changes until the result has
arrived; if writing it fails, the half-made actions are removed.
"""

from __future__ import annotations

import logging
import os
import uuid
from pathlib import Path
from typing import Any

import bpy
import numpy as np
from bpy.props import FloatProperty, IntProperty, StringProperty

from ..core.audio import file_hash
from ..errors import EngineError, InputError, MotionError, SpeechGesturesError, TranscriptError
from ..core.skeleton import BODY_JOINT_NAMES
from . import takes as tk
from .actions import assign_action, new_action, write_bone_quaternions
from .engine_client import EngineJob, EngineJobOperator, engine_params, error_report
from .rig import build_smplx_armature, find_smplx_bones, smplx_to_bone_quats
from .sequencer import StripRange, find_sound_strip, strip_range

log = logging.getLogger(__name__)

# Transcript files looked for beside the audio, in this order (same stem as the audio file).
TRANSCRIPT_EXTENSIONS = (".TextGrid", ".json", ".srt", ".vtt", ".txt", ".lab")


# ==== inputs ======================================================================================

def find_armature(context: bpy.types.Context) -> tuple[Any, list[str]]:
    """(active armature object, its pose bone names for the 21 SMPL-X body joints)."""
    obj = context.active_object
    if obj is None or obj.type != "ARMATURE":
        what = "Nothing is active" if obj is None else f"The active object {obj.name!r} is a {obj.type.lower()}"
        raise InputError(f"{what}; Speech Gestures animates an SMPL-X armature.",
                         "Select the character's armature, or add one with 'Add SMPL-X Armature'.")
    bones = find_smplx_bones(obj)  # InputError naming missing joints, suggesting the same operator
    return obj, [bones[j].name for j in BODY_JOINT_NAMES]


def _text_by_name(names: list[str]) -> Any | None:
    for n in names:
        if n and n in bpy.data.texts:
            return bpy.data.texts[n]
    return None


def _beside_audio(audio: str) -> str | None:
    """A transcript file with the audio's stem and a known extension (extension case ignored)."""
    folder, stem = os.path.dirname(audio), Path(audio).stem
    try:
        entries = {e.lower(): e for e in os.listdir(folder)}
    except OSError:
        return None
    for ext in TRANSCRIPT_EXTENSIONS:
        hit = entries.get((stem + ext).lower())
        if hit is not None and os.path.isfile(os.path.join(folder, hit)):
            return os.path.join(folder, hit)
    return None


def resolve_transcript(transcript: str, strip_name: str, audio: str) -> tuple[dict, str]:
    """(engine parameters for the words, description for the report).

    ``transcript``: a Text datablock name (sent as ``transcript_text``) or a file path (``//``
    relative to the .blend allowed; sent as ``transcript``). Empty: a Text named like the strip
    (or its audio file, with or without extension), else a file beside the audio with the same
    stem and one of :data:`TRANSCRIPT_EXTENSIONS`, else no words (audio only).
    """
    if transcript:
        text = _text_by_name([transcript])
        if text is not None:
            return _text_params(text), f"Text {text.name!r}"
        path = os.path.normpath(bpy.path.abspath(transcript))
        if not os.path.isfile(path):
            raise TranscriptError(f"The transcript {transcript!r} is neither a Text data-block nor a file "
                                  f"(no file at {path}).",
                                  "Pick an existing transcript file or Text, "
                                  "or leave it empty to look beside the audio.")
        return {"transcript": path}, f"file {os.path.basename(path)}"
    stems = [strip_name, Path(strip_name).stem, Path(audio).name, Path(audio).stem]
    stems += [Path(audio).stem + ext for ext in TRANSCRIPT_EXTENSIONS]
    text = _text_by_name(stems)
    if text is not None:
        return _text_params(text), f"Text {text.name!r}"
    path = _beside_audio(audio)
    if path is not None:
        return {"transcript": path}, f"file {os.path.basename(path)}"
    return {"words": []}, "no transcript"


def _text_params(text: Any) -> dict:
    body = text.as_string()
    if not body.strip():
        raise TranscriptError(f"The Text {text.name!r} is empty.", "Type or paste the spoken words into it.")
    return {"transcript_text": body}


def _setting(op: Any, context: bpy.types.Context, name: str) -> Any:
    """The operator's property when set by the caller, else the scene setting of the same name."""
    settings = getattr(context.scene, "speech_gestures", None)
    if op.properties.is_property_set(name) or settings is None:
        return getattr(op, name)
    return getattr(settings, name)


# ==== generate ====================================================================================

def prepare_generate(context: bpy.types.Context, *, strip: str = "", transcript: str = "", candidates: int = 4,
                     top_k: int = 10, temperature: float = 1.0, seed: int = 0) -> EngineJob:
    """Validate the inputs and build the generate job; changes nothing in the scene."""
    scene = context.scene
    if not 1 <= candidates <= 16:
        raise InputError(f"Candidates must be between 1 and 16, not {candidates}.", "")
    if not 0 <= top_k <= 256:
        raise InputError(f"Top-k must be between 0 and 256, not {top_k}.", "")
    if not 0.05 <= temperature <= 5.0:
        raise InputError(f"Temperature must be between 0.05 and 5, not {temperature}.", "")
    if seed < 0:
        raise InputError(f"The seed must be >= 0, not {seed}.", "")
    arm, bone_names = find_armature(context)
    rng = strip_range(scene, find_sound_strip(scene, strip))  # the file exists (AudioError otherwise)
    # A negative sound_start (a delayed sound) is fine: the engine pads the range with silence.
    words, source = resolve_transcript(transcript, rng.name, rng.filepath)
    params = request_params(context, audio=rng.filepath, start=rng.sound_start, end=rng.sound_end, words=words,
                            candidates=candidates, top_k=top_k, temperature=temperature, seed=seed, fps=rng.fps,
                            num_frames=rng.num_frames)
    state = {"armature": arm.name, "bones": bone_names, "range": rng, "generation": uuid.uuid4().hex,
             "audio_hash": file_hash(rng.filepath), "transcript": source}
    job = EngineJob("generate", params, f"Generating {candidates} take{'s' if candidates > 1 else ''}",
                    lambda result: apply_generate(state, params, result))
    job.info.update(state=state)
    return job


def request_params(context: bpy.types.Context | None, *, audio: str, start: float, end: float, words: dict,
                   candidates: int, top_k: int, temperature: float, seed: int, fps: float, num_frames: int,
                   **extra: Any) -> dict:
    """The engine request shared by generate and reroll (contract "Engine"): model and device from
    the preferences, the audio range in file seconds, ``words`` (one of ``words`` / ``transcript`` /
    ``transcript_text``), sampling settings, output rate and length; ``extra`` adds e.g. tokens and slots."""
    return dict(engine_params(context), audio=audio, start=float(start), end=float(end), candidates=int(candidates),
                top_k=int(top_k), temperature=float(temperature), seed=int(seed), fps=float(fps),
                num_frames=int(num_frames), **words, **extra)


def load_result_npz(result: dict) -> tuple[np.ndarray, np.ndarray]:
    """(quats (K, N, 21, 4) float64, tokens (K, S, D) int64) from the engine's result file."""
    path = result.get("npz")
    if not path or not os.path.isfile(path):
        raise EngineError(f"The engine's result file is missing: {path!r}.", "Try again; report it if it persists.")
    with np.load(path) as data:
        return np.asarray(data["quats"], dtype=np.float64), np.asarray(data["tokens"], dtype=np.int64)


def result_bone_quats(result: dict, arm: Any, bones: list[str], candidates: int, num_frames: int,
                      tokens_shape: tuple[int, int] | None, hint: str) -> tuple[np.ndarray, np.ndarray]:
    """The engine's motion as the armature's bone quaternions (K, N, B, 4), and its tokens (K, S, D).

    Raises MotionError (with ``hint``) when the shapes are not the requested ``candidates`` x
    ``num_frames`` x bones, or the tokens are not ``(K, *tokens_shape)`` (any (K, S, D) when None).
    """
    quats, tokens = load_result_npz(result)
    want_q = (candidates, num_frames, len(bones), 4)
    tokens_ok = tokens.ndim == 3 and tokens.shape[0] == candidates
    if tokens_shape is not None:
        tokens_ok = tokens_ok and tokens.shape[1:] == tuple(tokens_shape)
    if quats.shape != want_q or not tokens_ok:
        want_t = f" / ({candidates}, {', '.join(map(str, tokens_shape))})" if tokens_shape is not None else ""
        raise MotionError(f"The engine returned motion of shape {quats.shape} / tokens {tokens.shape}, expected "
                          f"{want_q}{want_t}.", hint)
    return smplx_to_bone_quats(arm, bones, quats), tokens


def apply_generate(state: dict, params: dict, result: dict) -> str:
    """One new tagged Action per candidate, keyed on the strip's visible frames; the first assigned."""
    arm = bpy.data.objects.get(state["armature"])
    if arm is None or arm.type != "ARMATURE":
        raise InputError(f"The armature {state['armature']!r} is gone.", "Generate again with an armature selected.")
    rng: StripRange = state["range"]
    bones = state["bones"]
    k, n = params["candidates"], rng.num_frames
    bone_quats, tokens = result_bone_quats(result, arm, bones, k, n, None,
                                           "The extension and engine versions may differ.")  # (K, N, B, 4), (K, S, D)
    frames = rng.frame_start + np.arange(n, dtype=np.float64)
    previous = arm.animation_data.action if arm.animation_data is not None else None
    made = []
    protect = False
    try:
        for c in range(k):
            act = new_action(f"{arm.name} take {c + 1}", arm)
            made.append(act)
            # Only one take can be assigned; the others would have no user and Blender drops
            # zero-user data-blocks on save (checked on 5.0.1), so every take keeps a fake user.
            act.use_fake_user = True
            write_bone_quaternions(act, arm, bones, frames, bone_quats[c])
            tk.write_tags(act, tk.build_tags(
                candidate=c + 1, seed=int(result.get("seed", params["seed"])), model=str(result.get("model_id", "")),
                tokens=tokens[c], generation=state["generation"], armature=arm.name, strip=rng.name,
                audio=rng.filepath, audio_hash=state["audio_hash"], sound_start=rng.sound_start,
                sound_end=rng.sound_end, frame_start=rng.frame_start, fps=rng.fps, num_frames=n,
                top_k=params["top_k"], temperature=params["temperature"], words=result.get("words", [])))
        protect = (previous is not None and not tk.is_take(previous) and previous.users <= 1
                   and not previous.use_fake_user)
        if protect:
            # The artist's action would lose its only user and vanish on save: keep it.
            previous.use_fake_user = True
        assign_action(arm, made[0])
    except BaseException:
        if arm.animation_data is not None and arm.animation_data.action != previous:
            if previous is not None:
                assign_action(arm, previous)
            else:
                arm.animation_data.action = None
        if protect:
            previous.use_fake_user = False
        for act in made:
            bpy.data.actions.remove(act)
        raise
    return (f"Generated {k} take{'s' if k > 1 else ''} on {arm.name!r} for frames {rng.frame_start}-"
            f"{rng.frame_end - 1} ({state['transcript']}); playing {made[0].name!r}")


class SPEECH_GESTURES_OT_generate(EngineJobOperator, bpy.types.Operator):
    """Generate gesture takes for the active SMPL-X armature from a sound strip and its transcript"""

    bl_idname = "speech_gestures.generate"
    bl_label = "Generate Gestures"
    bl_options = {"REGISTER", "UNDO"}

    strip: StringProperty(name="Sound Strip",
                          description="Sound strip to animate to (empty: the selected or only sound strip)",
                          default="")
    transcript: StringProperty(name="Transcript",
                               description=("Text data-block name or transcript file (TextGrid, text, SRT, WebVTT, "
                                            "JSON). Empty: a Text named like the strip or a file beside the audio"),
                               default="")
    candidates: IntProperty(name="Candidates", description="How many alternative takes to generate",
                            default=4, min=1, max=16)
    top_k: IntProperty(name="Top-k", description="Sample among the k most likely codes (0 = no filter)",
                       default=10, min=0, max=256)
    temperature: FloatProperty(name="Temperature", description="Sampling temperature (1 = as trained)",
                               default=1.0, min=0.05, max=5.0, soft_max=2.0)
    seed: IntProperty(name="Seed", description="Random seed; the same seed gives the same takes", default=0, min=0)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.scene is None:
            cls.poll_message_set("No scene")
            return False
        return cls.engine_poll(context)

    def prepare(self, context: bpy.types.Context) -> EngineJob:
        return prepare_generate(context, **{n: _setting(self, context, n) for n in
                                            ("strip", "transcript", "candidates", "top_k", "temperature", "seed")})


# ==== takes =======================================================================================

def use_take(obj: Any, index: int = 1, action_name: str = "") -> Any:
    """Assign take ``index`` (1-based among the active take's generation) or the take named
    ``action_name`` to ``obj``; returns it."""
    if not tk.list_takes(obj):
        raise InputError(f"{obj.name!r} has no Speech Gestures takes.", "Generate takes first.")
    act = _pick_take(obj, index, action_name, zero_is_playing=False)
    assign_action(obj, act)
    return act


def _pick_take(obj: Any, index: int, action_name: str, zero_is_playing: bool = True) -> Any:
    """The take named ``action_name``, else take ``index`` (1-based) of the active generation, or
    for ``index`` 0 (when ``zero_is_playing``) the playing take; InputError saying what exists otherwise."""
    if action_name:
        act = next((a for a in tk.list_takes(obj) if a.name == action_name), None)
        if act is None:
            raise InputError(f"{action_name!r} is not a take of {obj.name!r}.", "Pick one from the take list.")
        return act
    if index == 0 and zero_is_playing:
        act = tk.active_take(obj)
        if act is None:
            raise InputError(f"{obj.name!r} plays no take.", "Pick the take to delete by its number.")
        return act
    gen = tk.generation_takes(obj)
    if not 1 <= index <= len(gen):
        raise InputError(f"Take {index} does not exist; this generation has takes 1..{len(gen)}.", "")
    return gen[index - 1]


def delete_take(obj: Any, index: int = 0, action_name: str = "") -> str:
    """Remove a take (``index`` 1-based among the active take's generation, 0 = the active take, or
    by ``action_name``). If it was playing, another take of its generation plays, else none.
    Returns the removed action's name."""
    act = _pick_take(obj, index, action_name)
    playing = tk.active_take(obj) == act
    # .get: a take whose tags lost keys can still be deleted (it is what one does with it).
    siblings = tk.generation_takes(obj, tk.read_tags(act).get("generation", ""))
    rest = [a for a in siblings if a != act]
    name = act.name
    if playing:
        if rest:
            # The next take of the generation, or the previous one when the last was deleted.
            pos = siblings.index(act)
            assign_action(obj, rest[min(pos, len(rest) - 1)])
        else:
            obj.animation_data.action = None
    bpy.data.actions.remove(act)
    return name


class _TakeOperator:
    """Shared poll and execute of the operators that act on one take of the active armature.

    Subclasses declare ``index`` and ``action`` properties and implement ``act_on(obj) -> str``
    (the INFO report; raise our errors to cancel with an ERROR report).
    """

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.active_object
        if obj is None or obj.type != "ARMATURE":
            cls.poll_message_set("Make the armature with the takes active")
            return False
        if not tk.list_takes(obj):
            cls.poll_message_set(f"{obj.name} has no Speech Gestures takes; generate some first")
            return False
        return True

    def act_on(self, obj: Any) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            message = self.act_on(context.active_object)
        except SpeechGesturesError as err:
            self.report({"ERROR"}, error_report(err))
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        return {"FINISHED"}


class SPEECH_GESTURES_OT_use_candidate(_TakeOperator, bpy.types.Operator):
    """Play another take of the same generation on the active armature"""

    bl_idname = "speech_gestures.use_candidate"
    bl_label = "Use Take"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Take", description="Take number within its generation (1 = first)", default=1, min=1,
                       max=64)
    action: StringProperty(name="Action", description="Name of the take's Action (overrides the number)", default="")

    def act_on(self, obj: Any) -> str:
        return f"Playing {use_take(obj, self.index, self.action).name!r}"


class SPEECH_GESTURES_OT_delete_take(_TakeOperator, bpy.types.Operator):
    """Delete a take's Action (if it was playing, another take of its generation plays)"""

    bl_idname = "speech_gestures.delete_take"
    bl_label = "Delete Take"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Take", description="Take number within the active generation (0 = the playing take)",
                       default=0, min=0, max=64)
    action: StringProperty(name="Action", description="Name of the take's Action (overrides the number)", default="")

    def act_on(self, obj: Any) -> str:
        return f"Deleted {delete_take(obj, self.index, self.action)!r}"


class SPEECH_GESTURES_OT_add_armature(bpy.types.Operator):
    """Add an SMPL-X armature (with a simple mannequin mesh) at the 3D cursor"""

    bl_idname = "speech_gestures.add_armature"
    bl_label = "Add SMPL-X Armature"
    bl_options = {"REGISTER", "UNDO"}

    name: StringProperty(name="Name", description="Name of the new armature object", default="SMPLX")
    mannequin: bpy.props.BoolProperty(name="Mannequin", description="Add a box mannequin that follows the bones",
                                      default=True)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        if context.scene is None or context.view_layer is None:
            cls.poll_message_set("No scene to add to")
            return False
        if context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object mode first")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            obj = build_smplx_armature(context, self.name or "SMPLX", mannequin=self.mannequin)
        except SpeechGesturesError as err:
            self.report({"ERROR"}, error_report(err))
            return {"CANCELLED"}
        obj.location = context.scene.cursor.location
        for other in context.view_layer.objects:
            if other.select_get():
                other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"Added {obj.name!r}")
        return {"FINISHED"}


class SPEECH_GESTURES_OT_jump_to_slot(bpy.types.Operator):
    """Move the playhead to the first frame of a token slot of the playing take"""

    bl_idname = "speech_gestures.jump_to_slot"
    bl_label = "Jump to Slot"
    # Moving the playhead is navigation, not an edit: like Blender's own frame operators, no undo step.
    bl_options = {"REGISTER"}

    slot: IntProperty(name="Slot", description="Slot number (0.2 s each, from the strip's first frame)",
                      default=0, min=0)

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.active_object
        if obj is None or tk.active_take(obj) is None:
            cls.poll_message_set("The active object plays no Speech Gestures take")
            return False
        return True

    def execute(self, context: bpy.types.Context) -> set[str]:
        take = tk.active_take(context.active_object)
        try:
            first, _end = tk.slot_frame_range(tk.check_tags(tk.read_tags(take), repr(take.name)), self.slot)
        except SpeechGesturesError as err:
            self.report({"ERROR"}, error_report(err))
            return {"CANCELLED"}
        context.scene.frame_set(first)
        return {"FINISHED"}

"""Per-scene settings of the extension, stored in the .blend as ``scene.speech_gestures``.

One PropertyGroup per owner (house rule): everything the Generate / Reroll operators read from the
scene lives here, so a saved file reproduces the same request. None of these settings is animatable:
keyframing a seed or a candidate count has no meaning.
"""

from __future__ import annotations

from typing import Any

import bpy
from bpy.props import BoolProperty, BoolVectorProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..core.motion.body_mask import DEFAULT_MASK
from ..core.motion.skeleton import BODY_JOINT_NAMES
from ..limits import LIMITS
from ..sampling_settings import SamplingSettings
from .engine.model_info import get_speaker_menu, set_speaker_menu, speaker_items

_DEFAULTS = SamplingSettings()
_SAMPLING_UI = {  # name, description: the UI text of each SamplingSettings field
    "candidates": ("Candidates", "How many alternative takes to generate; each becomes its own Action"),
    "top_k": ("Top-k", "Sample each token only among the k most likely codes (0 = no filter). "
                       "Small values are steadier, larger ones more varied"),
    "temperature": ("Temperature", "Sampling temperature: below 1 is calmer and more repetitive, "
                                   "above 1 is livelier and noisier"),
    "seed": ("Seed", "Random seed of the request; the same seed gives the same takes"),
    "guidance": ("Follow Speech", "How closely the gestures follow the speech (classifier-free guidance): "
                                  "1 = as trained, higher follows pauses and beats more, 0 ignores the speech"),
    "beat_choices": ("Beat Search", "Samples drawn of each window per take; the one whose beats land best on the "
                                    "speech's syllable onsets is kept. 1 = off (fastest); time grows with it"),
    "speech_gain": ("Calm in Pauses", "How much the motion calms where no one speaks: 0 keeps the model's gestures "
                                      "through pauses, 1 calms them fully"),
}


def sampling_property(field: str, **overrides) -> Any:
    """The Blender property of a SamplingSettings field: its default and limits come from
    ``sampling_settings`` (one source for the CLI, the engine and Blender), never animatable."""
    name, description = _SAMPLING_UI[field]
    lo, hi = LIMITS[field]
    kw = dict(name=name, description=description, default=getattr(_DEFAULTS, field), min=lo, max=hi, options=set())
    if field == "speech_gain":  # a 0-1 share: a slider
        return FloatProperty(**{**kw, "subtype": "FACTOR", **overrides})
    if field in ("temperature", "guidance"):
        kw.update(soft_max=min(hi, 3.0), step=5, precision=2)
        return FloatProperty(**{**kw, **overrides})
    return IntProperty(**{**kw, **overrides})



def sampling_properties() -> dict[str, Any]:
    """{field: Blender property} of every SamplingSettings field but the speaker (a name the model's
    menu sets), in the dataclass's order: the Sampling panel's settings and the Generate operator's
    options are the same list. Used as ``__annotations__.update(sampling_properties())`` in a class body."""
    return {name: sampling_property(name) for name in _SAMPLING_UI}


MASK_ITEMS = [
    ("UPPER", "Upper Body", "Spine, chest, neck, head, collars, arms and hands (legs and root stay the artist's)"),
    ("FULL", "Full Body", "Every body joint (the root stays the artist's)"),
    ("ARMS", "Arms", "Collars, arms and hands only"),
    ("CUSTOM", "Custom", "The joints ticked in the Body Mask list"),
]


def recognise_words_property() -> Any:
    return BoolProperty(name="Recognise Words",
                        description="With no transcript, recognise the spoken words in the audio (the takes follow "
                                    "them); off: the takes follow the audio alone",
                        default=True, options=set())


def mask_property() -> Any:
    return EnumProperty(name="Body Mask", description="Which joints the takes key; the others keep the rig's own "
                                                      "animation (or rest pose)",
                        items=MASK_ITEMS, default=DEFAULT_MASK, options=set())


def influence_property() -> Any:
    return FloatProperty(name="Take Influence", description="How much the take replaces the animation under it "
                                                            "on the joints it keys (1 = fully)",
                         default=1.0, min=0.0, max=1.0, subtype="FACTOR", options=set())


def weight_shift_property() -> Any:
    return BoolProperty(name="Pelvis Weight Shifts",
                        description="Add small, slow weight shifts from the model's torso motion to the pelvis "
                                    "rotation, on top of the rig's own root motion (off: root motion stays yours)",
                        default=False, options=set())


def custom_joint_names(flags: Any) -> str:
    """The scene's ticked custom joints as the operator's comma-separated ``mask_joints``."""
    return ",".join(j for j, on in zip(BODY_JOINT_NAMES, flags) if on)


class SpeechGesturesSceneSettings(bpy.types.PropertyGroup):
    """What to generate from: a sound strip, its transcript, and the sampling settings."""

    strip: StringProperty(
        name="Sound Strip",
        description="Name of the sound strip in this scene's sequencer whose speech drives the gestures",
        default="",
        options=set(),
    )
    transcript: StringProperty(
        name="Transcript",
        description=(
            "Name of a Text datablock or path of a transcript file (plain text, TextGrid, SRT, "
            "WebVTT or Whisper-style JSON). Plain text is aligned to the audio; empty and none found: "
            "the words recognised in the audio"
        ),
        default="",
        options=set(),
    )
    __annotations__.update(sampling_properties())  # candidates .. speech_gain, here in the property order
    # The speaker (style) is a name, saved as it is: the menu over it is rebuilt from the model the
    # engine reports (operators/engine/model_info.py), so a file keeps its choice across models and sessions.
    speaker: StringProperty(
        name="Speaker", description="Speaker (style) of a multi-speaker model the takes are sampled in "
                                    "(empty: the model's first)", default="", options=set())
    speaker_menu: EnumProperty(
        name="Speaker", description="Whose gesture style the takes are sampled in (models trained on several "
                                    "speakers; each take remembers its speaker for its rerolls)",
        items=speaker_items, get=get_speaker_menu, set=set_speaker_menu, options=set())
    mask: mask_property()
    custom_joints: BoolVectorProperty(
        name="Custom Joints", description="Body joints a Custom mask keys (SMPL-X joint order)",
        size=len(BODY_JOINT_NAMES), default=[j in ("spine3", "neck", "head", "left_shoulder", "right_shoulder",
                                                   "left_elbow", "right_elbow", "left_wrist", "right_wrist")
                                             for j in BODY_JOINT_NAMES],
        options=set())
    influence: influence_property()
    weight_shift: weight_shift_property()
    recognise_words: recognise_words_property()

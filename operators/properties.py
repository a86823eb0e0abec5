"""Per-scene settings of the extension, stored in the .blend as ``scene.speech_gestures``.

One PropertyGroup per owner (house rule): everything the Generate / Reroll operators read from the
scene lives here, so a saved file reproduces the same request. None of these settings is animatable:
keyframing a seed or a candidate count has no meaning.
"""

from __future__ import annotations

import bpy
from bpy.props import FloatProperty, IntProperty, StringProperty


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
            "WebVTT or Whisper-style JSON). Plain text gets word times estimated from the audio"
        ),
        default="",
        options=set(),
    )
    candidates: IntProperty(
        name="Candidates",
        description="How many alternative takes to generate; each becomes its own Action",
        default=4,
        min=1,
        max=16,
        options=set(),
    )
    top_k: IntProperty(
        name="Top-k",
        description=(
            "Sample each token only among the k most likely codes (0 = no filter). "
            "Small values are steadier, larger ones more varied"
        ),
        default=10,
        min=0,
        max=256,
        options=set(),
    )
    temperature: FloatProperty(
        name="Temperature",
        description="Sampling temperature: below 1 is calmer and more repetitive, above 1 is livelier and noisier",
        default=1.0,
        min=0.05,
        max=5.0,
        soft_max=2.0,
        step=5,
        precision=2,
        options=set(),
    )
    seed: IntProperty(
        name="Seed",
        description="Random seed of the first candidate; candidate i uses seed + i, so the same seed gives the same takes",
        default=0,
        min=0,
        options=set(),
    )

"""Transcribe: the words the engine recognises in a sound strip's audio, as a Text to correct.

The engine recognises the words (core/speech/recognition.py; never Blender's UI thread: the job
runs as Generate's does, modal with progress and Esc, or blocking in background mode). The text is
written to a new Text data-block named like the strip and chosen as the scene's transcript, so the
next Generate aligns it as the artist corrected it (docs/blender.md, "Use"). The engine
keeps what it recognised per recording, so a Generate with the text as it is aligns nothing. An
existing Text of that name is never overwritten: Blender names the new one ``<strip>.001``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import bpy
from bpy.props import StringProperty

from ..errors import EngineError, InputError
from .engine.jobs import EngineJob
from .engine.job_operator import EngineJobOperator
from .generate import scene_setting
from .sequencer import find_sound_strip, strip_range


@dataclass(frozen=True)
class TranscribeState:
    """What :func:`apply_transcribe` needs from :func:`prepare_transcribe` besides the engine's answer."""

    scene: str   # the scene whose transcript setting the Text becomes (looked up again: it may be gone)
    strip: str   # the sound strip's name: the Text's name


def prepare_transcribe(context: bpy.types.Context, *, strip: str = "") -> EngineJob:
    """Find the strip (its file must exist) and build the transcribe job; changes nothing."""
    scene = context.scene
    span = strip_range(scene, find_sound_strip(scene, strip))  # AudioError when the file is missing
    state = TranscribeState(scene=scene.name, strip=span.name)
    return EngineJob("transcribe", {"audio": span.filepath}, f"Transcribing {span.name!r}",
                     lambda result: apply_transcribe(state, result))


def apply_transcribe(state: TranscribeState, result: dict) -> str:
    """Write the recognised text into a new Text named like the strip and choose it as the transcript."""
    body, words = result.get("text"), result.get("words")
    if not isinstance(body, str) or not isinstance(words, list):
        raise EngineError("The engine's transcription has no text.", "The extension and engine versions differ; "
                                                                     "restart Blender.")
    if not words:
        raise InputError(f"No words were heard in the audio of {state.strip!r}.",
                         "Check that the strip plays speech, or type the transcript into a Text named like it.")
    scene = bpy.data.scenes.get(state.scene)
    if scene is None:
        raise InputError(f"The scene {state.scene!r} is gone.", "Transcribe again in the scene with the strip.")
    kept = state.strip in bpy.data.texts
    text = bpy.data.texts.new(state.strip)
    text.from_string(body)
    scene.speech_gestures.transcript = text.name
    return (f"Transcribed {len(words)} words into the Text {text.name!r}, now the transcript: correct it in the "
            f"Text Editor, and Generate aligns it to the audio"
            + (f" (the Text {state.strip!r} is unchanged)" if kept else ""))


class SPEECH_GESTURES_OT_transcribe(EngineJobOperator, bpy.types.Operator):
    """Recognise the words spoken in the sound strip into a Text named like the strip (correct it, then Generate aligns it)"""

    bl_idname = "speech_gestures.transcribe"
    bl_label = "Transcribe"
    bl_options = {"REGISTER", "UNDO"}

    strip: StringProperty(name="Sound Strip",
                          description="Sound strip whose speech to transcribe (empty: the selected or only sound strip)",
                          default="")

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return cls.engine_poll(context)

    def prepare(self, context: bpy.types.Context) -> EngineJob:
        return prepare_transcribe(context, strip=scene_setting(self, context, "strip"))

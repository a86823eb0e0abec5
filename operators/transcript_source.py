"""Which transcript goes with a sound strip: a Text data-block or a file, and the file picker.

The words travel to the engine as one of its request parameters (``transcript_text`` for a Text,
``transcript`` for a file path, none of them for no transcript: the engine then recognises the
words in the audio); the engine parses them (core/speech/transcript.py) and aligns plain text.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import bpy

from ..core.speech.transcript import TRANSCRIPT_SUFFIXES
from ..errors import TranscriptError

# The file browser shows every known suffix, in both cases Praat and others write them.
_FILTER_GLOB = ";".join(sorted({f"*{s}" for s in TRANSCRIPT_SUFFIXES} | {f"*{s.lower()}" for s in TRANSCRIPT_SUFFIXES}))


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
    for ext in TRANSCRIPT_SUFFIXES:
        hit = entries.get((stem + ext).lower())
        if hit is not None and os.path.isfile(os.path.join(folder, hit)):
            return os.path.join(folder, hit)
    return None


def resolve_transcript(transcript: str, strip_name: str, audio: str, recognise: bool = True) -> tuple[dict, str]:
    """(engine parameters for the words, description for the report).

    ``transcript``: a Text datablock name (sent as ``transcript_text``) or a file path (``//``
    relative to the .blend allowed; sent as ``transcript``). Empty: a Text named like the strip
    (or its audio file, with or without extension), else a file beside the audio with the same
    stem and one of :data:`TRANSCRIPT_SUFFIXES`, else nothing: the engine recognises the words, or
    with ``recognise`` off the request says "no words" (the motion follows the audio alone).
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
    stems += [Path(audio).stem + ext for ext in TRANSCRIPT_SUFFIXES]
    text = _text_by_name(stems)
    if text is not None:
        return _text_params(text), f"Text {text.name!r}"
    path = _beside_audio(audio)
    if path is not None:
        return {"transcript": path}, f"file {os.path.basename(path)}"
    if not recognise:
        return {"words": []}, "no transcript, no recognition"
    return {}, "no transcript"


def _text_params(text: Any) -> dict:
    body = text.as_string()
    if not body.strip():
        raise TranscriptError(f"The Text {text.name!r} is empty.", "Type or paste the spoken words into it.")
    return {"transcript_text": body}


class SPEECH_GESTURES_OT_pick_transcript_file(bpy.types.Operator):
    """Choose a transcript file (TextGrid, plain text, SRT, WebVTT or Whisper-style JSON)"""

    bl_idname = "speech_gestures.pick_transcript_file"
    bl_label = "Choose Transcript File"
    bl_options = {"REGISTER", "UNDO", "INTERNAL"}

    filepath: bpy.props.StringProperty(name="File Path", description="Transcript file", subtype="FILE_PATH",
                                       default="", options={"SKIP_SAVE"})
    filter_glob: bpy.props.StringProperty(name="Filter", description="Transcript file types shown in the file browser",
                                          default=_FILTER_GLOB,
                                          options={"HIDDEN"})

    def invoke(self, context: bpy.types.Context, event: Any) -> set[str]:
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        if not self.filepath:
            self.report({"ERROR"}, "No file chosen")
            return {"CANCELLED"}
        context.scene.speech_gestures.transcript = self.filepath
        return {"FINISHED"}

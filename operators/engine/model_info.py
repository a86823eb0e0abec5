"""What Blender knows of the model the engine loads: its speakers (styles), for the Speaker menu.

The engine is the one that reads a model folder (Blender never imports torch), so what the panel
shows comes from its answers: the ``load`` command's model info, and the same ``speakers`` /
``default_speaker`` fields on every generate and reroll result (core/engine/protocol.py). The last
answer per model folder is kept for the session (never in the .blend: a folder can be retrained).

- :func:`remember` stores an answer; :func:`known_speakers` is what the panel draws from (None
  while the engine has not said);
- the scene's choice is a plain name (``scene.speech_gestures.speaker``, saved in the .blend) and
  ``speaker_menu`` its dynamic EnumProperty over the last model info (:func:`speaker_items`);
- :func:`request_speaker` is the speaker a Generate asks for: the menu's choice when the menu is
  shown, else the model's first (None);
- :class:`SPEECH_GESTURES_OT_load_model` asks the engine for the model info (and so loads the
  model, which makes the first Generate faster).
"""

from __future__ import annotations

from typing import Any

import bpy

from ...errors import SpeechGesturesError
from .jobs import EngineJob
from .session import engine_params
from .job_operator import EngineJobOperator

# Model folder ("" = the bundled default, as in engine requests) -> the engine's model info.
_SPEAKERS: dict[str, list[str]] = {}  # model folder -> its speakers, as the engine last said
# Blender keeps no reference to the strings of a dynamic EnumProperty's items: they must stay
# alive in Python while the menu may be drawn, or the UI reads freed memory. One list per
# speaker list, never rebuilt for the same names.
_ITEMS: dict[tuple[str, ...], list[tuple[str, str, str, int]]] = {}


def remember(model: str, answer: dict) -> None:
    """Keep the speakers of an engine answer (load, generate or reroll) for model folder ``model``;
    an answer without them (an older engine) changes nothing."""
    if isinstance(answer.get("speakers"), list):
        _SPEAKERS[model] = [str(s) for s in answer["speakers"]]


def forget() -> None:
    """Drop every stored answer (the next draw shows the model as not yet asked)."""
    _SPEAKERS.clear()


def current_model(context: Any) -> str | None:
    """The model folder of the preferences as requests send it, None when it is no folder."""
    try:
        return engine_params(context)["model"]
    except SpeechGesturesError:
        return None


def known_speakers(context: Any) -> list[str] | None:
    """The speakers of the preferences' model as the engine last said ([] for a model without
    speakers), None while it has not said (or the model folder is missing)."""
    model = current_model(context)
    speakers = _SPEAKERS.get(model) if model is not None else None
    return None if speakers is None else list(speakers)


def speaker_items(self: Any, context: Any) -> list[tuple[str, str, str, int]]:
    """Items of the Speaker menu: the known speakers of the model, the first one its default."""
    names = tuple(known_speakers(context) or ())
    if names not in _ITEMS:
        _ITEMS[names] = [(n, n, f"Gestures in the style of speaker {n}" + (" (the model's default)" if i == 0 else ""), i)
                         for i, n in enumerate(names)] or [("DEFAULT", "Default", "The model's only style", 0)]
    return _ITEMS[names]


def get_speaker_menu(self: Any) -> int:
    """The menu shows the stored name when the model has it, else the model's first speaker."""
    names = known_speakers(bpy.context) or []
    return names.index(self.speaker) if self.speaker in names else 0


def set_speaker_menu(self: Any, value: int) -> None:
    names = known_speakers(bpy.context) or []
    if 0 <= value < len(names):
        self.speaker = names[value]


def request_speaker(context: Any, settings: Any) -> str | None:
    """The speaker a Generate from the panel asks for: what the Speaker menu shows when it is
    shown (the model has more than one speaker), else None (the model's first)."""
    names = known_speakers(context) or []
    if len(names) < 2:
        return None
    return settings.speaker if settings.speaker in names else names[0]


def load_model_job(context: Any) -> EngineJob:
    """The engine job that loads the preferences' model and stores its model info."""
    params = engine_params(context)  # ModelError when the folder is missing

    def apply(result: dict) -> str:
        remember(params["model"], result)
        names = result.get("speakers") or []
        styles = f"{len(names)} speakers: {', '.join(names)}" if len(names) > 1 else "one speaker (style)"
        return f"Loaded model {result.get('model_id', '')}: {styles}"

    return EngineJob("load", params, "Loading the model", apply)


class SPEECH_GESTURES_OT_load_model(EngineJobOperator, bpy.types.Operator):
    """Load the model of the preferences in the engine and show its speakers (styles) in the Sampling panel"""

    bl_idname = "speech_gestures.load_model"
    bl_label = "Load Model"
    bl_options = {"REGISTER"}  # changes no data: nothing to undo

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return cls.engine_poll(context)

    def prepare(self, context: bpy.types.Context) -> EngineJob:
        return load_model_job(context)

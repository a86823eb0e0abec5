"""Sampling settings: the one definition of what a generate or reroll request may ask for.

A leaf module (no numpy, no torch, no bpy) at the package root, so every layer uses the same class;
its ranges live with every other option's in ``limits.py``: the command line (argparse ranges), the
engine protocol (parsing a request), ``core/generation/generator.py`` and the Blender properties (their
``min`` / ``max``). A value outside its range is refused where it enters, with the range in the
message, and never checked again.

``speaker`` is the one field without a range: which names are valid depends on the model, so here
it is only checked to be a name (or None, the model's first speaker); the model checks the name
(``Generator.speaker_index``, and the engine before any work: ``core/engine/request.check_speaker``).
"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

from .errors import InputError
from .limits import check, range_text, show_value


@dataclass(frozen=True)
class SamplingSettings:
    """How takes are sampled from the prior (validated on construction)."""

    candidates: int = 4         # K: alternative takes sampled together (one batch)
    top_k: int = 10             # sample among the k most likely codes; 0 = no filter (paper: 10)
    temperature: float = 1.0    # logits are divided by this before top-k and softmax
    seed: int = 0               # seeds one torch.Generator for the whole request
    guidance: float = 1.0       # "Follow speech": classifier-free guidance strength; 1 = none (as trained)
    beat_choices: int = 1       # "Beat search": samples per window and take, the best on the speech's beats kept
    # "Calm in pauses": 0 = the model's motion alone, 1 = full calming where no one speaks. 0.6: real
    # speakers keep gesturing through pauses (docs/performance.md, "Calm in Pauses").
    speech_gain: float = 0.6
    speaker: str | None = None  # speaker (style) name of a multi-speaker model; None = the model's first

    def __post_init__(self) -> None:
        for f in fields(self):  # numbers against limits.py (which knows the whole ones); names by _CHECKS
            checked = _CHECKS[f.name](getattr(self, f.name)) if f.name in _CHECKS else check(f.name, getattr(self, f.name))
            object.__setattr__(self, f.name, checked)

    @classmethod
    def from_mapping(cls, d: Mapping[str, Any], **overrides: Any) -> "SamplingSettings":
        """Settings from a request / JSON mapping (missing fields take their defaults).

        Values of the wrong type (``"many"``, ``null``, a list) are an InputError naming the field.
        """
        values = {f.name: d[f.name] for f in fields(cls) if f.name in d}
        values.update(overrides)
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def replace(self, **changes: Any) -> "SamplingSettings":
        return SamplingSettings(**{**self.to_dict(), **changes})


MAX_SPEAKER_NAME = 200  # characters; BEAT2's are like "2_scott"


def check_speaker_name(value: Any) -> str | None:
    """A speaker name as given, None for None or "" (the model's first speaker); InputError for
    anything that is no name (a number, a list, control characters, a very long string)."""
    if value is None or value == "":
        return None
    if not isinstance(value, str) or len(value) > MAX_SPEAKER_NAME or not value.isprintable():
        raise InputError(f"speaker must be a speaker name (text), not {show_value(value)}.",
                         "Leave it empty for the model's first speaker, or give one of the model's speaker names.")
    return value


_CHECKS = {"speaker": check_speaker_name}  # the fields that are not numbers of limits.py


def add_sampling_arguments(parser: argparse.ArgumentParser, defaults: SamplingSettings | None = SamplingSettings(),
                           unset: str = "") -> None:
    """--candidates, --top-k, --temperature, --seed, --guidance, --beat-choices, --speech-gain, --speaker: one flag
    per field, its range in the help (the values are checked where they are used, with the range in
    the message; a speaker name by the model it is used with).

    ``defaults``: each flag's default; None: every flag defaults to None, which the help calls
    ``unset`` (Blender's batch command: "the scene's setting").
    """
    def default(name: str, fmt: str = "") -> str:
        return f"default {format(getattr(defaults, name), fmt)}" if defaults else f"default: {unset}"

    def value(name: str) -> Any:
        return getattr(defaults, name) if defaults else None

    rng = range_text
    parser.add_argument("--candidates", type=int, default=value("candidates"),
                        help=f"number of takes ({rng('candidates')}, {default('candidates')})")
    parser.add_argument("--top-k", type=int, default=value("top_k"),
                        help=f"top-k sampling, 0 = no filter ({rng('top_k')}, {default('top_k')})")
    parser.add_argument("--temperature", type=float, default=value("temperature"),
                        help=f"sampling temperature ({rng('temperature')}, {default('temperature', 'g')})")
    parser.add_argument("--seed", type=int, default=value("seed"),
                        help=f"random seed ({rng('seed')}, {default('seed')})")
    parser.add_argument("--guidance", type=float, default=value("guidance"),
                        help=f"follow speech: classifier-free guidance strength ({rng('guidance')}; 1 = as "
                             f"trained; {default('guidance', 'g')}; models trained without condition dropout use 1)")
    parser.add_argument("--beat-choices", type=int, default=value("beat_choices"),
                        help=f"beat search: samples drawn of each window per take, the one whose motion beats land "
                             f"best on the speech's onsets kept ({rng('beat_choices')}; 1 = off; "
                             f"{default('beat_choices')}; time grows with it)")
    parser.add_argument("--speech-gain", type=float, default=value("speech_gain"),
                        help=f"calm in pauses: how much the motion calms where no one speaks ({rng('speech_gain')}; "
                             f"0 = the model's motion through pauses, 1 = full calming; {default('speech_gain', 'g')})")
    first = "the model's first" if defaults else unset  # SamplingSettings' speaker None is the model's first
    parser.add_argument("--speaker", default=value("speaker"),
                        help=f"speaker (style) of a multi-speaker model, e.g. 2_scott (default: {first}; an unknown "
                             "name is an error that lists the model's speakers)")


def sampling_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """The values of :func:`add_sampling_arguments`' flags in parsed ``args``, by field name; a flag
    left at a None default is left out (not given: the field's default, or the scene's setting)."""
    values = {f.name: getattr(args, f.name, None) for f in fields(SamplingSettings)}
    return {name: value for name, value in values.items() if value is not None}


def settings_from_arguments(args: argparse.Namespace) -> SamplingSettings:
    """The SamplingSettings of parsed command line ``args`` (checked: InputError with the range)."""
    return SamplingSettings(**sampling_arguments(args))

"""Sampling settings: the one definition of what a generate or reroll request may ask for.

A leaf module (no numpy, no torch, no bpy) at the package root, so every layer uses the same class
and the same limits: the command line (argparse ranges), the engine protocol (parsing a request),
``core/generate.py`` and the Blender properties (their ``min`` / ``max``). A value outside its
range is refused where it enters, with the range in the message, and never checked again.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

from .errors import InputError

# (lowest, highest) allowed value of each field. Seeds stop at 2**31 - 1 because Blender's
# IntProperty is 32-bit; top_k 0 means "no filter"; candidates bound the memory of one request.
LIMITS: dict[str, tuple[float, float]] = {
    "candidates": (1, 32),
    "top_k": (0, 1024),
    "temperature": (0.05, 5.0),
    "seed": (0, 2**31 - 1),
    "guidance": (0.0, 5.0),
}

_HINTS = {
    "candidates": "Ask for fewer takes per request, or run several requests with other seeds.",
    "top_k": "Use 0 for no filter, 10 as in the paper, or up to the model's codebook size.",
    "temperature": "1.0 samples as trained; lower is calmer, higher livelier.",
    "seed": "Use any whole number in the range; the same seed gives the same takes.",
    "guidance": "1 samples as trained, higher follows the speech more closely, 0 ignores it.",
}


@dataclass(frozen=True)
class SamplingSettings:
    """How takes are sampled from the prior (validated on construction)."""

    candidates: int = 4         # K: alternative takes sampled together (one batch)
    top_k: int = 10             # sample among the k most likely codes; 0 = no filter (paper: 10)
    temperature: float = 1.0    # logits are divided by this before top-k and softmax
    seed: int = 0               # seeds one torch.Generator for the whole request
    guidance: float = 1.0       # "Follow speech": classifier-free guidance strength; 1 = none (as trained)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            lo, hi = LIMITS[f.name]
            whole = f.type in ("int", int)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or (whole and not float(value).is_integer()) \
                    or not math.isfinite(value) or not lo <= value <= hi:
                kind = "a whole number" if whole else "a number"
                raise InputError(f"{f.name} must be {kind} {range_text(f.name)}, not {value!r}.",
                                 _HINTS[f.name])
            object.__setattr__(self, f.name, int(value) if whole else float(value))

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


def range_text(name: str) -> str:
    """"from LO to HI" for a field, as messages and command line help say it."""
    lo, hi = LIMITS[name]
    return f"from {_fmt(lo)} to {_fmt(hi)}"


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"

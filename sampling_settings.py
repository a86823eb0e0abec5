"""Sampling settings: the one definition of what a generate or reroll request may ask for.

A leaf module (no numpy, no torch, no bpy) at the package root, so every layer uses the same class;
its ranges live with every other option's in ``limits.py``: the command line (argparse ranges), the
engine protocol (parsing a request), ``core/generate.py`` and the Blender properties (their
``min`` / ``max``). A value outside its range is refused where it enters, with the range in the
message, and never checked again.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

from .limits import check


@dataclass(frozen=True)
class SamplingSettings:
    """How takes are sampled from the prior (validated on construction)."""

    candidates: int = 4         # K: alternative takes sampled together (one batch)
    top_k: int = 10             # sample among the k most likely codes; 0 = no filter (paper: 10)
    temperature: float = 1.0    # logits are divided by this before top-k and softmax
    seed: int = 0               # seeds one torch.Generator for the whole request
    guidance: float = 1.0       # "Follow speech": classifier-free guidance strength; 1 = none (as trained)
    beat_choices: int = 4       # "Beat search": samples per window and take, the best on the speech's beats kept

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, check(f.name, getattr(self, f.name), whole=f.type in ("int", int)))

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

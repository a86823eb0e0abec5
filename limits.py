"""Limits: the one table of what every request and command line option may ask for.

A leaf module (standard library only) at the package root, so every layer reads the same ranges:
the sampling settings (``sampling_settings.py``), the engine protocol (``core/engine/request.py``),
the command line (``core/cli.py``) and the Blender properties. A value outside its range is refused
where it enters, with the range in the message.
"""

from __future__ import annotations

import math
import os
from typing import Any

from .errors import InputError


def _cores() -> int:
    """CPU cores this process may run on (a container's share, not the host's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def memory_bytes(cgroup_root: str | os.PathLike = "/sys/fs/cgroup",
                 proc_cgroup: str | os.PathLike = "/proc/self/cgroup") -> int:
    """Memory this process may use: the machine's RAM, or less where its cgroup (a container,
    a systemd slice) limits it, v2 ``memory.max`` or v1 ``memory.limit_in_bytes``, the lowest of
    its cgroup and their parents. Half of the host's 64 GB inside a 0.7 GB container is a budget
    the kernel answers with the OOM killer."""
    try:
        host = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        host = 8 << 30
    limit = cgroup_memory_limit(cgroup_root, proc_cgroup)
    return min(host, limit) if limit else host


def cgroup_memory_limit(cgroup_root: str | os.PathLike = "/sys/fs/cgroup",
                        proc_cgroup: str | os.PathLike = "/proc/self/cgroup") -> int | None:
    """The lowest memory limit of this process's cgroups in bytes, None where there is none (or
    no cgroup filesystem: macOS, Windows)."""
    from pathlib import Path

    root = Path(cgroup_root)
    try:
        lines = Path(proc_cgroup).read_text().splitlines()
    except OSError:
        lines = []
    files: list[Path] = []
    for line in lines:
        parts = line.split(":", 2)  # "hierarchy-id:controllers:path"
        if len(parts) != 3:
            continue
        hid, controllers, path = parts
        if hid == "0" and controllers == "":  # v2 (unified), mounted at the root or, hybrid, at unified/
            bases, name = (root, root / "unified"), "memory.max"
        elif "memory" in controllers.split(","):
            bases, name = (root / "memory",), "memory.limit_in_bytes"
        else:
            continue
        rel = Path(path.lstrip("/"))
        chain = [rel, *rel.parents] if str(rel) not in ("", ".") else [Path()]
        files += [base / d / name for base in bases for d in chain]
    found = []
    for f in dict.fromkeys(files):  # the cgroup and each parent: the lowest limit applies
        try:
            text = f.read_text().strip()
        except OSError:
            continue
        if text.isdigit() and 0 < int(text) < 1 << 60:  # "max" (v2) or ~2**63 (v1): no limit
            found.append(int(text))
    return min(found) if found else None


# (lowest, highest) allowed value of each option, both inclusive.
LIMITS: dict[str, tuple[float, float]] = {
    # Sampling (SamplingSettings). Seeds stop at 2**31 - 1 because Blender's IntProperty is 32-bit;
    # top_k 0 means "no filter"; candidates bound the memory of one request.
    "candidates": (1, 32),
    "top_k": (0, 1024),
    "temperature": (0.05, 5.0),
    "seed": (0, 2**31 - 1),
    "guidance": (0.0, 5.0),  # "Follow speech": classifier-free guidance; 1 = as trained
    "beat_choices": (1, 16),  # samples per window and take for beat-aware sampling; 1 = off (cost grows with it)
    "speech_gain": (0.0, 1.0),  # strength of the speech-activity gain (core/generation/speech_gain.py); 0 = off
    # Output of a generate / reroll request.
    "fps": (1, 240),
    # Seconds of audio one request may cover: 3 hours (a long lecture); the memory budget
    # (core/generation/take_size.py) may refuse less on a small machine.
    "seconds": (0.01, 3 * 3600),
    # CPU threads of torch: 0 = torch's default; more threads than cores only thrash
    # (docs/performance.md, "Threads").
    "threads": (0, _cores()),
    # Training options.
    "batch_size": (1, 4096),
    "lr": (1e-7, 1.0),
    "train_fraction": (0.1, 1.0),
    "micro_batch": (0, 4096),        # 0 = the whole batch per forward
    "warmup_steps": (0, 10_000_000),  # 0 = no warm-up
    # The finger model (train-hands): principal finger poses of 30 joints x 3 values, ridge penalty.
    "components": (1, 90),
    "ridge": (0.0, 1e6),
}

WHOLE = {"candidates", "top_k", "seed", "beat_choices", "threads", "batch_size", "components", "micro_batch",
         "warmup_steps"}  # the rest are real numbers

HINTS: dict[str, str] = {
    "candidates": "Ask for fewer takes per request, or run several requests with other seeds.",
    "top_k": "Use 0 for no filter, 10 as in the paper, or up to the model's codebook size.",
    "temperature": "1.0 samples as trained; lower is calmer, higher livelier.",
    "seed": "Use any whole number in the range; the same seed gives the same takes.",
    "guidance": "1 samples as trained, higher follows the speech more closely, 0 ignores it.",
    "beat_choices": "1 samples each window once (the default, fastest); more draws that many samples of each window and keeps the one whose beats land best on the speech, at that many times the sampling work.",
    "speech_gain": "0 keeps the model's motion through pauses, 1 calms it fully where no one speaks.",
    "fps": "Use the scene's frame rate, e.g. 24 or 30.",
    "seconds": "Generate a long recording in parts (e.g. one request per chapter).",
    "threads": f"Use 1 (steady on a busy machine) up to this machine's {_cores()} cores; 0 = torch's default.",
    "batch_size": "32 suits the bundled data; lower it if training runs out of memory.",
    "lr": "The paper's learning rate is 5e-4.",
    "train_fraction": "The first part of each take trains and the rest validates; 0.85 is the default.",
    "micro_batch": "0 runs the whole batch at once; a smaller number (e.g. 8) saves memory, same result.",
    "warmup_steps": "0 is off; a few hundred steps steady the start of training.",
    "components": "8 (the default) captures most finger motion; at most 90 (30 joints x 3).",
    "ridge": "1 is the default; 0 fits without penalty, larger values give calmer fingers.",
}

# Ranges of the model config fields a command line may change with ``--set FIELD=VALUE``
# (models/config.py): sizes of zero build no network, or one that fails deep inside torch.
CONFIG_LIMITS: dict[str, tuple[float, float]] = {
    "depth": (1, 16), "codebook_size": (2, 65536), "latent_dim": (1, 4096), "hidden": (1, 4096),
    "res_blocks": (0, 16), "attn_blocks": (0, 16), "beta": (0.0, 10.0), "ema_decay": (0.0, 0.9999),
    "dead_code_threshold": (0.0, 1e6), "dropout": (0.0, 0.9), "audio_features": (1, 1024),
    "text_features": (1, 1024), "word_dim": (1, 1024), "tcn_channels": (1, 4096), "tcn_blocks": (1, 16),
    "tcn_kernel": (1, 16), "width": (8, 4096), "heads": (1, 64), "temporal_layers": (1, 64),
    "depth_layers": (1, 64), "prosody_features": (1, 1024), "cond_dropout": (0.0, 0.9),
    "word_dropout": (0.0, 0.9), "energy_coupling": (0.0, 10.0), "energy_smoothing": (1, 15),
    "tempo_augment": (1.0, 1.5), "heard_level_db": (-60.0, 0.0), "mismatch_weight": (0.0, 10.0),
    "mismatch_margin": (0.0, 10.0),
}


def range_text(name: str, table: dict[str, tuple[float, float]] = LIMITS) -> str:
    """"from LO to HI" for an option, as messages and command line help say it."""
    lo, hi = table[name]
    return f"from {_fmt(lo)} to {_fmt(hi)}"


def check(name: str, value: Any, label: str | None = None, whole: bool | None = None,
          table: dict[str, tuple[float, float]] = LIMITS, hint: str | None = None) -> int | float:
    """``value`` as the int / float it stands for, or InputError naming ``label`` (default the
    option's name) and its range. Refuses booleans, strings, None, NaN, infinities, fractions for
    whole-number options, and integers too large for a float (no OverflowError escapes)."""
    lo, hi = table[name]
    whole = name in WHOLE if whole is None else whole
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if ok and isinstance(value, int):
        ok = lo <= value <= hi  # compare as int: 10**400 has no float
    elif ok:
        ok = math.isfinite(value) and (not whole or value.is_integer()) and lo <= value <= hi
    if not ok:
        kind = "a whole number" if whole else "a number"
        raise InputError(f"{label or name} must be {kind} {range_text(name, table)}, not {show_value(value)}.",
                         HINTS.get(name, "") if hint is None else hint)
    return int(value) if whole else float(value)


def check_config(cfg: Any) -> None:
    """Refuse a model config (a models/config.py dataclass) with a field outside CONFIG_LIMITS,
    or a transformer width the heads do not divide (attention splits the width between heads)."""
    import dataclasses

    for f in dataclasses.fields(cfg):
        if f.name not in CONFIG_LIMITS:
            continue
        value = getattr(cfg, f.name)
        for v in value if isinstance(value, tuple) else (value,):
            check(f.name, v, label=f"Config field '{f.name}'", whole=isinstance(v, int), table=CONFIG_LIMITS,
                  hint=f"Set it with --set {f.name}=VALUE, {range_text(f.name, CONFIG_LIMITS)}.")
    width, heads = getattr(cfg, "width", None), getattr(cfg, "heads", None)
    if width is not None and heads and width % heads:
        raise InputError(f"Config field 'width' ({width}) must be a multiple of 'heads' ({heads}).",
                         "Attention splits the width evenly between heads: e.g. --set width=256 --set heads=8.")


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


def show_value(value: Any) -> str:
    """A value as it goes into an error message: its repr, cut to 40 characters."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."

"""Checkpoints: safetensors weights + JSON config. Loading never unpickles.

A model folder holds, for each part (``rqvae``, ``prior``, ``fgd``):

    <part>.safetensors   weights and buffers (torch state_dict, tensors only)
    <part>.json          {"config": <dataclass as dict>, "files": {name: sha256}, ...extra JSON}

plus the part's companion files: ``normalization.json`` (feature mean / std) with ``rqvae``,
``vocab.json`` (words of the text encoder) with ``prior``. Training state for resuming (optimizer
moments, step counter) is kept the same way, in ``<part>.train.safetensors`` + ``<part>.train.json``.

A part's files are one set (:func:`save_stage`): every file is written to a temporary name first and
then renamed into place, ``<part>.json`` last, and that JSON records the SHA-256 of the weights and
companions it belongs to. So an interrupted save, or a file copied in from another training, is
caught on load (:func:`load_module`) instead of silently pairing weights with the wrong statistics.

Every reading function turns a missing, truncated or malformed file into a :class:`ModelError` that
names the file and says what to do; weights must be finite.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any, Callable

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from ..errors import InputError, ModelError
from ..file_modes import give_default_mode
from ..limits import check_config
from .config import CONFIG_TYPES, config_from_dict, config_to_dict

# The config class each part's JSON must declare (its "__type__").
PART_CONFIG = {"rqvae": "RQVAEConfig", "prior": "PriorConfig", "fgd": "FGDConfig"}

REINSTALL = ("Retrain it (speech-gestures train-vae / train-prior) or reinstall / re-download the "
             "model folder; for the bundled default, reinstall the extension.")
RESUME_HINT = "Train without --resume (starts that stage afresh), or restore the folder from a backup."


# ---- writing ------------------------------------------------------------------------------------

def _tmp(path: Path) -> Path:
    return path.with_name(path.name + ".tmp")


def _json_bytes(obj: Any) -> bytes:
    # allow_nan=False: a NaN statistic must fail here, at training, not produce NaN takes later.
    return json.dumps(obj, indent=2, sort_keys=True, allow_nan=False).encode()


def _tensor_bytes(tensors: dict[str, torch.Tensor], path: Path) -> None:
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(path))


def file_sha256(path: str | Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict, dict, list]:
    """Optimizer moments as flat tensors ``state.<param index>.<name>``, other scalars, param groups."""
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for name, value in st.items():
            if torch.is_tensor(value):
                tensors[f"state.{idx}.{name}"] = value
            else:
                scalars[f"{idx}.{name}"] = value
    return tensors, scalars, sd["param_groups"]


def save_stage(folder: str | Path, part: str, module: torch.nn.Module, config, extra: dict | None = None,
               companions: dict[str, Any] | None = None, optimizer: torch.optim.Optimizer | None = None,
               train_info: dict | None = None) -> None:
    """Save ``module`` + its frozen dataclass ``config`` as ``folder/part.*``, with its companion
    JSON files (``{"normalization.json": {...}}``) and optionally its resumable training state, as
    one set of files (see the module docstring)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []  # final paths whose temporary file is written, in rename order

    def write(name: str, data: bytes | dict[str, torch.Tensor]) -> str:
        path = folder / name
        written.append(path)  # before writing: a failed write leaves a temporary file to remove
        if isinstance(data, bytes):
            _tmp(path).write_bytes(data)
        else:
            _tensor_bytes(data, _tmp(path))
        give_default_mode(_tmp(path))  # weights as readable as the JSON beside them, whatever the writer did
        return file_sha256(_tmp(path))

    try:
        # 1. the parts of the set, each under a temporary name
        hashes = {name: write(name, _json_bytes(obj)) for name, obj in (companions or {}).items()}
        hashes[f"{part}.safetensors"] = write(f"{part}.safetensors", module.state_dict())
        if optimizer is not None:
            # The training state says which weights it belongs to (checked on --resume).
            tensors, scalars, groups = _optimizer_tensors(optimizer)
            write(f"{part}.train.safetensors", tensors)
            info = {**(train_info or {}), "weights_sha256": hashes[f"{part}.safetensors"]}
            write(f"{part}.train.json", _json_bytes({"param_groups": groups, "scalars": scalars, "info": info}))
        # 2. the part's JSON, naming the others by hash: renamed last, it completes the set
        write(f"{part}.json", _json_bytes({"config": config_to_dict(config), **(extra or {}), "files": hashes}))
    except BaseException:
        for path in written:  # nothing half-written: the previous set stays as it was
            _tmp(path).unlink(missing_ok=True)
        raise
    for path in written:
        os.replace(_tmp(path), path)


def save_module(folder: str | Path, part: str, module: torch.nn.Module, config, extra: dict | None = None) -> None:
    """Save ``module`` (its state_dict) and its frozen dataclass ``config`` as ``folder/part.*``."""
    save_stage(folder, part, module, config, extra)


# ---- reading ------------------------------------------------------------------------------------

def read_json(path: str | Path, hint: str = REINSTALL) -> Any:
    """Parse a JSON file of a model folder; ModelError naming it when missing or damaged."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"Model folder {path.parent} has no {path.name}.", "Point to a complete model folder.")
    try:
        return json.loads(path.read_bytes().decode("utf-8"))
    except (ValueError, RecursionError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ModelError(f"{path} is damaged: it is not valid JSON ({e}).", hint) from None


def _weights_file(path: str | Path) -> Path:
    """``path`` as a Path; ModelError naming the folder when it has no such weights file."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"Model folder {path.parent} has no {path.name}.",
                         "Train that part first, or point to a complete model folder.")
    return path


def read_tensors(path: str | Path, hint: str = REINSTALL) -> dict[str, torch.Tensor]:
    """Tensors of a safetensors file (no pickle); ModelError when missing, damaged or non-finite."""
    path = _weights_file(path)
    try:
        tensors = load_file(str(path))
    except Exception as e:  # SafetensorError (truncated, random bytes), OSError; the library has no common base
        raise ModelError(f"{path} is damaged: it cannot be read as safetensors "
                         f"({type(e).__name__}: {str(e)[:120]}).", hint) from None
    for name, t in tensors.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise ModelError(f"{path} is damaged: tensor '{name}' holds NaN or infinite values.", hint)
    return tensors


def _check_fields(cfg, path: Path) -> None:
    """Each config field has its default's type (a hand-edited JSON can say ``"depth": "4"``)."""
    for f in dataclasses.fields(cfg):
        value, default = getattr(cfg, f.name), f.default
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        elif isinstance(default, tuple):
            # Widths are non-empty tuples of ints; name lists (e.g. prosody tracks) tuples of strings.
            kind = type(default[0]) if default else str
            ok = isinstance(value, tuple) and (len(value) > 0 or not default) and all(
                isinstance(v, kind) and not isinstance(v, bool) for v in value)
        else:
            ok = True
        if not ok:
            raise ModelError(f"{path} is damaged: config field '{f.name}' is {value!r}, "
                             f"expected a {type(default).__name__}.", REINSTALL)


def load_part_meta(folder: str | Path, part: str) -> dict:
    """The JSON beside a part's weights; ``meta["config"]`` is the rebuilt dataclass."""
    path = Path(folder) / f"{part}.json"
    if not path.is_file():
        raise ModelError(f"Model folder {folder} has no {part}.json.",
                         "Point to a folder written by 'speech-gestures train-vae/train-prior'.")
    meta = read_json(path)
    cfg = meta.get("config") if isinstance(meta, dict) else None
    if not isinstance(cfg, dict):
        raise ModelError(f"{path} is damaged: it has no 'config' object.", REINSTALL)
    want = PART_CONFIG.get(part)
    kind = cfg.get("__type__")
    if not isinstance(kind, str) or kind not in CONFIG_TYPES or (want and kind != want):
        raise ModelError(f"{path} is damaged: its config has __type__ {kind!r}, expected {want or 'a config type'!r}.",
                         REINSTALL)
    try:
        meta["config"] = config_from_dict(cfg)
    except Exception as e:  # a field the dataclass refuses (wrong type or range)
        raise ModelError(f"{path} is damaged: its config cannot be used ({type(e).__name__}: {e}).", REINSTALL) from None
    _check_fields(meta["config"], path)
    if not isinstance(meta.get("files", {}), dict):
        raise ModelError(f"{path} is damaged: 'files' is not an object.", REINSTALL)
    return meta


def check_files(folder: str | Path, part: str, meta: dict) -> None:
    """The weights and companion files are those ``part.json`` was saved with (folders written
    before the hashes were recorded have none to check)."""
    folder = Path(folder)
    for name, digest in meta.get("files", {}).items():
        path = folder / name if isinstance(name, str) else folder
        # Only files of the folder itself: a listed "../../x" or "/etc/x", or a link leading out,
        # would make loading read (and hash) any file the user can read.
        # A NUL byte cannot name a file (the OS refuses it; resolve() would raise ValueError).
        if not isinstance(name, str) or not name or "\0" in name or name != Path(name).name \
                or name in (".", "..") or "\\" in name or path.resolve().parent != folder.resolve():
            raise ModelError(f"{folder / (part + '.json')} is damaged: its 'files' lists {str(name)[:80]!r}, "
                             "which is not a file of the model folder itself.", REINSTALL)
        if not isinstance(digest, str):
            raise ModelError(f"{folder / (part + '.json')} is damaged: the hash of {name} is not text.", REINSTALL)
        if not path.is_file():
            raise ModelError(f"Model folder {folder} has no {name} (listed in {part}.json).", REINSTALL)
        if file_sha256(path) != digest:
            raise ModelError(f"{path} does not belong to {folder / (part + '.json')}: it was written by another "
                             "training run, or a save was interrupted.", REINSTALL)


def load_state(folder: str | Path, part: str) -> dict[str, torch.Tensor]:
    return read_tensors(Path(folder) / f"{part}.safetensors")


def load_module(folder: str | Path, part: str, build: Callable) -> tuple[torch.nn.Module, dict]:
    """Rebuild a module with ``build(config)`` and load its weights strictly, after checking that
    its files belong together."""
    meta = load_part_meta(folder, part)
    check_files(folder, part, meta)
    check_weights_fit(folder, part, meta["config"], build)  # before anything is allocated
    state = load_state(folder, part)
    try:
        module = build(meta["config"])
    except Exception as e:  # a config the module cannot be built from
        raise ModelError(f"{Path(folder) / (part + '.json')} describes a model that cannot be built "
                         f"({type(e).__name__}: {e}).", REINSTALL) from None
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as e:  # shape or key mismatch: config and weights disagree
        raise ModelError(f"{part} weights in {folder} do not match its config: {e}",
                         "The folder may be from another version; retrain or re-download it.") from e
    return module, meta


def weight_shapes(path: str | Path, hint: str = REINSTALL) -> dict[str, tuple[int, ...]]:
    """Tensor name -> shape from a safetensors file's header alone (no tensor is read)."""
    path = _weights_file(path)
    try:
        with safe_open(str(path), "pt") as f:
            return {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}
    except Exception as e:  # SafetensorError (truncated header, random bytes), OSError
        raise ModelError(f"{path} is damaged: it cannot be read as safetensors "
                         f"({type(e).__name__}: {str(e)[:120]}).", hint) from None


def check_weights_fit(folder: str | Path, part: str, cfg, build: Callable) -> None:
    """Refuse a config outside limits.CONFIG_LIMITS, or one whose network's parameter shapes are not
    the weights file's, before building the real network: a hand-edited ``width`` 16384 or
    ``temporal_layers`` 100000 would allocate gigabytes first and then fail (or be killed).

    The network is built on torch's meta device (shapes only, no memory) once the config is within
    the limits, so that build is small too; what the real build then allocates is what the
    weights file holds."""
    folder = Path(folder)
    path = folder / f"{part}.json"
    try:
        check_config(cfg)
    except InputError as e:
        raise ModelError(f"{path} describes a model outside the supported sizes: {e.message}", REINSTALL) from None
    stored = weight_shapes(folder / f"{part}.safetensors")
    try:
        with torch.device("meta"):
            wanted = {k: tuple(v.shape) for k, v in build(cfg).state_dict().items()}
    except Exception as e:  # a config the module cannot be built from
        raise ModelError(f"{path} describes a model that cannot be built ({type(e).__name__}: {e}).",
                         REINSTALL) from None
    wrong = [f"{k}: weights {stored.get(k)}, config {wanted.get(k)}" for k in sorted(set(stored) | set(wanted))
             if stored.get(k) != wanted.get(k)]
    if wrong:
        more = f" (and {len(wrong) - 3:,} more)" if len(wrong) > 3 else ""
        raise ModelError(f"{part} weights in {folder} do not match {path.name}'s config: {'; '.join(wrong[:3])}{more}.",
                         "The folder may be from another version, or its JSON was edited; retrain or re-download it.")


# ---- resumable training state -------------------------------------------------------------------

def load_train_state(folder: str | Path, part: str, optimizer: torch.optim.Optimizer) -> dict | None:
    """Restore optimizer state saved with the weights; returns its ``info`` or None if absent."""
    folder = Path(folder)
    meta_path = folder / f"{part}.train.json"
    if not meta_path.is_file():
        return None
    meta = read_json(meta_path, RESUME_HINT)
    tensors = read_tensors(folder / f"{part}.train.safetensors", RESUME_HINT)
    try:
        info = meta["info"]
        epoch = int(info["epoch"])
        if epoch < 0:
            raise ValueError(f"epoch {epoch}")
        weights = info.get("weights_sha256")
        state: dict[int, dict] = {}
        for key, value in tensors.items():
            _, idx, name = key.split(".", 2)
            state.setdefault(int(idx), {})[name] = value
        for key, value in meta["scalars"].items():
            idx, name = key.split(".", 1)
            state.setdefault(int(idx), {})[name] = value
        groups = meta["param_groups"]
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise ModelError(f"{meta_path} is damaged ({type(e).__name__}: {e}).", RESUME_HINT) from None
    if weights and file_sha256(folder / f"{part}.safetensors") != weights:
        raise ModelError(f"The training state {meta_path.name} in {folder} belongs to other {part} weights "
                         "(an interrupted save, or files copied from another run).", RESUME_HINT)
    try:
        optimizer.load_state_dict({"state": state, "param_groups": groups})
    except (ValueError, KeyError, TypeError) as e:  # another parameter layout (e.g. before the q/k/v fusion)
        raise ModelError(f"The {part} training state in {folder} does not fit this model's parameters: {e}",
                         "It was saved by another version; train without --resume (the weights still load).") from e
    return info


def model_id(folder: str | Path) -> str:
    """A short, stable id for a model folder: its name + a hash of its weights and configs."""
    folder = Path(folder)
    h = hashlib.sha1()
    for name in ("rqvae.json", "rqvae.safetensors", "prior.json", "prior.safetensors", "vocab.json"):
        p = folder / name
        if p.is_file():
            h.update(p.read_bytes())
    return f"{folder.resolve().name}-{h.hexdigest()[:10]}"

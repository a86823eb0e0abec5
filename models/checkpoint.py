"""Checkpoints: safetensors weights + JSON config. Loading never unpickles.

A model folder holds, for each part (``rqvae``, ``prior``, ``fgd``):

    <part>.safetensors   weights and buffers (torch state_dict, tensors only)
    <part>.json          {"config": <dataclass as dict>, ...extra JSON the trainer wants to keep}

plus ``vocab.json`` (words of the text encoder) and ``normalization.json`` (feature mean / std).
Training state for resuming (optimizer moments, step counter) is kept the same way, in
``<part>.train.safetensors`` + ``<part>.train.json``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from ..errors import ModelError
from .config import config_from_dict, config_to_dict


def _atomic_write_json(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True))
    os.replace(tmp, path)


def _atomic_save_tensors(tensors: dict[str, torch.Tensor], path: Path) -> None:
    # Write next to the target and rename, so an interrupted save never leaves a torn file.
    tmp = path.with_suffix(".tmp")
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(tmp))
    os.replace(tmp, path)


def save_module(folder: str | Path, part: str, module: torch.nn.Module, config, extra: dict | None = None) -> None:
    """Save ``module`` (its state_dict) and its frozen dataclass ``config`` as ``folder/part.*``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _atomic_save_tensors(module.state_dict(), folder / f"{part}.safetensors")
    _atomic_write_json(folder / f"{part}.json", {"config": config_to_dict(config), **(extra or {})})


def load_part_meta(folder: str | Path, part: str) -> dict:
    """The JSON beside a part's weights; ``meta["config"]`` is the rebuilt dataclass."""
    path = Path(folder) / f"{part}.json"
    if not path.is_file():
        raise ModelError(f"Model folder {folder} has no {part}.json.",
                         "Point to a folder written by 'speech-gestures train-vae/train-prior'.")
    meta = json.loads(path.read_text())
    meta["config"] = config_from_dict(meta["config"])
    return meta


def load_state(folder: str | Path, part: str) -> dict[str, torch.Tensor]:
    path = Path(folder) / f"{part}.safetensors"
    if not path.is_file():
        raise ModelError(f"Model folder {folder} has no {part}.safetensors.",
                         "Train that part first, or point to a complete model folder.")
    return load_file(str(path))  # safetensors: plain tensors, no pickle


def load_module(folder: str | Path, part: str, build) -> tuple[torch.nn.Module, dict]:
    """Rebuild a module with ``build(config)`` and load its weights strictly."""
    meta = load_part_meta(folder, part)
    module = build(meta["config"])
    try:
        module.load_state_dict(load_state(folder, part), strict=True)
    except RuntimeError as e:  # shape or key mismatch: config and weights disagree
        raise ModelError(f"{part} weights in {folder} do not match its config: {e}",
                         "The folder may be from another version; retrain or re-download it.") from e
    return module, meta


def save_json(folder: str | Path, name: str, obj: Any) -> None:
    Path(folder).mkdir(parents=True, exist_ok=True)
    _atomic_write_json(Path(folder) / name, obj)


def load_json(folder: str | Path, name: str) -> Any:
    path = Path(folder) / name
    if not path.is_file():
        raise ModelError(f"Model folder {folder} has no {name}.", "Point to a complete model folder.")
    return json.loads(path.read_text())


# ---- resumable training state -------------------------------------------------------------------

def save_train_state(folder: str | Path, part: str, optimizer: torch.optim.Optimizer, info: dict) -> None:
    """Optimizer moments as flat tensors ``state.<param index>.<name>``; the rest as JSON."""
    sd = optimizer.state_dict()
    tensors, scalars = {}, {}
    for idx, st in sd["state"].items():
        for name, value in st.items():
            if torch.is_tensor(value):
                tensors[f"state.{idx}.{name}"] = value
            else:
                scalars[f"{idx}.{name}"] = value
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _atomic_save_tensors(tensors, folder / f"{part}.train.safetensors")
    _atomic_write_json(folder / f"{part}.train.json",
                       {"param_groups": sd["param_groups"], "scalars": scalars, "info": info})


def load_train_state(folder: str | Path, part: str, optimizer: torch.optim.Optimizer) -> dict | None:
    """Restore optimizer state saved by ``save_train_state``; returns its ``info`` or None if absent."""
    folder = Path(folder)
    meta_path = folder / f"{part}.train.json"
    if not meta_path.is_file():
        return None
    meta = json.loads(meta_path.read_text())
    tensors = load_file(str(folder / f"{part}.train.safetensors"))
    state: dict[int, dict] = {}
    for key, value in tensors.items():
        _, idx, name = key.split(".", 2)
        state.setdefault(int(idx), {})[name] = value
    for key, value in meta["scalars"].items():
        idx, name = key.split(".", 1)
        state.setdefault(int(idx), {})[name] = value
    try:
        optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    except (ValueError, KeyError) as e:  # another parameter layout (e.g. before the q/k/v fusion)
        raise ModelError(f"The {part} training state in {folder} does not fit this model's parameters: {e}",
                         "It was saved by another version; train without --resume (the weights still load).") from e
    return meta["info"]


def model_id(folder: str | Path) -> str:
    """A short, stable id for a model folder: its name + a hash of its weights and configs."""
    folder = Path(folder)
    h = hashlib.sha1()
    for name in ("rqvae.json", "rqvae.safetensors", "prior.json", "prior.safetensors", "vocab.json"):
        p = folder / name
        if p.is_file():
            h.update(p.read_bytes())
    return f"{folder.resolve().name}-{h.hexdigest()[:10]}"

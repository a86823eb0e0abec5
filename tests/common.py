"""What tier 1 (tests/conftest.py) and tier 2 (tests/blender/conftest.py) share: where the real
recordings are and how the tests' tiny model is trained. Plain Python: no torch, no bpy."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

# A tiny model: real training on the BEAT2 clip with tiny sizes, 3 epochs per stage (seconds).
TINY_VAE = ["--set", "hidden=32,32,32", "--set", "attn_blocks=1", "--set", "res_blocks=1"]
TINY_PRIOR = ["--set", "width=64", "--set", "temporal_layers=2", "--set", "depth_layers=1",
              "--set", "tcn_blocks=2", "--set", "tcn_channels=64"]


def tiny_model_commands(data: Path, folder: Path) -> list[list[str]]:
    """The two ``speech-gestures`` command lines that train the tiny model into ``folder``."""
    return [
        ["train-vae", "--data", str(data), "--out", str(folder), "--epochs", "3", "--quiet", *TINY_VAE],
        ["train-prior", "--data", str(data), "--model", str(folder), "--epochs", "3", "--quiet", *TINY_PRIOR],
    ]


def tiny_model(default: Path, train: Callable[[list[str]], None]) -> Path:
    """The tiny model's folder: ``SG_TEST_TINY_MODEL`` if set, else ``default``; trained there with
    ``train(argv)`` per command line unless a finished one is there already (scripts/test.sh sets
    one folder for all its runs, so the model is trained once)."""
    folder = Path(os.environ.get("SG_TEST_TINY_MODEL") or default)
    done = folder / ".trained"
    if done.is_file():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    if any(folder.iterdir()):
        raise RuntimeError(f"{folder} holds files but no finished tiny model ({done.name}): "
                           "empty it or set SG_TEST_TINY_MODEL to a new folder")
    for argv in tiny_model_commands(SHARED_DATA / "beat2", folder):
        train(argv)
    done.write_text("complete\n")
    return folder

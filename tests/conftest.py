"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real recordings folder, ``../shared/data`` from the repository root (read only)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder not found: {SHARED_DATA}")
    return SHARED_DATA


# --- Blender extension builds (tests/blender_harness.py), one of each per pytest session ---


@pytest.fixture(scope="session")
def extension_build(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Light extension zip (no wheels), validated and built once per session: the build summary."""
    from blender_harness import build_extension_zip

    return build_extension_zip(tmp_path_factory.mktemp("extension_light"))


@pytest.fixture(scope="session")
def extension_build_full(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Full extension zip with torch CPU and the engine's wheels (~200 MB), built on first use."""
    from blender_harness import build_extension_zip

    root = tmp_path_factory.mktemp("extension_full")
    return build_extension_zip(root / "dist", with_wheels=True, stage_dir=root / "stage")


# --- A tiny trained model (real training on the BEAT2 clip, 2 epochs each stage), once per session ---

TINY_VAE = ["--set", "hidden=32,32,32", "--set", "attn_blocks=1", "--set", "res_blocks=1"]
TINY_PRIOR = ["--set", "width=64", "--set", "temporal_layers=2", "--set", "depth_layers=1",
              "--set", "tcn_blocks=2", "--set", "tcn_channels=64"]


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    """A model folder trained for a few epochs with tiny sizes: real files, real code path, seconds."""
    from speech_gestures.core.cli import main

    folder = tmp_path_factory.mktemp("tiny_model")
    beat2 = str(shared_data / "beat2")
    assert main(["train-vae", "--data", beat2, "--out", str(folder), "--epochs", "3", "--quiet", *TINY_VAE]) == 0
    assert main(["train-prior", "--data", beat2, "--model", str(folder), "--epochs", "3", "--quiet", *TINY_PRIOR]) == 0
    return folder


def pytest_configure(config):
    # The test models are tiny: one thread is as fast as two, and it cannot thrash when the
    # machine is shared (two OpenMP pools on two cores slowed tiny training loops ~20x here).
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)

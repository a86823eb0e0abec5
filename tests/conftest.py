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

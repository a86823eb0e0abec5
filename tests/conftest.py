"""Fixtures of the plain-pytest and packaging tests (tiers 1 and 3; tier 2, tests/blender, has its own)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable

import pytest

# Shared helpers (tests/support/) are imported by name in every test folder.
sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))

import common  # noqa: E402
from common import SHARED_DATA  # noqa: E402

# Tier 2 (tests/blender) runs inside Blender's Python, as its own pytest project (its pytest.ini):
# never collect it in this torch-importing session.
collect_ignore = ["blender"]


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real recordings folder, ``../shared/data`` from the repository root (read only)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder not found: {SHARED_DATA}")
    return SHARED_DATA


# --- Blender extension builds (tests/support/blender_harness.py), one of each per pytest session ---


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


# --- A tiny trained model (tests/support/common.py), trained once per session ---

@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    """A model folder trained for a few epochs with tiny sizes: real files, real code path, seconds."""
    from speech_gestures.core.cli import main

    def train(argv: list[str]) -> None:
        assert main(argv) == 0, argv

    return common.tiny_model(tmp_path_factory.mktemp("tiny_model"), train)


@pytest.fixture(scope="session")
def speaker_model(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> Path:
    """The tiny model trained on a BEAT2-layout corpus of three speakers (tests/support/common.py)."""
    from speech_gestures.core.cli import main
    from synthetic_beat2 import build_corpus

    def train(argv: list[str]) -> None:
        assert main(argv) == 0, argv

    return common.speaker_model(tmp_path_factory.mktemp("speaker_model"), train,
                                lambda data: build_corpus(data, shared_data / "beat2", common.SPEAKER_TAKES, split=None))


@pytest.fixture
def no_unpickling(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any attempt to unpickle (pickle.load/loads, torch.load) fails the test: model files load
    from safetensors and JSON only."""
    import pickle

    import torch

    def refuse(*a, **k):
        raise AssertionError("model loading tried to unpickle")
    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(torch, "load", refuse)


@pytest.fixture
def conditioned_windows(monkeypatch: pytest.MonkeyPatch) -> Callable[[Any], list[list[int]]]:
    """``record(gen)``: until the test ends, ``gen``'s sampler appends the windows of each
    conditioning call to the list ``record`` returns (the real conditioning still runs), so a test
    sees which windows a request conditioned and sampled."""

    def record(gen: Any) -> list[list[int]]:
        calls: list[list[int]] = []
        real = gen.sampler.condition

        def counting(wav, words, plan, windows, speaker=0, heard=1.0):
            calls.append(list(windows))
            return real(wav, words, plan, windows, speaker, heard)

        monkeypatch.setattr(gen.sampler, "condition", counting)
        return calls

    return record


# A test that needs a trained model (the tiny models train for a minute on first use) or the full
# extension zip is slow by that alone: `pytest -m "not slow"` (the fast loop) leaves it out. Tests
# slow for other reasons (they train, or run for more than a few seconds) carry the mark themselves.
_SLOW_FIXTURES = {"tiny_model", "speaker_model", "extension_build_full"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


def pytest_configure(config):
    # The preprocessed corpus of a read-only data folder (../shared/data) goes to a cache folder of
    # this test session, not ~/.cache (core/training/corpus.py); training subprocesses inherit it.
    import os
    import tempfile
    if "SPEECH_GESTURES_CACHE" not in os.environ:
        config._sg_corpus_cache = tempfile.mkdtemp(prefix="sg-corpus-cache-")
        os.environ["SPEECH_GESTURES_CACHE"] = config._sg_corpus_cache
    # The test models are tiny: one thread is as fast as two, and it cannot thrash when the
    # machine is shared (two OpenMP pools on two cores slowed tiny training loops ~20x here).
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)


def pytest_unconfigure(config):
    cache = getattr(config, "_sg_corpus_cache", None)
    if cache:
        import shutil
        shutil.rmtree(cache, ignore_errors=True)

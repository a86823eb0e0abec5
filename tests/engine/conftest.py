"""Fixtures of the engine tests: one real engine child process per test module, and the arguments
of a generate request with the tiny model on real speech."""

from __future__ import annotations

import pytest

from speech_gestures.core.engine.client import EngineClient


@pytest.fixture(scope="module")
def client():
    c = EngineClient(env={"OMP_NUM_THREADS": "1"})
    yield c
    c.stop()


@pytest.fixture()
def request_args(tiny_model, shared_data, tmp_path):
    return dict(model=str(tiny_model), audio=str(shared_data / "speech" / "acoustic_corpus.wav"),
                transcript=str(shared_data / "speech" / "acoustic_corpus.TextGrid"),
                candidates=2, top_k=10, temperature=1.0, seed=4, fps=25.0, out=str(tmp_path / "r.npz"))

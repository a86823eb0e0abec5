"""core/engine/protocol.py: the version a client checks is the one the engine answers and the one
docs/engine-protocol.md documents."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from speech_gestures.core.engine.protocol import PROTOCOL_VERSION
from engine_harness import Harness

DOC = Path(__file__).resolve().parents[2] / "docs" / "engine-protocol.md"


def test_the_engine_answers_ping_with_the_protocol_version():
    events = Harness().feed(b'{"id": 1, "cmd": "ping"}')
    assert [e["event"] for e in events] == ["result"] and events[0]["id"] == 1
    assert events[0]["protocol"] == PROTOCOL_VERSION and isinstance(PROTOCOL_VERSION, int)


def test_the_protocol_document_names_the_same_version():
    text = DOC.read_text()
    assert re.match(r"# The engine protocol \(version (\d+)\)", text).group(1) == str(PROTOCOL_VERSION)
    assert re.findall(r"`PROTOCOL_VERSION = (\d+)`", text) == [str(PROTOCOL_VERSION)]


def test_the_engine_takes_its_threads_from_the_environment_and_starts_whatever_it_says(monkeypatch, caplog):
    import os

    from speech_gestures.core.engine.protocol import THREADS_ENV

    cores = os.cpu_count() or 1
    for value, want in (("", 1), (str(min(2, cores)), min(2, cores)), ("0", 1), ("many", 1), (str(cores + 1), 1),
                        ("-3", 1)):
        monkeypatch.setenv(THREADS_ENV, value)
        events = Harness().feed(b'{"id": 1, "cmd": "ping"}')
        assert events[0]["threads"] == want, (value, events[0])
    assert "not a thread count" in caplog.text


@pytest.mark.slow
def test_a_real_engine_process_loads_its_generators_with_the_threads_it_was_given():
    """The client's environment reaches the child: its generators run with that many torch threads."""
    import os

    from speech_gestures.core.engine.client import EngineClient
    from speech_gestures.core.engine.protocol import THREADS_ENV

    threads = min(2, os.cpu_count() or 1)
    client = EngineClient(env={THREADS_ENV: str(threads), "OMP_NUM_THREADS": "1"})
    try:
        assert client.request("ping", timeout=120)["threads"] == threads
        assert client.request("load", timeout=120, model="", device="cpu")["threads"] == threads  # torch's, after loading
    finally:
        client.stop()

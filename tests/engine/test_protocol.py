"""core/engine/protocol.py: the version a client checks is the one the engine answers and the one
docs/engine-protocol.md documents."""

from __future__ import annotations

import re
from pathlib import Path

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

"""core/engine/client.py: the client half (no torch) with a real engine child: a missing engine
Python, a crashed engine restarted, a request too long for the engine refused before it is sent."""

import os
import time

import pytest

from speech_gestures.core.engine.client import EngineClient
from speech_gestures.errors import EngineError, InputError


def test_a_missing_engine_python_is_a_clear_error():
    with pytest.raises(EngineError, match="does not exist"):
        EngineClient(python="/no/such/python").request("ping", timeout=10)


def test_crash_is_reported_and_the_next_request_restarts(request_args):
    c = EngineClient(env={"OMP_NUM_THREADS": "1"})
    try:
        pid = c.request("ping", timeout=120)["pid"]
        rid = c.submit("generate", **request_args)
        os.kill(pid, 9)
        deadline = time.monotonic() + 60
        events = []
        while time.monotonic() < deadline and not events:
            time.sleep(0.05)
            events = [e for e in c.poll(rid) if e["event"] == "error"]
        assert events and events[0]["error"]["type"] == "EngineError"
        assert "exited unexpectedly" in events[0]["error"]["message"]
        assert c.request("ping", timeout=120)["pid"] != pid
        assert c.restarts == 1
    finally:
        c.stop()


def test_a_request_longer_than_the_engine_reads_is_refused_by_the_client_at_once(client, request_args):
    """Issue 19: a 72 MB transcript_text blocked forever (the engine answers such a line with id 0)."""
    t = time.monotonic()
    with pytest.raises(InputError, match="transcript_text") as info:
        client.request("generate", timeout=120, **dict(request_args, transcript_text="word " * 15_000_000))
    assert time.monotonic() - t < 20 and "64 MB" in info.value.message and "file" in info.value.hint
    assert client.request("ping", timeout=60)["pid"]

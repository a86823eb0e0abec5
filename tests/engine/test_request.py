"""Robustness of the engine's request handling (issue 10, item 1): whatever a client writes, every
line gets an answer (a result or a typed error event) and the engine keeps serving.

A real engine child process reads the raw lines; the property-based tests (Hypothesis) feed any
bytes and any JSON value to the engine's own line handler in this process (the same code the
stdin thread runs), with a real tiny model and real recordings behind generate and reroll.
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings, strategies as st

from speech_gestures.errors import ERROR_TYPES, InputError
from engine_harness import Harness

REPO = Path(__file__).resolve().parents[2]


class RawEngine:
    """``python -m speech_gestures engine`` with raw bytes on stdin and JSON events on stdout."""

    def __init__(self) -> None:
        env = dict(os.environ, OMP_NUM_THREADS="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "speech_gestures", "engine"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
        self.events: "queue.Queue[dict]" = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.events.put(json.loads(line))

    def write(self, data: bytes) -> None:
        # From a thread: an engine that stopped reading must fail the test, not block it on a full pipe.
        def send() -> None:
            try:
                self.proc.stdin.write(data)
                self.proc.stdin.flush()
            except OSError:
                pass
        threading.Thread(target=send, daemon=True).start()

    def until(self, rid: int, timeout: float = 60.0) -> list[dict]:
        """Events up to and including the result / error of request ``rid`` (fails on a hang)."""
        seen = []
        while True:
            try:
                ev = self.events.get(timeout=timeout)
            except queue.Empty:
                pytest.fail(f"the engine did not answer request {rid} within {timeout:.0f} s; saw {seen}")
            seen.append(ev)
            if ev.get("id") == rid and ev.get("event") in ("result", "error"):
                return seen

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(30)


def test_lines_that_are_not_requests_get_an_error_and_the_engine_keeps_serving():
    engine = RawEngine()
    try:
        bad = [b"[1,2,3]", b'"s"', b"42", b"null", b"\xff\xfe not utf-8", b"{nope", b"[" * 100_000,
               b'{"id": 5, "cmd": "cancel", "target": "x"}', b'{"id": "seven", "cmd": "ping"}',
               b'{"id": 6, "cmd": 3}']
        engine.write(b"\n".join(bad) + b'\n{"id": 99, "cmd": "ping"}\n')
        events = engine.until(99, timeout=120)
        errors = [e for e in events if e["event"] == "error"]
        assert len(errors) == len(bad), events
        assert all(e["error"]["type"] in ERROR_TYPES and "Internal" not in e["error"]["message"] for e in errors)
        # A bad id is echoed, so the client that sent it hears back; a bad cancel names its field.
        assert any(e["id"] == "seven" for e in errors) and any(e["id"] == 5 and "target" in e["error"]["message"]
                                                               for e in errors)
        assert events[-1]["event"] == "result" and events[-1]["pid"]
    finally:
        engine.close()


def test_bad_parameter_types_are_input_errors_naming_the_field(client, tiny_model, shared_data, tmp_path):
    base = dict(model=str(tiny_model), audio=str(shared_data / "speech" / "61-70968-0000.flac"),
                out=str(tmp_path / "r.npz"))
    for params, field in ((dict(candidates="many"), "candidates"), (dict(words=[["hello", 0.5]]), "words"),
                          (dict(fps=None), "fps"), (dict(start="later"), "start"), (dict(num_frames=-2), "num_frames"),
                          (dict(words=[["a", float("nan"), 1.0]]), "words"), (dict(device=7), "device"),
                          (dict(audio=["a.wav"]), "audio"), (dict(out=3), "out"),
                          (dict(out="relative.npz"), "out"), (dict(speech_gain=1.5), "speech_gain"),
                          (dict(speech_gain="calm"), "speech_gain"), (dict(beat_choices=0), "beat_choices")):
        with pytest.raises(InputError, match=field):
            client.request("generate", timeout=120, **{**base, **params})
    first = client.request("generate", timeout=120, **base, candidates=1)
    import numpy as np
    tokens = np.load(first["npz"])["tokens"][0].tolist()
    for params, field in ((dict(), "slots"), (dict(slots="3"), "slots"), (dict(slots=[1], tokens="x"), "tokens"),
                          (dict(slots=[1], tokens=tokens, frames=[0]), "frames")):
        params.setdefault("tokens", tokens)
        with pytest.raises(InputError, match=field):
            client.request("reroll", timeout=120, **{**base, **params})
    assert client.request("ping", timeout=60)["pid"]


# -- property-based: the line handler the stdin thread runs, in this process ----------------------


def check_answer(line: bytes, events: list[dict]) -> None:
    """The property: one terminal event per request line (none for a blank line, at most one for a
    cancel, which has no result), every error typed and none of them an internal error."""
    terminal = [e for e in events if e.get("event") in ("result", "error")]
    for e in terminal:
        if e["event"] == "error":
            assert e["error"]["type"] in ERROR_TYPES, e
            assert not e["error"]["message"].startswith("Internal engine error"), e
    try:
        obj = json.loads(line)
    except Exception:
        obj = None
    if not line.strip():
        assert not events, events
    elif isinstance(obj, dict) and obj.get("cmd") == "cancel":
        assert len(terminal) <= 1, events
    else:
        assert len(terminal) == 1, events


@pytest.fixture(scope="module")
def harness():
    return Harness()


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=200))
def test_any_bytes_get_one_typed_answer(harness, data):
    line = data.replace(b"\n", b" ")
    check_answer(line, harness.feed(line))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=json_values)
def test_any_json_value_gets_one_typed_answer(harness, value):
    line = json.dumps(value).encode()
    check_answer(line, harness.feed(line))


def _field_values(valid: list) -> st.SearchStrategy:
    """A field's value: mostly one that works (or is a sensible mistake), else any JSON value."""
    return st.one_of(st.sampled_from(valid), st.sampled_from(valid), json_values)


@pytest.fixture(scope="module")
def take_fields(tiny_model, shared_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("prop")
    audio = str(shared_data / "speech" / "61-70968-0000.flac")
    return dict(
        model=[str(tiny_model)], audio=[audio, str(out / "missing.wav")],
        start=[0.0, 0.5, -0.5, 1e7], end=[None, 2.0, 0.3, 1e7],
        words=[[["hello", 0.1, 0.5]], [], [["x", 0.0, 0.1], ["y", 0.2, 0.4]]],
        transcript_text=["hello there", ""], candidates=[1, 2], top_k=[0, 10], temperature=[1.0, 0.5],
        seed=[0, 3], fps=[20.0, 30, 1e9], num_frames=[None, 0, 40, 10**9],
        out=[str(out / "p.npz"), str(out / "sub" / "q.npz")],
        # 25 slots: the whole 4.9 s file; 10: its first 2 s (end 2.0)
        tokens=[[[0, 1, 2, 3]] * 25, [[5, 6, 7, 8]] * 10, [[0]]], slots=[[0], [1, 2], [50]],
        frames=[None, [0, 10], [5, 2]])


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_generate_or_reroll_gets_a_result_or_a_typed_error(harness, take_fields, data):
    cmd = data.draw(st.sampled_from(["generate", "reroll", "load"]))
    names = data.draw(st.sets(st.sampled_from(sorted(take_fields))))
    if cmd == "reroll":
        names |= {"tokens", "slots"}  # without them a reroll is always refused: explore further
    req = {"id": 1, "cmd": cmd, "model": take_fields["model"][0], "audio": take_fields["audio"][0]}
    for name in sorted(names):
        values = _field_values(take_fields[name])
        if name == "out":  # a random string is a path the engine would write: only the test's own, or non-strings
            values = st.one_of(st.sampled_from(take_fields["out"]), json_values.filter(lambda v: not isinstance(v, str)))
        req[name] = data.draw(values, label=name)
    line = json.dumps(req).encode()
    events = harness.feed(line)
    check_answer(line, events)
    assert events[-1]["id"] == 1
    last = events[-1]
    event(f"{cmd}: " + (last["event"] if last["event"] == "result" else last["error"]["type"]))


def test_a_late_cancel_is_dropped_and_cannot_cancel_a_later_request_with_its_id():
    h = Harness()
    assert h.feed(b'{"id": 3, "cmd": "ping"}')[-1]["event"] == "result"
    h.feed(b'{"id": 4, "cmd": "cancel", "target": 3}')  # its target finished already
    assert 3 not in h.server.cancelled
    # A cancel for a queued request is kept until that request has run, then forgotten.
    h.server.accept(b'{"id": 3, "cmd": "ping"}')
    h.server.accept(b'{"id": 5, "cmd": "cancel", "target": 3}')
    assert h.server.stop_requested(3)
    h.server.serve(h.server.requests.get_nowait())
    assert 3 not in h.server.cancelled and not h.server.pending

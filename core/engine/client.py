"""The client half of the engine protocol (core/engine/protocol.py): no torch, runs in Blender.

``EngineClient`` spawns the engine process, sends requests and reads events; the Blender operators
poll it from a modal timer (or block on it in background mode), and tests drive it directly.
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable

from ...errors import EngineError, InputError, error_from_dict
from .request import MAX_LINE_BYTES

PACKAGE_ROOT = Path(__file__).resolve().parents[2]

# The child imports our package by file location, whatever it is called in the parent (Blender
# installs extensions as ``bl_ext.<repo>.speech_gestures``). No sys.path change in the parent.
_BOOTSTRAP = (
    "import importlib.util, sys\n"
    "root = sys.argv[1]\n"
    "spec = importlib.util.spec_from_file_location('speech_gestures', root + '/__init__.py', "
    "submodule_search_locations=[root])\n"
    "mod = importlib.util.module_from_spec(spec); sys.modules['speech_gestures'] = mod\n"
    "spec.loader.exec_module(mod)\n"
    "from speech_gestures.core.engine.server import main\n"
    "sys.exit(main())\n"
)


class EngineClient:
    """Spawns and talks to the engine process. Thread-safe enough for one caller at a time."""

    def __init__(self, python: str | None = None, extra_paths: tuple[str, ...] = (),
                 env: dict[str, str] | None = None) -> None:
        self.python = python or sys.executable
        self.extra_paths = tuple(str(p) for p in extra_paths)
        self.env = dict(env or {})
        self._proc: subprocess.Popen | None = None
        self._events: "queue.Queue[dict]" = queue.Queue()
        self._pending: dict[int, list[dict]] = {}
        self._done: set[int] = set()  # ids whose result or error came: a cancel for them is not sent
        self._stderr: deque[str] = deque(maxlen=200)
        self._ids = itertools.count(1)
        self.restarts = 0

    # -- process --------------------------------------------------------------------------------
    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> None:
        if self.alive:
            return
        if self._proc is not None:
            self.restarts += 1
        if not Path(self.python).exists() and os.sep in self.python:
            raise EngineError(f"The engine Python '{self.python}' does not exist.",
                              "Fix the Python path in the extension preferences, or clear it to use Blender's own.")
        env = dict(os.environ, **self.env)
        env["PYTHONUNBUFFERED"] = "1"
        if self.extra_paths:
            env["PYTHONPATH"] = os.pathsep.join(self.extra_paths + tuple(filter(None, [env.get("PYTHONPATH")])))
        cmd = [self.python, "-c", _BOOTSTRAP, str(PACKAGE_ROOT)]
        try:
            self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          stderr=subprocess.PIPE, text=True, bufsize=1, env=env)
        except OSError as e:
            raise EngineError(f"Could not start the engine with '{self.python}': {e}.",
                              "Check the engine Python in the extension preferences.") from e
        self._events = queue.Queue()
        threading.Thread(target=self._read_stdout, args=(self._proc, self._events), daemon=True).start()
        threading.Thread(target=self._read_stderr, args=(self._proc,), daemon=True).start()

    def _read_stdout(self, proc: subprocess.Popen, events: "queue.Queue[dict]") -> None:
        for line in proc.stdout:
            line = line.strip()
            if not line:
                continue
            try:
                events.put(json.loads(line))
            except json.JSONDecodeError:
                self._stderr.append(line)
        events.put({"event": "exit"})

    def _read_stderr(self, proc: subprocess.Popen) -> None:
        for line in proc.stderr:
            self._stderr.append(line.rstrip())

    def stderr_tail(self, n: int = 15) -> str:
        return "\n".join(list(self._stderr)[-n:])

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the engine to exit; kill it if it does not within ``timeout`` seconds."""
        proc, self._proc = self._proc, None
        if proc is None or proc.poll() is not None:
            return
        try:
            proc.stdin.write(json.dumps({"id": 0, "cmd": "shutdown"}) + "\n")
            proc.stdin.flush()
            proc.wait(timeout)
        except (OSError, subprocess.TimeoutExpired, ValueError):
            proc.kill()
            proc.wait()

    def kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()

    # -- requests -------------------------------------------------------------------------------
    def submit(self, cmd: str, **params: Any) -> int:
        """Send a request without waiting; returns its id. (Re)starts the engine if needed."""
        rid = next(self._ids)
        line = json.dumps({"id": rid, "cmd": cmd, **params}) + "\n"
        size = len(line.encode("utf-8", "surrogatepass"))
        if size > MAX_LINE_BYTES:
            # The engine would answer it with id 0 (it cannot read the id of a line it skips), and
            # the caller would wait for an answer to its own id forever.
            big = max(params, key=lambda k: len(json.dumps(params[k])), default="?")
            raise InputError(f"The '{cmd}' request is {size / 2**20:.0f} MB of JSON (mostly '{big}'); "
                             f"the engine reads at most {MAX_LINE_BYTES >> 20} MB per request.",
                             "Send a long transcript as a file ('transcript'), or the words of the audio "
                             "range only.")
        self.start()
        self._pending[rid] = []
        try:
            self._proc.stdin.write(line)
            self._proc.stdin.flush()
        except (OSError, ValueError) as e:
            raise EngineError(f"The engine stopped before it took the request: {e}.", self._crash_hint()) from e
        return rid

    def cancel(self, rid: int) -> None:
        """Ask the engine to stop request ``rid``; nothing is sent once it has ended (a late cancel
        would stay pending in the engine and could hit a later request of the same id)."""
        self._drain(block=False)
        if rid in self._done or any(ev.get("event") in ("result", "error") for ev in self._pending.get(rid, [])):
            return
        if self.alive:
            self._proc.stdin.write(json.dumps({"id": 0, "cmd": "cancel", "target": rid}) + "\n")
            self._proc.stdin.flush()

    def poll(self, rid: int) -> list[dict]:
        """Events for ``rid`` that arrived since the last poll (non-blocking).

        The last one is a ``result`` or ``error`` when the request is done; an engine crash is
        reported as an ``error`` event of type EngineError.
        """
        self._drain(block=False)
        events, self._pending[rid] = self._pending.get(rid, []), []
        return events

    def _drain(self, block: bool, timeout: float | None = None) -> None:
        while True:
            try:
                ev = self._events.get(block=block, timeout=timeout)
            except queue.Empty:
                return
            block = False
            if ev.get("event") == "exit":
                crash = {"event": "error", "error": {"type": "EngineError",
                                                     "message": "The engine process exited unexpectedly.",
                                                     "hint": self._crash_hint()}}
                for events in self._pending.values():
                    events.append(dict(crash))
                continue
            self._pending.setdefault(ev.get("id", 0), []).append(ev)
            if ev.get("event") in ("result", "error"):
                self._done.add(ev.get("id", 0))

    def _crash_hint(self) -> str:
        tail = self.stderr_tail()
        return ("It will be restarted on the next request." + (f" Its last output:\n{tail}" if tail else ""))

    def request(self, cmd: str, on_progress: Callable[[float, str], None] | None = None,
                timeout: float | None = None, **params: Any) -> dict:
        """Send a request and block until its result; raises the engine's error as our exception."""
        rid = self.submit(cmd, **params)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self._drain(block=True, timeout=0.1)
            for ev in self.poll(rid):
                kind = ev.get("event")
                if kind == "progress" and on_progress:
                    on_progress(float(ev.get("fraction", 0.0)), str(ev.get("message", "")))
                elif kind == "result":
                    self._pending.pop(rid, None)
                    return ev
                elif kind == "error":
                    self._pending.pop(rid, None)
                    raise error_from_dict(ev.get("error", {}))
            if deadline is not None and time.monotonic() > deadline:
                self.kill()
                raise EngineError(f"The engine did not answer '{cmd}' within {timeout:.0f} s.",
                                  "It was stopped; try again, or with fewer candidates.")

"""The engine process: a long-lived child that loads models once and answers JSON-line requests.

Why a process (DESIGN.md section 1): Blender's UI never freezes, a torch crash cannot take Blender
down, and Blender's Python / numpy pin never constrain torch. This module has both halves:

* ``EngineClient`` (no torch): spawns the process, sends requests, reads events. Used by the Blender
  operators (polled from a modal timer, or blocking in background mode) and by tests.
* ``serve()`` / ``main()``: the loop inside the child. It imports torch and the models lazily.

Protocol: one JSON object per line.
  request  {"id": 7, "cmd": "generate", ...params}
  events   {"id": 7, "event": "progress", "fraction": 0.4, "message": "sampling tokens"}
           {"id": 7, "event": "result", ...}
           {"id": 7, "event": "error", "error": {"type": "TranscriptError", "message": "...", "hint": "..."}}
Commands: ping, load, generate, reroll, cancel (params: target id), shutdown. The engine is stateless
between requests apart from its model cache: every request carries what it needs. Bulk arrays travel
through ``.npz`` files named by the request (``out``).

generate / reroll params: model (folder, "" = bundled default), device ("cpu" | "gpu" | "auto"),
audio (path), start / end (seconds in the file; end null = to the end), words ([[text, start, end],
...] in file time) or transcript (path) or transcript_text (string), candidates, top_k, temperature,
seed, fps, num_frames (optional), out (.npz path). reroll also takes tokens (num_slots x D) and slots.
The npz holds ``quats`` (K, N, 21, 4) float32 (w, x, y, z) and ``tokens`` (K, num_slots, D).
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import queue
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable

from ..errors import CancelledError, EngineError, SpeechGesturesError, error_from_dict

log = logging.getLogger(__name__)

PACKAGE_ROOT = Path(__file__).resolve().parents[1]

# The child imports our package by file location, whatever it is called in the parent (Blender
# installs extensions as ``bl_ext.<repo>.speech_gestures``). No sys.path change in the parent.
_BOOTSTRAP = (
    "import importlib.util, sys\n"
    "root = sys.argv[1]\n"
    "spec = importlib.util.spec_from_file_location('speech_gestures', root + '/__init__.py', "
    "submodule_search_locations=[root])\n"
    "mod = importlib.util.module_from_spec(spec); sys.modules['speech_gestures'] = mod\n"
    "spec.loader.exec_module(mod)\n"
    "from speech_gestures.core.engine import main\n"
    "sys.exit(main())\n"
)


# ==== client (runs in Blender or any Python; no torch) ============================================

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
        self.start()
        rid = next(self._ids)
        self._pending[rid] = []
        try:
            self._proc.stdin.write(json.dumps({"id": rid, "cmd": cmd, **params}) + "\n")
            self._proc.stdin.flush()
        except (OSError, ValueError) as e:
            raise EngineError(f"The engine stopped before it took the request: {e}.", self._crash_hint()) from e
        return rid

    def cancel(self, rid: int) -> None:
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


# ==== server (runs in the child) ==================================================================

class _Server:
    def __init__(self, out) -> None:
        self.out = out
        self.lock = threading.Lock()
        self.generators: dict[tuple[str, str], Any] = {}
        self.cancelled: set[int] = set()
        self.requests: "queue.Queue[dict | None]" = queue.Queue()

    def send(self, obj: dict) -> None:
        with self.lock:
            self.out.write(json.dumps(obj) + "\n")
            self.out.flush()

    def read_stdin(self) -> None:
        # Cancels must be seen while a request runs, so stdin is read on its own thread.
        for line in sys.stdin:
            line = line.strip()
            if not line:
                continue
            try:
                req = json.loads(line)
            except json.JSONDecodeError:
                self.send({"id": 0, "event": "error",
                           "error": {"type": "EngineError", "message": f"not JSON: {line[:80]}", "hint": ""}})
                continue
            if req.get("cmd") == "cancel":
                self.cancelled.add(int(req.get("target", -1)))
            else:
                self.requests.put(req)
        self.requests.put(None)  # parent closed stdin: exit

    def run(self) -> int:
        threading.Thread(target=self.read_stdin, daemon=True).start()
        while True:
            req = self.requests.get()
            if req is None:
                return 0
            rid = req.get("id", 0)
            try:
                if req.get("cmd") == "shutdown":
                    self.send({"id": rid, "event": "result", "bye": True})
                    return 0
                result = self.handle(req)
                self.send({"id": rid, "event": "result", **result})
            except SpeechGesturesError as e:
                self.send({"id": rid, "event": "error", "error": e.to_dict()})
            except Exception as e:  # a bug, not a user error: report it with its type, keep serving
                log.exception("engine request failed")
                self.send({"id": rid, "event": "error", "error": {
                    "type": "EngineError", "message": f"Internal engine error: {type(e).__name__}: {e}",
                    "hint": "Please report this with the engine log."}})

    def handle(self, req: dict) -> dict:
        cmd = req.get("cmd")
        if cmd == "ping":
            import torch
            return {"pid": os.getpid(), "python": sys.executable, "torch": torch.__version__,
                    "cuda": torch.cuda.is_available()}
        if cmd == "load":
            g = self.generator(req)
            return {"model_id": g.id, "depth": g.depth, "window_slots": g.window_slots, "slot_seconds": 0.2}
        if cmd in ("generate", "reroll"):
            return self.generate(req, cmd == "reroll")
        raise EngineError(f"Unknown engine command '{cmd}'.", "The extension and engine versions may differ.")

    def generator(self, req: dict):
        from .generate import Generator
        key = (str(req.get("model") or ""), str(req.get("device") or "cpu"))
        if key not in self.generators:
            self.generators[key] = Generator(key[0] or None, key[1])
        return self.generators[key]

    def generate(self, req: dict, reroll: bool) -> dict:
        import numpy as np

        from .audio import SAMPLE_RATE, load_audio, slice_audio
        from ..errors import InputError
        from .transcript import Word, load_transcript, parse_transcript_text

        rid = req.get("id", 0)

        def progress(frac: float, msg: str) -> None:
            if rid in self.cancelled:
                raise CancelledError("Cancelled.", "")
            self.send({"id": rid, "event": "progress", "fraction": frac, "message": msg})

        progress(0.0, "loading model")
        g = self.generator(req)
        if not req.get("audio"):
            raise InputError("No audio file given.", "Pick a sound strip or pass --audio.")
        wav_full = load_audio(req["audio"])
        start = float(req.get("start") or 0.0)
        end = req.get("end")
        end = len(wav_full) / SAMPLE_RATE if end is None else float(end)
        if not start < end:
            raise InputError(f"The audio range {start:.2f}-{end:.2f} s is empty.", "Check the strip's trims.")
        # The range may start before the file (a delayed sound: Blender's sound offset) or end after
        # it (a strip longer than its sound): slice_audio pads those parts with silence.
        wav = slice_audio(wav_full, start, end)
        if req.get("words") is not None:
            words = [Word(str(t), float(a), float(b)) for t, a, b in req["words"]]
        elif req.get("transcript"):
            words = load_transcript(req["transcript"], wav=wav_full)
        elif req.get("transcript_text") is not None:
            words = parse_transcript_text(req["transcript_text"], wav=wav_full)
        else:
            words = []
        local = [Word(w.text, w.start - start, w.end - start) for w in words if w.end > start and w.start < end]
        common = dict(top_k=int(req.get("top_k", 10)), temperature=float(req.get("temperature", 1.0)),
                      fps=float(req.get("fps", 30.0)), num_frames=req.get("num_frames"), progress=progress)
        if reroll:
            takes = g.reroll(wav, local, np.asarray(req["tokens"]), [int(s) for s in req["slots"]],
                             seed=int(req.get("seed", 0)), **common)
        else:
            takes = g.generate(wav, local, candidates=int(req.get("candidates", 4)), seed=int(req.get("seed", 0)),
                               **common)
        out = Path(req.get("out") or Path(os.environ.get("TMPDIR", "/tmp")) / f"speech_gestures_{os.getpid()}_{rid}.npz")
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out, quats=takes.quats, tokens=takes.tokens)
        return {"npz": str(out), "model_id": takes.model_id, "tokens": takes.tokens.tolist(),
                "num_slots": int(takes.tokens.shape[1]), "depth": int(takes.tokens.shape[2]),
                "fps": takes.fps, "num_frames": takes.num_frames, "seed": takes.seed, "duration": takes.duration,
                "words": [[w.text, w.start + start, w.end + start] for w in local]}


def serve() -> int:
    # stdout carries the protocol only: anything a library prints goes to stderr instead.
    protocol_out = sys.stdout
    sys.stdout = sys.stderr
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="engine %(levelname)s %(message)s")
    return _Server(protocol_out).run()


def main(argv: list[str] | None = None) -> int:
    return serve()


if __name__ == "__main__":
    sys.exit(main())

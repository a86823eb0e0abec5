"""The server half of the engine protocol (core/engine_protocol.py): the loop inside the child.

It reads requests on its own stdin thread (so a cancel is seen while a request runs), runs them one
at a time, and imports torch and the models lazily (``ping`` answers before torch is loaded).
"""

from __future__ import annotations

import json
import logging
import os
import queue
import sys
import threading
from pathlib import Path
from typing import Any

from ..errors import CancelledError, EngineError, SpeechGesturesError

log = logging.getLogger(__name__)

_AUDIO_CACHE_FILES = 4  # recordings kept decoded between requests


class _Server:
    def __init__(self, out) -> None:
        self.out = out
        self.lock = threading.Lock()
        self.generators: dict[tuple[str, str], Any] = {}
        self.audio_cache: dict[tuple, tuple] = {}  # see audio()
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
            from .engine_protocol import PROTOCOL_VERSION
            return {"pid": os.getpid(), "python": sys.executable, "torch": torch.__version__, "protocol": PROTOCOL_VERSION,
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

    def audio(self, path: str):
        """(16 kHz mono samples, SHA-1 of the file) of ``path``, decoded once per file version.

        Keyed by size and modification time, so a replaced file is read again; the last few files
        stay in memory because rerolls ask for the same recording over and over (decoding and
        hashing a minute of audio costs more than a local reroll).
        """
        from .audio import file_hash, load_audio

        try:
            st = os.stat(path)
            key = (path, st.st_size, st.st_mtime_ns)
        except OSError:
            key = None  # load_audio raises the AudioError that says what is wrong
        hit = self.audio_cache.get(key) if key else None
        if hit is None:
            hit = (load_audio(path), file_hash(path))
            if key:
                self.audio_cache[key] = hit
                while len(self.audio_cache) > _AUDIO_CACHE_FILES:
                    self.audio_cache.pop(next(iter(self.audio_cache)))
        return hit

    def generate(self, req: dict, reroll: bool) -> dict:
        import numpy as np

        from ..errors import InputError
        from ..sampling_settings import SamplingSettings
        from .audio import SAMPLE_RATE, slice_audio
        from .transcript import load_transcript, parse_transcript_text
        from .words import Word

        rid = req.get("id", 0)

        def progress(frac: float, msg: str) -> None:
            if rid in self.cancelled:
                raise CancelledError("Cancelled.", "")
            self.send({"id": rid, "event": "progress", "fraction": frac, "message": msg})

        progress(0.0, "loading model")
        g = self.generator(req)
        if not req.get("audio"):
            raise InputError("No audio file given.", "Pick a sound strip or pass --audio.")
        wav_full, audio_hash = self.audio(str(req["audio"]))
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
        common = dict(fps=float(req.get("fps", 30.0)), num_frames=req.get("num_frames"), progress=progress)
        if reroll:
            frames = req.get("frames")
            settings = SamplingSettings.from_mapping(req, candidates=1)
            takes = g.reroll(wav, local, np.asarray(req["tokens"]), [int(s) for s in req["slots"]], settings,
                             frames=None if frames is None else (int(frames[0]), int(frames[1])), **common)
        else:
            takes = g.generate(wav, local, SamplingSettings.from_mapping(req), **common)
        out = Path(req.get("out") or Path(os.environ.get("TMPDIR", "/tmp")) / f"speech_gestures_{os.getpid()}_{rid}.npz")
        out.parent.mkdir(parents=True, exist_ok=True)
        arrays = {"quats": takes.quats, "tokens": takes.tokens}
        if takes.hands is not None:
            arrays["hands"] = takes.hands
        np.savez(out, **arrays)
        total = int(req.get("num_frames") or 0) or (takes.first_frame + takes.num_frames)
        return {"npz": str(out), "model_id": takes.model_id, "audio_hash": audio_hash,
                "num_slots": int(takes.tokens.shape[1]), "depth": int(takes.tokens.shape[2]),
                "fps": takes.fps, "num_frames": total, "first_frame": takes.first_frame,
                "frames": takes.num_frames, "seed": takes.seed, "guidance": takes.guidance, "duration": takes.duration,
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

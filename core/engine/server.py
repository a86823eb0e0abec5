"""The server half of the engine protocol (core/engine/protocol.py): the loop inside the child.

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

from ...errors import CancelledError, EngineError, SpeechGesturesError
from ...limits import check
from .cache import LRUCache
from .protocol import THREADS_ENV
from .request import (MAX_LINE_BYTES, check_speaker, model_and_device, parse_line, parse_take_request,
                      parse_transcribe_request, request_id)

log = logging.getLogger(__name__)

_AUDIO_CACHE_FILES = 4  # recordings kept decoded between requests
_WORDS_KEPT = 32  # aligned / recognised transcripts kept (a few kB each), per recording and text content
# The part of a generate's progress bar that aligning or recognising its words takes (about a
# fifth of the time of a default generate; 0 when the words were kept from an earlier request).
_WORDS_SHARE = 0.2


def engine_threads() -> int:
    """The engine's CPU threads from THREADS_ENV: 1 when unset; a value outside 1..this machine's
    cores is logged and 1 is used (the engine must start whatever the environment says)."""
    text = os.environ.get(THREADS_ENV, "").strip()
    if not text:
        return 1
    try:
        threads = check("threads", int(text), THREADS_ENV)  # 0 (torch's default) counts as 1 below
    except (ValueError, SpeechGesturesError) as e:
        log.warning("%s=%r is not a thread count (%s); using 1", THREADS_ENV, text, e)
        return 1
    return max(threads, 1)


class _Server:
    def __init__(self, out) -> None:
        self.out = out
        self.threads = engine_threads()
        self.lock = threading.Lock()
        self.generators: dict[tuple[str, str], Any] = {}
        self.audio_cache: dict[tuple, tuple] = {}  # see audio()
        # Timed words per (audio hash, transcript content): Generate after Transcribe, rerolls and
        # a second Generate do not align or recognise again (core/generation/take_request.py).
        self.words_cache = LRUCache(max_items=_WORDS_KEPT)
        self.cancelled: set[int] = set()
        # Ids of the requests queued or running: a cancel for any other id (a request that has
        # finished, or never came) is dropped, so it cannot cancel a later request reusing the id.
        self.pending: set[int] = set()
        self.pending_lock = threading.Lock()
        self.requests: "queue.Queue[dict | None]" = queue.Queue()
        # Set when the parent has gone (stdin closed, or stdout no longer writable): the running
        # request stops at its next check, as if cancelled, and the loop exits.
        self.closed = threading.Event()

    def send(self, obj: dict) -> None:
        with self.lock:
            try:
                self.out.write(json.dumps(obj) + "\n")
                self.out.flush()
            except (OSError, ValueError):  # the parent closed our stdout: nobody is listening
                self.closed.set()

    def read_stdin(self, stdin=None) -> None:
        """Feed each line of stdin (bytes: a line need not be UTF-8) to :meth:`accept`.

        Runs on its own thread so cancels are seen while a request runs; whatever happens, the
        loop is told when stdin ends, so the process never outlives its parent.
        """
        stdin = stdin or sys.stdin.buffer
        try:
            while True:
                line = stdin.readline(MAX_LINE_BYTES + 1)
                if not line:
                    break
                if len(line) > MAX_LINE_BYTES and not line.endswith(b"\n"):
                    while line and not line.endswith(b"\n"):  # skip the rest of the long line
                        line = stdin.readline(MAX_LINE_BYTES)
                    self.send({"id": 0, "event": "error", "error": EngineError(
                        f"A request line is longer than {MAX_LINE_BYTES >> 20} MB.",
                        "Send bulk data through files named in the request.").to_dict()})
                    continue
                self.accept(line)
        except Exception:  # never die silently: a dead reader would leave the client waiting forever
            log.exception("engine input failed")
        finally:
            self.closed.set()
            self.requests.put(None)  # parent closed stdin: exit

    def accept(self, line: bytes) -> None:
        """One input line: record a cancel, queue a request, or answer an error event at once."""
        line = line.strip()
        if not line:
            return
        try:
            req = parse_line(line)
        except SpeechGesturesError as e:
            self.send({"id": request_id(e), "event": "error", "error": e.to_dict()})
            return
        with self.pending_lock:
            if req["cmd"] == "cancel":
                if req["target"] in self.pending:
                    self.cancelled.add(req["target"])
                return
            self.pending.add(req.get("id", 0))
        self.requests.put(req)

    def run(self) -> int:
        threading.Thread(target=self.read_stdin, daemon=True).start()
        while True:
            req = self.requests.get()
            if req is None or self.serve(req) == "shutdown":
                return 0

    def serve(self, req: dict) -> str | None:
        """Answer one parsed request with its result or error event; "shutdown" when asked to exit."""
        rid = req.get("id", 0)
        try:
            if req["cmd"] == "shutdown":
                self.send({"id": rid, "event": "result", "bye": True})
                return "shutdown"
            result = self.handle(req)
            self.send({"id": rid, "event": "result", **result})
        except SpeechGesturesError as e:
            self.send({"id": rid, "event": "error", "error": e.to_dict()})
        except Exception as e:  # a bug, not a user error: report it with its type, keep serving
            log.exception("engine request failed")
            self.send({"id": rid, "event": "error", "error": {
                "type": "EngineError", "message": f"Internal engine error: {type(e).__name__}: {e}",
                "hint": "Please report this with the engine log."}})
        finally:
            with self.pending_lock:  # ids may be reused; a late cancel must not hit the next one
                self.pending.discard(rid)
                self.cancelled.discard(rid)
        return None

    def stop_requested(self, rid: int) -> bool:
        """True once request ``rid`` is cancelled or the parent has gone (checked between steps)."""
        return rid in self.cancelled or self.closed.is_set()

    def handle(self, req: dict) -> dict:
        cmd = req.get("cmd")
        if cmd == "ping":
            import torch
            from .protocol import PROTOCOL_VERSION
            return {"pid": os.getpid(), "python": sys.executable, "torch": torch.__version__, "protocol": PROTOCOL_VERSION,
                    "cuda": torch.cuda.is_available(), "threads": self.threads}
        if cmd == "load":
            import torch
            g = self.generator(*model_and_device(req))
            return {"model_id": g.id, "depth": g.depth, "window_slots": g.window_slots, "slot_seconds": 0.2,
                    "threads": torch.get_num_threads(), **self.speaker_info(g)}
        if cmd in ("generate", "reroll"):
            return self.generate(req, cmd == "reroll")
        if cmd == "transcribe":
            return self.transcribe(req)
        raise EngineError(f"Unknown engine command '{cmd}'.", "The extension and engine versions may differ.")

    @staticmethod
    def speaker_info(g) -> dict:
        """What a client shows of the model's speakers: ``speakers`` (names, [] for a model from
        before speakers) and ``default_speaker`` (the one used without a ``speaker`` field)."""
        return {"speakers": list(g.speakers), "default_speaker": g.speaker_name(None)}

    def generator(self, model: str, device: str):
        from ..generation.generator import Generator
        key = (model, device)
        if key not in self.generators:
            self.generators[key] = Generator(model or None, device, threads=self.threads)
        return self.generators[key]

    def audio(self, path: str):
        """(16 kHz mono samples, SHA-1 of the file) of ``path``, decoded once per file version.

        Keyed by size and modification time, so a replaced file is read again; the last few files
        stay in memory because rerolls ask for the same recording over and over (decoding and
        hashing a minute of audio costs more than a local reroll).
        """
        from ..speech.audio import file_hash, load_audio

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

    def progress_for(self, rid: int):
        """``progress(fraction, message)`` of request ``rid``: a progress event, or CancelledError
        once the request is cancelled (so every step that reports progress is a place to stop)."""
        def progress(frac: float, msg: str) -> None:
            if self.stop_requested(rid):
                raise CancelledError("Cancelled.", "")
            self.send({"id": rid, "event": "progress", "fraction": frac, "message": msg})
        return progress

    def generate(self, req: dict, reroll: bool) -> dict:
        from ..generation.take_request import Reroll, read_speech, sample_takes
        from ..output_files import prepare_folder, write_file_atomic, write_npz

        rid = req.get("id", 0)
        p = parse_take_request(req, reroll)  # every field checked before any work
        out = Path(p.out or Path(os.environ.get("TMPDIR", "/tmp")) / f"speech_gestures_{os.getpid()}_{rid}.npz")
        prepare_folder(out.parent, "The request's 'out' folder")  # fail now, not after generating
        progress = self.progress_for(rid)
        progress(0.0, "loading model")
        g = self.generator(p.model, p.device)
        check_speaker(p.settings.speaker, g)  # one loaded model serves every speaker: no reload
        wav, audio_hash = self.audio(p.audio)
        share = 0.0  # of the progress bar, the words' (once they are aligned or recognised here)

        def words_progress(frac: float, msg: str) -> None:
            nonlocal share
            share = _WORDS_SHARE
            progress(share * frac, msg)

        notes: list[str] = []
        speech = read_speech(wav, p.settings, p.fps, start=p.start, end=p.end, num_frames=p.num_frames,
                             words=p.words, transcript=p.transcript, transcript_text=p.transcript_text,
                             recognise=True, notes=notes, cache=self.words_cache, audio_hash=audio_hash,
                             progress=words_progress)
        warnings = notes + speech.warnings(g)
        takes = sample_takes(g, speech, p.settings, p.fps, num_frames=p.num_frames,
                             reroll=Reroll(p.tokens, p.slots, p.frames) if reroll else None,
                             progress=lambda frac, msg: progress(share + (1.0 - share) * frac, msg),
                             cancelled=lambda: self.stop_requested(rid))
        arrays = {"quats": takes.quats, "tokens": takes.tokens}
        if takes.hands is not None:
            arrays["hands"] = takes.hands
        # Written whole or not at all: the client never reads a half-written take.
        write_file_atomic(out, lambda f: write_npz(f, **arrays), "the takes")
        total = p.num_frames or (takes.first_frame + takes.num_frames)
        return {"npz": str(out), "model_id": takes.model_id, "audio_hash": audio_hash,
                "num_slots": int(takes.tokens.shape[1]), "depth": int(takes.tokens.shape[2]),
                "fps": takes.fps, "num_frames": total, "first_frame": takes.first_frame,
                "frames": takes.num_frames, "seed": takes.seed, "guidance": takes.guidance, "duration": takes.duration,
                "speaker": takes.speaker, **self.speaker_info(g),
                "warnings": warnings, "word_source": speech.word_source,
                "words": [[w.text, w.start + speech.start, w.end + speech.start] for w in takes.words]}

    def transcribe(self, req: dict) -> dict:
        """The words recognised in a recording, with their times and as plain text to edit; the text
        is kept as giving those words, so a Generate with it unedited aligns nothing."""
        from ..generation.take_request import remember_text, timed_words
        from ..speech.audio import SAMPLE_RATE
        from ..speech.transcript import format_text

        audio = parse_transcribe_request(req)
        progress = self.progress_for(req.get("id", 0))
        progress(0.0, "reading the audio")
        wav, audio_hash = self.audio(audio)
        notes: list[str] = []
        words = timed_words(wav, recognise=True, notes=notes, cache=self.words_cache, audio_hash=audio_hash,
                            progress=progress)
        if words.source != "recognised":
            raise EngineError("Speech recognition is not available in the engine: " + " ".join(notes),
                              "Install pocketsphinx==5.1.1 into the engine's Python (see the README), or type "
                              "the transcript.")
        text = format_text(words)
        if words:
            remember_text(self.words_cache, audio_hash, text, words)
        return {"words": [[w.text, w.start, w.end] for w in words], "text": text, "word_source": words.source,
                "audio_hash": audio_hash, "duration": len(wav) / SAMPLE_RATE, "warnings": notes}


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

"""The engine's own line handler in this process (tests/engine): a real ``_Server`` whose events go
to a buffer, fed one protocol line at a time as the engine's stdin thread feeds it."""

from __future__ import annotations

import io
import json

from speech_gestures.core.engine.server import _Server


class Harness:
    """A real ``_Server`` whose events go to a buffer; ``feed`` handles one line like the engine."""

    def __init__(self) -> None:
        self.out = io.StringIO()
        self.server = _Server(self.out)

    def feed(self, line: bytes) -> list[dict]:
        """Events answering ``line`` (the queued request, if any, is served right away)."""
        self.out.seek(0)
        self.out.truncate()
        self.server.accept(line)
        while not self.server.requests.empty():
            req = self.server.requests.get_nowait()
            if req is not None:
                self.server.serve(req)
        return [json.loads(x) for x in self.out.getvalue().splitlines()]

"""The engine protocol: JSON lines between the extension (or any client) and the engine process.

Why a process (DESIGN.md section 1): Blender's UI never freezes, a torch crash cannot take Blender
down, and Blender's Python / numpy pin never constrain torch. ``core/engine_client.py`` is the
client half (no torch), ``core/engine_server.py`` the loop inside the child.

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

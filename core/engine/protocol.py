"""The engine protocol: JSON lines between the extension (or any client) and the engine process.

Why a process (DESIGN.md section 1): Blender's UI never freezes, a torch crash cannot take Blender
down, and Blender's Python / numpy pin never constrain torch. ``core/engine/client.py`` is the
client half (no torch), ``core/engine/server.py`` the loop inside the child.

Protocol: one JSON object per line.
  request  {"id": 7, "cmd": "generate", ...params}
  events   {"id": 7, "event": "progress", "fraction": 0.4, "message": "sampling tokens"}
           {"id": 7, "event": "result", ...}
           {"id": 7, "event": "error", "error": {"type": "TranscriptError", "message": "...", "hint": "..."}}
Commands: ping, load, generate, reroll, cancel (params: target id), shutdown. Ids are integers.
load (params: model, device) loads a model and answers its model info: model_id, depth,
window_slots, slot_seconds, speakers (the model's speaker / style names, [] for a model trained
before speakers) and default_speaker (the first of them, null without speakers). A client shows a
speaker menu only when there is more than one.
Every line gets an answer: a line that is not a UTF-8 JSON object, has a non-integer id, an unknown
command or a bad field gets an error event (id 0 when it had none; an EngineError for the line
itself, an InputError naming the field), and the engine keeps serving (core/engine/request.py).
A cancel has no answer of its own: the cancelled request ends with a CancelledError event, seen
between sampling steps (milliseconds). When stdin closes, a running request stops and the process
exits. Sizes (num_frames, the audio range, the memory budget) are checked before any work. The engine is stateless
between requests apart from its model and decoded-audio caches: every request carries what it needs.
Bulk arrays travel through ``.npz`` files named by the request (``out``), and only there.

generate / reroll params: model (folder, "" = bundled default), device ("cpu" | "gpu" | "auto"),
audio (path), start / end (seconds in the file; end null = to the end), words ([[text, start, end],
...] in file time) or transcript (path) or transcript_text (string), the sampling settings
(candidates, top_k, temperature, seed, guidance, beat_choices, speaker: ``sampling_settings.SamplingSettings``,
whose limits apply; speaker is a name from the model's speakers, absent or null = the model's first,
and an unknown name is an InputError listing the model's speakers, sent before any work),
fps, num_frames (optional), out (absolute .npz path). reroll also takes tokens (num_slots x D), slots, and
optionally frames ([first, end) output frames to return, e.g. the slot and its cross-fade; default
the whole take): only the windows holding the slots are sampled and only those covering ``frames``
decoded, so a reroll costs the same on any clip length.

The result event: npz, model_id, audio_hash (SHA-1 of the audio file, so the client need not read
it), num_slots, depth, fps, num_frames (the take's length), first_frame and frames (the output
frames in the npz: [first_frame, first_frame + frames)), seed, guidance (what sampling used: 1 for a
model without an unconditional branch), speaker (the speaker sampled, null for a model without
speakers), speakers and default_speaker (the model info, as ``load`` answers it), duration, words
(file time), warnings (strings: words that do not fit the audio or the model, with numbers;
core/speech/input_checks.py).
The npz holds ``quats`` (K, frames, 21, 4) float32 (w, x, y, z), ``tokens`` (K, num_slots, D) and,
for a model with a finger model, ``hands`` (K, frames, 30, 3) float32: finger offsets from the
relaxed hand (SMPL-X joints 25-54, axis-angle, BEAT2's convention); a client without it keys a
relaxed hand. It is written to a temporary file and renamed, so a client never reads a part of one,
and its folder is checked (made) before the work.

Compatibility: the speaker fields came later in version 2 and are optional both ways: a client that
sends no ``speaker`` gets the model's first (as before), and a client ignores result fields it does
not know. Version 1 clients (no ``frames``; tokens read from the npz) work unchanged: without
``frames`` a reroll returns the whole take, first_frame 0. The JSON ``tokens`` field of version 1
results is gone (the npz always had them).
"""

PROTOCOL_VERSION = 2

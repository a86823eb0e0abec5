"""Takes: the extension's Actions, their tags, and the 0.2 s token-slot grid they are keyed on.

A take is an Action with the custom property group ``action["speech_gestures"]`` (the contract's
"Takes in the .blend"): everything a reroll needs (tokens, seed, model id, audio range, words,
frame mapping) lives there, so it works after save, reload, undo or an engine restart.

Most of this module works on plain tag dicts and needs no Blender; the few functions that take an
Action or an Object only use ``.get`` / ``[]`` / ``animation_data`` (duck typed), and
:func:`list_takes` looks through ``bpy.data.actions`` unless given a collection.

Slot grid: slot ``s`` covers file seconds ``[sound_start + 0.2 s, sound_start + 0.2 (s + 1))``,
i.e. scene frames ``frame_start + t * fps`` for ``t`` in ``[0.2 s, 0.2 (s + 1))`` with the fps
stored at generation (the scene's rate may have changed since; the keys have not).
"""

from __future__ import annotations

import json
import math
import time
from typing import Any, Iterable, Sequence

import numpy as np

from ..errors import InputError, MotionError
from ..core.windows import SLOT_SECONDS

TAG = "speech_gestures"
_EPS = 1e-6  # frames/slots: absorbs float error at exact slot boundaries

# Keys every take carries (contract), and their Python types when read back.
_INT_KEYS = ("candidate", "seed", "num_slots", "depth", "frame_start", "num_frames", "top_k", "rerolls")
_FLOAT_KEYS = ("sound_start", "sound_end", "fps", "temperature", "created")
_STR_KEYS = ("model", "generation", "armature", "strip", "audio", "audio_hash", "words")
REQUIRED_KEYS = _INT_KEYS + ("sound_start", "sound_end", "fps", "temperature") + _STR_KEYS + ("tokens",)


# ==== tags ========================================================================================

def tokens_to_flat(tokens: np.ndarray) -> list[int]:
    """(num_slots, D) token stacks -> flat list of ints, slot-major (as stored in the tags)."""
    arr = np.asarray(tokens)
    if arr.ndim != 2:
        raise MotionError(f"Expected tokens of shape (num_slots, D), got {arr.shape}.", "")
    return [int(v) for v in arr.reshape(-1)]


def tokens_from_flat(flat: Sequence[int], num_slots: int, depth: int) -> np.ndarray:
    """Flat stored tokens -> (num_slots, D) int64; MotionError if the count does not match."""
    arr = np.asarray(list(flat), dtype=np.int64)
    if arr.size != num_slots * depth:
        raise MotionError(f"The take stores {arr.size} tokens, but {num_slots} slots x {depth} levels need "
                          f"{num_slots * depth}.", "The take's tags were edited or damaged; generate a new take.")
    return arr.reshape(num_slots, depth)


def build_tags(*, candidate: int, seed: int, model: str, tokens: np.ndarray, generation: str, armature: str,
               strip: str, audio: str, audio_hash: str, sound_start: float, sound_end: float, frame_start: int,
               fps: float, num_frames: int, top_k: int, temperature: float,
               words: Iterable[Sequence[Any]], rerolls: int = 0, created: float | None = None) -> dict:
    """The tag dict of one take. ``tokens`` (num_slots, D); ``words`` [[text, start, end], ...] file time.

    ``created`` (seconds since the epoch, default now) orders generations in :func:`list_takes`;
    the generation uuid alone has no order.
    """
    tokens = np.asarray(tokens)
    return {
        "candidate": int(candidate),
        "seed": int(seed),
        "model": str(model),
        "tokens": tokens_to_flat(tokens),
        "num_slots": int(tokens.shape[0]),
        "depth": int(tokens.shape[1]),
        "generation": str(generation),
        "armature": str(armature),
        "strip": str(strip),
        "audio": str(audio),
        "audio_hash": str(audio_hash),
        "sound_start": float(sound_start),
        "sound_end": float(sound_end),
        "frame_start": int(frame_start),
        "fps": float(fps),
        "num_frames": int(num_frames),
        "top_k": int(top_k),
        "temperature": float(temperature),
        "words": json.dumps([[str(t), float(a), float(b)] for t, a, b in words]),
        "rerolls": int(rerolls),
        "created": float(time.time() if created is None else created),
    }


def write_tags(action: Any, tags: dict) -> None:
    """Store ``tags`` as the action's ``speech_gestures`` property group (replacing any)."""
    action[TAG] = tags


def _plain(value: Any) -> Any:
    """IDProperty values -> plain Python (arrays -> lists, groups -> dicts)."""
    if hasattr(value, "to_dict"):
        return {k: _plain(v) for k, v in value.to_dict().items()}
    if hasattr(value, "to_list"):
        return value.to_list()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def read_tags(action: Any) -> dict | None:
    """The take's tags as a plain dict (types normalised), or None if ``action`` is not a take."""
    if action is None:
        return None
    group = action.get(TAG) if hasattr(action, "get") else None
    if group is None:
        return None
    tags = _plain(group)
    if not isinstance(tags, dict) or "tokens" not in tags:
        return None
    for k in _INT_KEYS:
        if k in tags:
            tags[k] = int(tags[k])
    for k in _FLOAT_KEYS:
        if k in tags:
            tags[k] = float(tags[k])
    tags["tokens"] = [int(v) for v in tags["tokens"]]
    return tags


def check_tags(tags: dict | None, name: str = "this action") -> dict:
    """``tags`` if it has every key a reroll needs; MotionError naming the missing ones otherwise."""
    if tags is None:
        raise MotionError(f"{name} is not a Speech Gestures take.", "Generate takes first, or assign one of them.")
    missing = [k for k in REQUIRED_KEYS if k not in tags]
    if missing:
        raise MotionError(f"The tags of {name} lack {', '.join(missing)}.",
                          "The take was made by another version or edited; generate a new take.")
    return tags


def take_tokens(tags: dict) -> np.ndarray:
    """(num_slots, D) int64 tokens of a take."""
    return tokens_from_flat(tags["tokens"], tags["num_slots"], tags["depth"])


def take_words(tags: dict) -> list[list]:
    """[[text, start, end], ...] in file seconds."""
    words = tags.get("words") or "[]"
    return json.loads(words) if isinstance(words, str) else list(words)


def is_take(action: Any) -> bool:
    return read_tags(action) is not None


# ==== takes of an armature ========================================================================

def _assigned_action(obj: Any) -> Any | None:
    adt = getattr(obj, "animation_data", None)
    return adt.action if adt is not None else None


def list_takes(obj: Any, actions: Iterable[Any] | None = None) -> list:
    """Takes of armature ``obj``: tagged with its name (or assigned to it), oldest generation first,
    then by candidate."""
    if actions is None:
        import bpy
        actions = bpy.data.actions
    assigned = _assigned_action(obj)
    found = []
    for act in actions:
        tags = read_tags(act)
        if tags is not None and (tags.get("armature") == obj.name or act == assigned):
            found.append((act, tags))
    first_created: dict[str, float] = {}
    for _, tags in found:
        g = tags.get("generation", "")
        first_created[g] = min(first_created.get(g, math.inf), tags.get("created", 0.0))
    found.sort(key=lambda at: (first_created[at[1].get("generation", "")], at[1].get("generation", ""),
                               at[1].get("candidate", 0), at[0].name))
    return [act for act, _ in found]


def active_take(obj: Any) -> Any | None:
    """The take ``obj`` plays now, or None (nothing assigned, or the artist's own action)."""
    act = _assigned_action(obj)
    return act if is_take(act) else None


def generation_takes(obj: Any, generation: str | None = None, actions: Iterable[Any] | None = None) -> list:
    """Takes of one generation of ``obj``: ``generation`` (uuid), else the active take's, else the newest."""
    takes = list_takes(obj, actions)
    if not takes:
        return []
    if generation is None:
        act = active_take(obj)
        generation = read_tags(act if act is not None else takes[-1]).get("generation", "")
    return [a for a in takes if read_tags(a).get("generation", "") == generation]


# ==== the slot grid ===============================================================================

def slot_count(tags: dict) -> int:
    return int(tags["num_slots"])


def slot_at_frame(tags: dict, frame: float) -> int | None:
    """Slot under scene ``frame`` (the slot whose 0.2 s contains the frame's time), None outside the take."""
    rel = float(frame) - tags["frame_start"]
    if rel < -_EPS or rel > tags["num_frames"] - 1 + _EPS:
        return None
    slot = int(math.floor(rel / tags["fps"] / SLOT_SECONDS + _EPS))
    return min(max(slot, 0), slot_count(tags) - 1)


def slot_frame_range(tags: dict, slot: int) -> tuple[int, int]:
    """Scene frames ``[first, end)`` whose times fall in ``slot`` (clipped to the take's keys).

    Consistent with :func:`slot_at_frame`: every frame in the range maps back to ``slot``. A slot
    may hold no frame at very low frame rates (then first == end).
    """
    _check_slot(tags, slot)
    fps, n, f0 = tags["fps"], tags["num_frames"], tags["frame_start"]
    first = math.ceil(slot * SLOT_SECONDS * fps - _EPS)
    end = math.ceil((slot + 1) * SLOT_SECONDS * fps - _EPS)
    if slot == slot_count(tags) - 1:
        end = n  # the last slot takes the take's tail (its audio may end inside it)
    return f0 + min(max(first, 0), n), f0 + min(max(end, 0), n)


def slot_time_range(tags: dict, slot: int) -> tuple[float, float]:
    """File seconds ``[start, end)`` of ``slot``."""
    _check_slot(tags, slot)
    t0 = tags["sound_start"] + slot * SLOT_SECONDS
    return t0, t0 + SLOT_SECONDS


def words_in_slot(tags: dict, slot: int) -> list[str]:
    """Words spoken (even partly) during ``slot``, in order."""
    t0, t1 = slot_time_range(tags, slot)
    return [str(w) for w, a, b in take_words(tags) if float(b) > t0 and float(a) < t1]


def _check_slot(tags: dict, slot: int) -> None:
    if not 0 <= int(slot) < slot_count(tags):
        raise InputError(f"Slot {slot} is outside this take (slots 0..{slot_count(tags) - 1}).",
                         "Pick a slot from the take's slot list, or move the playhead into the take.")


def crossfade_weights(tags: dict, slot: int, fade_s: float) -> np.ndarray:
    """(num_frames,) weight of the new motion for a reroll of ``slot``: 1 over the slot's frames,
    ramping linearly to 0 over ``fade_s`` seconds on each side, 0 beyond.

    Computed in time so it is the same at any frame rate: a key at time t (from the take start)
    gets ``clip(min(t - (t0 - fade), (t1 + fade) - t) / fade, 0, 1)`` with [t0, t1) the slot. Keys
    with weight 0 are left out of the splice and so stay bitwise untouched.
    """
    first, end = slot_frame_range(tags, slot)
    n, fps = tags["num_frames"], tags["fps"]
    rel = np.arange(n, dtype=np.float64)
    inside = (rel >= first - tags["frame_start"]) & (rel < end - tags["frame_start"])
    if fade_s <= 0:
        return inside.astype(np.float64)
    t = rel / fps
    t0 = (first - tags["frame_start"]) / fps  # first key of the slot
    t1 = (end - 1 - tags["frame_start"]) / fps  # last key of the slot
    w = np.minimum(t - (t0 - fade_s), (t1 + fade_s) - t) / fade_s
    w = np.clip(w, 0.0, 1.0)
    w[inside] = 1.0
    return w

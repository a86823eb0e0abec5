"""Takes: the extension's Actions, their tags, and the 0.2 s token-slot grid they are keyed on.

A take is an Action with the custom property group ``action["speech_gestures"]`` (docs/design.md,
"Takes in the .blend"): everything a reroll needs (tokens, seed, model id, audio range, words,
frame mapping) lives there, so it works after save, reload, undo or an engine restart.

Most of this module works on :class:`TakeTags` and needs no Blender; the few functions that take an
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
from dataclasses import MISSING, asdict, dataclass, fields, replace
from typing import Any, Iterable, Sequence

import numpy as np

from ...errors import InputError, MotionError
from ...limits import LIMITS
from ...core.motion.skeleton import BODY_JOINT_NAMES
from ...core.motion.windows import SLOT_SECONDS

TAG = "speech_gestures"
_EPS = 1e-6  # frames/slots: absorbs float error at exact slot boundaries

# ==== tags ========================================================================================

@dataclass(frozen=True)
class TakeTags:
    """Everything a take remembers, as stored in ``action["speech_gestures"]`` (one place reads and
    writes it; the stored layout is docs/design.md's and unchanged since the first version)."""

    candidate: int               # 1-based number within its generation
    seed: int                    # seed of the request that made (or last rerolled) it
    model: str                   # model id (models/checkpoint.model_id)
    tokens: tuple[int, ...]      # (num_slots * depth,) token stacks, slot-major
    num_slots: int
    depth: int
    generation: str              # uuid shared by the takes of one Generate
    armature: str                # object name it was made for
    strip: str                   # sound strip name
    audio: str                   # audio file path
    audio_hash: str              # SHA-1 of the audio file (the engine reports it)
    sound_start: float           # file seconds of the first frame
    sound_end: float
    frame_start: int             # scene frame of output frame 0
    fps: float                   # scene rate at generation
    num_frames: int              # keyed frames
    top_k: int
    temperature: float
    words: tuple[tuple[str, float, float], ...]  # (text, start, end) in file seconds
    rerolls: int = 0
    created: float = 0.0         # seconds since the epoch: orders generations
    guidance: float = 1.0        # "Follow speech" the take was sampled with (takes made before it existed: 1)
    beat_choices: int = 1        # "Beat search" it was sampled with; its rerolls use it (takes made before it existed: 1)
    speech_gain: float = 1.0     # "Calm in pauses" it was decoded with; its rerolls use it (takes made before it
                                 # existed had the full calming: 1)
    speaker: str = ""            # speaker (style) it was sampled as; "" = the model's first (and takes made before
                                 # speakers existed, or by a model without them); its rerolls use it again
    # Body mask (core/motion/body_mask.py): the joints the take keys. Takes made before masks keyed every joint: FULL.
    mask: str = "FULL"
    mask_joints: tuple[str, ...] = ()  # the body joints keyed, BODY_JOINT_NAMES order (() = all of them)
    # Pelvis weight shifts (operators/rig/pelvis.py): the take also keys the pelvis rotation. Older takes: off.
    weight_shift: bool = False
    weight_shift_center: tuple[float, ...] = ()  # (3,) the posture its shifts are measured from (core/motion/weight_shift.py)
    # The pose bones our takes of this rig key, as they were before the first take keyed them (and
    # switched them to QUATERNION): (bone, rotation_mode, rotation_quaternion (4), rotation_euler (3),
    # rotation_axis_angle (4)), by bone name. Every later take of the rig inherits it, so it always holds
    # the original modes; deleting the rig's last take puts them back (operators/takes/rotation_modes.py).
    # Takes made before it existed: () (nothing recorded, nothing put back).
    bone_rotations: tuple[tuple[str, str, tuple[float, ...], tuple[float, ...], tuple[float, ...]], ...] = ()
    # Where the word times came from (core/speech/words.py WORD_SOURCES: textgrid, aligned, recognised,
    # estimated, none), as the engine said. Takes made before it existed: "" (not recorded).
    word_source: str = ""

    @classmethod
    def build(cls, *, tokens: np.ndarray, words: Iterable[Sequence[Any]], created: float | None = None,
              **values: Any) -> "TakeTags":
        """Tags of a new take: ``tokens`` (num_slots, D); ``words`` [[text, start, end], ...] file time;
        ``created`` default now."""
        arr = np.asarray(tokens)
        if arr.ndim != 2:
            raise MotionError(f"Expected tokens of shape (num_slots, D), got {arr.shape}.", "")
        return cls(tokens=tuple(int(v) for v in arr.reshape(-1)), num_slots=int(arr.shape[0]), depth=int(arr.shape[1]),
                   words=tuple((str(t), float(a), float(b)) for t, a, b in words),
                   created=float(time.time() if created is None else created), **values)

    @classmethod
    def read(cls, action: Any, name: str | None = None) -> "TakeTags":
        """The tags of ``action``; MotionError when it is no take or lacks keys (another version's
        take, or edited)."""
        raw = _raw_tags(action)
        label = name or (repr(action.name) if hasattr(action, "name") else "this action")
        if raw is None:
            raise MotionError(f"{label} is not a Speech Gestures take.", "Generate takes first, or assign one of them.")
        missing = [f.name for f in fields(cls) if f.name not in raw and f.default is MISSING]
        if missing:
            raise MotionError(f"The tags of {label} lack {', '.join(missing)}.",
                              "The take was made by another version or edited; generate a new take.")
        try:
            words = raw["words"]
            words = json.loads(words) if isinstance(words, str) else list(words)
            values = {f.name: _TYPES[f.name](raw[f.name]) for f in fields(cls) if f.name in raw and f.name != "words"}
            values["words"] = tuple((str(t), float(a), float(b)) for t, a, b in words)
            tags = cls(**values)
        except (TypeError, ValueError) as err:
            raise MotionError(f"The tags of {label} are damaged ({err}).", "Generate a new take.") from err
        _check_extent(tags, label)
        if len(tags.tokens) != tags.num_slots * tags.depth:
            raise MotionError(f"The take stores {len(tags.tokens)} tokens, but {tags.num_slots} slots x {tags.depth} "
                              f"levels need {tags.num_slots * tags.depth}.",
                              "The take's tags were edited or damaged; generate a new take.")
        return tags

    def write(self, action: Any) -> None:
        """Store as the action's ``speech_gestures`` property group (replacing any)."""
        d = asdict(self)
        d["tokens"] = list(self.tokens)
        d["words"] = json.dumps([list(w) for w in self.words])
        d["mask_joints"] = ",".join(self.mask_joints)  # IDProperties hold no string lists
        d["weight_shift_center"] = [float(v) for v in self.weight_shift_center]
        d["bone_rotations"] = json.dumps({b: [m, list(q), list(e), list(aa)] for b, m, q, e, aa in self.bone_rotations})
        action[TAG] = d

    def token_array(self) -> np.ndarray:
        """(num_slots, D) int64 tokens."""
        return np.asarray(self.tokens, dtype=np.int64).reshape(self.num_slots, self.depth)

    def word_list(self) -> list[list]:
        """[[text, start, end], ...] in file seconds (as the engine takes them)."""
        return [list(w) for w in self.words]

    def rerolled(self, tokens: np.ndarray) -> "TakeTags":
        """These tags after a reroll gave ``tokens`` (num_slots, D)."""
        return replace(self, tokens=tuple(int(v) for v in np.asarray(tokens).reshape(-1)), rerolls=self.rerolls + 1)

    @property
    def joints(self) -> tuple[str, ...]:
        """The SMPL-X body joints this take keys (its mask)."""
        return self.mask_joints or BODY_JOINT_NAMES

    @property
    def last_frame(self) -> int:
        return self.frame_start + self.num_frames - 1


_TYPES: dict[str, Any] = {f.name: {"int": int, "float": float, "str": str, "bool": bool}.get(f.type, lambda v: v)
                          for f in fields(TakeTags)}
_TYPES["tokens"] = lambda v: tuple(int(x) for x in v)
_TYPES["weight_shift_center"] = lambda v: tuple(float(x) for x in v)
_TYPES["mask_joints"] = lambda v: tuple(j for j in (v.split(",") if isinstance(v, str) else v) if j)


def _bone_rotations(stored: str) -> tuple:
    """The stored JSON ``{bone: [mode, quaternion, euler, axis_angle]}`` -> TakeTags.bone_rotations."""
    return tuple((str(b), str(m), tuple(float(v) for v in q), tuple(float(v) for v in e),
                  tuple(float(v) for v in aa)) for b, (m, q, e, aa) in sorted(json.loads(stored).items()))


_TYPES["bone_rotations"] = _bone_rotations


def _check_extent(tags: "TakeTags", label: str) -> None:
    """MotionError for tags whose length or rate no take can have (edited by hand): a reroll or a
    redraw sizes its arrays from them, so ``num_frames = 2**31 - 1`` must be refused, not allocated."""
    lo, hi = LIMITS["fps"]
    longest = LIMITS["seconds"][1]
    ok = (math.isfinite(tags.fps) and lo <= tags.fps <= hi and 1 <= tags.num_frames <= math.ceil(longest * hi) + 1
          and tags.num_frames <= math.ceil(longest * tags.fps) + 1 and 1 <= tags.depth <= 16
          and 1 <= tags.num_slots <= math.ceil(tags.num_frames / tags.fps / SLOT_SECONDS) + 1)
    if not ok:
        raise MotionError(f"The tags of {label} give an impossible extent ({tags.num_frames} frames at {tags.fps:g} fps, "
                          f"{tags.num_slots} slots x {tags.depth} levels).",
                          "The take's tags were edited or damaged; generate a new take.")


def _raw_tags(action: Any) -> dict | None:
    """The stored group as a plain dict, or None when ``action`` is not a take (no group / tokens)."""
    if action is None:
        return None
    group = action.get(TAG) if hasattr(action, "get") else None
    if group is None:
        return None
    raw = _plain(group)
    return raw if isinstance(raw, dict) and "tokens" in raw else None


def _plain(value: Any) -> Any:
    """IDProperty values -> plain Python (arrays -> lists, groups -> dicts)."""
    if hasattr(value, "to_dict"):
        return {k: _plain(v) for k, v in value.to_dict().items()}
    if hasattr(value, "to_list"):
        return value.to_list()
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def is_take(action: Any) -> bool:
    return _raw_tags(action) is not None


def take_info(action: Any) -> dict:
    """What listing and drawing need of a take, tolerant of damaged tags (never raises):
    generation, candidate, created, armature, seed, rerolls (missing ones take neutral values)."""
    raw = _raw_tags(action) or {}

    def get(key: str, kind: type, default: Any) -> Any:
        try:
            return kind(raw[key])
        except (KeyError, TypeError, ValueError):
            return default
    return {"generation": get("generation", str, ""), "candidate": get("candidate", int, 0),
            "created": get("created", float, 0.0), "armature": get("armature", str, ""),
            "seed": get("seed", int, None), "rerolls": get("rerolls", int, 0)}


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
    found = [(act, take_info(act)) for act in actions if is_take(act)]
    found = [(act, info) for act, info in found if info["armature"] == obj.name or act == assigned]
    first_created: dict[str, float] = {}
    for _, info in found:
        g = info["generation"]
        first_created[g] = min(first_created.get(g, math.inf), info["created"])
    found.sort(key=lambda ai: (first_created[ai[1]["generation"]], ai[1]["generation"], ai[1]["candidate"], ai[0].name))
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
        generation = take_info(act if act is not None else takes[-1])["generation"]
    return [a for a in takes if take_info(a)["generation"] == generation]


# ==== the slot grid ===============================================================================

def slot_count(tags: TakeTags) -> int:
    return int(tags.num_slots)


def slot_at_frame(tags: TakeTags, frame: float) -> int | None:
    """Slot under scene ``frame`` (the slot whose 0.2 s contains the frame's time), None outside the take."""
    rel = float(frame) - tags.frame_start
    if rel < -_EPS or rel > tags.num_frames - 1 + _EPS:
        return None
    slot = int(math.floor(rel / tags.fps / SLOT_SECONDS + _EPS))
    return min(max(slot, 0), slot_count(tags) - 1)


def slot_frame_range(tags: TakeTags, slot: int) -> tuple[int, int]:
    """Scene frames ``[first, end)`` whose times fall in ``slot`` (clipped to the take's keys).

    Consistent with :func:`slot_at_frame`: every frame in the range maps back to ``slot``. A slot
    may hold no frame at very low frame rates (then first == end).
    """
    _check_slot(tags, slot)
    fps, n, f0 = tags.fps, tags.num_frames, tags.frame_start
    first = math.ceil(slot * SLOT_SECONDS * fps - _EPS)
    end = math.ceil((slot + 1) * SLOT_SECONDS * fps - _EPS)
    if slot == slot_count(tags) - 1:
        end = n  # the last slot takes the take's tail (its audio may end inside it)
    return f0 + min(max(first, 0), n), f0 + min(max(end, 0), n)


def slot_time_range(tags: TakeTags, slot: int) -> tuple[float, float]:
    """File seconds ``[start, end)`` of ``slot``."""
    _check_slot(tags, slot)
    t0 = tags.sound_start + slot * SLOT_SECONDS
    return t0, t0 + SLOT_SECONDS


def words_in_slot(tags: TakeTags, slot: int) -> list[str]:
    """Words spoken (even partly) during ``slot``, in order."""
    t0, t1 = slot_time_range(tags, slot)
    return [str(w) for w, a, b in tags.words if float(b) > t0 and float(a) < t1]


def _check_slot(tags: TakeTags, slot: int) -> None:
    if not 0 <= int(slot) < slot_count(tags):
        raise InputError(f"Slot {slot} is outside this take (slots 0..{slot_count(tags) - 1}).",
                         "Pick a slot from the take's slot list, or move the playhead into the take.")


def crossfade_weights(tags: TakeTags, slot: int, fade_s: float) -> np.ndarray:
    """(num_frames,) weight of the new motion for a reroll of ``slot``: 1 over the slot's frames,
    ramping linearly to 0 over ``fade_s`` seconds on each side, 0 beyond.

    Computed in time so it is the same at any frame rate: a key at time t (from the take start)
    gets ``clip(min(t - (t0 - fade), (t1 + fade) - t) / fade, 0, 1)`` with [t0, t1) the slot. Keys
    with weight 0 are left out of the splice and so stay bitwise untouched.
    """
    first, end = slot_frame_range(tags, slot)
    n, fps = tags.num_frames, tags.fps
    rel = np.arange(n, dtype=np.float64)
    inside = (rel >= first - tags.frame_start) & (rel < end - tags.frame_start)
    if fade_s <= 0:
        return inside.astype(np.float64)
    t = rel / fps
    t0 = (first - tags.frame_start) / fps  # first key of the slot
    t1 = (end - 1 - tags.frame_start) / fps  # last key of the slot
    w = np.minimum(t - (t0 - fade_s), (t1 + fade_s) - t) / fade_s
    w = np.clip(w, 0.0, 1.0)
    w[inside] = 1.0
    return w

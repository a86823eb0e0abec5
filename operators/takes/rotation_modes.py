"""The pose bones' rotation modes our takes switch, and putting them back when the takes are gone.

A take keys ``rotation_quaternion``, so writing it switches each keyed bone to QUATERNION
(operators/takes/actions.py); on a rig whose bones are Euler (custom rigs, some Rigify controls) the
artist's own Euler keys of those bones stop playing while that lasts. "Everything we add is removed
by deleting our takes" (issue 11), so the first time a take keys a bone, what the bone had is
recorded (:class:`~.actions.BoneRotation`: its mode and all three rotation values, which a mode
change converts and which, for a bone nothing else animates, keep the take's last pose) in the tags
of the takes themselves: data we own, saved with the file and undone with it, and local Actions
even on a library-override rig (whose object may not take new custom properties). Every new take
of the rig starts from the record of the rig's takes, so it keeps the *original* state however many
generations, rerolls and deletions follow; when the rig's last take is deleted, :func:`restore`
puts it back.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Iterable

from ...errors import MotionError
from . import layers
from . import store
from .actions import BoneRotation

Record = dict[str, BoneRotation]  # bone name -> how it was before our first take keyed it


def from_tags(tags: store.TakeTags) -> Record:
    return {b: BoneRotation(m, q, e, aa) for b, m, q, e, aa in tags.bone_rotations}


def to_tags(record: Record) -> tuple:
    """``record`` as TakeTags.bone_rotations (sorted by bone, so equal records compare equal)."""
    return tuple((b, r.mode, r.quaternion, r.euler, r.axis_angle) for b, r in sorted(record.items()))


def recorded(obj: Any, takes: Iterable[Any] | None = None) -> Record:
    """What our takes of ``obj`` (default: all of them) recorded, merged. Takes with damaged tags
    record nothing (they cannot be read). Each take inherited the record of the takes before it, but
    an older take lacks the bones only a later generation keyed: hence the merge."""
    record: Record = {}
    for act in store.list_takes(obj) if takes is None else takes:
        try:
            stored = from_tags(store.TakeTags.read(act))
        except MotionError:
            continue
        for bone, rotation in stored.items():
            record.setdefault(bone, rotation)
    return record


def remember(takes: Iterable[Any], record: Record) -> None:
    """Store ``record`` in the tags of each of ``takes`` (readable ones whose record differs)."""
    stored = to_tags(record)
    for act in takes:
        try:
            tags = store.TakeTags.read(act)
        except MotionError:
            continue
        if tags.bone_rotations != stored:
            replace(tags, bone_rotations=stored).write(act)


def quaternions_still_needed(obj: Any) -> bool:
    """Whether something of ours that keys quaternions still plays on ``obj`` once its takes are
    gone: an action made by Bake to Action (operators/takes/bake.py), active or in one of its NLA strips.
    Its keys are ``rotation_quaternion``, so the bones stay QUATERNION for it to play; the modes are
    then left as they are (the record goes with the last take: the bake is the artist's action now,
    and an Euler mode would silently stop it)."""
    adt = getattr(obj, "animation_data", None)
    if adt is None:
        return False
    actions = [adt.action] + [s.action for t in adt.nla_tracks for s in t.strips]
    return any(a is not None and a.get(layers.BAKED_TAG) is not None for a in actions)


def restore(obj: Any, record: Record) -> list[str]:
    """Put each recorded bone of ``obj`` back as it was (mode and values); returns the bones restored.

    A bone no longer in QUATERNION mode (as our keys left it) was switched by the artist since: their
    choice stays, values too. A bone the rig lost (renamed or removed) is skipped."""
    done = []
    for bone, rotation in sorted(record.items()):
        pb = obj.pose.bones.get(bone)
        if pb is not None and pb.rotation_mode == "QUATERNION":
            rotation.apply(pb)
            done.append(bone)
    return done

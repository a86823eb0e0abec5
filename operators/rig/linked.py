"""Linked and library-override rigs: which armatures may get takes, and where their bone map lives.

A character usually enters a shot file linked from its own .blend. Linked data belongs to that
file: Blender reloads it from there, so anything written to it is lost on reload, and Python
(unlike the UI) does not stop the write. So we never write to linked data:

- Takes are local Actions on the animation data of a *library override* of the armature object
  (Object > Library Override > Make), which the shot file owns and saves (checked on 4.2 and 5.0:
  the action, NLA tracks and pose-bone rotation modes of an override survive save and reload).
  A linked object without an override, or a system override (one the UI does not let the artist
  edit), is refused by :func:`check_animatable` before anything changes.
- The armature *data* (bones, rest pose, and the bone map stored on it) stays linked even under an
  override: it is only read. A map stored in the character's own file is used as it is; without
  one, the map is detected anew each time (operators/rig/map_detection.py) and editing it is refused by
  :func:`check_map_editable`.
- Objects are looked up by name with :func:`local_object` / :func:`named_object`: an override has
  the same name as the linked object it overrides, and both can be in the scene
  (``override_hierarchy_create`` leaves a linked collection where it was).
"""

from __future__ import annotations

import os
from typing import Any

import bpy

from ...errors import InputError

MAKE_OVERRIDE = "Select it and use Object > Library Override > Make, then work on the override"


def _library_name(id_block: Any) -> str:
    lib = getattr(id_block, "library", None)
    return os.path.basename(lib.filepath) if lib is not None and lib.filepath else "another file"


def is_system_override(id_block: Any) -> bool:
    override = getattr(id_block, "override_library", None)
    return override is not None and override.is_system_override


def check_animatable(obj: Any) -> None:
    """InputError unless ``obj`` can get takes: a local object or an editable library override."""
    if obj.library is not None:
        raise InputError(f"{obj.name!r} is linked from {_library_name(obj)} and cannot be animated here (Blender "
                         "reloads linked data from its file).", f"Make a library override: {MAKE_OVERRIDE}.")
    if is_system_override(obj):
        raise InputError(f"{obj.name!r} is a library override that is not editable (a system override).",
                         f"Make it editable: {MAKE_OVERRIDE} (or Outliner > Library Override > Make Editable).")


def map_is_local(obj: Any) -> bool:
    """Whether ``obj``'s armature data is local, so a bone map can be stored (and saved) on it."""
    data = obj.data
    return data.library is None and data.override_library is None


def check_map_editable(obj: Any) -> None:
    """InputError when the bone map of ``obj`` cannot be stored: its armature data is linked."""
    if not map_is_local(obj):
        source = _library_name(obj.data if obj.data.library is not None else obj.data.override_library.reference)
        raise InputError(f"The bones of {obj.name!r} are linked from {source}, so its bone map cannot be stored "
                         "here; without one, Generate detects the map each time.",
                         f"Map the bones in {source} (the map is saved with the armature there), then reload the "
                         "library.")


def local_object(name: str) -> Any | None:
    """The object of this file named ``name`` (an override, never the linked object it overrides)."""
    return bpy.data.objects.get((name, None))


def named_object(objects: Any, name: str) -> Any | None:
    """The object named ``name`` among ``objects`` (e.g. a scene's): the local one (an override)
    when a linked object has the same name, else the linked one, else None."""
    same = [o for o in objects if o.name == name]
    return next((o for o in same if o.library is None), same[0] if same else None)


def overridden(objects: Any) -> set:
    """The linked objects among ``objects`` that a library override among them stands in for."""
    return {o.override_library.reference for o in objects if o.override_library is not None}

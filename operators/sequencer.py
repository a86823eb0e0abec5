"""Sound strips of the scene's sequencer, across Blender versions.

Blender 5.0 renamed the sequencer collections (``sequences`` -> ``strips``,
``sequences_all`` -> ``strips_all``); 4.2 has only the old names. This module hides that and turns a
sound strip into a :class:`StripRange`: which scene frames the strip covers and which seconds of
its sound file those frames play, which is what the engine slices.

Timing model (checked against ``bpy.ops.sound.mixdown`` on 5.0.1):

- ``frame_start`` is where the strip's *content* begins on the timeline (may be a float in 5.0);
  ``frame_final_start`` / ``frame_final_end`` are the visible handles (ints, end exclusive), i.e.
  ``frame_start + frame_offset_start`` and ``frame_start + frame_duration - frame_offset_end``.
- Scene frame ``f`` plays file time ``(f - frame_start + animation_offset_start) / fps - sound_offset``.
  ``sound_offset`` (seconds, 4.3+; absent in 4.2) *delays* the sound: a positive value means the
  file starts later than the strip.
- Retimed strips (more than the two implicit retiming keys) play the file at another speed; they
  are refused rather than silently mis-timed.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Any

import bpy

from ..errors import AudioError, InputError

log = logging.getLogger(__name__)


def _editor(scene: Any) -> Any | None:
    return getattr(scene, "sequence_editor", None)


def strip_collection_name(editor: Any, recursive: bool = True) -> str:
    """Name of the editor's strip collection: 5.0+ ``strips`` / ``strips_all``, 4.2 .. 4.5
    ``sequences`` / ``sequences_all`` (``recursive``: inside meta strips too). The one place that
    knows the rename; the sidebar's strip search uses it for ``prop_search``."""
    new = "strips_all" if recursive else "strips"
    return new if hasattr(editor, new) else ("sequences_all" if recursive else "sequences")


def scene_strips(scene: Any, recursive: bool = True) -> list:
    """All strips of ``scene`` (inside meta strips too when ``recursive``); [] without an editor."""
    ed = _editor(scene)
    if ed is None:
        return []
    return list(getattr(ed, strip_collection_name(ed, recursive)))


def top_level_strips(scene: Any) -> Any:
    """The editable top-level strip collection (has ``new_sound``), creating the editor if needed."""
    ed = scene.sequence_editor_create() if _editor(scene) is None else scene.sequence_editor
    return getattr(ed, strip_collection_name(ed, recursive=False))


def sound_strips(scene: Any) -> list:
    """Sound strips of ``scene`` sorted by visible start frame, then channel."""
    strips = [s for s in scene_strips(scene) if s.type == "SOUND"]
    return sorted(strips, key=lambda s: (s.frame_final_start, s.channel))


def find_sound_strip(scene: Any, name: str = "") -> Any:
    """The sound strip to animate to.

    Picks, in order: the strip called ``name``; else the selected sound strip (the active one if
    several are selected); else the only sound strip of the scene. Raises InputError otherwise,
    naming the sound strips available.
    """
    strips = sound_strips(scene)
    names = ", ".join(repr(s.name) for s in strips) or "none"
    if name:
        for s in strips:
            if s.name == name:
                return s
        raise InputError(f"No sound strip named {name!r} in scene {scene.name!r} (sound strips: {names}).",
                         "Pick one of the listed strips, or add the audio in the Video Sequencer.")
    if not strips:
        raise InputError(f"Scene {scene.name!r} has no sound strip.",
                         "Add the speech audio in the Video Sequencer (Add > Sound) first.")
    selected = [s for s in strips if s.select]
    if len(selected) > 1:
        active = scene.sequence_editor.active_strip
        if active is not None and active in selected:
            return active
    if len(selected) == 1:
        return selected[0]
    if len(selected) > 1:
        raise InputError(f"Several sound strips are selected ({', '.join(repr(s.name) for s in selected)}).",
                         "Select only one sound strip, make one active, or name it.")
    if len(strips) == 1:
        return strips[0]
    raise InputError(f"Scene {scene.name!r} has several sound strips ({names}) and none is selected.",
                     "Select the speech strip in the Video Sequencer, or name it.")


def scene_fps(scene: Any) -> float:
    """The scene's real frame rate ``fps / fps_base`` (e.g. 29.97 for 30 / 1.001)."""
    return float(scene.render.fps) / float(scene.render.fps_base)


@dataclass(frozen=True)
class StripRange:
    """Where a sound strip sits on the timeline and what part of its file it plays.

    Frames are scene frames; ``frame_end`` is exclusive, so the strip is visible on
    ``range(frame_start, frame_end)``. ``sound_start`` / ``sound_end`` are seconds in the sound file
    played at ``frame_start`` / ``frame_end``; ``sound_start`` may be negative when a positive
    ``sound_offset`` delays the sound (the engine pads that with silence).
    """

    name: str            # strip name
    filepath: str        # absolute path of the sound file
    fps: float           # scene rate fps / fps_base
    content_start: float  # strip.frame_start: timeline frame where the file's second 0 would play (before sound_offset)
    frame_start: int     # first visible frame (strip.frame_final_start)
    frame_end: int       # one past the last visible frame (strip.frame_final_end)
    sound_start: float   # seconds in the file played at frame_start
    sound_end: float     # seconds in the file played at frame_end

    @property
    def num_frames(self) -> int:
        return self.frame_end - self.frame_start

    @property
    def duration(self) -> float:
        """Visible length in seconds."""
        return self.num_frames / self.fps

    def frame_to_sound_time(self, frame: float) -> float:
        """Seconds in the sound file played at scene ``frame``."""
        return self.sound_start + (frame - self.frame_start) / self.fps

    def sound_time_to_frame(self, t: float) -> float:
        """Scene frame (float) at which second ``t`` of the file plays."""
        return self.frame_start + (t - self.sound_start) * self.fps


def strip_times(strip: Any, fps: float) -> tuple[int, int, float, float]:
    """(first visible frame, end frame exclusive, file seconds at first, file seconds at end).

    Works on any strip with the sequencer's time attributes (the sound-specific ones default to 0),
    so the frame arithmetic can be checked on builds without audio support.
    """
    retiming = getattr(strip, "retiming_keys", None)
    if retiming is not None and len(retiming) > 2:
        raise InputError(f"Strip {strip.name!r} is retimed (plays at another speed); that is not supported.",
                         "Reset the strip's retiming (Strip > Retiming > Reset) or render the retimed audio to a file.")
    first = int(strip.frame_final_start)
    end = int(strip.frame_final_end)
    if end <= first:
        raise InputError(f"Strip {strip.name!r} has no visible frames ({first}..{end}).",
                         "Widen the strip's handles in the Video Sequencer.")
    skip = float(getattr(strip, "animation_offset_start", 0))  # hard-cut frames, in scene frames
    offset = float(getattr(strip, "sound_offset", 0.0))  # seconds, 4.3+; delays the sound
    start = float(strip.frame_start)
    t0 = (first - start + skip) / fps - offset
    t1 = (end - start + skip) / fps - offset
    return first, end, t0, t1


def sound_file_path(strip: Any) -> str:
    """Absolute path of the strip's sound file; AudioError when missing or only packed."""
    sound = strip.sound
    if sound is None:
        raise AudioError(f"Sound strip {strip.name!r} has no sound data-block.", "Re-add the audio file.")
    path = bpy.path.abspath(sound.filepath, library=sound.library)
    path = os.path.normpath(path) if path else path
    exists = bool(path) and os.path.isfile(path)
    if sound.packed_file is not None and not exists:
        # The engine runs in another process and reads files, not the .blend's packed bytes.
        raise AudioError(f"The sound of strip {strip.name!r} is packed into the .blend file and has no file on disk.",
                         "Unpack it (File > External Data > Unpack Resources) so the engine can read it.")
    if not exists:
        raise AudioError(f"The sound file of strip {strip.name!r} was not found: {path or sound.filepath!r}.",
                         "Fix the path in the strip's properties (Sound > File) or relink the missing file.")
    return path


def strip_range(scene: Any, strip: Any) -> StripRange:
    """The :class:`StripRange` of a sound strip at the scene's frame rate."""
    if strip.type != "SOUND":
        raise InputError(f"Strip {strip.name!r} is a {strip.type} strip, not a sound strip.",
                         "Pick the speech audio strip.")
    fps = scene_fps(scene)
    first, end, t0, t1 = strip_times(strip, fps)
    return StripRange(name=strip.name, filepath=sound_file_path(strip), fps=fps,
                      content_start=float(strip.frame_start), frame_start=first, frame_end=end,
                      sound_start=t0, sound_end=t1)

"""Batch command line: ``blender -b --command speech_gestures --blend scene.blend --out DIR ...``.

Registered with ``bpy.utils.register_cli_command`` (Blender 4.2+). :func:`run_cli` opens the .blend,
picks or adds the SMPL-X armature, runs ``speech_gestures.generate`` (its synchronous ``execute``),
exports every take of that generation to ``DIR/<take>.<ext>`` and optionally saves the file. It is a
plain function of ``argv`` so tests call it directly (the ``bpy`` module has no ``--command``).

Exit status: 0 done, 1 a Speech Gestures error (message + hint on stderr), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import bpy

from ..core.output_files import OutputSet
from ..core.speech.transcript import TRANSCRIPT_SUFFIXES
from ..core.motion.body_mask import CUSTOM, MASK_NAMES, mask_joints
from ..core.motion.skeleton import BODY_JOINT_NAMES
from ..errors import InputError, SpeechGesturesError
from ..sampling_settings import add_sampling_arguments, sampling_arguments
from . import export
from .preferences import get_preferences
from .rig import armature
from .rig.map_storage import stored_map
from .takes import store
from .takes.actions import assign_action
from .rig.linked import named_object, overridden

log = logging.getLogger(__name__)

COMMAND_ID = "speech_gestures"
_TRANSCRIPT_TEXT = "Speech Gestures transcript"  # Text datablock made for a literal --transcript

_handle: Any = None  # what register_cli_command returned; needed to unregister


class _UsageError(Exception):
    """argparse wanted to exit: carries its exit status (0 for --help)."""

    def __init__(self, status: int) -> None:
        super().__init__(status)
        self.status = status


class _Parser(argparse.ArgumentParser):
    # argparse calls sys.exit on errors, which would end Blender from inside a command; raise instead
    # so run_cli returns the status (and stays callable from tests).
    def exit(self, status: int = 0, message: str | None = None) -> None:
        if message:
            sys.stderr.write(message)
        raise _UsageError(status)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="blender -b --command speech_gestures",
        description="Generate co-speech gesture takes for a .blend and export them.",
        epilog="Example: blender -b --command speech_gestures --blend talk.blend --out takes/ --candidates 3 --save",
    )
    p.add_argument("--blend", required=True, help=".blend file to open (its scene has the speech sound strip)")
    p.add_argument("--out", required=True, help="folder the takes are exported to, as <take name>.<format>")
    p.add_argument("--strip", default=None,
                   help="sound strip to animate to (default: the scene's setting, else the selected or only one)")
    p.add_argument("--transcript", default=None,
                   help="transcript file, name of a Text datablock, or the spoken text itself")
    p.add_argument("--no-asr", action="store_true",
                   help="with no transcript, generate from the audio alone instead of recognising the words")
    p.add_argument("--armature", default=None,
                   help="armature object to animate: SMPL-X or any humanoid rig, mapped with Map Bones or "
                        "detected now (default: the only SMPL-X or mapped armature; an SMPL-X one is added if none)")
    p.add_argument("--scene", default=None, help="scene to use (default: the file's active scene)")
    add_sampling_arguments(p, defaults=None, unset="the scene's setting")
    p.add_argument("--mask", default=None, type=str.upper, choices=MASK_NAMES,
                   help="body mask: the joints the takes key (default: the scene's setting, UPPER in a new scene)")
    p.add_argument("--joints", default=None,
                   help="comma-separated SMPL-X body joints of a CUSTOM mask (implies --mask CUSTOM)")
    p.add_argument("--influence", type=float, default=None,
                   help="take influence over the rig's own animation, 0-1 (default: the scene's setting)")
    p.add_argument("--weight-shift", action="store_true", default=None,
                   help="add small weight shifts from the model to the pelvis rotation, on top of the rig's own "
                        "root motion (default: the scene's setting, off in a new scene)")
    p.add_argument("--model", default=None,
                   help="model folder for this run (default: the preferences' folder, else the bundled model)")
    p.add_argument("--format", default="fbx", type=str.lower, choices=("fbx", "bvh", "npz"),
                   help="export format (default fbx)")
    p.add_argument("--save", nargs="?", const="", default=None, metavar="PATH",
                   help="save the .blend after generating (in place, or to PATH)")
    return p


# -- steps --------------------------------------------------------------------------------------


def _open_blend(path: str) -> None:
    blend = Path(path).expanduser().resolve()
    if not blend.is_file():
        raise InputError(f"Blend file not found: {str(blend)!r}.", "Check the --blend path.")
    try:
        bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    except RuntimeError as err:
        raise InputError(f"Could not open {str(blend)!r}: {str(err).strip()}", "Is it a .blend file?") from err


def _pick_scene(name: str | None) -> Any:
    if not name:
        return bpy.context.window.scene if bpy.context.window is not None else bpy.context.scene
    scene = bpy.data.scenes.get(name)
    if scene is None:
        raise InputError(f"No scene named {name!r} (scenes: {', '.join(s.name for s in bpy.data.scenes)}).",
                         "Check the --scene name.")
    if bpy.context.window is not None:
        bpy.context.window.scene = scene
    return scene


def _is_smplx(obj: Any) -> bool:
    """An SMPL-X armature, or one with a stored bone map (operators/rig/map_storage.py)."""
    return bool(stored_map(obj)) or armature.smplx_bones_or_none(obj) is not None


def _pick_armature(context: Any, name: str | None) -> Any:
    """The named armature, else the scene's only SMPL-X armature, else a new one (add_armature)."""
    scene = context.scene
    if name:
        obj = named_object(scene.objects, name)  # an override before the linked object it overrides
        if obj is None:
            raise InputError(f"No object named {name!r} in scene {scene.name!r}.", "Check the --armature name.")
        if obj.type != "ARMATURE":
            raise InputError(f"{name!r} is a {obj.type.lower()}, not an armature.", "Name the armature object.")
        return obj
    skip = overridden(scene.objects)
    rigs = [o for o in scene.objects if o.type == "ARMATURE" and o not in skip and _is_smplx(o)]
    if len(rigs) > 1:
        raise InputError(f"Scene {scene.name!r} has several SMPL-X armatures ({', '.join(o.name for o in rigs)}).",
                         "Choose one with --armature NAME.")
    if rigs:
        return rigs[0]
    before = set(scene.objects)
    ret = bpy.ops.speech_gestures.add_armature()
    added = [o for o in scene.objects if o not in before and o.type == "ARMATURE"]
    if "FINISHED" not in ret or not added:
        raise InputError("Adding an SMPL-X armature failed.", "Add one in the file and name it with --armature.")
    log.info("No SMPL-X armature in the scene: added %s", added[0].name)
    return added[0]


def _make_active(context: Any, obj: Any) -> None:
    view_layer = context.view_layer
    for o in view_layer.objects:
        o.select_set(False)
    obj.select_set(True)
    view_layer.objects.active = obj


def _transcript_setting(value: str) -> str:
    """What goes into the scene's transcript field for ``--transcript value``."""
    path = Path(value).expanduser()
    if path.is_file():
        return str(path.resolve())
    if value in bpy.data.texts:
        return value
    looks_like_path = os.sep in value or path.suffix.lower() in {x.lower() for x in TRANSCRIPT_SUFFIXES}
    if looks_like_path and "\n" not in value and len(value.split()) == 1:
        raise InputError(f"Transcript file not found: {value!r}.",
                         "Check the --transcript path, or pass the spoken text itself in quotes.")
    text = bpy.data.texts.get(_TRANSCRIPT_TEXT) or bpy.data.texts.new(_TRANSCRIPT_TEXT)
    text.from_string(value)
    return text.name


def _apply_settings(scene: Any, a: argparse.Namespace) -> None:
    settings = scene.speech_gestures
    if a.joints is not None:
        chosen = mask_joints(CUSTOM, [j.strip() for j in a.joints.split(",") if j.strip()])  # InputError if bad
        if a.mask not in (None, CUSTOM):
            raise InputError(f"--joints sets a custom mask, but --mask is {a.mask}.", "Drop one of them.")
        settings.custom_joints = [j in chosen for j in BODY_JOINT_NAMES]
        settings.mask = CUSTOM
    elif a.mask is not None:
        settings.mask = a.mask
    if a.weight_shift:
        settings.weight_shift = True
    if a.strip is not None:
        settings.strip = a.strip
    if a.transcript is not None:
        settings.transcript = _transcript_setting(a.transcript)
    if a.no_asr:
        settings.recognise_words = False
    given = sampling_arguments(a)  # the sampling flags given, by property name
    # The scene's speaker is the Speaker menu's choice, which only a model loaded in this session
    # shows; --speaker goes to the Generate operator itself (_generate), which sends it as it is.
    given.pop("speaker", None)
    if a.influence is not None:
        given["influence"] = a.influence
    for prop, value in given.items():
        # Values outside the properties' limits would be clamped silently; refuse them instead.
        rna = settings.bl_rna.properties[prop]
        if not (rna.hard_min <= value <= rna.hard_max):
            flag = "--" + prop.replace("_", "-")
            raise InputError(f"{flag} {value} is out of range [{rna.hard_min:g}, {rna.hard_max:g}].",
                             f"Pass a value in range for {flag}.")
        setattr(settings, prop, value)


def _generate(context: Any, obj: Any, model: str | None, speaker: str | None) -> list:
    """Run the Generate operator on ``obj`` (with ``speaker``, when given); return the takes it made."""
    prefs = get_preferences(context)
    old_model = prefs.model_dir if prefs is not None else None
    if model:
        if not Path(model).is_dir():
            raise InputError(f"Model folder not found: {model!r}.", "Check the --model path.")
        if prefs is None:
            raise InputError("The Speech Gestures extension is not enabled, so --model cannot be set.",
                             "Enable it in Preferences > Add-ons.")
        prefs.model_dir = str(Path(model).resolve())
    before = set(bpy.data.actions)
    try:
        # An operator reports its errors and returns CANCELLED; in background mode bpy.ops turns an
        # ERROR report into RuntimeError carrying the message.
        ret = bpy.ops.speech_gestures.generate(**({"speaker": speaker} if speaker else {}))
    except RuntimeError as err:
        raise InputError(f"Generate failed: {str(err).strip().removeprefix('Error: ')}", "") from err
    finally:
        if prefs is not None and model:
            prefs.model_dir = old_model  # a batch run must not change the user's preferences
    if "FINISHED" not in ret:
        raise InputError(f"Generate did not finish ({', '.join(ret)}).", "See the messages above.")
    made = [a for a in bpy.data.actions if a not in before and store.is_take(a)]
    if not made:
        raise InputError("Generate made no takes.", "See the messages above.")
    return store.generation_takes(obj, store.take_info(made[0])["generation"])


def _export_all(context: Any, obj: Any, actions: list, out: Path, fmt: str) -> list[Path]:
    """Export each take (assigned in turn) to ``out``; the take assigned before is assigned again."""
    adt = obj.animation_data
    assigned = adt.action if adt is not None else None
    paths = []
    try:
        for action in actions:
            assign_action(obj, action)
            paths.append(export.export_take(context, obj, out / bpy.path.clean_name(action.name), fmt))
    finally:
        if assigned is not None:
            assign_action(obj, assigned)
    return paths


def run_cli(argv: list[str]) -> int:
    """Run the batch command on ``argv`` (the arguments after the command id); return the exit status."""
    try:
        a = build_parser().parse_args(list(argv))
    except _UsageError as err:
        return err.status
    t0 = time.perf_counter()
    output = None
    try:
        _open_blend(a.blend)
        scene = _pick_scene(a.scene)
        context = bpy.context
        obj = _pick_armature(context, a.armature)
        _make_active(context, obj)
        _apply_settings(scene, a)
        # --out is checked (and a staging folder made in it) before generating; the exports are
        # moved in as a set, replacing an earlier run's takes of this armature (core/output_files.py).
        out = Path(a.out).expanduser().resolve()
        owned = tuple(f"{bpy.path.clean_name(obj.name)}_take_*.{ext}" for ext in ("fbx", "bvh", "npz"))
        output = OutputSet(out, owned, what="--out")
        t_gen = time.perf_counter()
        made = _generate(context, obj, a.model, a.speaker)
        t_gen = time.perf_counter() - t_gen
        with output as staging:
            _export_all(context, obj, made, staging, a.format.upper())
        paths = output.written
        saved = None
        if a.save is not None:
            saved = str(Path(a.save).expanduser().resolve()) if a.save else bpy.data.filepath
            bpy.ops.wm.save_as_mainfile(filepath=saved)
    except SpeechGesturesError as err:
        if output is not None:
            output.discard()  # nothing half-written: the folder is as it was
        sys.stderr.write(f"speech_gestures: error: {err}\n")
        return 1
    summary = {
        "blend": bpy.data.filepath, "scene": scene.name, "armature": obj.name,
        "takes": [t.name for t in made], "files": [str(p) for p in paths], "saved": saved,
        "generate_s": round(t_gen, 2), "total_s": round(time.perf_counter() - t0, 2),
    }
    sys.stdout.write(f"speech_gestures: {len(made)} takes on {obj.name} ({scene.name}) -> {out} "
                     f"[generate {t_gen:.1f} s, total {summary['total_s']:.1f} s]\n")
    for p in paths:
        sys.stdout.write(f"  {p}\n")
    if saved:
        sys.stdout.write(f"  saved {saved}\n")
    sys.stdout.write("SPEECH_GESTURES_CLI " + json.dumps(summary) + "\n")
    sys.stdout.flush()
    return 0


def register() -> None:
    global _handle
    _handle = bpy.utils.register_cli_command(COMMAND_ID, run_cli)


def unregister() -> None:
    global _handle
    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None

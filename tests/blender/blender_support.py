"""Helpers the Blender tests share: operator output capture, the two ways to get a sound strip,
the artist's own keyed object. Imported by conftest.py after it pointed Blender at a throw-away
user folder (so importing bpy here is safe).

Sound strips (docs/design.md, "Blender versions"): the PyPI bpy 4.2 wheel has no Audaspace, so ``new_sound``
fails there, but it reads sound strips from a file. :data:`FIXTURE` opens
``tests/fixtures/speech_strips_42.blend`` (made by scripts/make_blend_fixture.py under bpy 4.5,
readable by 4.2 and 5.0) and :data:`CREATED` makes the strip with ``new_sound``; tests that need a
strip are parametrized over both, so every version exercises the same strips, and ``[created]`` is
skipped (saying why) only where Blender 4.2 cannot create one.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import bpy
import numpy as np
import pytest

EXT_REPO = "user_default"
MODULE = f"bl_ext.{EXT_REPO}.speech_gestures"  # the installed extension's module
REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples"
WAV = EXAMPLES / "example_speech.wav"
TEXTGRID = EXAMPLES / "example_speech.TextGrid"
FIXTURE_BLEND = REPO / "tests" / "fixtures" / "speech_strips_42.blend"
USER = Path(os.environ["BLENDER_USER_RESOURCES"])  # the throw-away user folder conftest.py made


def raise_error(ex: BaseException) -> None:
    """``handle_error`` for addon_utils: fail loudly instead of printing."""
    raise ex


# ---------------------------------------------------------------- running operators

@contextlib.contextmanager
def captured_output(out: list):
    """Capture what Blender prints, as one string appended to ``out``: operator reports in
    background mode go to ``sys.stdout`` (PySys_WriteStdout: pytest's capture object, not fd 1),
    other messages to fd 1 and 2 from C."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    py_out = io.StringIO()
    with tempfile.TemporaryFile(mode="w+b") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        try:
            with contextlib.redirect_stdout(py_out), contextlib.redirect_stderr(py_out):
                yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            f.seek(0)
            out.append(f.read().decode("utf-8", "replace") + py_out.getvalue())
        # Shown with the test's captured output when it fails.
        sys.stdout.write(out[-1])


def run_op(op, **kw) -> tuple[set, str]:
    """(returned set, printed output). Called from Python, an operator that reports an ERROR raises
    RuntimeError with the report's text: that comes back as ({"CANCELLED"}, text) (the operator's
    only way to report an error is report({'ERROR'}) + CANCELLED)."""
    out: list = []
    err = ""
    with captured_output(out):
        try:
            ret = op(**kw)
        except RuntimeError as e:
            ret, err = {"CANCELLED"}, str(e)
    return ret, out[0] + err


# ---------------------------------------------------------------- sound strips

def strip_collection(scene) -> Any:
    """The scene's top-level strips (5.0 ``strips``, 4.2 ``sequences``), making the editor if needed."""
    ed = scene.sequence_editor or scene.sequence_editor_create()
    return ed.strips if hasattr(ed, "strips") else ed.sequences


def skip_without_audaspace(err: RuntimeError, ran_instead: str) -> None:
    """``new_sound`` failed with ``err``: skip the test if this is Blender 4.2's PyPI wheel, which
    has no Audaspace (and only there); on any other build re-raise, failing the test."""
    if bpy.app.version[:2] != (4, 2) or "Audaspace" not in str(err):
        raise err
    pytest.skip(f"bpy {bpy.app.version_string} cannot create sound strips (no Audaspace; new_sound: "
                f"{str(err).strip()}); {ran_instead}")


def use_scene(scene) -> None:
    """Make ``scene`` the context scene. Headless bpy (5.0.1 and 4.2.23) has a window after
    ``open_mainfile``, and ``window.scene`` is what ``bpy.context.scene`` follows."""
    window = bpy.context.window
    if window is None and bpy.context.window_manager.windows:
        window = bpy.context.window_manager.windows[0]
    assert window is not None, "no window to switch scenes in"
    window.scene = scene
    assert bpy.context.scene == scene, (bpy.context.scene, scene)


@dataclass(frozen=True)
class StripSource:
    """How a test gets its sound strip: where it starts and how it is trimmed (frames)."""

    label: str               # "created" | "fixture": the test id of the tests that use it
    start: int               # strip.frame_start
    trims: tuple[int, int]   # (frame_offset_start, frame_offset_end)

    def __str__(self) -> str:
        return self.label

    @property
    def first_frame(self) -> int:
        """The strip's first visible frame."""
        return self.start + self.trims[0]

    def open(self, fps: int, folder: Path) -> tuple[Any, Any]:
        """A scene at ``fps`` holding one sound strip, audio copied into ``folder``: (scene, strip).

        The file is replaced (an empty one, or the fixture), so earlier Python references die; the
        preferences and the enabled extension stay (checked).
        """
        folder.mkdir(parents=True, exist_ok=True)
        if self.label == "fixture":
            scene, strip = self._open_fixture(fps, folder)
        else:
            scene, strip = self._create(fps, folder)
        assert MODULE in bpy.context.preferences.addons, f"loading the {self.label} file disabled the extension"
        assert strip.type == "SOUND" and int(strip.frame_final_start) == self.first_frame, (
            strip.type, strip.frame_final_start, self.first_frame)
        return scene, strip

    def _create(self, fps: int, folder: Path) -> tuple[Any, Any]:
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = fps, 1.0  # before adding: the length in frames is fixed then
        wav = folder / "speech.wav"
        shutil.copy(WAV, wav)
        try:
            strip = strip_collection(scene).new_sound("speech", str(wav), 1, self.start)
        except RuntimeError as err:
            skip_without_audaspace(err, f"the same test ran on the sound strips read from {FIXTURE_BLEND.name}")
        strip.frame_offset_start, strip.frame_offset_end = self.trims
        return scene, strip

    def _open_fixture(self, fps: int, folder: Path) -> tuple[Any, Any]:
        # The strip's sound path is "//example_speech.wav": the wav goes beside the copied .blend.
        blend = folder / FIXTURE_BLEND.name
        shutil.copy(FIXTURE_BLEND, blend)
        shutil.copy(WAV, folder / WAV.name)
        bpy.ops.wm.open_mainfile(filepath=str(blend))
        scene = bpy.data.scenes[f"fps{fps}"]
        use_scene(scene)
        assert (scene.render.fps, scene.render.fps_base) == (fps, 1.0), (scene.render.fps, scene.render.fps_base)
        strips = [s for s in strip_collection(scene) if s.type == "SOUND"]
        assert len(strips) == 1 and strips[0].name == "Speech", [(s.name, s.type) for s in strips]
        strip = strips[0]
        assert (strip.frame_start, strip.frame_offset_start, strip.frame_offset_end) == (self.start, *self.trims), (
            strip.frame_start, strip.frame_offset_start, strip.frame_offset_end)
        assert os.path.isfile(bpy.path.abspath(strip.sound.filepath)), strip.sound.filepath
        return scene, strip


# The strip a test makes itself (needs Audaspace), and the fixture's (scripts/make_blend_fixture.py).
CREATED = StripSource("created", start=37, trims=(10, 20))
FIXTURE = StripSource("fixture", start=37, trims=(12, 30))


def fixture_with_armature(folder: Path, name: str = "SMPLX", fps: int = 25) -> tuple[Any, Any, Any]:
    """The fixture's strip at ``fps`` with the example's TextGrid beside its audio (Generate finds it
    there) and a new SMPL-X armature ``name``, the active object: (scene, strip, armature)."""
    scene, strip = FIXTURE.open(fps, folder)
    shutil.copy(TEXTGRID, Path(bpy.path.abspath(strip.sound.filepath)).with_suffix(".TextGrid"))
    assert bpy.ops.speech_gestures.add_armature(name=name) == {"FINISHED"}
    return scene, strip, bpy.context.active_object
SOURCES = (FIXTURE, CREATED)
# For @pytest.mark.parametrize("src", **PER_SOURCE): test ids [fixture] and [created].
PER_SOURCE = {"argvalues": SOURCES, "ids": [s.label for s in SOURCES]}


# ---------------------------------------------------------------- scenes

def artist_object():
    """A cube with the artist's own keyed action: it must never change."""
    mesh = bpy.data.meshes.new("cube")
    cube = bpy.data.objects.new("Cube", mesh)
    bpy.context.scene.collection.objects.link(cube)
    for f, x in ((1, 0.0), (20, 1.5), (40, -0.5)):
        cube.location.x = x
        cube.keyframe_insert("location", index=0, frame=f)
    return cube, cube.animation_data.action


def artist_keys(obj) -> list:
    """(data path, index, key coordinates) of every F-curve of ``obj``'s action, on either action API."""
    from bpy_extras import anim_utils  # present in both versions

    act = obj.animation_data.action
    if hasattr(act, "fcurves"):
        fcs = list(act.fcurves)
    else:
        bag = anim_utils.action_get_channelbag_for_slot(act, obj.animation_data.action_slot)
        fcs = list(bag.fcurves)
    out = []
    for fc in fcs:
        co = np.empty(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out.append((fc.data_path, fc.array_index, co.tolist()))
    return out


def rig_snapshot(arm) -> dict:
    """What the artist owns on a rig and the extension must never change: the rest pose (bone
    matrices, which hold the rolls, heads, tails, parents, deform flags), bone and object constraints,
    the object transform, the modifiers of the meshes it deforms, and the pose bones' rotation modes
    (a take switches the bones it keys to QUATERNION while it exists; deleting the takes switches them
    back, so compare this with takes on the rig only where its bones were QUATERNION already)."""
    def matrix(m) -> tuple:
        return tuple(round(v, 7) for row in m for v in row)

    def constraints(owner) -> list:
        return [(c.type, c.name, c.influence, c.mute, getattr(getattr(c, "target", None), "name", None))
                for c in owner.constraints]

    meshes = [o for o in bpy.data.objects if any(m.type == "ARMATURE" and m.object == arm for m in o.modifiers)]
    return {
        "bones": {b.name: (matrix(b.matrix_local), tuple(b.head_local), tuple(b.tail_local),
                           b.parent.name if b.parent else "", b.use_deform) for b in arm.data.bones},
        "pose_position": arm.data.pose_position,
        "bone_constraints": {pb.name: constraints(pb) for pb in arm.pose.bones if len(pb.constraints)},
        "object": (matrix(arm.matrix_basis), constraints(arm)),  # (matrix_world is evaluated, not data)
        "modifiers": {o.name: [(m.type, m.name, getattr(getattr(m, "object", None), "name", None), m.show_viewport)
                               for m in o.modifiers] for o in meshes},
        "rotation_modes": {pb.name: pb.rotation_mode for pb in arm.pose.bones},
    }


def pose_rotations(arm) -> dict:
    """Each pose bone's rotation mode and its three rotation properties as they are now (what a mode
    change converts, so what putting a mode back must restore too)."""
    return {pb.name: (pb.rotation_mode, tuple(pb.rotation_quaternion), tuple(pb.rotation_euler),
                      tuple(pb.rotation_axis_angle)) for pb in arm.pose.bones}


class FakeEvent:
    """An event for a modal() call (background mode delivers none)."""

    def __init__(self, type_: str, value: str = "NOTHING") -> None:
        self.type, self.value = type_, value


def modal_op(ext, job):
    """An object running the operators' real invoke-side state and modal() on a started job (feed it
    events: background mode delivers none); its reports are collected in ``op.reports``."""

    class ModalDriver(ext.job_operator.EngineJobOperator):
        bl_idname = "speech_gestures.generate"

        def __init__(self) -> None:
            self.reports: list = []

        def report(self, kind, message) -> None:
            self.reports.append((sorted(kind), message))

    op = ModalDriver()
    op._runner = ext.jobs.JobRunner(job, ext.session.client())
    op._runner.start()
    return op


class SilentEngine:
    """Stands in for the engine client: takes the request, never answers, accepts the cancel."""

    def __init__(self, calls: list | None = None) -> None:
        self.calls = calls if calls is not None else []

    def submit(self, cmd: str, **params) -> int:
        return 1

    def poll(self, rid: int) -> list:
        return []

    def cancel(self, rid: int) -> None:
        self.calls.append("engine cancel")


# ---------------------------------------------------------------- registration

def our_classes() -> list[type]:
    """Every Blender class (bpy_struct subclass) defined in the extension's loaded modules.

    PropertyGroups and AddonPreferences do not show up in ``dir(bpy.types)`` (operators, panels and
    menus do), so the extension's classes are found through its modules and asked directly.
    """
    found = {}
    for name, mod in list(sys.modules.items()):
        if mod is None or not (name == MODULE or name.startswith(MODULE + ".")):
            continue
        for obj in vars(mod).values():
            if (isinstance(obj, type) and issubclass(obj, bpy.types.bpy_struct)
                    and obj.__module__.startswith(MODULE)):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return list(found.values())


def registered_class_names() -> list[str]:
    return sorted(c.__name__ for c in our_classes() if c.is_registered)


# ---------------------------------------------------------------- takes without the engine

def clear_scene(fps: int = 25):
    """Empty the current scene (objects, actions, texts, strips) without reloading preferences.

    ``read_factory_settings`` would also reset the preferences, i.e. disable the extension.
    """
    scene = bpy.context.scene
    for coll in (bpy.data.objects, bpy.data.actions, bpy.data.texts, bpy.data.armatures, bpy.data.meshes):
        for block in list(coll):
            coll.remove(block)
    if scene.sequence_editor is not None:
        scene.sequence_editor_clear()
    scene.render.fps, scene.render.fps_base = fps, 1.0
    scene.frame_start, scene.frame_end, scene.frame_current = 1, 250, 1
    return scene


def synthetic_take(ext, arm, frame_start: int, num_frames: int, seed: int = 0, fps: int = 25):
    """A tagged take of smooth random SMPL-X body rotations, keyed and assigned like Generate does.

    Returns (action, SMPL-X local quaternions (N, 21, 4)).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames)[:, None, None] / fps  # (N, 1, 1)
    amp, freq, phase = rng.uniform(0.1, 0.6, (1, 21, 3)), rng.uniform(0.3, 1.5, (1, 21, 3)), rng.uniform(0, 6, (1, 21, 3))
    aa = amp * np.sin(2 * np.pi * freq * t + phase)  # (N, 21, 3)
    q = ext.rotations.aa_to_quat(aa)
    armature, actions, store = ext.armature, ext.actions, ext.store
    names = [armature.find_smplx_bones(arm)[j].name for j in ext.skeleton.BODY_JOINT_NAMES]
    act = actions.new_action(f"{arm.name} take 1", arm)
    frames = frame_start + np.arange(num_frames, dtype=np.float64)
    actions.write_bone_quaternions(act, arm, names, frames, armature.smplx_to_bone_quats(arm, names, q))
    num_slots = int(np.ceil(num_frames / fps / 0.2))
    store.TakeTags.build(
        candidate=1, seed=seed, model="synthetic", tokens=np.zeros((num_slots, 4), np.int64), generation="g0",
        armature=arm.name, strip="Speech", audio="/nonexistent.wav", audio_hash="0", sound_start=0.0,
        sound_end=num_frames / fps, frame_start=frame_start, fps=fps, num_frames=num_frames, top_k=10,
        temperature=1.0, words=[["hello", 0.0, 0.5], ["world", 0.6, 1.0]]).write(act)
    actions.assign_action(arm, act)
    return act, q

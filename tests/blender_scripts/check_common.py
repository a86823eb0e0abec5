"""What the real-Blender check scripts share: the user-folder guard, check bookkeeping, the result
line, operator output capture, and the two ways to get a sound strip.

The scripts run as ``<bpy venv python> tests/blender_scripts/<check>.py ...``, so this folder is
``sys.path[0]`` and they ``import check_common``. Nothing here imports ``bpy`` at module level:
bpy reads ``BLENDER_USER_RESOURCES`` when it is first imported, and the scripts check that first.

Sound strips (DESIGN.md section 5): the PyPI bpy 4.2 wheel has no Audaspace, so ``new_sound``
fails there, but it reads sound strips from a file. :data:`FIXTURE` opens
``tests/fixtures/speech_strips_42.blend`` (made by scripts/make_blend_fixture.py under bpy 4.5,
readable by 4.2 and 5.0) and :data:`CREATED` makes the strip with ``new_sound``; checks run on
both where they can, so every version exercises the same strips.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import shutil
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

PKG_ID = "speech_gestures"
EXT_REPO = "user_default"
MODULE = f"bl_ext.{EXT_REPO}.{PKG_ID}"
RESULT_PREFIX = "SPEECH_GESTURES_RESULT "
REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples"
WAV = EXAMPLES / "example_speech.wav"
TEXTGRID = EXAMPLES / "example_speech.TextGrid"
FIXTURE_BLEND = REPO / "tests" / "fixtures" / "speech_strips_42.blend"


class Skip(Exception):
    """Raised by a check that cannot run on this build; the message says exactly why."""


# ---------------------------------------------------------------- process set-up and results

def require_empty_user_folder(script: str) -> str:
    """``BLENDER_USER_RESOURCES``, which must name an existing empty folder (never a real user's Blender)."""
    user = os.environ.get("BLENDER_USER_RESOURCES", "")
    if not user or not Path(user).is_dir() or any(Path(user).iterdir()):
        raise SystemExit(f"{script}: BLENDER_USER_RESOURCES must name an existing empty folder")
    return user


def run_check(checks: dict, name: str, fn: Callable, *args: Any) -> None:
    """Run one check into ``checks[name]``: {"status": "ok", **info} / "skipped: why" / "failed" + error."""
    t = time.perf_counter()
    try:
        info = fn(*args) or {}
        checks[name] = {"status": "ok", **info}
    except Skip as why:
        checks[name] = {"status": f"skipped: {why}"}
    except Exception:  # noqa: BLE001 - a failed check is reported, the others still run
        checks[name] = {"status": "failed", "error": traceback.format_exc()[-4000:]}
    checks[name]["seconds"] = round(time.perf_counter() - t, 3)


def emit_result(result: dict) -> None:
    """The one line tests/blender_harness.py reads."""
    sys.stdout.write(RESULT_PREFIX + json.dumps(result) + "\n")
    sys.stdout.flush()


def report_failures(checks: dict) -> int:
    """Write the failed checks' tracebacks to stderr; 1 if any failed, else 0."""
    failed = {k: v for k, v in checks.items() if v["status"] == "failed"}
    for k, v in failed.items():
        sys.stderr.write(f"--- {k} failed:\n{v['error']}\n")
    return 1 if failed else 0


def exit_after(main: Callable[[], int]) -> None:
    """Run ``main`` and leave with its status through ``os._exit``: bpy's atexit teardown can be
    slow or noisy, and the result line is already printed."""
    try:
        code = main()
    except Exception:  # noqa: BLE001
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def choose_engine_python(prefs) -> str:
    """Point the Engine Python preference at ``SG_ENGINE_PYTHON`` when Blender's own Python has no
    torch (the 4.2 venv; a light zip bundles no wheels), as a user with a separate torch environment
    would; returns the interpreter the engine will run. ``find_spec`` does not import torch."""
    other = os.environ.get("SG_ENGINE_PYTHON", "")
    if other and importlib.util.find_spec("torch") is None:
        prefs.engine_python = other
    return prefs.engine_python or sys.executable


def raise_error(ex: BaseException) -> None:
    """``handle_error`` for addon_utils: fail loudly instead of printing."""
    raise ex


# ---------------------------------------------------------------- running operators

@contextlib.contextmanager
def captured_output(out: list):
    """Capture what Blender prints to fd 1 and 2 (operator reports in background mode)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as f:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            f.seek(0)
            out.append(f.read().decode("utf-8", "replace"))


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


def use_scene(scene) -> None:
    """Make ``scene`` the context scene. Headless bpy (5.0.1 and 4.2.23) has a window after
    ``open_mainfile``, and ``window.scene`` is what ``bpy.context.scene`` follows."""
    import bpy

    window = bpy.context.window
    if window is None and bpy.context.window_manager.windows:
        window = bpy.context.window_manager.windows[0]
    assert window is not None, "no window to switch scenes in"
    window.scene = scene
    assert bpy.context.scene == scene, (bpy.context.scene, scene)


@dataclass(frozen=True)
class StripSource:
    """How a check gets its sound strip: where it starts and how it is trimmed (frames)."""

    label: str               # "created" | "fixture": the suffix of the checks that use it
    start: int               # strip.frame_start
    trims: tuple[int, int]   # (frame_offset_start, frame_offset_end)

    @property
    def first_frame(self) -> int:
        """The strip's first visible frame."""
        return self.start + self.trims[0]

    def open(self, fps: int, folder: Path) -> tuple[Any, Any]:
        """A scene at ``fps`` holding one sound strip, audio copied into ``folder``: (scene, strip).

        The file is replaced (an empty one, or the fixture), so earlier Python references die; the
        preferences and the enabled extension stay (checked).
        """
        import bpy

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
        import bpy

        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        scene.render.fps, scene.render.fps_base = fps, 1.0  # before adding: the length in frames is fixed then
        wav = folder / "speech.wav"
        shutil.copy(WAV, wav)
        try:
            strip = strip_collection(scene).new_sound("speech", str(wav), 1, self.start)
        except RuntimeError as err:
            raise Skip(f"bpy {bpy.app.version_string} cannot create sound strips (new_sound: {str(err).strip()}); "
                       f"the same check ran on the sound strips read from {FIXTURE_BLEND.name}") from err
        strip.frame_offset_start, strip.frame_offset_end = self.trims
        return scene, strip

    def _open_fixture(self, fps: int, folder: Path) -> tuple[Any, Any]:
        import bpy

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


# The strip a check makes itself (needs Audaspace), and the fixture's (scripts/make_blend_fixture.py).
CREATED = StripSource("created", start=37, trims=(10, 20))
FIXTURE = StripSource("fixture", start=37, trims=(12, 30))
SOURCES = (FIXTURE, CREATED)


# ---- transitional names ------------------------------------------------------------------------
# The restructuring of issue 9 renamed extension internals these scripts drive (operators/
# engine_client.py split into engine_session / engine_jobs / job_operator / errors_text, the take
# operations and transcript lookup out of operators/generate.py, tag dicts into TakeTags). Until
# these checks are ported to the plain-pytest Blender suite, ``legacy_modules`` maps the old names
# onto the new code, live (module globals such as the session's client are read at each access).

class _Merged:
    def __init__(self, aliases: dict[str, tuple[Any, str]], *modules: Any) -> None:
        self._aliases, self._modules = aliases, modules

    def __setattr__(self, name: str, value: Any) -> None:
        if name.startswith("_"):
            object.__setattr__(self, name, value)
            return
        for mod in self._modules:  # a test's patch goes to the module that owns the name
            if hasattr(mod, name):
                setattr(mod, name, value)
                return
        raise AttributeError(name)

    def __getattr__(self, name: str) -> Any:
        if name in self._aliases:
            mod, real = self._aliases[name]
            return getattr(mod, real)
        for mod in self._modules:
            if hasattr(mod, name):
                return getattr(mod, name)
        raise AttributeError(name)


class _TagDict(dict):
    """A take's tags as the old dict, also readable as attributes (what the slot functions use)."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError as err:
            raise AttributeError(name) from err

    def word_list(self) -> list:
        return json.loads(self["words"])


def legacy_modules(pkg: str) -> dict[str, Any]:
    imp = importlib.import_module
    session, jobs, job_op, text = (imp(f"{pkg}.operators.{n}") for n in
                                   ("engine_session", "engine_jobs", "job_operator", "errors_text"))
    takes = imp(f"{pkg}.operators.takes")
    errors = imp(f"{pkg}.errors")
    import numpy as np

    def read_tags(action: Any) -> _TagDict | None:
        if not takes.is_take(action):
            return None
        try:
            t = takes.TakeTags.read(action)
        except errors.MotionError:
            raw = takes._raw_tags(action)
            return _TagDict(raw)
        d = _TagDict(vars(t))
        d["tokens"], d["words"] = list(t.tokens), json.dumps([list(w) for w in t.words])
        return d

    def check_tags(tags: Any, name: str = "this action") -> Any:
        if tags is None:
            raise errors.MotionError(f"{name} is not a Speech Gestures take.", "")
        missing = [f for f in takes.TakeTags.__dataclass_fields__ if f not in tags and f not in ("rerolls", "created")]
        if missing:
            raise errors.MotionError(f"The tags of {name} lack {', '.join(missing)}.", "generate a new take.")
        return tags

    def build_tags(*, tokens: Any, words: Any, **kw: Any) -> _TagDict:
        t = takes.TakeTags.build(tokens=tokens, words=words, **kw)
        d = _TagDict(vars(t))
        d["tokens"], d["words"] = list(t.tokens), json.dumps([list(w) for w in t.words])
        return d

    def tokens_from_flat(flat: Any, num_slots: int, depth: int) -> Any:
        arr = np.asarray(list(flat), dtype=np.int64)
        if arr.size != num_slots * depth:
            raise errors.MotionError(f"The take stores {arr.size} tokens, but {num_slots} slots x {depth} levels need {num_slots * depth}.", "")
        return arr.reshape(num_slots, depth)

    def _tags(t: Any) -> Any:
        return t if isinstance(t, _TagDict) else _TagDict(t)

    tk = _Merged({}, type("_TakesShim", (), {
        "read_tags": staticmethod(read_tags), "check_tags": staticmethod(check_tags),
        "build_tags": staticmethod(build_tags),
        "write_tags": staticmethod(lambda action, tags: action.__setitem__(takes.TAG, dict(tags))),
        "take_tokens": staticmethod(lambda t: np.asarray(t["tokens"], np.int64).reshape(t["num_slots"], t["depth"])),
        "take_words": staticmethod(lambda t: json.loads(t["words"]) if isinstance(t["words"], str) else list(t["words"])),
        "tokens_to_flat": staticmethod(lambda a: [int(v) for v in np.asarray(a).reshape(-1)]),
        "tokens_from_flat": staticmethod(tokens_from_flat),
        "slot_at_frame": staticmethod(lambda t, f: takes.slot_at_frame(_tags(t), f)),
        "slot_frame_range": staticmethod(lambda t, s: takes.slot_frame_range(_tags(t), s)),
        "slot_time_range": staticmethod(lambda t, s: takes.slot_time_range(_tags(t), s)),
        "words_in_slot": staticmethod(lambda t, s: takes.words_in_slot(_tags(t), s)),
        "crossfade_weights": staticmethod(lambda t, s, f: takes.crossfade_weights(_tags(t), s, f)),
        "slot_count": staticmethod(lambda t: takes.slot_count(_tags(t))),
    }), takes)
    ec = _Merged({"get_client": (session, "client"), "stop_client": (jobs, "stop_all")}, session, jobs, job_op, text)
    gen = _Merged({}, *(imp(f"{pkg}.operators.{n}") for n in
                       ("generate", "engine_result", "rig", "transcript_source", "take_ops", "actions")))
    return {"operators.takes": tk, "operators.engine_client": ec, "operators.generate": gen}

"""Tier 2: the extension in real Blender, as ordinary pytest tests running inside Blender's Python.

    .venv/bin/python -m pytest tests/blender         # Blender 5.0.1
    .venv-bpy42/bin/python -m pytest tests/blender   # Blender 4.2

Before anything imports bpy, this file points Blender at a throw-away user folder
(``BLENDER_USER_RESOURCES``, deleted at exit) and keeps the user's own site-packages and Blender
folders out. The session fixture :func:`installed` then installs and enables the extension zip
there, as a user would (``package_install_files``); tests reach it only through the :func:`ext`
fixture, which also names, in one table (:data:`INTERNALS`), every module inside the extension
that a test imports. Tests marked ``disables_extension`` run after all others; ``ext`` enables the
extension again for any test that needs it.

Environment (all optional):
  SG_EXTENSION_ZIP    the zip to install (default: build the light zip with scripts/build_extension.py)
  SG_TEST_TINY_MODEL  folder for the tiny trained model: trained there when empty, reused when it holds
                      a finished one (scripts/test.sh shares one between all its runs; tests/support/common.py)
  SG_ENGINE_PYTHON    a Python with torch for the engine, used where Blender's own Python has none
                      (Blender 4.2's venv; default: .venv/bin/python)
  SG_EXPECT_BLENDER   e.g. "4.2": stop unless this interpreter's Blender is that version
"""

from __future__ import annotations

import atexit
import importlib
import importlib.util
import json
import os
import shutil
import site
import subprocess
import sys
import tempfile
import time
import tomllib
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import pytest

# ---------------------------------------------------------------- isolation, before bpy is imported

if "bpy" in sys.modules:
    raise RuntimeError("bpy was imported before tests/blender/conftest.py could give it a throw-away user folder")

_USER_PATH_VARS = ("BLENDER_USER_CONFIG", "BLENDER_USER_SCRIPTS", "BLENDER_USER_DATAFILES",
                   "BLENDER_USER_EXTENSIONS")
USER = Path(tempfile.mkdtemp(prefix="sg_blender_user_")).resolve()
for _var in _USER_PATH_VARS:
    os.environ.pop(_var, None)
os.environ["BLENDER_USER_RESOURCES"] = str(USER)
# The user's ~/.local site-packages must not leak into the Blender under test, nor into its children.
os.environ["PYTHONNOUSERSITE"] = "1"
_user_site = os.path.normpath(site.getusersitepackages())
sys.path[:] = [p for p in sys.path if os.path.normpath(p) != _user_site]
# One torch thread in the engine child (it inherits this): on a shared two-core machine two OpenMP
# pools thrash, and single requests stalled for ~20 s.
os.environ["OMP_NUM_THREADS"] = "1"
_VENV_ENGINE = Path(__file__).resolve().parents[2] / ".venv" / "bin" / "python"
if _VENV_ENGINE.exists():
    os.environ.setdefault("SG_ENGINE_PYTHON", str(_VENV_ENGINE))  # a Python with torch, for Blender 4.2
# Registered before bpy is imported, so it runs after Blender's own exit handlers.
atexit.register(shutil.rmtree, USER, True)

try:
    import bpy
except ImportError as _err:
    raise ImportError(f"tests/blender runs inside Blender: start pytest with a bpy venv's Python "
                      f"(.venv/bin/python or .venv-bpy42/bin/python), not {sys.executable}") from _err

import addon_utils  # noqa: E402  (on the path bpy sets up)

pytest.register_assert_rewrite("blender_support")
from blender_support import EXT_REPO, MODULE, REPO, raise_error, registered_class_names  # noqa: E402

_common_spec = importlib.util.spec_from_file_location("sg_tests_common", REPO / "tests" / "support" / "common.py")
common = importlib.util.module_from_spec(_common_spec)
_common_spec.loader.exec_module(common)

# Every module inside the extension that a test uses, by its module name (``ext.<module name>``).
# operators/ and panels/ are being reorganised: when a module moves, change its path here only.
INTERNALS = {
    "actions": "operators.takes.actions",
    "map_storage": "operators.rig.map_storage",
    "map_detection": "operators.rig.map_detection",
    "map_files": "operators.rig.map_files",
    "map_operators": "operators.rig.map_operators",
    "target": "operators.rig.target",
    "bone_map_file": "core.rig.bone_map_file",
    "retarget": "core.rig.retarget",
    "bone_names": "core.rig.bone_names",
    "batch_command": "operators.batch_command",
    "session": "operators.engine.session",
    "jobs": "operators.engine.jobs",
    "model_info": "operators.engine.model_info",
    "job_operator": "operators.engine.job_operator",
    "errors_text": "operators.errors_text",
    "result": "operators.engine.result",
    "take_operators": "operators.takes.take_operators",
    "transcript_source": "operators.transcript_source",
    "transcribe": "operators.transcribe",
    "transcript": "core.speech.transcript",
    "words": "core.speech.words",
    "word_accuracy": "core.evaluation.word_accuracy",
    "operators": "operators",
    "export": "operators.export",
    "generate": "operators.generate",
    "reroll": "operators.reroll",
    "armature": "operators.rig.armature",
    "sequencer": "operators.sequencer",
    "store": "operators.takes.store",
    "layers": "operators.takes.layers",
    "bake": "operators.takes.bake",
    "weight_shift": "core.motion.weight_shift",
    "body_mask": "core.motion.body_mask",
    "preferences": "operators.preferences",
    "sidebar": "panels.sidebar",
    "errors": "errors",
    "limits": "limits",
    "clip": "core.motion.clip",
    "rotations": "core.motion.rotations",
    "skeleton": "core.motion.skeleton",
}

# ---------------------------------------------------------------- pytest hooks

def pytest_configure(config: pytest.Config) -> None:
    if config.inipath != Path(__file__).with_name("pytest.ini"):
        raise pytest.UsageError("tests/blender is its own pytest project (tests/blender/pytest.ini): run it on its "
                                "own, `<bpy venv>/bin/python -m pytest tests/blender`, not together with tests/")
    want = os.environ.get("SG_EXPECT_BLENDER", "")
    if want and not bpy.app.version_string.startswith(want):
        raise pytest.UsageError(f"SG_EXPECT_BLENDER={want}, but {sys.executable} runs Blender "
                                f"{bpy.app.version_string}")


def pytest_report_header(config: pytest.Config) -> list[str]:
    return [f"Blender {bpy.app.version_string} in {sys.executable}, throw-away user folder {USER}",
            f"engine Python for a Blender without torch: {os.environ.get('SG_ENGINE_PYTHON', '(none)')}"]


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests that disable or unregister the extension run last (stable: same order otherwise)."""
    items.sort(key=lambda item: item.get_closest_marker("disables_extension") is not None)


# ---------------------------------------------------------------- the installed extension

@dataclass
class Install:
    """What the session's install did, measured around ``package_install_files``."""

    zip: Path
    ret: set
    seconds: float
    types_before: set[str]           # dir(bpy.types) before the install
    modules_before: set[str]         # sys.modules before the install
    modules_after: set[str]          # sys.modules right after install + enable
    wheels: list[str]                # the wheels the zip's manifest lists ([] for the light zip)
    bundled_model: bool              # the zip ships models/pretrained/default
    registered_classes: list[str]    # the extension's registered classes right after enabling
    preferences: dict = field(default_factory=dict)  # what every test starts with (Extension.reset)

    @property
    def site_packages(self) -> Path:
        """Where Blender extracts extension wheels, and puts on sys.path."""
        return (USER / "extensions" / ".local" / "lib" /
                f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages")


def _build_light_zip(out: Path) -> Path:
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "build_extension.py"), "--json",
                           "--output-dir", str(out)], capture_output=True, text=True, cwd=REPO, timeout=600)
    if proc.returncode != 0:
        pytest.fail(f"building the extension failed (exit {proc.returncode}):\n{proc.stderr}{proc.stdout}",
                    pytrace=False)
    return Path(json.loads(proc.stdout.strip().splitlines()[-1])["zip"])


@pytest.fixture(scope="session")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Install:
    """The extension zip installed and enabled in the throw-away user folder, once per session."""
    zip_path = Path(os.environ.get("SG_EXTENSION_ZIP") or _build_light_zip(tmp_path_factory.mktemp("zip"))).resolve()
    with zipfile.ZipFile(zip_path) as zf:
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8"))
        bundled = "models/pretrained/default/prior.json" in zf.namelist()
    assert not any(USER.iterdir()), f"the user folder {USER} is not empty before the install"
    types_before, modules_before = set(dir(bpy.types)), set(sys.modules)
    t = time.perf_counter()
    ret = bpy.ops.extensions.package_install_files(filepath=str(zip_path), repo=EXT_REPO, enable_on_install=True)
    seconds = time.perf_counter() - t
    install = Install(zip=zip_path, ret=set(ret), seconds=seconds, types_before=types_before,
                      modules_before=modules_before, modules_after=set(sys.modules),
                      wheels=list(manifest.get("wheels", [])), bundled_model=bundled,
                      registered_classes=registered_class_names())
    assert MODULE in bpy.context.preferences.addons, f"installing {zip_path} returned {ret}; {MODULE} is not enabled"
    # The engine's Python: Blender's own where it has torch (or bundled wheels), else SG_ENGINE_PYTHON,
    # as a user with a separate torch environment would set it. find_spec does not import torch.
    other = os.environ.get("SG_ENGINE_PYTHON", "")
    engine_python = other if other and importlib.util.find_spec("torch") is None else ""
    install.preferences = {"model_dir": "", "device": "CPU", "engine_python": engine_python, "engine_threads": 1}
    if not bundled:  # a zip without the bundled default: generate with the tiny trained model
        install.preferences["model_dir"] = str(_tiny_model(install, tmp_path_factory))
    return install


class Extension:
    """The installed extension (``bl_ext.user_default.speech_gestures``) as the tests see it.

    ``ext.module`` is the package, ``ext.prefs`` its preferences, and ``ext.<module name>`` one of
    its modules from :data:`INTERNALS`, imported when asked for (after a cold re-enable that is the
    new module object).
    """

    name = MODULE

    def __init__(self, install: Install) -> None:
        self.install = install

    def __getattr__(self, short: str):
        if short not in INTERNALS:
            raise AttributeError(f"{short!r} is not in tests/blender/conftest.py INTERNALS")
        return importlib.import_module(f"{MODULE}.{INTERNALS[short]}")

    @property
    def module(self):
        return importlib.import_module(MODULE)

    @property
    def root(self) -> Path:
        """The installed package folder."""
        return Path(self.module.__file__).parent

    @property
    def enabled(self) -> bool:
        return MODULE in bpy.context.preferences.addons

    @property
    def prefs(self):
        return bpy.context.preferences.addons[MODULE].preferences

    @property
    def engine_python(self) -> str:
        """The interpreter the engine runs with in these tests."""
        return self.install.preferences["engine_python"] or sys.executable

    def enable(self) -> None:
        """Enable again after a test disabled it (Blender re-extracts the zip's wheels first)."""
        addon_utils.extensions_refresh(addon_modules_pending=[MODULE], handle_error=raise_error)
        addon_utils.enable(MODULE, default_set=True, refresh_handled=True, handle_error=raise_error)
        assert self.enabled, f"could not enable {MODULE} again"

    def reset_preferences(self) -> None:
        for key, value in self.install.preferences.items():
            if getattr(self.prefs, key) != value:
                setattr(self.prefs, key, value)


@pytest.fixture
def ext(installed: Install) -> Extension:
    """The installed extension, enabled, with the session's preferences."""
    extension = Extension(installed)
    if not extension.enabled:
        extension.enable()
    extension.reset_preferences()
    return extension


def _engine_run(install: Install):
    """``run(argv, what)``: a command line in the engine's Python with the installed package on its
    path (its folder is named speech_gestures): never torch in this process."""
    if not (common.SHARED_DATA / "beat2").is_dir():
        pytest.skip(f"real data folder not found: {common.SHARED_DATA / 'beat2'}")
    root = Extension(install).root
    python = install.preferences.get("engine_python") or sys.executable
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(root.parent), os.environ.get("PYTHONPATH")]))}

    def run(argv: list[str], what: str) -> None:
        proc = subprocess.run([python, *argv], capture_output=True, text=True, timeout=900, env=env, cwd=root.parent)
        if proc.returncode != 0:
            pytest.fail(f"{what} failed: {argv}\n{proc.stderr[-4000:]}", pytrace=False)

    return run


def _tiny_model(install: Install, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = _engine_run(install)
    return common.tiny_model(tmp_path_factory.mktemp("tiny_model"),
                             lambda argv: run(["-m", "speech_gestures", *argv], "training the tiny model"))


@pytest.fixture(scope="session")
def tiny_model(installed: Install, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model folder trained for a few epochs with tiny sizes (tests/support/common.py): seconds."""
    return _tiny_model(installed, tmp_path_factory)


@pytest.fixture(scope="session")
def speaker_model(installed: Install, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny model trained on a BEAT2-layout corpus of three speakers (tests/support/common.py), the
    corpus written by tests/support/synthetic_beat2.py in the engine's Python (numpy + soundfile)."""
    run = _engine_run(installed)
    build = str(REPO / "tests" / "support" / "synthetic_beat2.py")
    return common.speaker_model(
        tmp_path_factory.mktemp("speaker_model"),
        lambda argv: run(["-m", "speech_gestures", *argv], "training the speaker model"),
        lambda data: run([build, str(data), str(common.SHARED_DATA / "beat2"), str(common.SPEAKER_TAKES)],
                         "building the speaker corpus"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real recordings folder, ``../shared/data`` from the repository root (read only)."""
    if not common.SHARED_DATA.is_dir():
        pytest.skip(f"real data folder not found: {common.SHARED_DATA}")
    return common.SHARED_DATA


_torch_reported = False


@pytest.fixture(autouse=True)
def _no_torch_in_blender():
    """The Blender side never imports torch (docs/design.md, "Layers"): the first test that does errors."""
    global _torch_reported
    yield
    if "torch" in sys.modules and not _torch_reported:
        _torch_reported = True
        pytest.fail("torch was imported in Blender's process during this test", pytrace=False)


def pytest_unconfigure(config: pytest.Config) -> None:
    # Stop the engine child before Blender exits (the extension's atexit hook would, too).
    mod = sys.modules.get(f"{MODULE}.{INTERNALS['jobs']}")
    if mod is not None:
        mod.stop_all()

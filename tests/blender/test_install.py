"""The zip installs into a clean user folder, enables, disables and enables again, as a user's would.

The session's install (conftest.py ``installed``: ``package_install_files(..., enable_on_install=True)``
into the empty throw-away user folder) is what these tests look at. They run on the light zip here,
and tests/test_packaging.py runs this file on the full zip (torch CPU and the engine's wheels
bundled, ``SG_EXTENSION_ZIP``), where the wheel tests run instead of being skipped.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import addon_utils
import bpy
import pytest

from blender_support import MODULE, USER, our_classes, raise_error, registered_class_names

# Loose bound for a shared CI machine; the real number is recorded (target: well under 1 s).
ENABLE_LIMIT_S = 5.0
HEAVY = ("torch", "safetensors", "soundfile", "soxr", "librosa", "gensim", "smplx", "pocketsphinx")


def _needs_wheels(installed) -> None:
    if not installed.wheels:
        pytest.skip(f"{installed.zip.name} bundles no wheels (tests/test_packaging.py runs this on the full zip)")


def leftovers(types_before: set[str], classes: list[type]) -> list[str]:
    """Anything of ours still registered: classes, new bpy.types, our idnames, operators, Scene property."""
    found = [f"registered:{c.__name__}" for c in classes if c.is_registered]
    found += sorted(set(dir(bpy.types)) - types_before)
    found += [n for n in dir(bpy.types) if "speech_gestures" in n.lower() and n not in found]
    if hasattr(bpy.types.Scene, "speech_gestures"):
        found.append("Scene.speech_gestures")
    found += [f"bpy.ops.speech_gestures.{op}" for op in dir(bpy.ops.speech_gestures)]
    return found


def test_install_enables_the_extension(installed, record_property) -> None:
    record_property("install_s", round(installed.seconds, 3))
    assert installed.ret == {"FINISHED"}
    assert MODULE in bpy.context.preferences.addons, f"{MODULE} is not enabled after install"
    assert addon_utils.check(MODULE)[1], f"{MODULE} is not loaded after install"


def test_enabling_imports_no_heavy_module(installed) -> None:
    # torch is importable in the 5.0 venv (and from the full zip's wheels), so this can fail.
    assert "torch" not in installed.modules_after, "enabling the extension imported torch"
    heavy = sorted(m for m in HEAVY if m in installed.modules_after - installed.modules_before)
    assert not heavy, f"enabling imported {heavy}"


def test_classes_registered(installed) -> None:
    for name in ("SpeechGesturesSceneSettings", "SpeechGesturesPreferences"):
        assert name in installed.registered_classes, f"{name} not registered"


def test_user_models_folder_is_the_extensions_own(ext) -> None:
    """User models belong in the extension's own user folder, inside this throw-away user folder."""
    models_dir = ext.preferences.user_models_dir()
    assert models_dir.startswith(str(USER)) and Path(models_dir).name == "models" \
        and "speech_gestures" in models_dir, f"unexpected user models folder {models_dir!r}"


def test_scene_settings_defaults_and_limits(ext) -> None:
    """Scene settings exist with their defaults, clamp to their limits; preferences are reachable."""
    bpy.ops.wm.read_homefile(use_empty=True)
    assert hasattr(bpy.types.Scene, "speech_gestures"), "bpy.types.Scene.speech_gestures missing"
    s = bpy.context.scene.speech_gestures
    defaults = {"strip": s.strip, "transcript": s.transcript, "candidates": s.candidates,
                "top_k": s.top_k, "temperature": round(s.temperature, 6), "seed": s.seed}
    assert defaults == {"strip": "", "transcript": "", "candidates": 4, "top_k": 10,
                        "temperature": 1.0, "seed": 0}, f"unexpected defaults {defaults}"
    s.candidates, s.top_k, s.temperature, s.seed = 100, 5000, 0.0, -3
    clamped = (s.candidates, s.top_k, round(s.temperature, 6), s.seed)
    lim = ext.limits.LIMITS  # the one definition the CLI and the engine use too
    want = (lim["candidates"][1], lim["top_k"][1], lim["temperature"][0], lim["seed"][0])
    assert clamped == want == (32, 1024, 0.05, 0), f"limits not applied: {clamped}"
    prefs = bpy.context.preferences.addons[MODULE].preferences
    assert prefs is not None and hasattr(prefs, "engine_python"), "add-on preferences missing"


def test_wheels_extracted_onto_sys_path(installed) -> None:
    """Blender extracts the manifest's wheels into one site-packages that it puts on sys.path."""
    site = installed.site_packages
    if site.is_dir():
        assert str(site) in sys.path, f"{site} holds wheels but is not on sys.path"
    assert (site / "torch").is_dir() == bool(installed.wheels), (installed.wheels, site)


def test_engine_imports_from_bundled_wheels(installed, record_property) -> None:
    """With bundled wheels, the engine's imports must resolve from them in a child process.

    That is how the engine runs by default: Blender's Python with the wheels' folder first on its path
    (first, so that a torch in the test venv cannot stand in for a missing or broken bundled one).
    """
    _needs_wheels(installed)
    site = installed.site_packages
    code = (
        "import sys, json; sys.path.insert(0, sys.argv[1]);"
        "import torch, safetensors.torch, soundfile, soxr, numpy, pocketsphinx;"
        "torch.zeros(2, 3).sum().item();"
        "pocketsphinx.Decoder(loglevel='FATAL', lm=None);"  # its model and dictionary came with the wheel
        "print(json.dumps({m.__name__: m.__file__ for m in (torch, safetensors, soundfile, soxr, numpy, pocketsphinx)}))"
    )
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, str(site)], capture_output=True, text=True)
    record_property("engine_import_s", round(time.perf_counter() - t, 3))
    assert proc.returncode == 0, f"engine imports from the bundled wheels failed: {proc.stderr[-2000:]}"
    files = json.loads(proc.stdout.strip().splitlines()[-1])
    for name in ("torch", "safetensors", "soundfile", "soxr", "pocketsphinx"):
        assert files[name].startswith(str(site)), f"{name} came from {files[name]}, not the bundled wheels"
    assert "/extensions/.local/" in files["torch"]


@pytest.mark.disables_extension
def test_disable_leaves_nothing_registered(ext) -> None:
    classes = our_classes()
    addon_utils.disable(MODULE, default_set=True)
    assert MODULE not in bpy.context.preferences.addons, f"{MODULE} still enabled after disable"
    left = leftovers(ext.install.types_before, classes)
    assert not left, f"left after disable: {left}"


@pytest.mark.disables_extension
def test_cold_enable_registers_again(installed, record_property) -> None:
    """Disabled, our modules forgotten, enable: the timing covers import + register, as at start-up.

    Not through the ``ext`` fixture: the test before this one left the extension disabled, and
    enabling it first would extract the full zip's wheels once more (seconds).
    """
    site = installed.site_packages
    if MODULE in bpy.context.preferences.addons:
        addon_utils.disable(MODULE, default_set=True)
    purged = [m for m in sys.modules if m == MODULE or m.startswith(MODULE + ".")]
    for name in purged:
        del sys.modules[name]
    # Disabling removed the extension's wheels; Blender re-extracts them before enabling (seconds
    # for torch). Time that apart, so `enable_s` is our import + register alone.
    t = time.perf_counter()
    addon_utils.extensions_refresh(addon_modules_pending=[MODULE], handle_error=raise_error)
    record_property("wheel_sync_s", round(time.perf_counter() - t, 3))
    t = time.perf_counter()
    mod = addon_utils.enable(MODULE, default_set=True, refresh_handled=True, handle_error=raise_error)
    enable_s = time.perf_counter() - t
    record_property("enable_s", round(enable_s, 3))
    assert mod is not None, "re-enable returned no module"
    assert enable_s < ENABLE_LIMIT_S, f"enabling took {enable_s:.3f} s (limit {ENABLE_LIMIT_S} s)"
    assert hasattr(bpy.types.Scene, "speech_gestures"), "Scene.speech_gestures missing after re-enable"
    assert registered_class_names() == installed.registered_classes, "re-enable registered a different set of classes"
    assert "torch" not in sys.modules, "re-enabling imported torch"
    if installed.wheels:
        assert (site / "torch").is_dir(), "wheels not restored on re-enable"
    classes = our_classes()
    addon_utils.disable(MODULE, default_set=True)
    left = leftovers(installed.types_before, classes)
    assert not left, f"left after second disable: {left}"

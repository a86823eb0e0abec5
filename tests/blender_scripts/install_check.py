"""Install the extension zip into a throw-away Blender user folder, enable, disable; check each step.

Run by tests/blender_harness.py as ``<bpy venv python> install_check.py ZIP`` with
``BLENDER_USER_RESOURCES`` set to an empty folder in the environment (this script refuses to run
without it: it must never install into a real user's Blender). It prints one line
``SPEECH_GESTURES_RESULT {json}`` with what it measured and found, and exits 1 if a check failed.

Checks:
- ``package_install_files(..., enable_on_install=True)`` installs and enables
  ``bl_ext.user_default.speech_gestures``; wheels listed in the manifest land on ``sys.path``;
- enabling does not import torch (torch is importable in the test venvs, so this can fail);
- ``Scene.speech_gestures`` exists with its defaults and clamps to its limits; preferences exist;
- disabling leaves nothing of ours on ``bpy.types``, ``bpy.ops`` or ``Scene``;
- a cold re-enable (modules purged) registers again, and times the enable alone.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from check_common import EXT_REPO, MODULE, emit_result, exit_after, raise_error, require_empty_user_folder

# Loose bound for a shared CI machine; the real number is reported (target: well under 1 s).
ENABLE_LIMIT_S = 5.0


def main(zip_path: str) -> int:
    user = require_empty_user_folder("install_check")

    result: dict = {"zip": zip_path, "user_resources": user}
    failures: list[str] = []

    def check(ok: bool, what: str) -> None:
        if not ok:
            failures.append(what)

    t = time.perf_counter()
    # Imported here, not at the top: bpy reads BLENDER_USER_RESOURCES when it is first imported,
    # and addon_utils lives on the path that importing bpy sets up.
    import bpy
    import addon_utils

    result["import_bpy_s"] = round(time.perf_counter() - t, 3)
    result["blender_version"] = bpy.app.version_string

    types_before = set(dir(bpy.types))
    modules_before = set(sys.modules)

    # 1. Install + enable.
    t = time.perf_counter()
    ret = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo=EXT_REPO, enable_on_install=True,
    )
    result["install_s"] = round(time.perf_counter() - t, 3)
    result["install_ret"] = sorted(ret)
    check(ret == {"FINISHED"}, f"package_install_files returned {ret}")
    check(MODULE in bpy.context.preferences.addons, f"{MODULE} is not enabled after install")
    check(addon_utils.check(MODULE)[1], f"{MODULE} is not loaded after install")

    new_modules = set(sys.modules) - modules_before
    result["torch_imported"] = "torch" in sys.modules
    check("torch" not in sys.modules, "enabling the extension imported torch")
    result["heavy_modules_imported"] = sorted(
        m for m in ("torch", "safetensors", "soundfile", "soxr", "librosa", "gensim", "smplx")
        if m in new_modules
    )
    check(not result["heavy_modules_imported"], f"enabling imported {result['heavy_modules_imported']}")

    # User models belong in the extension's own user folder, inside this throw-away user folder.
    import importlib
    models_dir = importlib.import_module(MODULE + ".operators.preferences").user_models_dir()
    result["user_models_dir"] = models_dir
    check(models_dir.startswith(str(Path(user).resolve())) and Path(models_dir).name == "models"
          and "speech_gestures" in models_dir, f"unexpected user models folder {models_dir!r}")

    # Wheels: Blender extracts them into one site-packages that it puts on sys.path.
    site = Path(user) / "extensions" / ".local" / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    result["wheel_site_packages"] = sorted(p.name for p in site.iterdir()) if site.is_dir() else []
    result["torch_installed_by_wheels"] = (site / "torch").is_dir()
    if site.is_dir():
        check(str(site) in sys.path, f"{site} holds wheels but is not on sys.path")

    if result["torch_installed_by_wheels"]:
        engine_imports(site, check, result)

    # PropertyGroups and AddonPreferences do not show up in dir(bpy.types) (operators, panels and
    # menus do), so the extension's classes are found through its modules and asked directly.
    classes = our_classes(bpy)
    result["registered_classes"] = sorted(c.__name__ for c in classes if c.is_registered)
    result["new_bpy_types"] = sorted(set(dir(bpy.types)) - types_before)
    for name in ("SpeechGesturesSceneSettings", "SpeechGesturesPreferences"):
        check(name in result["registered_classes"], f"{name} not registered")
    check_settings(bpy, check, result)

    # 2. Disable (unregister) and look for leftovers.
    addon_utils.disable(MODULE, default_set=True)
    check(MODULE not in bpy.context.preferences.addons, f"{MODULE} still enabled after disable")
    result["wheels_kept_after_disable"] = (site / "torch").is_dir()
    result["leftovers_after_disable"] = leftovers(bpy, types_before, classes)
    check(not result["leftovers_after_disable"], f"left after disable: {result['leftovers_after_disable']}")

    # 3. Cold enable: forget our modules so the timing covers import + register, as at start-up.
    purged = [m for m in sys.modules if m == MODULE or m.startswith(MODULE + ".")]
    for name in purged:
        del sys.modules[name]
    result["purged_modules"] = len(purged)
    # Disabling removed the extension's wheels; Blender re-extracts them before enabling (seconds
    # for torch). Time that apart, so `enable_s` is our import + register alone.
    t = time.perf_counter()
    addon_utils.extensions_refresh(addon_modules_pending=[MODULE], handle_error=raise_error)
    result["wheel_sync_s"] = round(time.perf_counter() - t, 3)
    t = time.perf_counter()
    mod = addon_utils.enable(MODULE, default_set=True, refresh_handled=True, handle_error=raise_error)
    result["enable_s"] = round(time.perf_counter() - t, 3)
    check(mod is not None, "re-enable returned no module")
    check(result["enable_s"] < ENABLE_LIMIT_S, f"enabling took {result['enable_s']} s (limit {ENABLE_LIMIT_S} s)")
    check(hasattr(bpy.types.Scene, "speech_gestures"), "Scene.speech_gestures missing after re-enable")
    classes = our_classes(bpy)
    check(sorted(c.__name__ for c in classes if c.is_registered) == result["registered_classes"],
          "re-enable registered a different set of classes")
    check("torch" not in sys.modules, "re-enabling imported torch")
    if result["torch_installed_by_wheels"]:
        check((site / "torch").is_dir(), "wheels not restored on re-enable")

    addon_utils.disable(MODULE, default_set=True)
    result["leftovers_after_second_disable"] = leftovers(bpy, types_before, classes)
    check(not result["leftovers_after_second_disable"],
          f"left after second disable: {result['leftovers_after_second_disable']}")

    result["failures"] = failures
    emit_result(result)
    if failures:
        sys.stderr.write("install_check failed:\n  " + "\n  ".join(failures) + "\n")
        return 1
    return 0


def check_settings(bpy, check, result: dict) -> None:
    """Scene settings exist with their defaults, clamp to their limits; preferences are reachable."""
    check(hasattr(bpy.types.Scene, "speech_gestures"), "bpy.types.Scene.speech_gestures missing")
    if not hasattr(bpy.types.Scene, "speech_gestures"):
        return
    s = bpy.context.scene.speech_gestures
    defaults = {"strip": s.strip, "transcript": s.transcript, "candidates": s.candidates,
                "top_k": s.top_k, "temperature": round(s.temperature, 6), "seed": s.seed}
    result["scene_defaults"] = defaults
    check(defaults == {"strip": "", "transcript": "", "candidates": 4, "top_k": 10,
                       "temperature": 1.0, "seed": 0}, f"unexpected defaults {defaults}")
    s.candidates, s.top_k, s.temperature, s.seed = 100, 1000, 0.0, -3
    clamped = (s.candidates, s.top_k, round(s.temperature, 6), s.seed)
    result["scene_clamped"] = clamped
    check(clamped == (32, 1000, 0.05, 0), f"limits not applied: {clamped}")  # sampling_settings.LIMITS; 1000 is inside top_k 0-1024
    prefs = bpy.context.preferences.addons[MODULE].preferences if MODULE in bpy.context.preferences.addons else None
    check(prefs is not None and hasattr(prefs, "engine_python"), "add-on preferences missing")


def engine_imports(site: Path, check, result: dict) -> None:
    """With bundled wheels, the engine's imports must resolve from them in a child process.

    That is how the engine runs by default: Blender's Python with the wheels' folder first on its path
    (first, so that a torch in the test venv cannot stand in for a missing or broken bundled one).
    """
    import subprocess

    code = (
        "import sys, json; sys.path.insert(0, sys.argv[1]);"
        "import torch, safetensors.torch, soundfile, soxr, numpy;"
        "torch.zeros(2, 3).sum().item();"
        "print(json.dumps({m.__name__: m.__file__ for m in (torch, safetensors, soundfile, soxr, numpy)}))"
    )
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code, str(site)], capture_output=True, text=True)
    result["engine_import_s"] = round(time.perf_counter() - t, 3)
    if proc.returncode != 0:
        check(False, f"engine imports from the bundled wheels failed: {proc.stderr[-2000:]}")
        return
    files = json.loads(proc.stdout.strip().splitlines()[-1])
    result["engine_import_files"] = files
    for name in ("torch", "safetensors", "soundfile", "soxr"):
        check(files[name].startswith(str(site)), f"{name} came from {files[name]}, not the bundled wheels")


def our_classes(bpy) -> list[type]:
    """Every Blender class (bpy_struct subclass) defined in the extension's loaded modules."""
    found = {}
    for name, mod in list(sys.modules.items()):
        if mod is None or not (name == MODULE or name.startswith(MODULE + ".")):
            continue
        for obj in vars(mod).values():
            if (isinstance(obj, type) and issubclass(obj, bpy.types.bpy_struct)
                    and obj.__module__.startswith(MODULE)):
                found[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return list(found.values())


def leftovers(bpy, types_before: set[str], classes: list[type]) -> list[str]:
    """Anything of ours still registered: classes, new bpy.types, our idnames, operators, Scene property."""
    found = [f"registered:{c.__name__}" for c in classes if c.is_registered]
    found += sorted(set(dir(bpy.types)) - types_before)
    found += [n for n in dir(bpy.types) if "speech_gestures" in n.lower() and n not in found]
    if hasattr(bpy.types.Scene, "speech_gestures"):
        found.append("Scene.speech_gestures")
    found += [f"bpy.ops.speech_gestures.{op}" for op in dir(bpy.ops.speech_gestures)]
    return found


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.stderr.write(f"usage: {sys.argv[0]} ZIP\n")
        sys.exit(2)
    exit_after(lambda: main(str(Path(sys.argv[1]).resolve())))

"""Validate and build the Speech Gestures extension zip with Blender's own extension builder.

Usage (from the repository root; any Python that has the ``bpy`` wheel installed):

    .venv/bin/python scripts/build_extension.py                 # light zip: pure Python, every platform
    .venv/bin/python scripts/build_extension.py --with-wheels   # full zip: + torch CPU etc., linux-x64 only

The builder is ``bpy/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py`` from the bpy wheel, the
same code that runs behind ``blender --command extension build``; it is run with the interpreter
given by ``--python`` (default: this one), with Blender's list of valid tags.

Light build: the committed ``blender_manifest.toml`` is built straight from the repository root.
The engine then runs with the Python named in the preferences (or, under the bpy module,
``sys.executable``), which must have torch.

Full build (``--with-wheels``): ``pip download --only-binary=:all: --no-deps`` fetches the engine's
wheels for CPython 3.11 / manylinux x86_64 into ``./wheels`` (gitignored; kept between builds), the
package files are copied into ``build/stage``, and a generated manifest with ``wheels = [...]`` and
``platforms = ["linux-x64"]`` is written there. The committed manifest is never edited.

Prints one JSON line (``--json``) or a short summary; exits non-zero with the builder's output on error.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

log = logging.getLogger("build_extension")

REPO = Path(__file__).resolve().parents[1]
MANIFEST = "blender_manifest.toml"

# The engine's runtime wheels, pinned to what the development venv runs (requirements.txt).
# numpy is not listed: Blender bundles numpy 1.x and a second copy would shadow it.
# torch's own dependencies follow it; setuptools (a torch requirement used only to compile C++
# extensions) is left out, Blender's Python ships one.
ENGINE_WHEELS = (
    "torch==2.13.0+cpu",
    "filelock==4.5.1",
    "typing_extensions==4.16.0",
    "sympy==1.14.0",
    "mpmath==1.3.0",
    "networkx==3.6.1",
    "Jinja2==3.1.6",
    "MarkupSafe==3.0.4",
    "fsspec==2026.9.0",
    "safetensors==0.4.5",
    "soundfile==0.12.1",
    # soundfile loads libsndfile through cffi, which Blender does not bundle.
    "cffi==2.1.1",
    "pycparser==3.12",
    "soxr==1.2.0",
    # Forced alignment and speech recognition; the wheel carries its en-us model and dictionary.
    # Its one dependency, sounddevice, is left out: only its live-microphone helper imports it.
    "pocketsphinx==5.1.1",
)

# Blender's own Python is CPython 3.11 on Linux x86_64 with glibc >= 2.28 (Blender 4.2 .. 5.0).
WHEEL_PYTHON = "3.11"
WHEEL_ABI = "cp311"
WHEEL_PLATFORMS = (
    "manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64",
)
BLENDER_PLATFORM = "linux-x64"

# Copied into the staging folder: everything but what can never ship. The manifest's own
# `paths_exclude_pattern` then decides the exact contents, as it does for the light build.
_STAGE_SKIP_TOP = {"build", "dist", "wheels", "runs", "out", "tests", "scripts"}


class BuildError(RuntimeError):
    """The builder or pip failed; the message carries their output."""


def find_blender_ext(python: str) -> tuple[Path, Path]:
    """Locate ``blender_ext.py`` and Blender's ``tags.py`` in the bpy wheel of ``python``.

    Asks the interpreter where bpy lives without importing it (importing bpy starts Blender).
    """
    code = (
        "import importlib.util, sys;"
        "s = importlib.util.find_spec('bpy');"
        "sys.stdout.write(s.submodule_search_locations[0] if s else '')"
    )
    out = subprocess.run([python, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    if not out:
        raise BuildError(f"{python} has no 'bpy' module; install the bpy wheel or pass --python")
    candidates = sorted(Path(out).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not candidates:
        raise BuildError(f"no addons_core/bl_pkg/cli/blender_ext.py under {out}")
    builder = candidates[-1]
    tags = builder.parents[3] / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    return builder, tags


def run_builder(python: str, builder: Path, tags: Path, args: list[str]) -> str:
    """Run ``blender_ext.py <args>`` with Blender's valid tags; return its output or raise BuildError."""
    sub, rest = args[0], args[1:]
    cmd = [python, str(builder), sub]
    if tags.is_file():
        cmd.append(f"--valid-tags={tags}")
    cmd += rest
    log.info("running %s", " ".join(cmd))
    proc = subprocess.run(cmd, capture_output=True, text=True)
    output = (proc.stdout + proc.stderr).strip()
    # The builder exits 1 on any error (checked with 4.2 and 5.0); FATAL_ERROR is its error prefix.
    if proc.returncode != 0 or "FATAL_ERROR" in output:
        raise BuildError(f"blender_ext {sub} failed (exit {proc.returncode}):\n{output}")
    return output


def download_wheels(python: str, dest: Path, pip_args: list[str] = ()) -> list[Path]:
    """``pip download`` the engine wheels for Blender's Python into ``dest``; return their paths.

    Wheels already in ``dest`` are reused (pip skips files it has). ``torch==...+cpu`` is not on
    PyPI: where pip's configuration does not already find it, pass
    ``--pip-arg=--extra-index-url=https://download.pytorch.org/whl/cpu``.
    """
    dest.mkdir(parents=True, exist_ok=True)
    cmd = [
        python, "-m", "pip", "download", "--only-binary=:all:", "--no-deps",
        "--python-version", WHEEL_PYTHON, "--implementation", "cp", "--abi", WHEEL_ABI,
        "--dest", str(dest), "--disable-pip-version-check", "--quiet",
    ]
    for plat in WHEEL_PLATFORMS:
        cmd += ["--platform", plat]
    cmd += list(pip_args) + list(ENGINE_WHEELS)
    log.info("downloading %d wheels into %s", len(ENGINE_WHEELS), dest)
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"pip download failed (exit {proc.returncode}):\n{proc.stdout}{proc.stderr}")
    wheels = []
    for req in ENGINE_WHEELS:
        name = req.split("==")[0].lower().replace("-", "_")
        version = req.split("==")[1]
        # Wheel file names are normalised: lower case (mostly), `_` for `-`.
        found = [w for w in dest.glob("*.whl")
                 if w.name.lower().startswith(f"{name}-{version.lower()}-")]
        if len(found) != 1:
            raise BuildError(f"expected one wheel for {req} in {dest}, found {[w.name for w in found]}")
        wheels.append(found[0])
    return wheels


def _stage_ignore(root: Path):
    def ignore(directory: str, names: list[str]) -> set[str]:
        skip = {n for n in names if n.startswith(".") or n == "__pycache__" or n.endswith((".pyc", ".egg-info"))}
        if Path(directory) == root:
            skip |= _STAGE_SKIP_TOP & set(names)
        return skip
    return ignore


def stage_with_wheels(source: Path, stage: Path, wheels: list[Path]) -> Path:
    """Copy the package into ``stage`` with its wheels and a generated manifest that lists them."""
    if stage.exists():
        shutil.rmtree(stage)
    shutil.copytree(source, stage, ignore=_stage_ignore(source))
    (stage / "wheels").mkdir()
    rel = []
    for w in wheels:
        target = stage / "wheels" / w.name
        try:
            os.link(w, target)  # the torch wheel is ~190 MB: a hard link costs nothing
        except OSError:
            shutil.copy2(w, target)
        rel.append(f"./wheels/{w.name}")

    text = (source / MANIFEST).read_text(encoding="utf-8")
    committed = tomllib.loads(text)
    for key in ("wheels", "platforms"):
        if key in committed:
            raise BuildError(f"{MANIFEST} already sets '{key}'; the wheels build writes it itself, remove it")
    # Top-level keys must precede the first [table], so the generated keys go in front.
    header = "\n".join([
        f"# GENERATED by scripts/build_extension.py --with-wheels from {MANIFEST}; do not edit.",
        f'platforms = ["{BLENDER_PLATFORM}"]',
        "wheels = [",
        *[f'  "{r}",' for r in rel],
        "]",
        "",
    ])
    generated = header + "\n" + text
    parsed = tomllib.loads(generated)  # fail here, not in the builder, if the result is not TOML
    assert parsed["wheels"] == rel
    (stage / MANIFEST).write_text(generated, encoding="utf-8")
    return stage


def build(
    *,
    with_wheels: bool = False,
    output_dir: Path | None = None,
    python: str | None = None,
    wheels_dir: Path | None = None,
    stage_dir: Path | None = None,
    pip_args: list[str] = (),
) -> dict:
    """Validate and build the zip; return a summary dict (zip path, size, timings, builder output)."""
    python = python or sys.executable
    output_dir = (output_dir or REPO / "dist").resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    builder, tags = find_blender_ext(python)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()

    if with_wheels:
        t = time.perf_counter()
        wheels = download_wheels(python, (wheels_dir or REPO / "wheels").resolve(), pip_args)
        timings["download_s"] = time.perf_counter() - t
        t = time.perf_counter()
        source = stage_with_wheels(REPO, (stage_dir or REPO / "build" / "stage").resolve(), wheels)
        timings["stage_s"] = time.perf_counter() - t
        zip_path = output_dir / f"speech_gestures-{_version()}-{BLENDER_PLATFORM.replace('-', '_')}.zip"
    else:
        wheels = []
        source = REPO
        zip_path = output_dir / f"speech_gestures-{_version()}.zip"

    t = time.perf_counter()
    validate_out = run_builder(python, builder, tags, ["validate", str(source)])
    timings["validate_s"] = time.perf_counter() - t
    t = time.perf_counter()
    build_out = run_builder(python, builder, tags, [
        "build", "--source-dir", str(source), "--output-filepath", str(zip_path),
    ])
    timings["build_s"] = time.perf_counter() - t
    t = time.perf_counter()
    validate_zip_out = run_builder(python, builder, tags, ["validate", str(zip_path)])
    timings["validate_zip_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t0

    return {
        "zip": str(zip_path),
        "size_bytes": zip_path.stat().st_size,
        "with_wheels": with_wheels,
        "wheels": [w.name for w in wheels],
        "builder": str(builder),
        "timings": {k: round(v, 3) for k, v in timings.items()},
        "validate": validate_out,
        "build": build_out,
        "validate_zip": validate_zip_out,
    }


EXTENSION_REPO = "user_default"
EXTENSION_MODULE = f"bl_ext.{EXTENSION_REPO}.speech_gestures"


def install_extension(zip_path: str | Path) -> str:
    """Install and enable the zip in the running Blender (``bpy`` module); return the module name.

    Call it in a process whose ``BLENDER_USER_RESOURCES`` named a throw-away folder *before* bpy
    was first imported (bpy reads it then): the extension, its wheels and the preferences go there,
    never into a real user's Blender. Raises BuildError when Blender does not install or enable it.
    """
    user = os.environ.get("BLENDER_USER_RESOURCES", "")
    if not user:
        raise BuildError("BLENDER_USER_RESOURCES is not set; refusing to install into the real user folder")
    import bpy  # only here: importing bpy starts Blender

    try:
        ret = bpy.ops.extensions.package_install_files(
            filepath=str(Path(zip_path).resolve()), repo=EXTENSION_REPO, enable_on_install=True)
    except RuntimeError as err:
        raise BuildError(f"installing {zip_path} failed: {err}") from err
    if ret != {"FINISHED"} or EXTENSION_MODULE not in bpy.context.preferences.addons:
        raise BuildError(f"installing {zip_path} returned {ret}; {EXTENSION_MODULE} is not enabled")
    return EXTENSION_MODULE


def _version() -> str:
    return tomllib.loads((REPO / MANIFEST).read_text(encoding="utf-8"))["version"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--with-wheels", action="store_true",
                        help="bundle torch (CPU) and the engine's other wheels (linux-x64 zip, ~200 MB)")
    parser.add_argument("--output-dir", type=Path, default=None, help="where the zip goes (default: dist/)")
    parser.add_argument("--python", default=None,
                        help="interpreter with the bpy wheel that runs Blender's builder (default: this one)")
    parser.add_argument("--wheels-dir", type=Path, default=None, help="wheel download cache (default: wheels/)")
    parser.add_argument("--stage-dir", type=Path, default=None,
                        help="staging folder of the wheels build (default: build/stage; it is wiped)")
    parser.add_argument("--pip-arg", action="append", default=[], dest="pip_args",
                        help="extra argument for `pip download`, repeatable "
                             "(e.g. --pip-arg=--extra-index-url=https://download.pytorch.org/whl/cpu)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.json else logging.INFO, format="%(message)s")
    try:
        summary = build(with_wheels=args.with_wheels, output_dir=args.output_dir, python=args.python,
                        wheels_dir=args.wheels_dir, stage_dir=args.stage_dir, pip_args=args.pip_args)
    except (BuildError, subprocess.CalledProcessError) as err:
        sys.stderr.write(f"build_extension: {err}\n")
        return 1
    if args.json:
        sys.stdout.write(json.dumps(summary) + "\n")
    else:
        sys.stdout.write(
            f"{summary['zip']} ({summary['size_bytes'] / 1e6:.1f} MB, {len(summary['wheels'])} wheels) "
            f"in {summary['timings']['total_s']:.1f} s\n"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

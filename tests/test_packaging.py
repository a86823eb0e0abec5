"""Tier 3, packaging: Blender's own builder validates and builds the extension; it installs cleanly.

The light zip (pure Python) is built once per session; its install, enable and disable in a clean
user folder is tests/blender/test_install.py, part of the Blender suite of each version. The full zip
(torch CPU and the other engine wheels bundled) runs that same file in a child process per Blender
version, with the full zip installed instead; it is marked ``slow``: its build takes seconds, but
each install extracts ~200 MB of wheels.
"""

from __future__ import annotations

import importlib.util
import logging
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from blender_harness import BLENDER_TESTS, REPO, blender_params, build_extension_zip, run_blender_tests

log = logging.getLogger(__name__)

REQUIRED = ("__init__.py", "blender_manifest.toml", "core/", "models/", "operators/", "panels/")
# Nothing of these may ship: development files, caches, virtual environments, downloaded wheels.
FORBIDDEN_PARTS = {"tests", ".venv", ".venv-bpy42", ".git", "__pycache__", "scripts", "docs", ".ci", "build",
                   "dist", "runs", "out"}
FORBIDDEN_TOP_FILES = {"pyproject.toml", "requirements.txt", "requirements-dev.txt", ".gitignore"}


def _load_build_script():
    spec = importlib.util.spec_from_file_location("build_extension", REPO / "scripts" / "build_extension.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _zip_problems(names: list[str], *, wheels_allowed: bool) -> list[str]:
    problems = [f"missing {r}" for r in REQUIRED
                if not any(n == r or (r.endswith("/") and n.startswith(r)) for n in names)]
    for n in names:
        parts = n.rstrip("/").split("/")
        if FORBIDDEN_PARTS & set(parts) or parts[0].startswith(".venv"):
            problems.append(f"forbidden path {n}")
        elif n in FORBIDDEN_TOP_FILES or n.endswith((".pyc", ".egg-info")) or ".egg-info/" in n:
            problems.append(f"forbidden file {n}")
        elif parts[0] == "wheels" and not wheels_allowed:
            problems.append(f"wheel in the light zip: {n}")
    return problems


def test_committed_manifest_is_the_light_one() -> None:
    """The committed manifest has no generated keys; the wheels build writes them into a copy."""
    manifest = tomllib.loads((REPO / "blender_manifest.toml").read_text(encoding="utf-8"))
    assert manifest["id"] == "speech_gestures"
    assert manifest["type"] == "add-on"
    assert manifest["blender_version_min"] == "4.2.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert "wheels" not in manifest and "platforms" not in manifest
    assert "files" in manifest["permissions"]


@pytest.mark.slow
def test_light_build_validates_and_ships_only_the_package(extension_build: dict) -> None:
    assert "Success" in extension_build["validate"], extension_build["validate"]
    assert "Success" in extension_build["validate_zip"], extension_build["validate_zip"]
    assert extension_build["wheels"] == []
    with zipfile.ZipFile(extension_build["zip"]) as zf:
        names = zf.namelist()
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode("utf-8"))
    assert _zip_problems(names, wheels_allowed=False) == []
    assert "wheels" not in manifest
    # A light zip is the source plus the bundled default model: not a model zoo or a venv by mistake.
    model = REPO / "models" / "pretrained" / "default"
    assert {f"models/pretrained/default/{n}" for n in ("rqvae.safetensors", "prior.safetensors", "vocab.json")} <= set(names)
    assert not [n for n in names if n.endswith(".train.safetensors")], "optimizer state is not shipped"
    presets = sorted(p.relative_to(REPO).as_posix() for p in (REPO / "core" / "rig" / "bone_map_presets").glob("*.json"))
    assert len(presets) >= 7 and set(presets) <= set(names), "the bone map presets ship"
    model_bytes = sum(f.stat().st_size for f in model.iterdir())
    assert extension_build["size_bytes"] < model_bytes + 2_000_000
    log.info("light build: %.3f MB, timings %s", extension_build["size_bytes"] / 1e6, extension_build["timings"])


@pytest.mark.parametrize("python", blender_params())
def test_validate_with_each_blender_builder(python: Path) -> None:
    """The manifest passes the validator of every supported Blender, not only the newest."""
    build = _load_build_script()
    builder, tags = build.find_blender_ext(str(python))
    out = build.run_builder(str(python), builder, tags, ["validate", str(REPO)])
    assert "Success" in out


@pytest.mark.slow
def test_wheels_stage_lists_wheels_and_leaves_manifest_alone(tmp_path: Path) -> None:
    """The staged manifest of a wheels build lists the wheels and validates; the committed one is unchanged.

    Uses two tiny stand-in wheels, so this runs in a fraction of a second (the real wheels: see below).
    """
    build = _load_build_script()
    before = (REPO / "blender_manifest.toml").read_bytes()
    wheels = []
    for name in ("alpha-1.0-py3-none-any.whl", "beta_pkg-2.0-cp311-cp311-manylinux_2_28_x86_64.whl"):
        with zipfile.ZipFile(tmp_path / name, "w") as zf:
            zf.writestr("placeholder.txt", name)
        wheels.append(tmp_path / name)

    stage = build.stage_with_wheels(REPO, tmp_path / "stage", wheels)

    assert (REPO / "blender_manifest.toml").read_bytes() == before
    staged = tomllib.loads((stage / "blender_manifest.toml").read_text(encoding="utf-8"))
    assert staged["wheels"] == [f"./wheels/{w.name}" for w in wheels]
    assert staged["platforms"] == ["linux-x64"]
    assert not (stage / "tests").exists() and not (stage / ".venv").exists() and not (stage / ".git").exists()
    builder, tags = build.find_blender_ext(sys.executable)
    build.run_builder(sys.executable, builder, tags, [
        "build", "--source-dir", str(stage), "--output-filepath", str(tmp_path / "out.zip"),
    ])
    with zipfile.ZipFile(tmp_path / "out.zip") as zf:
        names = zf.namelist()
    assert _zip_problems(names, wheels_allowed=True) == []
    assert {f"wheels/{w.name}" for w in wheels} <= set(names)


def test_build_reports_builder_errors(tmp_path: Path) -> None:
    """A manifest the validator rejects makes the build fail with the validator's message."""
    build = _load_build_script()
    (tmp_path / "__init__.py").write_text("")
    text = (REPO / "blender_manifest.toml").read_text(encoding="utf-8")
    (tmp_path / "blender_manifest.toml").write_text(text.replace('version = "0.1.0"', 'version = "zero"'))
    builder, tags = build.find_blender_ext(sys.executable)
    with pytest.raises(build.BuildError, match="version"):
        build.run_builder(sys.executable, builder, tags, ["validate", str(tmp_path)])


@pytest.mark.blender
@pytest.mark.slow
@pytest.mark.parametrize("python", blender_params())
def test_install_full_zip_with_wheels(python: Path, extension_build_full: dict, tmp_path: Path) -> None:
    """The zip with bundled wheels installs them on sys.path; the engine imports torch from them.

    tests/blender/test_install.py in a child Blender with the full zip: every one of its tests must
    pass, the wheel tests included (they skip only for a zip without wheels).
    """
    assert any(w.startswith("torch-") for w in extension_build_full["wheels"])
    assert any(w.startswith("pocketsphinx-5.1.1-") for w in extension_build_full["wheels"])  # alignment, recognition
    with zipfile.ZipFile(extension_build_full["zip"]) as zf:
        assert _zip_problems(zf.namelist(), wheels_allowed=True) == []
    tests = run_blender_tests(python, str(BLENDER_TESTS / "test_install.py"), report=tmp_path / "junit.xml",
                              env={"SG_EXTENSION_ZIP": extension_build_full["zip"]}, timeout=600)
    not_passed = {name: t for name, t in tests.items() if t["outcome"] != "passed"}
    assert not not_passed, "\n\n".join(f"{name} {t['outcome']}:\n{t['message']}" for name, t in not_passed.items())
    for name in ("test_install_enables_the_extension", "test_enabling_imports_no_heavy_module",
                 "test_wheels_extracted_onto_sys_path", "test_engine_imports_from_bundled_wheels",
                 "test_disable_leaves_nothing_registered", "test_cold_enable_registers_again"):
        assert name in tests, sorted(tests)
    log.info("%s full zip: install+enable %s s, engine import %s s, cold enable %s s", python,
             tests["test_install_enables_the_extension"].get("install_s"),
             tests["test_engine_imports_from_bundled_wheels"].get("engine_import_s"),
             tests["test_cold_enable_registers_again"].get("enable_s"))


@pytest.mark.slow
def test_build_script_cli_light(tmp_path: Path) -> None:
    """The script's command line works as documented and writes where it is told."""
    summary = build_extension_zip(tmp_path)
    assert Path(summary["zip"]).parent == tmp_path
    assert Path(summary["zip"]).name == "speech_gestures-0.1.0.zip"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "build_extension.py"),
                           "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "--with-wheels" in proc.stdout

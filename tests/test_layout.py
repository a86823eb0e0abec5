"""Layering rules of docs/design.md, "Layers", checked on the real package."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_core_and_models_never_import_bpy():
    offenders = [str(p.relative_to(ROOT)) for d in ("core", "models") for p in (ROOT / d).rglob("*.py")
                 if {"bpy", "bpy_extras", "mathutils"} & _imports(p)]
    assert offenders == []


def test_blender_side_never_imports_torch():
    offenders = [str(p.relative_to(ROOT)) for d in ("operators", "panels") for p in (ROOT / d).rglob("*.py")
                 if {"torch", "safetensors", "gensim", "librosa"} & _imports(p)]
    offenders += ["__init__.py"] if {"torch", "bpy"} & _imports(ROOT / "__init__.py") else []
    assert offenders == []


def test_package_imports_without_bpy_and_light_modules_without_torch():
    # A fresh interpreter where bpy cannot be imported at all.
    code = (
        "import sys; sys.modules['bpy'] = None\n"
        "import speech_gestures, speech_gestures.core, speech_gestures.models\n"
        "import speech_gestures.core.engine.client, speech_gestures.core.speech.transcript, speech_gestures.core.motion.clip\n"
        "import speech_gestures.core.motion.rotations, speech_gestures.core.speech.audio, speech_gestures.core.motion.windows\n"
        "assert 'torch' not in sys.modules, 'a light module imported torch'\n"
        "import speech_gestures.models.rqvae, speech_gestures.core.generation.generator, speech_gestures.core.cli\n"
        "print('ok')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_no_pickle_in_model_loading():
    for path in (ROOT / "models").rglob("*.py"):
        text = path.read_text()
        assert "torch.load(" not in text and "pickle" not in _imports(path), path


def test_console_script_and_module_entry_point():
    for cmd in ([sys.executable, "-m", "speech_gestures", "--help"],
                [str(Path(sys.executable).parent / "speech-gestures"), "--help"]):
        r = subprocess.run(cmd, capture_output=True, text=True, cwd="/")
        assert r.returncode == 0 and "generate" in r.stdout and "train-vae" in r.stdout, r.stderr


# Which top-level parts of the package each layer may import (docs/design.md, "Layers": operators/ and
# panels/ -> core/ -> models/; the package-root leaf modules such as errors.py are for everyone).
_FORBIDDEN_LAYERS = {
    "models": {"core", "operators", "panels"},
    "core": {"operators", "panels"},
    "operators": {"panels"},
}


def _package_imports(path: Path, where: Path | None = None) -> set[str]:
    """The in-package modules ``path`` imports, as dotted names relative to the package root.

    ``where``: the file's place in the package (default: its path under the repository root)."""
    parts = list((where or path.relative_to(ROOT)).with_suffix("").parts)
    package = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0:
                if node.module and node.module.split(".")[0] == "speech_gestures":
                    found.add(node.module.partition(".")[2])
                continue
            base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
            if node.level - 1 > len(package):
                raise AssertionError(f"{path}: relative import above the package root")
            target = ".".join(base + ([node.module] if node.module else []))
            found.add(target)
            if not node.module:  # from . import a, b
                found |= {".".join(base + [a.name]) for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name.partition(".")[2] for a in node.names if a.name.split(".")[0] == "speech_gestures"}
    return found


def test_layers_point_one_way():
    offenders = []
    for layer, forbidden in _FORBIDDEN_LAYERS.items():
        for path in sorted((ROOT / layer).rglob("*.py")):
            for target in _package_imports(path):
                if target.split(".")[0] in forbidden:
                    offenders.append(f"{path.relative_to(ROOT)} imports {target}")
    assert offenders == []


def test_the_layering_check_sees_upward_imports(tmp_path):
    # The rule above must catch a relative import that climbs a layer, and pass a sibling one.
    fake = tmp_path / "probe.py"
    fake.write_text("from ..core.speech.audio import load_audio\nfrom .config import PriorConfig\nfrom ..errors import InputError\n"
                    "from . import blocks\n")
    assert _package_imports(fake, Path("models/probe.py")) == {"core.speech.audio", "models.config", "errors", "models",
                                                               "models.blocks"}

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
    paths = sorted((ROOT / "models").rglob("*.py"))
    assert paths, ROOT / "models"  # the check below would pass on nothing
    for path in paths:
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


# ---------------------------------------------------------------- the import graph of the whole package

_PACKAGE_DIRS = ("core", "models", "operators", "panels")


def _package_modules() -> dict[str, Path]:
    """Every module of the package by dotted name relative to the root ('' the root's __init__)."""
    paths = list(ROOT.glob("*.py")) + [p for d in _PACKAGE_DIRS for p in (ROOT / d).rglob("*.py")]
    out = {}
    for path in paths:
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _import_edges(path: Path, modules: dict[str, Path], where: Path | None = None) -> set[str]:
    """The package modules ``path`` imports anywhere in it (module level and inside functions).

    ``from P import a`` is an edge to the module P.a when there is one, else to P (``a`` is a name
    in P); ``from P.m import a`` is an edge to P.m. The implicit import of a parent package's
    __init__ is left out: the packages' __init__ files here only register, they import no sibling."""
    parts = list((where or path.relative_to(ROOT)).with_suffix("").parts)
    package = parts[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level == 0:
                if not node.module or node.module.split(".")[0] != "speech_gestures":
                    continue
                base = node.module.split(".")[1:]
            else:
                base = package[: len(package) - (node.level - 1)] + (node.module.split(".") if node.module else [])
            for alias in node.names:
                sub = ".".join(base + [alias.name])
                found.add(sub if sub in modules else ".".join(base))
        elif isinstance(node, ast.Import):
            found |= {a.name.partition(".")[2] for a in node.names if a.name.split(".")[0] == "speech_gestures"}
    return found & set(modules)


def _import_graph() -> dict[str, set[str]]:
    modules = _package_modules()
    return {name: _import_edges(path, modules) - {name} for name, path in modules.items()}


def _find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` as [a, b, ..., a], or None when it has none (depth-first)."""
    done: set[str] = set()
    for start in sorted(graph):
        if start in done:
            continue
        path = [start]
        stack = [iter(sorted(graph[start]))]
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:  # every import of path[-1] explored: no circle through it
                stack.pop()
                done.add(path.pop())
            elif nxt in path:
                return path[path.index(nxt):] + [nxt]
            elif nxt not in done:
                path.append(nxt)
                stack.append(iter(sorted(graph.get(nxt, ()))))
    return None


def test_no_import_circles():
    cycle = _find_cycle(_import_graph())
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_the_cycle_check_finds_a_circle_through_a_function_level_import(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "a.py").write_text("from . import b\n")
    (tmp_path / "pkg" / "b.py").write_text("def f():\n    from .a import g\n")
    modules = {"pkg.a": tmp_path / "pkg" / "a.py", "pkg.b": tmp_path / "pkg" / "b.py"}
    graph = {n: _import_edges(p, modules, Path(*n.split(".")).with_suffix(".py")) for n, p in modules.items()}
    assert graph == {"pkg.a": {"pkg.b"}, "pkg.b": {"pkg.a"}}
    assert _find_cycle(graph) == ["pkg.a", "pkg.b", "pkg.a"]
    assert _find_cycle({"pkg.a": {"pkg.b"}, "pkg.b": set()}) is None


def _subpackages(graph: dict[str, set[str]], layer: str) -> set[str]:
    """The sub-packages of a layer (``operators.rig``), from the modules found in them."""
    return {".".join(n.split(".")[:2]) for n in graph if n.startswith(layer + ".") and n.count(".") >= 2}


def _leaf_rule_breaks(graph: dict[str, set[str]]) -> list[str]:
    """Imports of a parent-level module of a layer by one of its sub-packages' modules where that
    parent-level module imports a sub-package of the layer (is no shared leaf)."""
    offenders = []
    for layer in _PACKAGE_DIRS:
        subs = _subpackages(graph, layer)
        parent_level = {n for n in graph if n.startswith(layer + ".") and n.count(".") == 1 and n not in subs}
        for name in sorted(graph):
            if not any(name.startswith(s + ".") for s in subs):
                continue
            for target in sorted(graph[name] & parent_level):
                used = sorted(t for t in graph[target] if any(t == s or t.startswith(s + ".") for s in subs))
                if used:
                    offenders.append(f"{name} imports {target}, which imports {', '.join(used)}")
    return offenders


def test_subpackages_import_only_shared_leaves_of_their_layer():
    # A module of operators/rig/ may import operators/errors_text.py (imports no sub-package of operators),
    # never operators/export.py (imports operators/rig/target.py): that is how circles between a layer's parts start.
    assert _leaf_rule_breaks(_import_graph()) == []


def test_the_leaf_rule_sees_a_parent_level_module_that_is_no_leaf():
    graph = {"operators.rig.a": {"operators.export", "operators.errors_text"},
             "operators.export": {"operators.rig.b"}, "operators.errors_text": {"errors"},
             "operators.rig.b": set(), "errors": set()}
    assert _leaf_rule_breaks(graph) == ["operators.rig.a imports operators.export, which imports operators.rig.b"]


# Which other parts of core a group of core may not import (docs/design.md, "Folders by stage"). A
# parent-level module of core (output_files.py, progress.py) is no group: the shared-leaf rule covers those.
_CORE_GROUP_RULES = {
    "core.speech": None,  # None: no other group of core at all
    "core.motion": None,
    "core.generation": {"core.training", "core.evaluation", "core.engine", "core.cli"},
}
def test_core_groups_import_what_they_may():
    graph = _import_graph()
    groups = _subpackages(graph, "core") | {"core.cli"}
    offenders = []
    for group, forbidden in _CORE_GROUP_RULES.items():
        for name in sorted(n for n in graph if n.startswith(group + ".")):
            for target in sorted(graph[name]):
                other = next((g for g in groups if target == g or target.startswith(g + ".")), group)
                if other != group and (forbidden is None or other in forbidden):
                    offenders.append(f"{name} imports {target}")
    assert offenders == []


def test_every_core_and_models_module_has_its_own_test_file():
    """Tests mirror the layout (docs/development.md): core/<group>/<name>.py is tested in
    tests/<group>/test_<name>.py, a module at core/'s top level in tests/, one of models/ in
    tests/models/ (operators/ and panels/ are tested in real Blender, tests/blender/)."""
    missing = []
    for folder in ("core", "models"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.name == "__init__.py":
                continue
            rel = path.relative_to(ROOT)
            group = rel.parent.parts[1:] if folder == "core" else rel.parent.parts
            test = ROOT.joinpath("tests", *group, f"test_{path.stem}.py")
            if not test.is_file():
                missing.append(f"{rel} (no {test.relative_to(ROOT)})")
    assert missing == []

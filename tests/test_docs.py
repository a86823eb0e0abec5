"""Every reference in the docs and the code points into the repository, at something that exists.

A clone has only the repository: a path, link or design-note reference that points outside it, or
at a file that has moved, leaves a reader with nothing. Checked on the real tree, as text:

- repository paths named anywhere in code, comments, docstrings and documents (``core/...``,
  ``docs/...``, ``tests/...``, ``scripts/...``, ...) exist;
- relative Markdown links exist, and so do their ``#anchors``;
- a cited section, ``docs/design.md, "<Heading>"`` (or a Markdown link followed by ``, "<Heading>"``),
  is a heading of that document;
- nothing names the design notes outside the repository or documents that do not exist;
- ``../shared`` (the real recordings beside the repository) is named only by tests, which read
  them, and by docs/development.md, which says so.
"""

from __future__ import annotations

import ast
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
THIS = Path(__file__).resolve().relative_to(ROOT).as_posix()

TEXT_SUFFIXES = {".py", ".md", ".sh", ".toml", ".ini", ".cfg", ".txt"}
# Not the project's own text: environments, build and run outputs, caches (any dot folder too).
SKIP_DIRS = {"dist", "out", "runs", "build", "__pycache__", "node_modules"}

# Top-level folders of the repository; a path under one of them must exist. The look-behind keeps
# out paths inside other paths (".../bpy/<ver>/scripts/addons_core/..." is Blender's, not ours).
PATH_RE = re.compile(r"(?<![\w/.\-<>{}$~])((?:core|docs|tests|scripts|models|operators|panels|examples)/[\w./\-]*)")
LINK_RE = re.compile(r"\]\(([^)\s]+)\)")
SECTION_RE = re.compile(r"(\]\()?([\w./\-]+\.md)\)?,\s*\"([^\"\n]+)\"")
# Phrases that cite documents no clone has: the owner's private design notes and the task texts
# the code was first written from. Point to docs/*.md instead.
DANGLING_RES = {
    "DESIGN.md outside the repository": re.compile(r"(?<![\w/])DESIGN\.md"),
    "a contract that is not in the repository": re.compile(r"contract \"|the contract's"),
    "a brief that is not in the repository": re.compile(r"\bthe brief\b"),
}
SHARED = "../shared"
# Who may name ../shared: tests read the real recordings there; one document says so.
SHARED_ALLOWED_DOCS = {"docs/development.md": "../shared/data"}


def _text_files() -> dict[str, str]:
    """{repository-relative posix path: text} of the project's own text files."""
    files = {}
    for folder, dirs, names in os.walk(ROOT):
        dirs[:] = [d for d in dirs if not d.startswith(".") and d not in SKIP_DIRS and not d.endswith(".egg-info")]
        for name in names:
            path = Path(folder) / name
            if path.suffix in TEXT_SUFFIXES and not path.is_symlink():
                files[path.relative_to(ROOT).as_posix()] = path.read_text(errors="replace")
    return files


FILES = _text_files()


def _prose(name: str, text: str) -> str:
    """What a reader reads, with its lines where they are: a Python file's comments, docstrings and
    code, its other strings blanked (they are data, e.g. a test's made-up path); any other file whole."""
    if not name.endswith(".py"):
        return text
    tree = ast.parse(text)
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and node.body and isinstance(node.body[0], ast.Expr)
                  and isinstance(node.body[0].value, ast.Constant) and isinstance(node.body[0].value.value, str)}
    lines = [line.encode() for line in text.splitlines(keepends=True)]  # ast offsets are UTF-8 bytes
    for node in ast.walk(tree):
        if isinstance(node, (ast.Constant, ast.JoinedStr)) and id(node) not in docstrings and (
                isinstance(node, ast.JoinedStr) or isinstance(node.value, str)):
            for row in range(node.lineno - 1, node.end_lineno):
                line = lines[row]
                start = node.col_offset if row == node.lineno - 1 else 0
                end = node.end_col_offset if row == node.end_lineno - 1 else len(line.rstrip(b"\r\n"))
                lines[row] = line[:start] + b" " * (end - start) + line[end:]
    return b"".join(lines).decode(errors="replace")


PROSE = {name: _prose(name, text) for name, text in FILES.items()}


def _exists(path: str) -> bool:
    """Whether a named path exists; ``models/checkpoint.model_id`` (module ``models/checkpoint.py``,
    attribute ``model_id``) counts when the module does."""
    path = path.rstrip(".")
    module, dot, _ = path.rpartition(".")
    return (ROOT / path).exists() or bool(dot and "/" in module and (ROOT / f"{module}.py").is_file())


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _headings(md: Path) -> set[str]:
    return {line.lstrip("#").strip() for line in md.read_text().splitlines() if re.match(r"#{1,6} ", line)}


def _line(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def test_the_scan_sees_the_tree():
    # The checks below mean nothing if the walk misses the package or the documents.
    assert {"README.md", "docs/design.md", "core/engine/protocol.py", "tests/test_layout.py", THIS} <= FILES.keys()


def test_named_repository_paths_exist():
    missing = []
    for name, prose in PROSE.items():
        for m in PATH_RE.finditer(prose):
            if not _exists(m.group(1)):
                missing.append(f"{name}:{_line(prose, m.start())}: {m.group(1).rstrip('.')}")
    assert missing == [], "\n".join(missing)


def test_relative_markdown_links_and_anchors_exist():
    broken = []
    for name, text in FILES.items():
        if not name.endswith(".md"):
            continue
        for m in LINK_RE.finditer(text):
            target = m.group(1)
            if re.match(r"[a-z]+:", target):  # https:, mailto:
                continue
            file, _, anchor = target.partition("#")
            path = (ROOT / name).parent / file if file else ROOT / name
            if not path.exists():
                broken.append(f"{name}:{_line(text, m.start())}: {target}")
            elif anchor and path.suffix == ".md" and anchor not in {_slug(h) for h in _headings(path)}:
                broken.append(f"{name}:{_line(text, m.start())}: no heading for #{anchor}")
    assert broken == [], "\n".join(broken)


def test_cited_sections_are_headings():
    unknown = []
    for name, prose in PROSE.items():
        for m in SECTION_RE.finditer(prose):
            link, doc, heading = m.groups()
            path = ((ROOT / name).parent if link else ROOT) / doc
            if path.is_file() and not heading.startswith("<") and heading not in _headings(path):  # <...>: a placeholder
                unknown.append(f"{name}:{_line(prose, m.start())}: {doc} has no heading {heading!r}")
    assert unknown == [], "\n".join(unknown)


def test_no_reference_to_documents_outside_the_repository():
    found = []
    for name, text in FILES.items():
        if name == THIS:
            continue
        for what, pattern in DANGLING_RES.items():
            found += [f"{name}:{_line(text, m.start())}: {what}" for m in pattern.finditer(text)]
    assert found == [], "\n".join(found)


def test_only_tests_name_the_shared_folder():
    found = []
    for name, text in FILES.items():
        if name.startswith("tests/"):
            continue
        allowed = SHARED_ALLOWED_DOCS.get(name)
        for m in re.finditer(re.escape(SHARED) + r"[\w./\-]*", text):
            if not (allowed and m.group(0).startswith(allowed)):
                found.append(f"{name}:{_line(text, m.start())}: {m.group(0)}")
    assert found == [], "\n".join(found)


def test_the_checks_catch_what_they_are_for():
    # Each pattern must fire on a dangling reference and stay quiet on a good one.
    assert PATH_RE.findall("see core/speech/audio.py and bpy/5.0/scripts/addons_core/x.py") == ["core/speech/audio.py"]
    assert SECTION_RE.search('(docs/design.md, "Layers")').groups() == (None, "docs/design.md", "Layers")
    assert "Layers" in _headings(ROOT / "docs" / "design.md")
    assert _exists("models/checkpoint.model_id") and not _exists("core/engine_request.check_speaker")
    assert _prose("x.py", 'x = "core/made_up.py"  # see scripts/test.sh\n') == 'x = ' + ' ' * len('"core/made_up.py"') + '  # see scripts/test.sh\n'
    assert DANGLING_RES["DESIGN.md outside the repository"].search("see " + "DESIGN" + ".md section 1")
    assert not DANGLING_RES["DESIGN.md outside the repository"].search("see docs/design.md")
    assert _slug("Does it listen? (evaluate-listening)") == "does-it-listen-evaluate-listening"

#!/usr/bin/env bash
# Set up the project's Python environments from nothing (idempotent):
#   .venv        Python 3.11 + torch CPU + the engine's dependencies + bpy 5.0.1 + pytest
#   .venv-bpy42  Blender 4.2 as a Python module + pytest, for the oldest-supported-Blender tests (tests/blender)
# A stamp file holds the hash of the requirements, so a second run with nothing changed is instant.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3

stamp() { cat requirements.txt requirements-dev.txt requirements-bpy42.txt pyproject.toml | sha1sum | cut -c1-40; }
want=$(stamp)
if [ -f .venv/.setup-stamp ] && [ "$(cat .venv/.setup-stamp)" = "$want" ] && [ -x .venv-bpy42/bin/python ]; then
  exit 0
fi

[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/pip install -q -r requirements-dev.txt
.venv/bin/pip install -q --no-deps -e .

[ -x .venv-bpy42/bin/python ] || "$PY" -m venv .venv-bpy42
.venv-bpy42/bin/pip install -q -r requirements-bpy42.txt
.venv-bpy42/bin/pip install -q --no-deps -e .

echo "$want" > .venv/.setup-stamp

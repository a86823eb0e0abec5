#!/usr/bin/env bash
# Set up (idempotent) and run every test: plain pytest, real Blender 5.0.1 and 4.2, packaging.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/python -m pytest -q -rs "$@"

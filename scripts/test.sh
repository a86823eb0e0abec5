#!/usr/bin/env bash
# Set up (idempotent) and run every test: plain pytest and packaging in .venv, then the real-Blender
# suite (tests/blender) inside each Blender: .venv (bpy 5.0.1) and .venv-bpy42 (bpy 4.2).
# Extra arguments go to every pytest run (e.g. -x, -k reroll, -m "not slow").
# Exits non-zero when any run fails.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
status=0
# One tiny trained model for all runs (tests/support/common.py), trained by the first that needs it.
export SG_TEST_TINY_MODEL="$tmp/tiny_model"
run() {  # run a pytest command; "no tests collected" (5, e.g. after -k) is not a failure
  local rc=0
  "$@" || rc=$?
  if [ "$rc" -ne 0 ] && [ "$rc" -ne 5 ]; then status=1; fi
}

echo "== tier 1 and packaging (.venv)"
run .venv/bin/python -m pytest -q -rs "$@"

# The Blender suites install one light zip, built once.
if ! .venv/bin/python scripts/build_extension.py --output-dir "$tmp/zip" >"$tmp/build.log" 2>&1; then
  cat "$tmp/build.log"; echo "building the extension zip failed"; exit 1
fi
export SG_EXTENSION_ZIP=$(ls "$tmp"/zip/*.zip)

for spec in .venv:5.0 .venv-bpy42:4.2; do
  venv=${spec%%:*} version=${spec##*:}
  echo "== real Blender $version ($venv)"
  if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import importlib.util as u, sys; sys.exit(not (u.find_spec('bpy') and u.find_spec('pytest')))"; then
    echo "SKIPPED: Blender $version tests: no bpy + pytest venv at $venv (bash scripts/setup.sh creates it)"
    continue
  fi
  run env SG_EXPECT_BLENDER="$version" "$venv/bin/python" -m pytest -q -rs tests/blender "$@"
done
exit $status

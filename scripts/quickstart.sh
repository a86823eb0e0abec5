#!/usr/bin/env bash
# Set up (idempotent), then run the main job on the bundled defaults: the bundled model generates
# takes for the bundled example speech, from the command line and in Blender (demo .blend, FBX, preview).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/speech-gestures generate --audio examples/example_speech.wav \
  --transcript examples/example_speech.TextGrid --candidates 3 --seed 0 --out out/example
.venv/bin/python scripts/demo.py --out out/demo

"""Make tests/fixtures/speech_strips_42.blend: sound strips readable by Blender 4.2 (run with bpy 4.5).

Why: the PyPI ``bpy`` 4.2 wheel is built without Audaspace, so it cannot create sound strips
(``new_sound`` fails), but it reads them from a file. bpy 5.0 writes files 4.2 cannot open; 4.5 LTS
writes files 4.2 reads. So this script runs once under bpy 4.5 and the small .blend is committed:

    python3 -m venv /tmp/venv45 && /tmp/venv45/bin/pip install "bpy==4.5.*" "numpy<2"
    /tmp/venv45/bin/python scripts/make_blend_fixture.py

Scenes "fps24" and "fps25" each hold a sound strip "Speech" of examples/example_speech.wav (path
relative to the .blend: tests copy the wav beside it) starting late (frame 37) and trimmed at both ends.
"""

import shutil
import tempfile
from pathlib import Path

import bpy

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "tests" / "fixtures" / "speech_strips_42.blend"

bpy.ops.wm.read_factory_settings(use_empty=True)
work = Path(tempfile.mkdtemp())
wav = work / "example_speech.wav"
shutil.copy(ROOT / "examples" / "example_speech.wav", wav)
first = bpy.context.scene
for i, fps in enumerate((24, 25)):
    scene = first if i == 0 else bpy.data.scenes.new("tmp")
    scene.name = f"fps{fps}"
    scene.render.fps, scene.render.fps_base = fps, 1.0
    ed = scene.sequence_editor_create()
    strips = ed.strips if hasattr(ed, "strips") else ed.sequences
    strip = strips.new_sound("Speech", str(wav), 1, 37)
    strip.frame_offset_start = 12
    strip.frame_offset_end = 30
    scene.frame_start, scene.frame_end = strip.frame_final_start, strip.frame_final_end - 1
blend = work / OUT.name
bpy.ops.wm.save_as_mainfile(filepath=str(blend), compress=True, relative_remap=True)
for s in bpy.data.sounds:
    s.filepath = "//example_speech.wav"
bpy.ops.wm.save_as_mainfile(filepath=str(blend), compress=True)
OUT.parent.mkdir(parents=True, exist_ok=True)
shutil.copy(blend, OUT)
print("wrote", OUT, OUT.stat().st_size, "bytes")

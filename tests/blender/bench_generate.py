"""Benchmark (not collected as a test: run by ``scripts/bench_blender_generate.py``): Generate in
real Blender, the installed extension and its warm engine, on a 25 s strip, 2 takes, at the default
settings and with beat search 8, interleaved; prints each median and their ratio (issue 18: the
default within 2x of its time with beat search off).

The strip is the first 25 s of held-out BEAT2 speech (2_scott_0_2_2) when ../shared/data is there,
else the example speech repeated to 25 s; no transcript, so the first (untimed) run recognises the
words once and every timed run reads them from the cache, as an animator's second Generate does.
Blender 4.2's PyPI build cannot make a sound strip (no Audaspace): there it times the test fixture's
strip instead (the example speech, 17.6 s), and says so.
"""

from __future__ import annotations

import statistics
import time
import wave
from pathlib import Path

import bpy
import numpy as np

from blender_support import FIXTURE, REPO, WAV, run_op, strip_collection

SECONDS = 25.0
ROUNDS = 3
SHARED_WAV = REPO.parent / "shared" / "data" / "beat2" / "2_scott_0_2_2.wav"


def _read_wav(path: Path) -> tuple[np.ndarray, int]:
    """(int16 mono samples, rate) of a 16-bit PCM wav."""
    with wave.open(str(path), "rb") as w:
        data = np.frombuffer(w.readframes(w.getnframes()), np.int16).reshape(-1, w.getnchannels())
        return data[:, 0].copy(), w.getframerate()


def _strip_audio(folder: Path) -> Path:
    samples, rate = _read_wav(SHARED_WAV if SHARED_WAV.is_file() else WAV)
    n = int(SECONDS * rate)
    samples = np.resize(samples, n)  # cut, or repeat a shorter recording, to 25 s
    out = folder / "speech25.wav"
    with wave.open(str(out), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(samples.tobytes())
    return out


def test_bench_generate(ext, tmp_path: Path) -> None:
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 25, 1.0
    try:
        strip = strip_collection(scene).new_sound("speech", str(_strip_audio(tmp_path)), 1, 1)
    except RuntimeError:  # no Audaspace (the PyPI Blender 4.2): the fixture's strip
        scene, strip = FIXTURE.open(25, tmp_path)
    seconds = strip.frame_final_duration / 25.0
    assert bpy.ops.speech_gestures.add_armature(name="SMPLX") == {"FINISHED"}
    settings = scene.speech_gestures

    def generate(beat: int) -> float:
        settings.beat_choices = beat
        t = time.perf_counter()
        ret, out = run_op(bpy.ops.speech_gestures.generate, candidates=2, seed=0)
        elapsed = time.perf_counter() - t
        assert ret == {"FINISHED"}, out
        return elapsed

    first = generate(1)  # starts the engine, loads the model, recognises the words
    times: dict[int, list[float]] = {1: [], 8: []}
    for _ in range(ROUNDS):
        for beat in (1, 8):
            times[beat].append(generate(beat))
    default, searched = (statistics.median(times[b]) for b in (1, 8))
    print(f"\nGenerate in Blender {bpy.app.version_string}, {seconds:.1f} s strip, 2 takes "
          f"(first run with engine start and recognition {first:.2f} s):")
    print(f"  default (beat search 1): {default:.3f} s  (runs {', '.join(f'{t:.3f}' for t in times[1])})")
    print(f"  beat search 8:           {searched:.3f} s  (runs {', '.join(f'{t:.3f}' for t in times[8])})")
    print(f"  beat search 8 / default: {searched / default:.2f}x")

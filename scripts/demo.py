"""End-to-end demo: build the extension, install it in a throw-away Blender, generate, save, export, render.

Usage (from the repository root, with the ``bpy`` module's venv):

    .venv/bin/python scripts/demo.py [--out out/demo] [--model DIR]

Steps, each timed:
 1. build the light extension zip with Blender's builder (``scripts/build_extension.py``);
 2. install + enable it in an empty temporary Blender user folder (deleted at the end);
 3. a 25 fps scene: ``examples/example_speech.wav`` as the sound strip "Speech" from frame 1, its
    TextGrid in a Text datablock, an SMPL-X armature with the mannequin (``speech_gestures.add_armature``);
 4. ``speech_gestures.generate`` with 3 candidates (the bundled default model, or ``--model``);
 5. save ``<out>/demo.blend``; export take 1 as ``<out>/take1.fbx``;
 6. render a preview strip with Workbench: ``--frames`` frames spread over the clip, tiled side by
    side into ``<out>/preview.png``.

The engine runs in this interpreter (``sys.executable``), which must have torch: the ``.venv``.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import build_extension  # scripts/ is this script's folder, hence on sys.path

log = logging.getLogger("demo")

REPO = Path(__file__).resolve().parents[1]
EXAMPLE_WAV = REPO / "examples" / "example_speech.wav"
EXAMPLE_TEXTGRID = REPO / "examples" / "example_speech.TextGrid"
DEFAULT_MODEL = REPO / "models" / "pretrained" / "default"
FPS = 25
STRIP = "Speech"


class Timer:
    """Collects ``name -> seconds`` for the summary."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}

    def __call__(self, name: str):
        timer = self

        class _Step:
            def __enter__(self):
                self.t = time.perf_counter()
                log.info("%s ...", name)

            def __exit__(self, *exc):
                timer.times[name] = round(time.perf_counter() - self.t, 2)
                if exc[0] is None:
                    log.info("%s: %.2f s", name, timer.times[name])

        return _Step()


def make_scene(bpy, ext) -> tuple:
    """Empty the startup scene and set it up: 25 fps, the speech strip, the transcript, the armature."""
    scene = bpy.context.scene
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    strip = ext.operators.sequencer.top_level_strips(scene).new_sound(STRIP, str(EXAMPLE_WAV), 1, 1)
    scene.frame_start, scene.frame_end = strip.frame_final_start, strip.frame_final_end - 1
    text = bpy.data.texts.new(EXAMPLE_TEXTGRID.name)
    text.from_string(EXAMPLE_TEXTGRID.read_text(encoding="utf-8"))
    settings = scene.speech_gestures
    settings.strip, settings.transcript = strip.name, text.name
    ret = bpy.ops.speech_gestures.add_armature()
    if "FINISHED" not in ret or bpy.context.active_object is None:
        raise RuntimeError(f"add_armature returned {ret}")
    arm = ext.operators.export.resolve_armature(bpy.context.active_object)
    return scene, strip, arm


def preview_frames(ext, arm, count: int) -> list[int]:
    """``count`` frames spread evenly over the take assigned to ``arm``."""
    first, last = ext.operators.export.take_frame_range(arm.animation_data.action)
    return sorted({int(round(f)) for f in np.linspace(first, last, count)})


def _world_bounds(bpy, objects, scene, frames: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) world corners of the evaluated meshes over ``frames``: the camera must fit every pose."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for f in frames:
        scene.frame_set(f)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for obj in objects:
            ev = obj.evaluated_get(depsgraph)
            mesh = ev.to_mesh()
            co = np.empty(3 * len(mesh.vertices), np.float64)
            mesh.vertices.foreach_get("co", co)
            ev.to_mesh_clear()
            mat = np.array(ev.matrix_world, dtype=np.float64)
            world = co.reshape(-1, 3) @ mat[:3, :3].T + mat[:3, 3]
            lo, hi = np.minimum(lo, world.min(0)), np.maximum(hi, world.max(0))
    return lo, hi


def render_preview(bpy, scene, arm, out: Path, frames: list[int], size: tuple[int, int]) -> Path:
    """Render ``frames`` with Workbench at ``size`` (w, h) and tile them left to right into ``out``."""
    meshes = [c for c in arm.children if c.type == "MESH"]
    lo, hi = _world_bounds(bpy, meshes, scene, frames)
    centre, extent = (lo + hi) / 2, hi - lo
    w, h = size

    cam_data = bpy.data.cameras.new("Preview")
    cam_data.type = "ORTHO"
    # Ortho scale spans the longer image side; the character is tall, the image portrait.
    cam_data.ortho_scale = 1.15 * max(extent[2], extent[0] * h / w) * max(1.0, w / h)
    cam = bpy.data.objects.new("Preview Camera", cam_data)
    scene.collection.objects.link(cam)
    # The SMPL-X rig faces -Y in Blender; a camera rotated +90 deg about X looks along +Y at it.
    cam.location = (centre[0], lo[1] - 3.0, centre[2])
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)
    scene.camera = cam

    render = scene.render
    render.engine = "BLENDER_WORKBENCH"
    render.resolution_x, render.resolution_y, render.resolution_percentage = w, h, 100
    render.image_settings.file_format = "PNG"
    render.image_settings.color_mode = "RGBA"
    render.film_transparent = False
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = "SINGLE"
    shading.single_color = (0.8, 0.55, 0.35)
    shading.show_cavity = True
    world = scene.world or bpy.data.worlds.new("World")
    scene.world = world
    world.color = (0.9, 0.92, 0.95)

    tiles = []
    tmp = Path(tempfile.mkdtemp(prefix="sg_demo_frames_"))
    try:
        for f in frames:
            scene.frame_set(f)
            render.filepath = str(tmp / f"frame_{f:04d}.png")
            bpy.ops.render.render(write_still=True)
            img = bpy.data.images.load(render.filepath)
            px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
            img.pixels.foreach_get(px)
            tiles.append(px.reshape(img.size[1], img.size[0], 4))  # rows bottom-up, as Blender stores them
            bpy.data.images.remove(img)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    gap = 4
    strip = np.ones((h, len(tiles) * (w + gap) - gap, 4), np.float32)
    for i, tile in enumerate(tiles):
        strip[:, i * (w + gap): i * (w + gap) + w] = tile
    image = bpy.data.images.new("Preview Strip", strip.shape[1], strip.shape[0], alpha=True)
    image.pixels.foreach_set(strip.reshape(-1))
    image.filepath_raw = str(out)
    image.file_format = "PNG"
    image.save()
    bpy.data.images.remove(image)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "out" / "demo", help="output folder (default out/demo)")
    parser.add_argument("--model", type=Path, default=None,
                        help=f"model folder (default: the bundled {DEFAULT_MODEL.relative_to(REPO)})")
    parser.add_argument("--candidates", type=int, default=3, help="takes to generate (default 3)")
    parser.add_argument("--frames", type=int, default=6, help="frames in the preview strip (default 6)")
    parser.add_argument("--size", default="240x320", help="size of one preview frame, WxH (default 240x320)")
    parser.add_argument("--keep-user-folder", action="store_true",
                        help="keep the temporary Blender user folder (its path is printed)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    model = args.model or DEFAULT_MODEL
    if not (model / "prior.json").is_file():
        sys.stderr.write(f"demo: no trained model in {model}. The bundled default is not there yet: train one "
                         "(scripts/train_default.sh) or pass --model DIR (a folder written by "
                         "'speech-gestures train-prior').\n")
        return 2
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        sys.stderr.write(f"demo: --size must look like 240x320, not {args.size!r}\n")
        return 2
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    timer = Timer()
    t_all = time.perf_counter()

    with timer("build zip"):
        summary = build_extension.build(output_dir=out / "dist")
    user = Path(tempfile.mkdtemp(prefix="sg_demo_user_"))
    # Before the first `import bpy`: Blender reads its user folder once, at start-up.
    os.environ["BLENDER_USER_RESOURCES"] = str(user)
    try:
        with timer("start Blender"):
            import bpy
        with timer("install + enable"):
            module = build_extension.install_extension(summary["zip"])
        import importlib

        ext = importlib.import_module(module)
        importlib.import_module(module + ".operators.sequencer")
        importlib.import_module(module + ".operators.export")
        prefs = bpy.context.preferences.addons[module].preferences
        if args.model is not None:
            prefs.model_dir = str(model.resolve())

        with timer("scene + armature"):
            scene, strip, arm = make_scene(bpy, ext)
            scene.speech_gestures.candidates = args.candidates
            scene.speech_gestures.seed = 0
        with timer(f"generate {args.candidates} takes"):
            ret = bpy.ops.speech_gestures.generate()
            if "FINISHED" not in ret:
                raise RuntimeError(f"generate returned {ret}")
        takes = sorted((a for a in bpy.data.actions if a.get("speech_gestures") is not None),
                       key=lambda a: int(a["speech_gestures"]["candidate"]))
        with timer("save .blend"):
            blend = out / "demo.blend"
            bpy.ops.wm.save_as_mainfile(filepath=str(blend))
        with timer("export take 1 (FBX)"):
            fbx = out / "take1.fbx"
            bpy.context.view_layer.objects.active = arm
            ret = bpy.ops.speech_gestures.export(filepath=str(fbx), format="FBX")
            if "FINISHED" not in ret:
                raise RuntimeError(f"export returned {ret}")
        frames = preview_frames(ext, arm, args.frames)
        with timer(f"render preview ({len(frames)} frames)"):
            preview = render_preview(bpy, scene, arm, out / "preview.png", frames, (w, h))
        ext.operators.engine.jobs.stop_all()
    finally:
        if args.keep_user_folder:
            log.info("Blender user folder kept: %s", user)
        else:
            shutil.rmtree(user, ignore_errors=True)

    timer.times["total"] = round(time.perf_counter() - t_all, 2)
    result = {
        "zip": summary["zip"], "blend": str(blend), "fbx": str(fbx), "preview": str(preview),
        "preview_frames": frames, "takes": [a.name for a in takes], "armature": arm.name,
        "strip": {"name": strip.name, "frames": [strip.frame_final_start, strip.frame_final_end]},
        "model": str(model), "blender": bpy.app.version_string, "timings_s": timer.times,
    }
    print(f"\nSpeech Gestures demo (Blender {result['blender']}, model {model}):")
    for key in ("zip", "blend", "fbx", "preview"):
        print(f"  {key:8s} {result[key]}")
    print(f"  takes    {', '.join(result['takes'])}")
    print("  timings  " + ", ".join(f"{k} {v:.1f} s" for k, v in timer.times.items()))
    print("DEMO_RESULT " + json.dumps(result))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    # bpy's atexit teardown can be slow or noisy; everything is written and printed already.
    os._exit(code)

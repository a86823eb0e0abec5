"""What tier 1 (tests/conftest.py) and tier 2 (tests/blender/conftest.py) share: where the real
recordings are and how the tests' tiny model is trained. Plain Python: no torch, no bpy."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[2]
SHARED_DATA = REPO.parent / "shared" / "data"

# A tiny model: real training on the BEAT2 clip with tiny sizes, 3 epochs per stage (seconds).
TINY_VAE = ["--set", "hidden=32,32,32", "--set", "attn_blocks=1", "--set", "res_blocks=1"]
TINY_PRIOR = ["--set", "width=64", "--set", "temporal_layers=2", "--set", "depth_layers=1",
              "--set", "tcn_blocks=2", "--set", "tcn_channels=64"]


def tiny_model_commands(data: Path, folder: Path) -> list[list[str]]:
    """The two ``speech-gestures`` command lines that train the tiny model into ``folder``."""
    return [
        ["train-vae", "--data", str(data), "--out", str(folder), "--epochs", "3", "--quiet", *TINY_VAE],
        ["train-prior", "--data", str(data), "--model", str(folder), "--epochs", "3", "--quiet", *TINY_PRIOR],
    ]


def tiny_model(default: Path, train: Callable[[list[str]], None]) -> Path:
    """The tiny model's folder: ``SG_TEST_TINY_MODEL`` if set, else ``default``; trained there with
    ``train(argv)`` per command line unless a finished one is there already (scripts/test.sh sets
    one folder for all its runs, so the model is trained once)."""
    folder = Path(os.environ.get("SG_TEST_TINY_MODEL") or default)
    done = folder / ".trained"
    if done.is_file():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    if any(folder.iterdir()):
        raise RuntimeError(f"{folder} holds files but no finished tiny model ({done.name}): "
                           "empty it or set SG_TEST_TINY_MODEL to a new folder")
    for argv in tiny_model_commands(SHARED_DATA / "beat2", folder):
        train(argv)
    done.write_text("complete\n")
    return folder


# A tiny multi-speaker model: the tiny model's sizes and epochs on a BEAT2-layout corpus of the real
# clip under three speaker ids (tests/support/synthetic_beat2.py), so its prior has a trained speaker
# embedding row per speaker. Trained in seconds, once per session.
SPEAKER_TAKES = 3  # 16 s takes of 2_scott, 4_lawrence, 6_carla
SPEAKERS = ["2_scott", "4_lawrence", "6_carla"]


def speaker_model(default: Path, train: Callable[[list[str]], None], build: Callable[[Path], None]) -> Path:
    """The tiny multi-speaker model's folder (beside ``SG_TEST_TINY_MODEL`` when that is set, so
    scripts/test.sh trains it once too, else ``default``); ``build(data)`` writes the corpus
    (synthetic_beat2.build_corpus with SPEAKER_TAKES takes), ``train(argv)`` runs a command line."""
    shared = os.environ.get("SG_TEST_TINY_MODEL")
    folder = Path(shared).with_name(Path(shared).name + "_speakers") if shared else Path(default)
    done = folder / ".trained"
    if done.is_file():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    if any(p.name != "corpus" for p in folder.iterdir()):
        raise RuntimeError(f"{folder} holds files but no finished speaker model ({done.name}): empty it")
    data = folder / "corpus"
    if not data.is_dir():
        build(data)
    for argv in tiny_model_commands(data, folder):
        train(argv)
    done.write_text("complete\n")
    return folder


def long_speech(folder: Path, minutes: float, source: str = "2_scott_0_1_1") -> tuple[Path, Path]:
    """(wav, TextGrid) of ``minutes`` of real speech in ``folder``: the BEAT2 recording ``source``
    repeated end to end, its words shifted with it (for memory and cancel checks on long clips)."""
    import numpy as np
    import soundfile as sf

    from speech_gestures.core.speech.transcript import format_textgrid, load_transcript
    from speech_gestures.core.speech.words import Word

    wav_path, tg_path = folder / f"long_{minutes:g}min.wav", folder / f"long_{minutes:g}min.TextGrid"
    if wav_path.is_file() and tg_path.is_file():
        return wav_path, tg_path
    data, sr = sf.read(SHARED_DATA / "beat2" / f"{source}.wav", dtype="float32")
    words = load_transcript(SHARED_DATA / "beat2" / f"{source}.TextGrid")
    piece = len(data) / sr
    n = int(round(minutes * 60 * sr))
    reps = -(-n // len(data))
    folder.mkdir(parents=True, exist_ok=True)
    sf.write(wav_path, np.tile(data, reps)[:n], sr, subtype="PCM_16")
    tiled = [Word(w.text, w.start + r * piece, w.end + r * piece) for r in range(reps) for w in words
             if w.end + r * piece <= n / sr]
    tg_path.write_text(format_textgrid(tiled, n / sr), encoding="utf-8")
    return wav_path, tg_path

"""A BEAT2-layout corpus built from the one real BEAT2 take in ``../shared/data/beat2``.

The 64 s take is cut into segments (motion, audio and words cut at the same times); each synthetic
take is one segment under a BEAT2 name ``<speaker id>_<name>_0_<k>_<k>`` in ``smplxflame_30/``,
``wave16k/`` and ``textgrid/``, with a ``train_test_split.csv`` (id,type) beside them. Always built
in a temporary folder, never in the repository. Plain numpy + soundfile: tests and the memory
benchmark (scripts/bench_corpus_memory.py) share it.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import soundfile as sf

SPEAKERS = ((2, "scott"), (4, "lawrence"), (6, "carla"))
_INTERVAL = re.compile(r'xmin = ([\d.]+)\s*\n\s*xmax = ([\d.]+)\s*\n\s*text = "(.*)"')


def _words(textgrid: Path) -> list[tuple[float, float, str]]:
    """(start, end, text) of the word tier's non-empty intervals (the real file's first tier)."""
    text = textgrid.read_text()
    first = text.split("item [2]:")[0]
    return [(float(a), float(b), t) for a, b, t in _INTERVAL.findall(first) if t.strip()]


def write_textgrid(path: Path, words: list[tuple[float, float, str]], duration: float) -> None:
    """A Praat long-format TextGrid with one interval tier "words" (silence as empty intervals)."""
    cells, t = [], 0.0
    for a, b, w in words:
        if a > t:
            cells.append((t, a, ""))
        cells.append((a, b, w))
        t = b
    if t < duration:
        cells.append((t, duration, ""))
    lines = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "xmin = 0 ", f"xmax = {duration} ",
             "tiers? <exists> ", "size = 1 ", "item []: ", "    item [1]:", '        class = "IntervalTier" ',
             '        name = "words" ', "        xmin = 0 ", f"        xmax = {duration} ",
             f"        intervals: size = {len(cells)} "]
    for i, (a, b, w) in enumerate(cells, 1):
        lines += [f"        intervals [{i}]:", f"            xmin = {a} ", f"            xmax = {b} ",
                  f'            text = "{w}" ']
    path.write_text("\n".join(lines) + "\n")


def build_corpus(root: Path, source: Path, takes: int, seconds: float = 16.0,
                 split: dict[int, str] | None = None, speakers=SPEAKERS) -> list[str]:
    """Write ``takes`` synthetic takes into ``root`` (BEAT2 layout); returns their names.

    Take k is segment ``k mod (64 s / seconds)`` of the real take, spoken by ``speakers[k mod len]``.
    ``split`` maps take numbers to a split type (train / val / test / additional) for the split
    file; takes it does not name are train; None writes no split file.
    """
    root = Path(root)
    for sub in ("smplxflame_30", "wave16k", "textgrid"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    stem = "2_scott_0_1_1"
    motion = dict(np.load(source / f"{stem}.npz", allow_pickle=False))
    fps = float(motion["mocap_frame_rate"])
    wav, sr = sf.read(str(source / f"{stem}.wav"), dtype="int16")
    words = _words(source / f"{stem}.TextGrid")
    total = min(motion["poses"].shape[0] / fps, len(wav) / sr)
    segments = max(1, int(total // seconds))
    names = []
    for k in range(takes):
        seg = k % segments
        t0, t1 = seg * seconds, (seg + 1) * seconds
        sid, sname = speakers[k % len(speakers)]
        name = f"{sid}_{sname}_0_{k + 1}_{k + 1}"
        a, b = int(round(t0 * fps)), int(round(t1 * fps))
        part = {**motion, "poses": motion["poses"][a:b], "trans": motion["trans"][a:b],
                "expressions": motion["expressions"][a:b]}
        np.savez(root / "smplxflame_30" / f"{name}.npz", **part)
        sf.write(str(root / "wave16k" / f"{name}.wav"), wav[int(t0 * sr):int(t1 * sr)], sr, subtype="PCM_16")
        seg_words = [(max(s, t0) - t0, min(e, t1) - t0, w) for s, e, w in words if e > t0 and s < t1]
        write_textgrid(root / "textgrid" / f"{name}.TextGrid", seg_words, t1 - t0)
        names.append(name)
    if split is not None:
        with (root / "train_test_split.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["id", "type"])
            for k, name in enumerate(names):
                w.writerow([name, split.get(k, "train")])
    return names


if __name__ == "__main__":  # python tests/support/synthetic_beat2.py ROOT SOURCE TAKES (no split file)
    import sys

    build_corpus(Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3]), split=None)

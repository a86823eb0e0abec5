"""Loss curves as a PNG without a plotting library (numpy + zlib).

Training writes ``<part>_loss.png`` next to the CSV log; a small line chart is all that is needed,
so we rasterise it ourselves instead of adding matplotlib to the dependencies.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

COLOURS = [(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189)]


def _png_bytes(rgb: np.ndarray) -> bytes:
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))  # filter type 0 per row

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))


def plot_curves(path: str | Path, curves: dict[str, list[float]], width: int = 480, height: int = 300,
                log_y: bool = True) -> None:
    """Draw each named curve (values per epoch) in its own colour; y on a log scale by default.

    Legend colours are in ``COLOURS`` order of ``curves``; axes are drawn, labels are not (the CSV
    beside the image has the numbers).
    """
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    m = 20  # margin
    img[m:height - m, m] = 0
    img[height - m, m:width - m] = 0
    series = [np.asarray(v, dtype=np.float64) for v in curves.values() if len(v)]
    if series:
        allv = np.concatenate(series)
        allv = allv[np.isfinite(allv)]
        if log_y:
            allv = np.log10(np.maximum(allv, 1e-12))
        lo, hi = (float(allv.min()), float(allv.max())) if allv.size else (0.0, 1.0)
        hi = hi if hi > lo else lo + 1.0
        n_max = max(len(s) for s in series)
        for k, s in enumerate(series):
            vals = np.log10(np.maximum(s, 1e-12)) if log_y else s
            xs = m + 1 + (np.arange(len(s)) / max(1, n_max - 1)) * (width - 2 * m - 2)
            ys = height - m - 1 - (vals - lo) / (hi - lo) * (height - 2 * m - 2)
            # Draw segments by dense sampling: simple and good enough for a few thousand points.
            for i in range(max(1, len(s) - 1)):
                x0, y0 = xs[i], ys[i]
                x1, y1 = (xs[i + 1], ys[i + 1]) if len(s) > 1 else (x0, y0)
                steps = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
                for t in np.linspace(0.0, 1.0, steps + 1):
                    x, y = int(round(x0 + (x1 - x0) * t)), int(round(y0 + (y1 - y0) * t))
                    if np.isfinite(y) and 0 <= y < height - 1 and 0 <= x < width - 1:
                        img[y:y + 2, x:x + 2] = COLOURS[k % len(COLOURS)]
    Path(path).write_bytes(_png_bytes(img))

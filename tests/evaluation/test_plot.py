"""core/evaluation/plot.py: loss curves drawn into a PNG, read back pixel by pixel."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from speech_gestures.core.evaluation.plot import COLOURS, plot_curves


def _read_png(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 of an 8-bit RGB PNG with filter 0 rows, checking each chunk's CRC."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, {}
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        tag, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        assert struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])[0] == zlib.crc32(tag + body) & 0xFFFFFFFF
        chunks[tag] = chunks.get(tag, b"") + body
        pos += 12 + n
    w, h, depth, colour = struct.unpack(">IIBB", chunks[b"IHDR"][:10])
    assert (depth, colour) == (8, 2) and b"IEND" in chunks
    rows = np.frombuffer(zlib.decompress(chunks[b"IDAT"]), np.uint8).reshape(h, 1 + 3 * w)
    assert not rows[:, 0].any()  # filter type 0 on every row
    return rows[:, 1:].reshape(h, w, 3)


def _rows_of(img: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    """Per image column, the mean row of the pixels of ``colour`` (NaN where there are none)."""
    hit = (img == colour).all(-1)  # (H, W)
    ys = np.arange(img.shape[0])[:, None]
    with np.errstate(invalid="ignore"):
        return np.where(hit.any(0), (hit * ys).sum(0) / hit.sum(0), np.nan)


def test_curves_are_drawn_in_their_colours_on_a_log_scale(tmp_path: Path) -> None:
    path = tmp_path / "loss.png"
    plot_curves(path, {"train": [100.0, 10.0, 1.0], "val": [50.0, 50.0, 50.0]}, width=200, height=120)
    img = _read_png(path)
    assert img.shape == (120, 200, 3)
    assert (img[0, 0] == 255).all() and (img[20:100, 20] == 0).all()  # white, with the y axis at the margin
    train, val = _rows_of(img, COLOURS[0]), _rows_of(img, COLOURS[1])
    assert np.isfinite(train).sum() > 100 and np.isfinite(val).sum() > 100
    # 100 -> 10 -> 1 falls by equal steps on the log scale: the middle point halfway down.
    top, mid, bottom = train[22], train[100], train[177]
    assert top < 25 and bottom > 95 and abs(mid - (top + bottom) / 2) < 3
    # The flat curve at 50: log10(50) = 1.7 of the 0..2 decades, so 15 % of the way down.
    assert np.nanstd(val) < 1.5 and abs(np.nanmean(val) - (top + 0.15 * (bottom - top))) < 3


def test_linear_scale_and_empty_curves(tmp_path: Path) -> None:
    plot_curves(tmp_path / "lin.png", {"loss": [100.0, 10.0, 1.0]}, width=200, height=120, log_y=False)
    rows = _rows_of(_read_png(tmp_path / "lin.png"), COLOURS[0])
    assert rows[100] > 90  # 10 is near the bottom of a linear 1..100 axis
    plot_curves(tmp_path / "none.png", {"loss": []}, width=60, height=50)
    img = _read_png(tmp_path / "none.png")
    assert img.shape == (50, 60, 3) and not any((img == c).all(-1).any() for c in COLOURS)
    assert (img[20:30, 20] == 0).all() and (img[30, 20:40] == 0).all()  # the axes alone
    assert (img[:20] == 255).all() and (img[31:] == 255).all()

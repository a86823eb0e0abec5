"""core/progress.py: the command line's one-line progress bar, drawn into a stream."""

from __future__ import annotations

import io

from speech_gestures.core.progress import ProgressBar


def _last_line(stream: io.StringIO) -> str:
    return stream.getvalue().split("\r")[-1]


def test_the_bar_counts_up_to_its_total_and_no_further() -> None:
    out = io.StringIO()
    bar = ProgressBar(4, "train-vae", stream=out, width=8)
    bar.update(info="loss 0.5")
    line = _last_line(out)
    assert line.startswith("train-vae [##      ] 1/4 ") and "loss 0.5" in line
    bar.update(2)
    assert "[######  ] 3/4" in _last_line(out)
    bar.update(5)  # past the end: held at the total
    assert bar.n == 4 and "[########] 4/4" in _last_line(out) and "eta    0s" in _last_line(out)
    bar.close()
    assert out.getvalue().endswith("\n") and out.getvalue().count("\r") == 3  # one line, redrawn in place


def test_a_fraction_sets_the_position_and_an_empty_total_still_draws() -> None:
    out = io.StringIO()
    bar = ProgressBar(200, "align", stream=out, width=10)
    bar.show(0.5, "chunk 3")
    assert bar.n == 100 and "[#####     ] 100/200" in _last_line(out)
    bar.show(0.25)  # a fraction may go back (a new stage of the work)
    assert bar.n == 50
    empty = ProgressBar(0, "none", stream=io.StringIO())
    empty.update()
    assert empty.total == 1 and empty.n == 1

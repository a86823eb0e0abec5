"""Window plans on the global slot grid and linear blending of decoded windows."""

import numpy as np
import pytest

from speech_gestures.core.motion.windows import (SLOT_FRAMES, blend_windows, num_slots_for, plan_windows, slot_of_time)


@pytest.mark.parametrize("num_slots", [1, 5, 16, 17, 30, 31, 300, 301])
def test_plan_covers_every_slot_and_even_windows_never_overlap(num_slots):
    plan = plan_windows(num_slots, 16, 2)
    assert plan.starts[0] == 0
    assert plan.padded_slots >= num_slots
    # Last window is needed: without it the slots would not be covered.
    assert len(plan.starts) == 1 or plan.starts[-1] < num_slots
    even, odd = plan.passes()
    for group in (even, odd):
        spans = [(plan.starts[w], plan.starts[w] + 16) for w in group]
        for (a0, a1), (b0, b1) in zip(spans, spans[1:]):
            assert a1 <= b0, "windows of one pass overlap"
    # Consecutive windows share exactly the overlap.
    for a, b in zip(plan.starts, plan.starts[1:]):
        assert b - a == 14


def test_num_slots_and_slot_of_time():
    assert num_slots_for(0.2) == 1
    assert num_slots_for(0.21) == 2
    assert num_slots_for(60.0) == 300
    assert slot_of_time(0.0) == 0 and slot_of_time(0.399) == 1 and slot_of_time(0.4) == 2


def test_blend_is_identity_for_agreeing_windows_and_smooth_in_overlaps():
    plan = plan_windows(40, 16, 2)
    n = plan.padded_slots * SLOT_FRAMES
    signal = np.sin(np.arange(n) / 7.0)[:, None].repeat(3, 1)
    wins = np.stack([signal[s * 4:s * 4 + 64] for s in plan.starts])
    np.testing.assert_allclose(blend_windows(wins, plan), signal, atol=1e-12)

    # Two windows disagreeing by a constant: the overlap ramps (raised cosine) from one to the other.
    wins = np.stack([np.zeros((64, 1)), np.ones((64, 1)), np.ones((64, 1))])[: len(plan.starts)]
    wins[0] = 0.0
    out = blend_windows(wins, plan)[:, 0]
    o0 = plan.starts[1] * 4
    assert np.all(out[:o0] == 0.0)
    ramp = out[o0:o0 + 8]
    assert np.all(np.diff(ramp) > 0) and 0 < ramp[0] < 0.1 and 0.9 < ramp[-1] < 1
    assert np.all(out[o0 + 8:] == 1.0)


def test_blend_rejects_wrong_shapes():
    plan = plan_windows(20)
    with pytest.raises(ValueError):
        blend_windows(np.zeros((1, 64, 2)), plan)


def test_blend_ramp_has_no_kink_at_the_overlap_edges():
    # Raised cosine: the cross-fade starts and ends with zero slope, so a join adds no acceleration
    # spike where a linear ramp's slope would jump from 0 to 1/8 per frame.
    plan = plan_windows(24, 16, 8)
    wins = np.stack([np.zeros((64, 1)), np.ones((64, 1))])
    out = blend_windows(wins, plan)[:, 0]
    o0 = plan.starts[1] * 4
    step = np.diff(out[o0 - 1:o0 + 33])
    assert step[0] < 0.2 * step.max() and step[-1] < 0.2 * step.max()
    assert abs(step.sum() - 1.0) < 0.01 and np.all(step >= 0)

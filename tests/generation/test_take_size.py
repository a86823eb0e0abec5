"""Request sizing (core/generation/take_size.py): frame counts and memory checked before any work."""

from __future__ import annotations

import os

import numpy as np
import pytest

from speech_gestures.core.generation.take_size import check_take_size, memory_budget
from speech_gestures.errors import InputError


def test_sizes_are_checked_against_the_audio_and_the_memory_budget(monkeypatch):
    frames = int(np.ceil(60 * 30))
    assert check_take_size(60.0, 5, 30, None) == frames
    assert check_take_size(60.0, 5, 30, frames + 6) == frames + 6  # a strip's rounding: one slot more
    for num_frames in (frames * 10, 10**9, -3, 2.5):
        with pytest.raises(InputError, match=f"num_frames must be a whole number from 1 to {frames + 6} "):
            check_take_size(60.0, 5, 30, num_frames)
    with pytest.raises(InputError, match="audio range"):
        check_take_size(1e7, 1, 30, None)
    monkeypatch.setenv("SG_MEMORY_BUDGET_MB", "100")
    with pytest.raises(InputError, match="memory budget"):
        check_take_size(20 * 60, 32, 240, None)


def test_memory_budget_is_the_setting_or_half_the_machine(monkeypatch):
    half = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    monkeypatch.delenv("SG_MEMORY_BUDGET_MB", raising=False)
    assert memory_budget() == half
    monkeypatch.setenv("SG_MEMORY_BUDGET_MB", "1.5")
    assert memory_budget() == int(1.5 * 2**20)
    monkeypatch.setenv("SG_MEMORY_BUDGET_MB", "lots")  # not a number: logged, and the machine's half
    assert memory_budget() == half

"""The sampling flags (sampling_settings.add_sampling_arguments): one definition for the
``speech-gestures`` commands and Blender's batch command, turned into SamplingSettings in one place."""

from __future__ import annotations

import argparse

import pytest

from speech_gestures.errors import InputError
from speech_gestures.limits import range_text
from speech_gestures.sampling_settings import (SamplingSettings, add_sampling_arguments, sampling_arguments,
                                               settings_from_arguments)

ARGV = ["--candidates", "3", "--top-k", "0", "--temperature", "0.7", "--seed", "9", "--guidance", "1.5",
        "--beat-choices", "2", "--speaker", "2_scott"]
GIVEN = dict(candidates=3, top_k=0, temperature=0.7, seed=9, guidance=1.5, beat_choices=2, speaker="2_scott")


def _parser(*args, **kwargs) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_sampling_arguments(p, *args, **kwargs)
    return p


def test_each_flag_sets_its_field_and_the_settings_come_from_them():
    assert settings_from_arguments(_parser().parse_args(ARGV)) == SamplingSettings(**GIVEN)
    assert settings_from_arguments(_parser().parse_args([])) == SamplingSettings()
    assert settings_from_arguments(_parser(SamplingSettings(candidates=5)).parse_args([])).candidates == 5


def test_flags_without_defaults_give_only_what_was_passed():
    # Blender's batch command: a flag not given keeps the scene's setting.
    p = _parser(None, unset="the scene's setting")
    assert sampling_arguments(p.parse_args([])) == {}
    assert sampling_arguments(p.parse_args(ARGV)) == GIVEN
    assert sampling_arguments(p.parse_args(["--seed", "0"])) == {"seed": 0}  # 0 is a value, not "not given"
    text = p.format_help()
    assert "default: the scene's setting" in text and "first take" not in text and range_text("seed") in text


def test_a_value_out_of_range_says_the_range():
    with pytest.raises(InputError, match=f"seed must be a whole number {range_text('seed')}"):
        settings_from_arguments(_parser().parse_args(["--seed", "-1"]))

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
        "--beat-choices", "2", "--speech-gain", "0.25", "--speaker", "2_scott"]
GIVEN = dict(candidates=3, top_k=0, temperature=0.7, seed=9, guidance=1.5, beat_choices=2, speech_gain=0.25,
             speaker="2_scott")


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
    assert sampling_arguments(p.parse_args(["--speech-gain", "0"])) == {"speech_gain": 0.0}
    text = p.format_help()
    assert "default: the scene's setting" in text and "first take" not in text and range_text("seed") in text


def test_a_value_out_of_range_says_the_range():
    with pytest.raises(InputError, match=f"seed must be a whole number {range_text('seed')}"):
        settings_from_arguments(_parser().parse_args(["--seed", "-1"]))


def test_every_field_has_its_flag():
    """A new SamplingSettings field cannot be left out of the command line (nor Blender's batch command)."""
    names = {a.dest for a in _parser()._actions} - {"help"}
    assert names == {f for f in SamplingSettings().to_dict()}, names


def test_speech_gain_range_and_the_fast_default():
    with pytest.raises(InputError, match=f"speech_gain must be a number {range_text('speech_gain')}"):
        settings_from_arguments(_parser().parse_args(["--speech-gain", "1.5"]))
    help_text = _parser().format_help()
    assert "calm in pauses" in help_text and "0 = the model's motion" in help_text
    assert SamplingSettings().beat_choices == 1  # beat search is opt-in: it buys little for its cost (docs/performance.md)

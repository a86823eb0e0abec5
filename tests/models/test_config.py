"""models/config.py: the model configs written into a model folder's JSON and read back."""

from __future__ import annotations

import dataclasses
import json

import pytest

from speech_gestures.models.config import (CONFIG_TYPES, FGDConfig, PriorConfig, RQVAEConfig, config_from_dict,
                                           config_to_dict)


@pytest.mark.parametrize("cfg", [RQVAEConfig(hidden=(16, 32, 32), depth=3), FGDConfig(hidden=64),
                                 PriorConfig(prosody=("rms", "onset"), speakers=("2_scott", "4_lawrence"),
                                             width=64, aligned_condition=True)])
def test_a_config_survives_json_with_its_type_and_tuples(cfg):
    d = json.loads(json.dumps(config_to_dict(cfg)))  # as a model folder stores it: tuples become lists
    assert d["__type__"] == type(cfg).__name__
    back = config_from_dict(d)
    assert back == cfg and type(back) is type(cfg)
    assert all(isinstance(getattr(back, f.name), tuple) for f in dataclasses.fields(back)
               if isinstance(getattr(cfg, f.name), tuple))  # hashable again: frozen dataclasses compare equal


def test_fields_a_newer_version_wrote_are_ignored_and_missing_ones_take_the_default():
    d = config_to_dict(PriorConfig(width=64))
    d["a_future_field"] = 3
    del d["speakers"]  # a model saved before speakers existed
    back = config_from_dict(d)
    assert back == PriorConfig(width=64) and back.speakers == ()
    assert set(CONFIG_TYPES) == {"RQVAEConfig", "PriorConfig", "FGDConfig"}


def test_derived_sizes():
    assert RQVAEConfig().downsample == 4 and RQVAEConfig(hidden=(8, 8)).downsample == 2
    assert PriorConfig().condition_features == 64  # audio 32 + text 32, the paper
    assert PriorConfig(prosody=("rms",), prosody_features=16).condition_features == 80
    with pytest.raises(dataclasses.FrozenInstanceError):
        PriorConfig().width = 3  # type: ignore[misc]

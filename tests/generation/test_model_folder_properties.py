"""Property-based loading of damaged model folders (issue 19): random edits of the configs, the
weights' shapes, the ``files`` lists and ``hands.json`` give a loaded model or a ModelError naming
a file of the folder, never a traceback, and never make loading follow a path out of the folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st
from safetensors.torch import load_file, save_file

from speech_gestures.core.generation.generator import DEFAULT_MODEL, Generator
from speech_gestures.errors import ModelError

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**40, 2**40) | st.floats() | st.text(max_size=12),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=6)
sizes = st.integers(-3, 5000) | st.sampled_from([16384, 100000, 10**6, 2**31, 2**70])
OUTSIDE = ["../x", "../../x", "/etc/hostname", "sub/../../x", "..", "", "a/b", "prior.json/.."]


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    dst = tmp_path_factory.mktemp("prop") / "model"
    shutil.copytree(DEFAULT_MODEL, dst)
    return dst


def _edit_config(folder: Path, part: str, field: str, value) -> None:
    d = json.loads((folder / f"{part}.json").read_text())
    d.pop("files", None)  # reach the config checks (a changed JSON would fail its hash first)
    d["config"][field] = value
    (folder / f"{part}.json").write_text(json.dumps(d))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_damaged_model_folder_loads_or_is_a_model_error(folder, data):
    originals = {p.name: p.read_bytes() for p in folder.iterdir()}
    kind = data.draw(st.sampled_from(["config", "size", "files", "shape", "hands"]))
    part = data.draw(st.sampled_from(["rqvae", "prior"]))
    cfg = json.loads(originals[f"{part}.json"])["config"]
    outside = False
    try:
        if kind == "config":
            _edit_config(folder, part, data.draw(st.sampled_from(sorted(cfg))), data.draw(json_values))
        elif kind == "size":
            fields = sorted(k for k, v in cfg.items() if isinstance(v, int) and not isinstance(v, bool))
            value = data.draw(sizes)
            field = data.draw(st.sampled_from(fields + ["hidden"] if part == "rqvae" else fields))
            _edit_config(folder, part, field, [value] * 3 if field == "hidden" else value)
        elif kind == "files":
            name = data.draw(st.sampled_from(OUTSIDE) | st.text(max_size=10))
            outside = name in OUTSIDE
            d = json.loads(originals[f"{part}.json"])
            d["files"] = {**d.get("files", {}), name: data.draw(st.text(max_size=64) | json_values)}
            (folder / f"{part}.json").write_text(json.dumps(d))
        elif kind == "shape":
            tensors = load_file(str(folder / f"{part}.safetensors"))
            name = data.draw(st.sampled_from(sorted(tensors)))
            shape = data.draw(st.lists(st.integers(0, 40), min_size=0, max_size=3))
            tensors[name] = torch.zeros(shape, dtype=tensors[name].dtype)
            save_file(tensors, str(folder / f"{part}.safetensors"))
            d = json.loads(originals[f"{part}.json"])
            d.pop("files", None)
            (folder / f"{part}.json").write_text(json.dumps(d))
        else:
            hands = json.loads(originals["hands.json"])
            key = data.draw(st.sampled_from(sorted(hands) + ["<whole>"]))
            value = data.draw(json_values | st.sampled_from([float("nan"), 1e308, -1.0, 0.0]))
            doc = value if key == "<whole>" else {**hands, key: value}
            (folder / "hands.json").write_text(json.dumps(doc))
        try:
            gen = Generator(folder)
        except ModelError as err:
            assert str(folder) in err.message or any(n in err.message for n in originals), err.message
            assert err.hint
            if outside:
                assert "not a file of the model folder" in err.message, err.message
        else:
            assert not outside, "a 'files' entry outside the folder was accepted"
            assert gen.prior is not None
    finally:
        for p in folder.iterdir():
            if p.name not in originals:
                p.unlink()
        for name, data_ in originals.items():
            (folder / name).write_bytes(data_)

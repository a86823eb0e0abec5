"""models/checkpoint.py: a part saved as safetensors + JSON, loaded back without unpickling, its
files checked as one set, its training state restored."""

from __future__ import annotations

import json

import pytest
import torch

from speech_gestures.errors import ModelError
from speech_gestures.models.checkpoint import load_module, load_train_state, model_id, save_stage, weight_shapes
from speech_gestures.models.config import FGDConfig, RQVAEConfig
from speech_gestures.models.fgd import FGDAutoencoder

TINY_VAE = RQVAEConfig(hidden=(32, 32, 32), attn_blocks=1, res_blocks=1)
TINY_FGD = FGDConfig(hidden=16, feature_dim=4)


def _trained_step(module: torch.nn.Module) -> torch.optim.Optimizer:
    """One Adam step on ``module``, so its optimizer holds moments and a step count."""
    optimizer = torch.optim.Adam(module.parameters(), lr=1e-3)
    module(torch.randn(2, TINY_FGD.window_frames, TINY_FGD.pose_dim)).sum().backward()
    optimizer.step()
    return optimizer


def test_a_saved_part_loads_back_exactly_without_unpickling(tmp_path, request):
    torch.manual_seed(0)
    model = FGDAutoencoder(TINY_FGD)
    save_stage(tmp_path, "fgd", model, TINY_FGD, extra={"epoch": 7}, companions={"notes.json": {"a": [1, 2]}})
    request.getfixturevalue("no_unpickling")  # from here on, saving is done
    loaded, meta = load_module(tmp_path, "fgd", FGDAutoencoder)
    assert meta["config"] == TINY_FGD and meta["epoch"] == 7
    assert set(meta["files"]) == {"fgd.safetensors", "notes.json"}
    for (name, a), b in zip(model.state_dict().items(), loaded.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    assert weight_shapes(tmp_path / "fgd.safetensors")["enc_fc.weight"] == (4, 16 * 8)
    assert model_id(tmp_path).startswith(tmp_path.name + "-")


def test_a_companion_from_another_save_is_refused(tmp_path):
    """The JSON records its companions' hashes: a file swapped in from elsewhere is caught on load."""
    save_stage(tmp_path, "fgd", FGDAutoencoder(TINY_FGD), TINY_FGD, companions={"notes.json": {"a": 1}})
    (tmp_path / "notes.json").write_text(json.dumps({"a": 2}))
    with pytest.raises(ModelError, match="does not belong"):
        load_module(tmp_path, "fgd", FGDAutoencoder)


def test_training_state_restores_the_optimizer_and_belongs_to_its_weights(tmp_path):
    torch.manual_seed(0)
    model = FGDAutoencoder(TINY_FGD)
    optimizer = _trained_step(model)
    save_stage(tmp_path, "fgd", model, TINY_FGD, optimizer=optimizer, train_info={"epoch": 3})
    fresh = torch.optim.Adam(model.parameters(), lr=1e-3)
    assert load_train_state(tmp_path, "fgd", fresh)["epoch"] == 3
    before, after = optimizer.state_dict()["state"], fresh.state_dict()["state"]
    assert before.keys() == after.keys() and before
    for idx in before:
        assert torch.equal(before[idx]["exp_avg"], after[idx]["exp_avg"])
        assert float(before[idx]["step"]) == float(after[idx]["step"]) == 1.0
    # Weights saved again without their optimizer: the old training state no longer belongs to them.
    with torch.no_grad():
        next(model.parameters()).add_(1.0)
    save_stage(tmp_path, "fgd", model, TINY_FGD)
    with pytest.raises(ModelError, match="belongs to other fgd weights"):
        load_train_state(tmp_path, "fgd", fresh)
    assert load_train_state(tmp_path / "none", "fgd", fresh) is None


def test_weights_are_written_with_the_mode_of_the_json_beside_them(tmp_path):
    """The umask decides, as for any file the user makes (not 0600: shared folders must load)."""
    import os

    module = torch.nn.Linear(3, 2)
    optimizer = torch.optim.Adam(module.parameters())
    module(torch.ones(1, 3)).sum().backward()
    optimizer.step()
    for mask, mode in ((0o022, 0o644), (0o027, 0o640), (0o002, 0o664)):
        old = os.umask(mask)
        try:
            save_stage(tmp_path / oct(mask), "rqvae", module, TINY_VAE, companions={"normalization.json": {"a": 1}},
                       optimizer=optimizer, train_info={"epoch": 1})
        finally:
            os.umask(old)
        modes = {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / oct(mask)).iterdir()}
        assert set(modes) == {"rqvae.safetensors", "rqvae.json", "rqvae.train.safetensors", "rqvae.train.json",
                              "normalization.json"}
        assert set(modes.values()) == {mode}, modes

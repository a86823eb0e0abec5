"""Fixtures of the models/ tests: the tiny prior of tests/support/tiny_prior.py with large random
weights, and its condition of the tiny batch."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from speech_gestures.models.rq_transformer import RQTransformer
from tiny_prior import TINY, tiny_batch, tiny_model


@pytest.fixture(scope="module")
def model_cond():
    model = tiny_model()
    # Larger random weights than the GPT init, so the logits are far from uniform and a wrong
    # cache or mask changes sampled tokens rather than only the 7th decimal of a probability.
    with torch.no_grad():
        for p in model.parameters():
            if p.dim() >= 2:  # weights and embeddings; LayerNorm / bias vectors keep their init
                p.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(p.numel()))
    wav, ids, _ = tiny_batch()
    with torch.no_grad():
        cond = model.condition(wav, ids)
    return model, cond


@pytest.fixture(scope="module")
def aligned_model_cond():
    """The tiny prior with the aligned condition path, all weights random (the path non-zero)."""
    torch.manual_seed(0)
    model = RQTransformer(dataclasses.replace(TINY, aligned_condition=True)).eval()
    with torch.no_grad():
        for p in model.parameters():
            if p.dim() >= 2:
                p.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(p.numel()))
    wav, ids, _ = tiny_batch()
    with torch.no_grad():
        return model, model.condition(wav, ids)

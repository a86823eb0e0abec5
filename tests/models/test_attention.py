"""models/attention.py: causal self-attention with a KV cache (appended, shared prefix), the
inference linear, prefix caches, and checkpoints with separate query / key / value."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from speech_gestures.errors import ModelError
from speech_gestures.models.attention import KVCache, SelfAttentionBlock, _attend_few, linear, run_blocks
from speech_gestures.models.sampling import sample_codes
from tiny_prior import tiny_batch, tiny_model


def test_attention_cache_with_several_new_positions_matches_full_pass():
    torch.manual_seed(0)
    block = SelfAttentionBlock(32, 2, 0.0).eval()
    x = torch.randn(2, 10, 32)
    full, whole = block(x)
    empty = KVCache.empty(2, 2, 16, 12, x)
    first, past = block(x[:, :4], empty)
    rest, present = block(x[:, 4:], past)  # 6 new positions after 4 cached: the explicit mask path
    last, _ = block(x[:, 9:], block(x[:, :9], empty.cleared())[1])  # one new position
    assert torch.allclose(torch.cat((first, rest), dim=1), full, atol=1e-5)
    assert torch.allclose(last, full[:, 9:], atol=1e-5)
    assert present.keys.shape == (2, 2, 10, 16) and present.capacity == 12
    assert torch.allclose(present.keys, whole.keys, atol=1e-6)
    assert torch.allclose(present.values, whole.values, atol=1e-6)
    assert past.length == 4 and empty.length == 0  # appending returns a new, longer cache
    with pytest.raises(ModelError):
        block(x[:, :3], present)  # 13 positions do not fit in 12


def test_inference_linear_follows_the_weight_and_keeps_autograd():
    torch.manual_seed(0)
    layer = nn.Linear(16, 24)
    x = torch.randn(3, 5, 16)
    with torch.no_grad():
        assert torch.allclose(linear(layer, x), layer(x), atol=1e-6)  # through the (in, out) copy
        layer.weight.mul_(2.0)  # an optimizer step or a checkpoint load: the copy must follow
        assert torch.allclose(linear(layer, x), layer(x), atol=1e-6)
    with torch.inference_mode():
        assert torch.allclose(linear(layer, x), layer(x), atol=1e-6)
    y = linear(layer, x)  # with autograd: the weight itself, so gradients reach it
    y.sum().backward()
    assert layer.weight.grad is not None and torch.allclose(layer.weight.grad, x.reshape(-1, 16).sum(0).expand(24, -1))


def test_attention_over_a_few_keys_equals_the_attention_kernel():
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(6, 2, n, 8, generator=g) for n in (1, 4, 4))
    expect = torch.nn.functional.scaled_dot_product_attention(q, k, v)
    assert torch.allclose(_attend_few(q, k, v), expect, atol=1e-6)


@pytest.mark.parametrize("new,k", [(1, 3), (2, 3), (3, 3), (1, 1), (2, 1)])
def test_attention_over_a_shared_prefix_matches_each_row_with_its_own_copy(new, k):
    # K candidates of Wp = 2 windows: row k * Wp + j continues window j's prefix.
    torch.manual_seed(0)
    block = SelfAttentionBlock(32, 2, 0.0).eval()
    wp, f = 2, 5
    prefix = torch.randn(wp, f, 32)
    own = torch.randn(k * wp, 4, 32)  # 4 own positions per row, fed 4 - new then new
    _, (window_cache,) = run_blocks(nn.ModuleList([block]), prefix)
    first, past = block(own[:, :4 - new], window_cache.shared(k, capacity=4))
    rest, present = block(own[:, 4 - new:], past)
    # One group per window: its prefix once, then the 3 candidates' 4 positions interleaved.
    assert present.keys.shape == (wp, 2, f + 4 * k, 16) and (present.group, present.prefix) == (k, f)
    for row in range(k * wp):
        full, _ = block(torch.cat((prefix[row % wp], own[row]))[None])  # (1, F + 4, 32)
        assert torch.allclose(torch.cat((first[row], rest[row])), full[0, f:], atol=1e-5)


def test_prefix_caches_equal_the_full_pass_keys_and_values(model_cond):
    model, cond = model_cond
    prefix = model.prefix_embeddings(cond)
    with torch.no_grad():
        _, full = model.temporal(prefix)
        only = model.temporal_prefix(prefix)
    assert len(full) > 0  # one cache per temporal layer
    for a, b in zip(full, only, strict=True):
        assert torch.allclose(a.keys, b.keys, atol=1e-6) and torch.allclose(a.values, b.values, atol=1e-6)


def test_checkpoint_with_separate_query_key_value_loads_into_the_fused_projection(model_cond):
    # Checkpoints written before the q/k/v fusion hold attn.query / attn.key / attn.value.
    model, cond = model_cond
    old = {}
    for name, tensor in model.state_dict().items():
        if ".attn.qkv." in name:
            for part, chunk in zip(("query", "key", "value"), tensor.chunk(3, dim=0)):
                old[name.replace(".qkv.", f".{part}.")] = chunk.clone()
        else:
            old[name] = tensor
    assert any(".attn.key.weight" in n for n in old) and not any(".qkv." in n for n in old)
    loaded = tiny_model(seed=5)
    loaded.load_state_dict(old, strict=True)
    _, _, codes = tiny_batch()
    with torch.no_grad():
        assert torch.equal(loaded(cond, codes), model(cond, codes))
    a, b = (sample_codes(m, cond, None, 5, 1.0, torch.Generator().manual_seed(3)) for m in (model, loaded))
    assert torch.equal(a, b)

"""Stage 2 prior: condition encoders, RQ-Transformer (teacher forced) and sampling with a KV cache."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from speech_gestures.errors import InputError, ModelError
from speech_gestures.models.attention import KVCache, SelfAttentionBlock, _attend_few, linear, run_blocks
from speech_gestures.models.config import PriorConfig
from speech_gestures.models.encoders import AudioEncoder, CausalConv1d, TextEncoder
from speech_gestures.models.rq_transformer import RQTransformer
from speech_gestures.models.sampling import sample_codes, top_k_filter

# 16 frames = 0.8 s at 20 fps -> 12800 samples at 16 kHz; the audio conv output is interpolated.
TINY = PriorConfig(codebook_size=16, depth=3, slots=4, frames=16, audio_features=8, vocab_size=20,
                   word_dim=12, tcn_channels=16, tcn_blocks=2, text_features=8, width=32, heads=2,
                   temporal_layers=2, depth_layers=1, dropout=0.1)
SAMPLES = 12800


def tiny_model(seed: int = 0) -> RQTransformer:
    torch.manual_seed(seed)
    return RQTransformer(TINY).eval()


def tiny_batch(b: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    wav = torch.randn(b, SAMPLES, generator=g) * 0.1
    ids = torch.randint(0, TINY.vocab_size, (b, TINY.frames), generator=g)
    codes = torch.randint(0, TINY.codebook_size, (b, TINY.slots, TINY.depth), generator=g)
    return wav, ids, codes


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


# -------------------------------------------------------------------------------------------------
# Encoders


def test_audio_encoder_paper_numbers_give_64_frames_without_interpolation():
    enc = AudioEncoder(PriorConfig())
    raw = enc.feat_extractor(torch.zeros(1, 1, 51200))
    assert raw.shape == (1, 32, 64)


def test_text_encoder_is_causal_and_word_vectors_load():
    torch.manual_seed(0)
    enc = TextEncoder(TINY).eval()
    ids = torch.randint(1, TINY.vocab_size, (2, TINY.frames))
    changed = ids.clone()
    changed[:, 9] = (changed[:, 9] % (TINY.vocab_size - 1)) + 1
    with torch.no_grad():
        a, b = enc(ids), enc(changed)
    assert a.shape == (2, TINY.frames, TINY.text_features)
    assert torch.allclose(a[:, :9], b[:, :9])
    assert not torch.allclose(a[:, 9:], b[:, 9:])

    vectors = np.arange(TINY.vocab_size * TINY.word_dim, dtype=np.float32).reshape(
        TINY.vocab_size, TINY.word_dim)
    enc.set_word_vectors(vectors)
    assert torch.equal(enc.embedding.weight[1:], torch.from_numpy(vectors[1:]))
    assert torch.count_nonzero(enc.embedding.weight[0]) == 0  # padding stays silent
    with pytest.raises(ModelError):
        enc.set_word_vectors(vectors[:-1])


@pytest.mark.parametrize("kernel,dilation,length", [(2, 1, 16), (2, 8, 16), (2, 16, 16), (2, 32, 16),
                                                     (3, 4, 10), (3, 9, 10)])
def test_causal_conv_equals_the_padded_and_chomped_conv(kernel, dilation, length):
    # Bai et al.'s form: pad both sides by (k - 1) * d, keep the first L outputs.
    torch.manual_seed(0)
    conv = CausalConv1d(6, 5, kernel, dilation)
    padded = torch.nn.Conv1d(6, 5, kernel, padding=(kernel - 1) * dilation, dilation=dilation)
    padded.load_state_dict(conv.state_dict())
    x = torch.randn(2, 6, length)
    with torch.no_grad():
        assert torch.allclose(conv(x), padded(x)[..., :length], atol=1e-6)


# -------------------------------------------------------------------------------------------------
# Teacher-forced model


def test_shapes_and_initial_loss():
    model = tiny_model()
    wav, ids, codes = tiny_batch()
    with torch.no_grad():
        cond = model.condition(wav, ids)
    assert cond.shape == (3, TINY.frames, TINY.condition_features)
    with torch.no_grad():
        logits = model(cond, codes)
        loss = model.loss(cond, codes)
    assert logits.shape == (3, TINY.slots, TINY.depth, TINY.codebook_size)
    # Near-uniform predictions at initialisation.
    assert abs(loss.item() - np.log(TINY.codebook_size)) < 0.5
    with pytest.raises(InputError):
        model(cond[:, :-1], codes)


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


def test_prefix_caches_equal_the_full_pass_keys_and_values(model_cond):
    model, cond = model_cond
    prefix = model.prefix_embeddings(cond)
    with torch.no_grad():
        _, full = model.temporal(prefix)
        only = model.temporal_prefix(prefix)
    assert len(full) > 0  # one cache per temporal layer
    for a, b in zip(full, only, strict=True):
        assert torch.allclose(a.keys, b.keys, atol=1e-6) and torch.allclose(a.values, b.values, atol=1e-6)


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


@pytest.mark.parametrize("t", [0, 1, 2])
def test_temporal_causality(model_cond, t):
    model, cond = model_cond
    _, _, codes = tiny_batch()
    changed = codes.clone()
    changed[:, t] = (changed[:, t] + 5) % TINY.codebook_size
    with torch.no_grad():
        a, b = model(cond, codes), model(cond, changed)
    # Slot t's own logits may depend on codes (t, < d) only through the depth transformer, which
    # the depth test covers; here the whole slot changes, so compare slots < t fully and slot t
    # at depth 0, which sees no code of slot t.
    assert torch.allclose(a[:, :t], b[:, :t], atol=1e-6)
    assert torch.allclose(a[:, t, 0], b[:, t, 0], atol=1e-6)
    assert not torch.allclose(a[:, t + 1:], b[:, t + 1:], atol=1e-4)


@pytest.mark.parametrize("t,d", [(0, 0), (1, 1), (3, 0), (2, 2)])
def test_depth_causality(model_cond, t, d):
    model, cond = model_cond
    _, _, codes = tiny_batch()
    changed = codes.clone()
    changed[:, t, d] = (changed[:, t, d] + 3) % TINY.codebook_size
    with torch.no_grad():
        a, b = model(cond, codes), model(cond, changed)
    assert torch.allclose(a[:, :t], b[:, :t], atol=1e-6)
    assert torch.allclose(a[:, t, : d + 1], b[:, t, : d + 1], atol=1e-6)
    if d + 1 < TINY.depth:
        assert not torch.allclose(a[:, t, d + 1:], b[:, t, d + 1:], atol=1e-4)


def test_last_condition_frame_reaches_first_slot(model_cond):
    model, cond = model_cond
    _, _, codes = tiny_batch()
    changed = cond.clone()
    changed[:, -1] += 1.0
    with torch.no_grad():
        a, b = model(cond, codes), model(changed, codes)
    assert not torch.allclose(a[:, 0, 0], b[:, 0, 0], atol=1e-4)


# -------------------------------------------------------------------------------------------------
# Sampling


def test_top_k_filter():
    logits = torch.tensor([[0.1, 3.0, -1.0, 2.0, 0.5]])
    kept = torch.isfinite(top_k_filter(logits, 2))
    assert kept.tolist() == [[False, True, False, True, False]]
    for k in (None, 0, -3, 5, 99):
        assert torch.equal(top_k_filter(logits, k), logits)


def random_locked(b: int, seed: int, fraction: float = 0.3) -> torch.Tensor:
    g = torch.Generator().manual_seed(100 + seed)
    codes = torch.randint(0, TINY.codebook_size, (b, TINY.slots, TINY.depth), generator=g)
    keep = torch.rand(codes.shape, generator=g) < fraction
    return torch.where(keep, codes, torch.full_like(codes, -1))


@pytest.mark.parametrize("seed,top_k,temperature,with_locked", [
    (0, 10, 1.0, False), (1, None, 1.0, True), (2, 3, 0.7, True), (3, 1, 1.0, False),
    (4, 0, 2.0, True), (5, 50, 1.3, False),
])
def test_cached_sampling_equals_uncached(model_cond, seed, top_k, temperature, with_locked):
    model, cond = model_cond
    locked = random_locked(cond.shape[0], seed) if with_locked else None
    out = []
    for use_cache in (True, False):
        g = torch.Generator().manual_seed(seed)
        out.append(sample_codes(model, cond, locked, top_k, temperature, g, use_cache=use_cache))
    assert out[0].shape == (cond.shape[0], TINY.slots, TINY.depth)
    assert torch.equal(out[0], out[1])


@pytest.mark.parametrize("use_cache", [True, False])
def test_wholly_locked_slots_and_rows_are_kept_and_cached_equals_uncached(model_cond, use_cache):
    # Like the odd windows of a clip: the first slots locked in every row, the last ones in some rows.
    model, cond = model_cond
    b = 2 * cond.shape[0]
    g = torch.Generator().manual_seed(11)
    locked = torch.full((b, TINY.slots, TINY.depth), -1, dtype=torch.long)
    locked[:, 0] = torch.randint(0, TINY.codebook_size, (b, TINY.depth), generator=g)
    locked[: b - 2, -1] = torch.randint(0, TINY.codebook_size, (b - 2, TINY.depth), generator=g)
    locked[1, 2, 1] = 7  # one locked token in a sampled row
    out = [sample_codes(model, cond, locked, 5, 1.0, torch.Generator().manual_seed(2), use_cache=c,
                        candidates=2) for c in (use_cache, False)]
    assert torch.equal(out[0], out[1])
    keep = locked >= 0
    assert torch.equal(out[0][keep], locked[keep]) and bool((out[0] >= 0).all())
    everything = torch.randint(0, TINY.codebook_size, (b, TINY.slots, TINY.depth), generator=g)
    assert torch.equal(sample_codes(model, cond, everything, candidates=2), everything)


@pytest.mark.parametrize("seed,with_locked", [(0, False), (1, True)])
def test_candidates_share_one_window_condition(model_cond, seed, with_locked):
    # K candidates of Wp windows (row k * Wp + j) from the (Wp, F, C) condition: the same tokens as
    # the condition repeated per row, cached and uncached.
    model, cond = model_cond
    k = 2
    locked = random_locked(k * cond.shape[0], seed) if with_locked else None
    repeated = cond.unsqueeze(0).expand(k, *cond.shape).reshape(k * cond.shape[0], *cond.shape[1:])
    out = []
    for c, candidates, use_cache in ((cond, k, True), (cond, k, False), (repeated, 1, True)):
        g = torch.Generator().manual_seed(seed)
        out.append(sample_codes(model, c, locked, 5, 1.0, g, use_cache=use_cache, candidates=candidates))
    assert out[0].shape == (k * cond.shape[0], TINY.slots, TINY.depth)
    assert torch.equal(out[0], out[1]) and torch.equal(out[0], out[2])


@pytest.mark.parametrize("top_k", [1, 2, 5])
def test_samples_stay_in_top_k_and_locked_tokens_kept(model_cond, top_k):
    model, cond = model_cond
    locked = random_locked(cond.shape[0], top_k)
    g = torch.Generator().manual_seed(top_k)
    codes = sample_codes(model, cond, locked, top_k=top_k, temperature=1.5, generator=g)
    is_locked = locked >= 0
    assert torch.equal(codes[is_locked], locked[is_locked])
    # The teacher-forced logits on the sampled codes are the logits each step sampled from.
    with torch.no_grad():
        logits = model(cond, codes)  # (B, T, D, N)
    chosen = logits.gather(-1, codes.unsqueeze(-1))  # (B, T, D, 1)
    rank = (logits > chosen).sum(-1)  # (B, T, D) how many codes scored higher
    assert int(rank[~is_locked].max()) < top_k
    if top_k == 1:
        assert torch.equal(codes[~is_locked], logits.argmax(-1)[~is_locked])


def test_seed_reproducibility_and_training_mode_restored(model_cond):
    model, cond = model_cond
    model.train()
    try:
        def run(seed):
            return sample_codes(model, cond, None, top_k=None, temperature=1.0,
                                generator=torch.Generator().manual_seed(seed))
        a, b, c = run(7), run(7), run(8)
        assert model.training
    finally:
        model.eval()
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert not a.is_inference()  # sampled under inference_mode, returned as an ordinary tensor


def test_sampling_rejects_bad_arguments(model_cond):
    model, cond = model_cond
    with pytest.raises(InputError):
        sample_codes(model, cond, None, temperature=0.0)
    with pytest.raises(InputError):
        sample_codes(model, cond, torch.full((3, TINY.slots, TINY.depth + 1), -1))
    with pytest.raises(InputError):
        sample_codes(model, cond, torch.full((3, TINY.slots, TINY.depth), TINY.codebook_size))
    with pytest.raises(InputError):
        sample_codes(model, cond, None, candidates=0)
    with pytest.raises(InputError):  # locked must have K * Wp rows
        sample_codes(model, cond, torch.full((3, TINY.slots, TINY.depth), -1), candidates=2)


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


# -------------------------------------------------------------------------------------------------
# Training and the paper's configuration


@pytest.mark.slow
def test_training_on_a_fixed_batch_reduces_loss():
    model = tiny_model(1).train()
    wav, ids, codes = tiny_batch(4, seed=1)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, betas=(0.9, 0.95))
    losses = []
    for _ in range(150):
        loss = model.loss(model.condition(wav, ids), codes)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])


def test_paper_config_builds():
    cfg = PriorConfig()
    model = RQTransformer(cfg)
    params = sum(p.numel() for p in model.parameters())
    # 8 + 4 blocks of width 256 (~0.79 M each), 4040 x 300 word vectors, TCN 8 x 300.
    assert 13_000_000 < params < 15_000_000
    assert model.classifier[-1].out_features == cfg.codebook_size
    assert len(model.temporal_blocks) == 8 and len(model.depth_blocks) == 4


def test_speaker_embedding_starts_at_zero_and_leaves_older_models_as_they_were():
    """A prior with speakers is, before training, the model without them plus a zero embedding:
    same parameters, same condition; a model without speakers (older checkpoints) has no such
    parameter, so its files load strictly as before."""
    import dataclasses

    cfg = PriorConfig(width=32, heads=2, temporal_layers=1, depth_layers=1, tcn_blocks=1, tcn_channels=16,
                      vocab_size=10, dropout=0.0)
    torch.manual_seed(0)
    plain = RQTransformer(cfg).eval()
    torch.manual_seed(0)
    styled = RQTransformer(dataclasses.replace(cfg, speakers=("2_scott", "4_lawrence"))).eval()
    assert "speaker_emb.weight" not in plain.state_dict()
    extra = set(styled.state_dict()) - set(plain.state_dict())
    assert extra == {"speaker_emb.weight"}
    for k, v in plain.state_dict().items():
        assert torch.equal(v, styled.state_dict()[k]), k
    wav, ids = torch.randn(2, 51200), torch.randint(0, 10, (2, 64))
    with torch.no_grad():
        assert torch.equal(plain.condition(wav, ids), styled.condition(wav, ids, torch.tensor([0, 1])))
        styled.speaker_emb.weight[1] = 1.0
        c = styled.condition(wav, ids, torch.tensor([0, 1]))
        assert torch.equal(c[0], plain.condition(wav, ids)[0]) and not torch.equal(c[1], plain.condition(wav, ids)[1])
    assert styled.speaker_index("4_lawrence") == 1 and styled.speaker_index(None) == 0
    with pytest.raises(InputError, match="Known speakers: 2_scott, 4_lawrence"):
        styled.speaker_index("9_nobody")
    assert plain.speaker_index(None) == 0


@pytest.fixture(scope="module")
def aligned_model_cond():
    """The tiny prior with the aligned condition path, all weights random (the path non-zero)."""
    import dataclasses

    torch.manual_seed(0)
    model = RQTransformer(dataclasses.replace(TINY, aligned_condition=True)).eval()
    with torch.no_grad():
        for p in model.parameters():
            if p.dim() >= 2:
                p.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(p.numel()))
    wav, ids, _ = tiny_batch()
    with torch.no_grad():
        return model, model.condition(wav, ids)


def test_aligned_condition_starts_as_the_paper_model_and_reaches_its_own_slot(aligned_model_cond):
    """At initialisation the aligned path is zero (the paper's model, same parameters); trained
    (random here), slot t's input carries the mean prefix over its own frames 4t..4t+3 (s = F / T)."""
    import dataclasses

    torch.manual_seed(0)
    plain = RQTransformer(TINY).eval()
    torch.manual_seed(0)
    fresh = RQTransformer(dataclasses.replace(TINY, aligned_condition=True)).eval()
    assert set(fresh.state_dict()) - set(plain.state_dict()) == {"aligned_proj.weight", "aligned_proj.bias"}
    wav, ids, codes = tiny_batch()
    with torch.no_grad():
        assert torch.equal(plain(plain.condition(wav, ids), codes), fresh(fresh.condition(wav, ids), codes))
    model, cond = aligned_model_cond
    with torch.no_grad():
        prefix = model.prefix_embeddings(cond)
        got = model.aligned_inputs(prefix)
        s = TINY.frames // TINY.slots
        want = model.aligned_proj(prefix[:, s:2 * s].mean(1))
    assert got.shape == (cond.shape[0], TINY.slots, TINY.width)
    torch.testing.assert_close(got[:, 1], want)
    with pytest.raises(ValueError, match="aligned"):
        model.temporal_inputs(codes, 0, 2)  # the path cannot be forgotten silently


@pytest.mark.parametrize("seed,with_locked,candidates,guidance", [(0, False, 1, 1.0), (1, True, 2, 1.0),
                                                                 (2, False, 2, 1.5)])
def test_aligned_condition_cached_sampling_equals_uncached(aligned_model_cond, seed, with_locked, candidates,
                                                           guidance):
    import dataclasses

    model, cond = aligned_model_cond
    if guidance != 1.0:  # guidance needs the learned "no speech" condition
        torch.manual_seed(0)
        model = RQTransformer(dataclasses.replace(TINY, aligned_condition=True, cond_dropout=0.1)).eval()
        with torch.no_grad():
            for p in model.parameters():
                if p.dim() >= 2:
                    p.normal_(0.0, 0.3, generator=torch.Generator().manual_seed(p.numel()))
    locked = random_locked(candidates * cond.shape[0], seed) if with_locked else None
    out = [sample_codes(model, cond, locked, 5, 1.0, torch.Generator().manual_seed(seed), use_cache=c,
                        candidates=candidates, guidance=guidance) for c in (True, False)]
    assert torch.equal(out[0], out[1])
    # The path matters: the same draws without it give other tokens.
    saved = model.aligned_proj
    with torch.no_grad():
        w = saved.weight.clone()
        saved.weight.zero_()
        without = sample_codes(model, cond, locked, 5, 1.0, torch.Generator().manual_seed(seed), candidates=candidates,
                               guidance=guidance)
        saved.weight.copy_(w)
    assert not torch.equal(out[0], without)


def test_word_dropout_hears_whole_words_as_unknown_and_keeps_silence():
    import dataclasses

    torch.manual_seed(0)
    model = RQTransformer(dataclasses.replace(TINY, word_dropout=0.5, frames=16)).train()
    # 400 windows of 16 frames: silence, word 5 (4 frames), word 6 (5), silence, word 6 again (4)
    row = torch.tensor([0, 5, 5, 5, 5, 6, 6, 6, 6, 6, 0, 0, 6, 6, 6, 6])
    ids = row.repeat(400, 1)
    out = model._unknown_words(ids)
    assert torch.equal(out[:, [0, 10, 11]], ids[:, [0, 10, 11]])             # silence stays silence
    for span in (slice(1, 5), slice(5, 10), slice(12, 16)):                    # a word is hidden whole or kept whole
        part = out[:, span]
        assert bool(((part == 1).all(1) | (part == ids[:, span]).all(1)).all())
    hidden = (out[:, [1, 5, 12]] == 1).float().mean().item()
    assert 0.4 < hidden < 0.6, hidden


def test_word_starts_reach_the_text_encoder_and_default_to_id_changes():
    """With word_starts the text features depend on where words start, not only on their ids: two
    unknown words in a row (one id) differ from one long unknown word. Without explicit starts the
    model takes them from id changes (training: every word has its own id)."""
    import dataclasses

    from speech_gestures.models.rq_transformer import starts_from_ids

    torch.manual_seed(0)
    model = RQTransformer(dataclasses.replace(TINY, word_starts=True, dropout=0.0)).eval()
    ids = torch.tensor([[0, 0, 1, 1, 1, 1, 1, 1, 0, 0, 5, 5, 6, 6, 0, 0]])
    derived = starts_from_ids(ids)
    assert derived.int().tolist() == [[0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 1, 0, 1, 0, 0, 0]]
    wav = torch.randn(1, SAMPLES) * 0.1
    two = derived.clone()
    two[0, 5] = True  # the same <unk> frames said as two words
    with torch.no_grad():
        a, b, c = model.condition(wav, ids), model.condition(wav, ids, word_starts=derived), \
            model.condition(wav, ids, word_starts=two)
    assert torch.equal(a, b) and not torch.equal(b, c)
    assert torch.equal(c[:, :5], b[:, :5])  # the causal TCN: frames before the new start are unchanged
    torch.manual_seed(0)
    plain = RQTransformer(dataclasses.replace(TINY, dropout=0.0)).eval()  # a model without the channel ignores it
    with torch.no_grad():
        assert torch.equal(plain.condition(wav, ids), plain.condition(wav, ids, word_starts=two))

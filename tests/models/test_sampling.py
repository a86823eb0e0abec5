"""models/sampling.py: sampling codes with a KV cache (equal to uncached), locked tokens, top-k,
candidates sharing a window's condition, seeds, the aligned condition and classifier-free guidance."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from speech_gestures.errors import InputError
from speech_gestures.models.config import PriorConfig
from speech_gestures.models.rq_transformer import RQTransformer
from speech_gestures.models.sampling import sample_codes, top_k_filter
from tiny_prior import SMALL, TINY, random_locked


def test_top_k_filter():
    logits = torch.tensor([[0.1, 3.0, -1.0, 2.0, 0.5]])
    kept = torch.isfinite(top_k_filter(logits, 2))
    assert kept.tolist() == [[False, True, False, True, False]]
    for k in (None, 0, -3, 5, 99):
        assert torch.equal(top_k_filter(logits, k), logits)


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


@pytest.mark.parametrize("seed,with_locked,candidates,guidance", [(0, False, 1, 1.0), (1, True, 2, 1.0),
                                                                 (2, False, 2, 1.5)])
def test_aligned_condition_cached_sampling_equals_uncached(aligned_model_cond, seed, with_locked, candidates,
                                                           guidance):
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


def _guided_model():
    torch.manual_seed(1)
    m = RQTransformer(PriorConfig(cond_dropout=0.1, codebook_size=32, **SMALL)).eval()
    with torch.no_grad():
        m.null_cond.normal_()  # a "no speech" condition unlike the speech ones
    return m


def test_guidance_is_seeded_cached_like_uncached_and_keeps_locks():
    m = _guided_model()
    cond = torch.randn(3, 64, 64)  # 3 windows
    locked = torch.full((6, 16, 4), -1, dtype=torch.long)  # 2 candidates x 3 windows
    locked[:, 0] = 5
    locked[1, 7, 2] = 9

    def run(s, cache=True, seed=0):
        gen = torch.Generator().manual_seed(seed)
        return sample_codes(m, cond, locked, top_k=8, generator=gen, use_cache=cache, candidates=2, guidance=s)

    a = run(3.0)
    assert torch.equal(a, run(3.0)) and torch.equal(a, run(3.0, cache=False))
    assert (a[:, 0] == 5).all() and a[1, 7, 2] == 9
    assert not torch.equal(a, run(1.0))  # guidance changes what is drawn
    assert torch.equal(run(1.0), sample_codes(m, cond, locked, top_k=8, generator=torch.Generator().manual_seed(0),
                                              candidates=2))  # 1 is no guidance at all
    # Strong guidance towards the speech condition differs from guidance towards "no speech" (s = 0).
    assert not torch.equal(run(0.0), a)

"""models/rq_transformer.py: the prior teacher forced (shapes, causality in time and depth), training,
the paper's configuration, speakers, the aligned condition, word dropout and condition dropout."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from speech_gestures.errors import InputError
from speech_gestures.models.config import PriorConfig
from speech_gestures.models.rq_transformer import RQTransformer
from tiny_prior import SAMPLES, SMALL, TINY, tiny_batch, tiny_model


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


def test_aligned_condition_starts_as_the_paper_model_and_reaches_its_own_slot(aligned_model_cond):
    """At initialisation the aligned path is zero (the paper's model, same parameters); trained
    (random here), slot t's input carries the mean prefix over its own frames 4t..4t+3 (s = F / T)."""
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


def test_word_dropout_hears_whole_words_as_unknown_and_keeps_silence():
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


def test_condition_dropout_only_while_training_and_only_with_a_null_condition():
    torch.manual_seed(0)
    m = RQTransformer(PriorConfig(cond_dropout=0.5, **SMALL))
    with torch.no_grad():
        m.null_cond.fill_(7.0)
    cond = torch.randn(64, 64, 64)
    m.train()
    dropped = (m.drop_condition(cond) == 7.0).all(dim=(1, 2))
    assert 16 < int(dropped.sum()) < 48  # about half of the windows
    m.eval()
    assert torch.equal(m.drop_condition(cond), cond)
    assert m.unconditional(3).shape == (3, 64, 64) and m.guidable
    plain = RQTransformer(PriorConfig(**SMALL))
    assert not plain.guidable and torch.equal(plain.train().drop_condition(cond), cond)
    with pytest.raises(InputError, match="condition dropout"):
        plain.unconditional(1)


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

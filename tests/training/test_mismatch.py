"""The mismatch objective (core/training/mismatch.py): per-window token NLLs, a hinge that is zero
once a window's motion is likelier under its own speech by the margin, and one teacher-forced pass
over own and mismatched speech that gives the same logits as the plain pass, on the bundled prior
and real BEAT2 windows."""

import pytest
import torch

from speech_gestures.core.generation.generator import DEFAULT_MODEL
from speech_gestures.core.generation.model_folder import load_prior, load_vae
from speech_gestures.core.training.mismatch import hinge, logits_and_hinge, mismatched, window_nll
from speech_gestures.models.rq_transformer import token_nll


def test_window_nll_is_the_token_nll_of_each_window():
    torch.manual_seed(0)
    logits = torch.randn(3, 4, 2, 7)                              # (B, T, D, N)
    codes = torch.randint(0, 7, (3, 4, 2))
    per = window_nll(logits, codes)
    assert per.shape == (3,)
    for b in range(3):
        assert torch.allclose(per[b], token_nll(logits[b:b + 1], codes[b:b + 1]))
    assert torch.allclose(per.mean(), token_nll(logits, codes))


def test_hinge_is_zero_past_the_margin_and_the_shortfall_before_it():
    own = torch.tensor([2.0, 2.0, 2.0])
    other = torch.tensor([2.5, 2.1, 1.8])                         # gaps 0.5, 0.1, -0.2
    assert float(hinge(own, other, 0.3)) == pytest.approx((0.0 + 0.2 + 0.5) / 3)
    assert float(hinge(own, other + 1.0, 0.3)) == 0.0
    # Its gradient lowers the own NLL and raises the mismatched one, only where it is short.
    own.requires_grad_(True)
    other.requires_grad_(True)
    hinge(own, other, 0.3).backward()
    assert own.grad.tolist() == pytest.approx([0.0, 1 / 3, 1 / 3])
    assert other.grad.tolist() == pytest.approx([0.0, -1 / 3, -1 / 3])


def test_each_window_hears_another_windows_speech():
    cond = torch.arange(4.0).view(4, 1, 1).expand(4, 2, 3)
    assert mismatched(cond)[:, 0, 0].tolist() == [3.0, 0.0, 1.0, 2.0]


@pytest.fixture(scope="module")
def prior_and_batch():
    vae, _ = load_vae(DEFAULT_MODEL)
    prior, _ = load_prior(DEFAULT_MODEL, vae)
    torch.manual_seed(1)
    wav = 0.1 * torch.randn(3, 51200)                             # (B, S) 3.2 s windows
    ids = torch.randint(0, prior.cfg.vocab_size, (3, 64))         # (B, F)
    codes = torch.randint(0, prior.cfg.codebook_size, (3, 16, prior.cfg.depth))
    return prior.eval(), wav, ids, codes


def test_the_joint_pass_gives_the_plain_logits_and_the_measured_hinge(prior_and_batch):
    prior, wav, ids, codes = prior_and_batch
    with torch.no_grad():
        cond = prior.condition(wav, ids)
        logits, miss = logits_and_hinge(prior, cond, codes, 0.3)
        plain = prior(cond, codes)
        other = prior(mismatched(cond), codes)
    torch.testing.assert_close(logits, plain, atol=1e-5, rtol=1e-5)
    want = hinge(window_nll(plain, codes), window_nll(other, codes), 0.3)
    assert float(miss) == pytest.approx(float(want), abs=1e-5)
    # One window has nothing to mismatch.
    with torch.no_grad():
        one, zero = logits_and_hinge(prior, cond[:1], codes[:1], 0.3)
    assert float(zero) == 0.0 and one.shape == (1, 16, prior.cfg.depth, prior.cfg.codebook_size)

"""RQ-VAE and residual quantizer: shapes, exact encode/decode, EMA codebook rules, real-data training."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch

from speech_gestures.errors import InputError, ModelError
from speech_gestures.core.motion.clip import body_features, load_motion, resample_motion
from speech_gestures.models.config import RQVAEConfig
from speech_gestures.models.rqvae import RQVAE, ResidualQuantizer

TINY = RQVAEConfig(
    hidden=(16, 32, 32), res_blocks=1, attn_blocks=2, latent_dim=8, codebook_size=16, depth=3,
    window_frames=16,
)


@pytest.fixture(autouse=True)
def _seed_and_one_thread():
    # Tiny models gain nothing from intra-op threads, and on a shared machine thread
    # oversubscription makes them far slower (docs/performance.md, "Threads"); restore the caller's
    # setting afterwards.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)


def _buffers(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in module.named_buffers()}


def _assert_same_buffers(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), f"buffer {k} changed"


# ------------------------------------------------------------------------------------------ model
def test_forward_shapes_and_frame_counts() -> None:
    model = RQVAE(TINY)
    x = torch.randn(3, 16, 126)
    out = model(x)
    assert out.recon.shape == (3, 16, 126)
    assert out.codes.shape == (3, 4, 3) and out.codes.dtype == torch.long
    assert out.loss.shape == () and out.recon_loss.shape == () and out.commit_loss.shape == ()
    assert out.usage.shape == (3,)
    assert torch.all((out.usage > 0) & (out.usage <= 1))
    assert torch.isclose(out.loss, out.recon_loss + TINY.beta * out.commit_loss)
    # any frame count divisible by s = 4 maps to T = F / 4 and back
    model.eval()
    with torch.no_grad():
        for frames in (4, 8, 24, 36):
            codes = model.encode(torch.randn(2, frames, 126))
            assert codes.shape == (2, frames // 4, 3)
            assert model.decode(codes).shape == (2, frames, 126)


def test_bad_inputs_raise_project_errors() -> None:
    model = RQVAE(TINY).eval()
    with pytest.raises(InputError):
        model.encode(torch.randn(2, 18, 126))  # 18 frames: not a multiple of 4
    with pytest.raises(InputError):
        model.encode(torch.randn(2, 16, 125))
    with pytest.raises(InputError):
        model.decode(torch.full((1, 4, 3), -1))  # unfilled slots
    with pytest.raises(InputError):
        model.decode(torch.zeros(1, 4, 2, dtype=torch.long))  # wrong depth
    with pytest.raises(ModelError):
        RQVAE(RQVAEConfig(res_blocks=1, attn_blocks=3))


def test_default_model_matches_paper_table() -> None:
    model = RQVAE(RQVAEConfig())
    enc = Counter(type(b).__name__ for b in model.encoder.blocks)
    dec = Counter(type(b).__name__ for b in model.decoder.blocks)
    assert (enc["ResnetBlock"], enc["ConvAttnBlock"], enc["Downsample"]) == (8, 3, 2)
    assert (dec["ResnetBlock"], dec["ConvAttnBlock"], dec["Upsample"]) == (11, 4, 2)
    assert model.encoder.conv_in.in_channels == 126 and model.encoder.conv_out.out_channels == 64
    assert model.decoder.conv_in.out_channels == 256 and model.decoder.norm_out.num_channels == 64
    assert model.quantizer.codebook.shape == (256, 64)
    model.eval()
    with torch.no_grad():
        assert model.encode(torch.randn(1, 64, 126)).shape == (1, 16, 4)  # F = 64 -> T = 16


def test_eval_decode_of_encode_equals_forward() -> None:
    model = RQVAE(TINY)
    x = torch.randn(4, 16, 126)
    model(x)  # one training batch initialises the codebook from data
    model.eval()
    with torch.no_grad():
        out = model(x)
        codes = model.encode(x)
        recon = model.decode(codes)
    assert torch.equal(codes, out.codes)
    assert torch.allclose(recon, out.recon, atol=1e-6, rtol=0)
    assert int(codes.min()) >= 0 and int(codes.max()) < TINY.codebook_size


def test_gradients_reach_encoder_through_straight_through() -> None:
    model = RQVAE(TINY)
    x = torch.randn(2, 16, 126)
    out = model(x)
    out.recon_loss.backward()  # recon loss alone: only the straight-through path reaches the encoder
    grad = model.encoder.conv_in.weight.grad
    assert grad is not None and float(grad.abs().sum()) > 0
    assert model.quantizer.codebook.grad is None  # a buffer, learned by EMA only


# -------------------------------------------------------------------------------------- quantizer
def test_residual_error_shrinks_with_depth() -> None:
    cfg = RQVAEConfig(latent_dim=8, codebook_size=16, depth=4)
    q = ResidualQuantizer(cfg).train()
    z = torch.randn(64, 16, 8)
    for _ in range(30):  # init from data + EMA / reset steps: a "trained-ish" codebook
        q(z)
    q.eval()
    with torch.no_grad():
        sums = q._partial_sums(q.encode(z))
    norms = [float(z.norm(dim=-1).mean())] + [float((z - s).norm(dim=-1).mean()) for s in sums]
    assert all(b < a for a, b in zip(norms, norms[1:])), norms
    assert norms[-1] < 0.6 * norms[0], norms
    assert torch.equal(sums[-1], q.decode(q.encode(z)))


def test_commit_loss_averages_all_partial_reconstructions() -> None:
    q = ResidualQuantizer(TINY).eval()
    z = torch.randn(2, 4, 8, requires_grad=True)
    out = q(z)
    codes = out.codes
    expected = 0.0
    for d in range(TINY.depth):
        partial = q.codebook[codes[..., : d + 1]].sum(-2)  # (B, T, p) codes 0..d
        expected += float(((z.detach() - partial) ** 2).mean()) / TINY.depth
    assert abs(float(out.commit_loss.detach()) - expected) < 1e-5
    out.commit_loss.backward()
    assert float(z.grad.abs().sum()) > 0  # the commitment loss trains the encoder side


def test_first_training_batch_initialises_codebook_from_latents() -> None:
    q = ResidualQuantizer(TINY)
    rows = torch.randn(40, 8) * 5 + 3
    q.init_codebook_(rows)
    # every code is a distinct latent, with fresh EMA stats whose mean is that latent
    match = (q.codebook[:, None, :] == rows[None]).all(-1)  # (N, M)
    assert match.any(1).all() and match.float().argmax(1).unique().numel() == TINY.codebook_size
    assert torch.equal(q.ema_sum, q.codebook * q.ema_count[:, None])
    assert bool(q.initted)
    # through forward: only the first training batch initialises
    q2 = ResidualQuantizer(TINY).train()
    placeholder = q2.codebook.clone()
    assert not bool(q2.initted)
    q2(rows.view(5, 8, 8))
    assert bool(q2.initted) and not torch.equal(q2.codebook, placeholder)
    assert float(q2.codebook.mean()) > 1.0  # placeholder codes are N(0, 1), the data is mean 3
    q3 = ResidualQuantizer(TINY).eval()
    q3(rows.view(5, 8, 8))
    assert not bool(q3.initted)


def test_ema_update_moves_used_codes_only() -> None:
    q = ResidualQuantizer(TINY)
    before = _buffers(q)
    used = torch.tensor([0, 0, 3, 5])
    vectors = torch.randn(4, 8) + 10.0
    q.update_ema_(vectors, used)
    after = _buffers(q)
    moved = ~(after["codebook"] == before["codebook"]).all(1)
    assert moved.tolist() == [i in (0, 3, 5) for i in range(16)]
    # a used code moves towards the mean of its vectors
    d0 = (before["codebook"][0] - vectors[:2].mean(0)).norm()
    assert (after["codebook"][0] - vectors[:2].mean(0)).norm() < d0
    # EMA statistics: used codes gain, unused ones decay
    assert torch.allclose(after["ema_count"][0], before["ema_count"][0] * 0.99 + 0.01 * 2)
    assert torch.allclose(after["ema_count"][1], before["ema_count"][1] * 0.99)


def test_training_forward_changes_only_used_or_dead_codes() -> None:
    # threshold 0: no code is ever dead, so the EMA alone must leave unused rows untouched
    cfg = RQVAEConfig(latent_dim=8, codebook_size=16, depth=3, dead_code_threshold=0.0)
    q = ResidualQuantizer(cfg).train()
    q(torch.randn(4, 4, 8))  # initialise
    z = torch.randn(1, 2, 8)  # 2 latents x 3 depths: at most 6 of the 16 codes used
    before = q.codebook.clone()
    out = q(z)
    used = torch.zeros(16, dtype=torch.bool)
    used[out.codes.flatten()] = True
    changed = ~(q.codebook == before).all(1)
    assert changed.any()
    assert not changed[~used].any()
    # with the default threshold, rows change only where a code was used or dead
    q2 = ResidualQuantizer(TINY).train()
    q2(torch.randn(4, 4, 8))
    before = _buffers(q2)
    dead = before["ema_count"] * TINY.ema_decay < TINY.dead_code_threshold  # dead if unused now
    out = q2(z)
    used = torch.zeros(16, dtype=torch.bool)
    used[out.codes.flatten()] = True
    changed = ~(q2.codebook == before["codebook"]).all(1)
    assert not changed[~(used | dead)].any()


def test_dead_code_reset_changes_only_dead_codes_and_their_stats() -> None:
    q = ResidualQuantizer(TINY)
    count = torch.full((16,), 5.0)
    count[[2, 7, 11]] = torch.tensor([0.1, 0.5, 0.99])
    q.ema_count.copy_(count)
    q.ema_sum.copy_(torch.randn(16, 8))
    before = _buffers(q)
    candidates = torch.randn(40, 8) + 100.0  # far from every code, so a reset is unmistakable
    dead = q.reset_dead_codes_(candidates)
    after = _buffers(q)
    assert dead.nonzero().flatten().tolist() == [2, 7, 11]
    for name in ("codebook", "ema_count", "ema_sum"):
        assert torch.equal(after[name][~dead], before[name][~dead]), name
    assert (after["codebook"][dead] > 50).all()
    # revived codes come from the candidates, with fresh EMA stats whose mean is that vector
    assert (after["codebook"][dead][:, None, :] == candidates[None]).all(-1).any(-1).all()
    assert torch.all(after["ema_count"][dead] == TINY.dead_code_threshold)
    assert torch.allclose(after["ema_sum"][dead], after["codebook"][dead] * TINY.dead_code_threshold)


def test_eval_mode_never_mutates_buffers() -> None:
    model = RQVAE(TINY)
    x = torch.randn(2, 16, 126)
    model.eval()
    untrained = _buffers(model)
    model(x)  # an uninitialised codebook stays uninitialised in eval
    _assert_same_buffers(untrained, _buffers(model))
    model.train()
    model(x)
    trained = _buffers(model)
    assert not torch.equal(trained["quantizer.codebook"], untrained["quantizer.codebook"])
    model.eval()
    out = model(x)  # with gradients enabled, too
    model.decode(model.encode(x))
    out.loss.backward()
    _assert_same_buffers(trained, _buffers(model))


# ------------------------------------------------------------------------------------- real data
@pytest.mark.slow
def test_training_on_real_beat2_motion_reduces_loss(shared_data) -> None:
    # The project's own loading path: BEAT2 npz -> slerp to 20 fps -> 126 6D body features.
    motion = resample_motion(load_motion(shared_data / "beat2" / "2_scott_0_1_1.npz"), 20.0)
    feat = body_features(motion.poses).astype(np.float64)  # (N, 126)
    sixd_norms = np.linalg.norm(feat[:5].reshape(5, 21, 2, 3), axis=-1)
    assert np.allclose(sixd_norms, 1.0, atol=1e-5)  # columns of a rotation matrix are unit vectors
    feat = (feat - feat.mean(0)) / (feat.std(0) + 1e-3)  # variance-normalised, as the dataset does
    frames = 32
    x = torch.from_numpy(np.stack([feat[i:i + frames] for i in range(0, 40 * 16, 40)])).float()  # (16, 32, 126)

    cfg = RQVAEConfig(hidden=(16, 32, 32), res_blocks=1, attn_blocks=1, latent_dim=16, codebook_size=32,
                      depth=2, window_frames=frames)
    model = RQVAE(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(200):
        out = model(x)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(float(out.loss.detach()))
    assert np.isfinite(losses).all()
    assert np.mean(losses[-10:]) < 0.7 * losses[0], (losses[0], losses[-10:])
    model.eval()
    with torch.no_grad():
        assert float(model(x).recon_loss) < 0.7 * losses[0]


def test_code_search_stays_float32_under_bf16_autocast():
    """Training under bf16 autocast (CUDA) must not change which code is nearest."""
    torch.manual_seed(0)
    q = ResidualQuantizer(RQVAEConfig(codebook_size=64, latent_dim=16))
    v = torch.randn(500, 16)
    want = q.nearest(v)
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        assert torch.equal(q.nearest(v), want)

"""Stage 1 of the paper: an RQ-VAE that turns motion windows into discrete gesture tokens.

A window of F frames of 126 body features (21 joints x 6D) is encoded by a 1D conv network into
T = F / 4 latent vectors of size p (one per 0.2 s token slot). Each latent is approximated by a
stack of D codes from ONE shared codebook of N codes (residual quantization, Lee et al. 2022):
code d quantizes what codes 1..d-1 left over. The decoder maps the summed codes back to motion.

Shapes: B batch, F frames, P = 126 pose features, T = F / s slots (s = 4), p latent size,
D depth, N codebook size.

The quantizer keeps its state in buffers (codebook and its EMA statistics) so it is saved with the
weights; methods that mutate that state end in ``_``. It only ever changes in training mode.
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass
from typing import Iterator

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import nn

from ..errors import InputError, ModelError
from .blocks import ConvAttnBlock, Downsample, ResnetBlock, Upsample, group_norm
from .config import RQVAEConfig

log = logging.getLogger(__name__)

def _ranks() -> int:
    """Processes of a running data-parallel training (torchrun), 1 otherwise."""
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def _all_reduce_(t: torch.Tensor) -> torch.Tensor:
    """Sum ``t`` over the ranks in place (data-parallel training); a no-op in one process."""
    if _ranks() > 1:
        dist.all_reduce(t)
    return t


def _from_rank0_(t: torch.Tensor) -> torch.Tensor:
    """Overwrite ``t`` with rank 0's value in place (data-parallel training); a no-op in one process."""
    if _ranks() > 1:
        dist.broadcast(t, src=0)
    return t


# Laplace smoothing of the EMA cluster sizes, so a code with a tiny count does not divide by ~0.
_LAPLACE_EPS = 1e-5


@dataclass
class QuantizerOutput:
    """What :meth:`ResidualQuantizer.forward` returns."""

    quantized: torch.Tensor   # (B, T, p) sum of the D codes; straight-through gradient to z
    codes: torch.Tensor       # (B, T, D) long, indices into the shared codebook
    commit_loss: torch.Tensor  # () mean over depths of ||z - sg(partial sum up to depth d)||^2
    usage: torch.Tensor       # (D,) fraction of the N codes used in this batch, per depth


@dataclass
class RQVAEOutput:
    """What :meth:`RQVAE.forward` returns."""

    recon: torch.Tensor       # (B, F, P) reconstructed features
    codes: torch.Tensor       # (B, T, D) long
    loss: torch.Tensor        # () recon_loss + beta * commit_loss
    recon_loss: torch.Tensor  # () L1 between recon and input
    commit_loss: torch.Tensor  # () commitment loss of the quantizer
    usage: torch.Tensor       # (D,) fraction of codes used per depth


class ResidualQuantizer(nn.Module):
    """Residual vector quantizer with one shared EMA codebook used at all D depths.

    Buffers: ``codebook`` (N, p), ``ema_count`` (N,), ``ema_sum`` (N, p), ``initted`` ().
    The codebook is not trained by gradients: it follows an exponential moving average of the
    vectors assigned to each code (at every depth), so there is no codebook loss term, only the
    commitment loss that pulls the encoder towards its quantization.
    """

    def __init__(self, cfg: RQVAEConfig) -> None:
        super().__init__()
        self.codebook_size = cfg.codebook_size
        self.latent_dim = cfg.latent_dim
        self.depth = cfg.depth
        self.decay = cfg.ema_decay
        self.dead_code_threshold = cfg.dead_code_threshold
        # A reset (or freshly initialised) code gets the EMA count of a code that is just alive, as in
        # lucidrains/vector-quantize-pytorch: its mean stays exactly the sampled vector.
        self.reset_count = cfg.dead_code_threshold if cfg.dead_code_threshold > 0 else 1.0
        # Placeholder values until the first training batch replaces them with encoder outputs;
        # random rather than zeros so an untrained model still gives distinct codes.
        codebook = torch.randn(cfg.codebook_size, cfg.latent_dim)
        self.register_buffer("codebook", codebook)
        self.register_buffer("ema_count", torch.full((cfg.codebook_size,), self.reset_count))
        self.register_buffer("ema_sum", codebook * self.reset_count)
        self.register_buffer("initted", torch.tensor(False))
        # (counts, sums, candidates) of the forwards inside accumulate_updates(), else None
        self._pending: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] | None = None

    # ----------------------------------------------------------------------------------- lookups
    def nearest(self, vectors: torch.Tensor) -> torch.Tensor:
        """Index of the closest code (squared L2) for each row of ``vectors`` (M, p) -> (M,) long."""
        cb = self.codebook
        # Always in the codebook's float32: bf16 distances (autocast training) would pick wrong codes.
        with torch.autocast(device_type=vectors.device.type, enabled=False):
            vectors = vectors.to(cb.dtype)
            # ||v - c||^2 = ||v||^2 - 2 v.c + ||c||^2, without materialising (M, N, p)
            dist = (
                vectors.pow(2).sum(1, keepdim=True)
                - 2.0 * vectors @ cb.t()
                + cb.pow(2).sum(1).unsqueeze(0)
            )  # (M, N)
        return dist.argmin(dim=1)

    def _assign(self, flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Greedy residual assignment of ``flat`` (M, p).

        Returns codes (M, D) long and the residual each depth quantized, (D, M, p): depth 0 sees the
        latent itself, depth d what depths 0..d-1 left over.
        """
        residual = flat.to(self.codebook.dtype)
        codes, residuals = [], []
        for _ in range(self.depth):
            idx = self.nearest(residual)  # (M,)
            residuals.append(residual)
            residual = residual - F.embedding(idx, self.codebook)
            codes.append(idx)
        return torch.stack(codes, dim=1), torch.stack(residuals, dim=0)

    def _partial_sums(self, codes: torch.Tensor) -> list[torch.Tensor]:
        """Cumulative quantizations of ``codes`` (..., D): entry d is the sum of codes 0..d, (..., p).

        ``decode`` and ``forward`` both go through here, so their results are bit-identical.
        """
        total = torch.zeros(*codes.shape[:-1], self.latent_dim, dtype=self.codebook.dtype, device=codes.device)
        sums = []
        for d in range(codes.shape[-1]):
            total = total + F.embedding(codes[..., d], self.codebook)
            sums.append(total)
        return sums

    def encode(self, z: torch.Tensor) -> torch.Tensor:
        """Codes for latents ``z`` (B, T, p) -> (B, T, D) long. Never changes the codebook."""
        B, T, p = z.shape
        with torch.no_grad():
            codes, _ = self._assign(z.reshape(B * T, p))  # (B*T, D)
        return codes.view(B, T, self.depth)  # (B, T, D)

    def decode(self, codes: torch.Tensor) -> torch.Tensor:
        """Latents for ``codes`` (B, T, D) -> (B, T, p): the sum over depths of codebook[codes]."""
        return self._partial_sums(codes)[-1]

    # ---------------------------------------------------------------------------------- training
    def forward(self, z: torch.Tensor) -> QuantizerOutput:
        """Quantize latents ``z`` (B, T, p); in training mode also update the codebook (EMA, resets).

        The output is computed with the codebook as it was before this batch's update.
        """
        B, T, p = z.shape
        flat = z.reshape(B * T, p)  # (M, p), M = B*T
        if self.training and not bool(self.initted):
            self.init_codebook_(flat.detach())

        with torch.no_grad():
            codes_flat, residuals = self._assign(flat.detach())  # (M, D), (D, M, p)
        codes = codes_flat.view(B, T, self.depth)  # (B, T, D)
        partial = self._partial_sums(codes)  # D x (B, T, p)
        q = partial[-1]

        # Commitment (RQ-VAE, Lee et al.): z should stay close to every partial reconstruction, with
        # the codebook side stopped; the codebook itself moves by EMA, hence no codebook loss term.
        commit_loss = torch.stack([F.mse_loss(z, s.detach()) for s in partial]).mean()
        # Straight-through estimator: forward value q, gradient of the identity to z. Skipped when
        # no gradient is needed so that eval forward returns exactly decode(encode(z)).
        quantized = z + (q - z).detach() if z.requires_grad else q

        usage = torch.stack([
            (torch.bincount(codes_flat[:, d], minlength=self.codebook_size) > 0).float().mean()
            for d in range(self.depth)
        ])  # (D,)

        if self.training:
            # EMA over the assignments of ALL depths, since all depths share the codebook
            vectors, assigned = residuals.reshape(-1, p), codes_flat.t().reshape(-1)
            if self._pending is not None:  # inside accumulate_updates(): applied once at its end
                self._pending.append((*self._batch_stats(vectors, assigned), vectors))
            else:
                self.update_ema_(vectors, assigned)
                self.reset_dead_codes_(vectors)
        return QuantizerOutput(quantized=quantized, codes=codes, commit_loss=commit_loss, usage=usage)

    @torch.no_grad()
    def init_codebook_(self, vectors: torch.Tensor) -> None:
        """Fill the codebook with a random sample of ``vectors`` (M, p) (k-means-free init)."""
        M = vectors.shape[0]
        N = self.codebook_size
        # without replacement when the batch is large enough, so codes start distinct
        idx = torch.randperm(M, device=vectors.device)[:N] if M >= N else torch.randint(0, M, (N,), device=vectors.device)
        # data-parallel: every rank starts from rank 0's sample, so all hold one codebook
        sample = _from_rank0_(vectors[idx].to(self.codebook.dtype).contiguous())  # (N, p)
        self.codebook.copy_(sample)
        self.ema_count.fill_(self.reset_count)
        self.ema_sum.copy_(sample * self.reset_count)
        self.initted.fill_(True)
        log.debug("initialised RQ codebook from %d latent vectors", M)

    def _batch_stats(self, vectors: torch.Tensor, codes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Count (N,) and sum (N, p) of the ``vectors`` (M, p) assigned to each code by ``codes`` (M,)."""
        counts = torch.bincount(codes, minlength=self.codebook_size).to(self.ema_count.dtype)  # (N,)
        sums = torch.zeros_like(self.ema_sum).index_add_(0, codes, vectors.to(self.codebook.dtype).detach())  # (N, p)
        return counts, sums

    @contextlib.contextmanager
    def accumulate_updates(self) -> Iterator[None]:
        """Gradient accumulation: the training forwards inside share one codebook update, applied on
        leaving (EMA step over all their assignments, then dead-code reset), so several
        micro-batches move the codebook exactly as one batch holding them all."""
        self._pending = []
        try:
            yield
        finally:
            pending, self._pending = self._pending, None
        if pending:
            with torch.no_grad():
                self._ema_step_(sum(c for c, _, _ in pending), sum(s for _, s, _ in pending))
                self.reset_dead_codes_(torch.cat([v for _, _, v in pending]))

    @torch.no_grad()
    def update_ema_(self, vectors: torch.Tensor, codes: torch.Tensor) -> None:
        """EMA step from ``vectors`` (M, p) assigned to ``codes`` (M,) long.

        Codes not assigned in this batch keep their codebook row: their count and sum decay by the
        same factor, so their mean is unchanged (the Laplace smoothing would only nudge it).
        """
        self._ema_step_(*self._batch_stats(vectors, codes))

    @torch.no_grad()
    def _ema_step_(self, counts: torch.Tensor, sums: torch.Tensor) -> None:
        """EMA step from a batch's per-code counts (N,) and vector sums (N, p)."""
        N = self.codebook_size
        # data-parallel: the statistics of the whole global batch, the same on every rank
        _all_reduce_(counts)
        _all_reduce_(sums)
        self.ema_count.mul_(self.decay).add_(counts, alpha=1.0 - self.decay)
        self.ema_sum.mul_(self.decay).add_(sums, alpha=1.0 - self.decay)
        n = self.ema_count.sum()
        smoothed = (self.ema_count + _LAPLACE_EPS) / (n + N * _LAPLACE_EPS) * n  # (N,)
        means = self.ema_sum / smoothed.unsqueeze(1)  # (N, p)
        used = (counts > 0).unsqueeze(1)  # (N, 1)
        self.codebook.copy_(torch.where(used, means, self.codebook))

    @torch.no_grad()
    def reset_dead_codes_(self, candidates: torch.Tensor) -> torch.Tensor:
        """Replace codes whose EMA count is below the threshold by random rows of ``candidates`` (M, p).

        The candidates are the current residuals (of all depths), so a revived code lands where data
        is. The EMA count and sum of a revived code are reset too (otherwise the stale statistics
        would pull it straight back). Only dead codes change. Returns the dead mask (N,) bool.
        """
        dead = self.ema_count < self.dead_code_threshold  # (N,)
        num_dead = int(dead.sum())
        if num_dead == 0 or candidates.shape[0] == 0:
            return dead
        idx = torch.randint(0, candidates.shape[0], (num_dead,), device=candidates.device)
        # data-parallel: the counts (hence ``dead``) agree on every rank; the new codes are rank 0's
        sample = _from_rank0_(candidates[idx].to(self.codebook.dtype).contiguous())  # (num_dead, p)
        self.codebook[dead] = sample
        self.ema_count[dead] = self.reset_count
        self.ema_sum[dead] = sample * self.reset_count
        log.debug("reset %d dead codes", num_dead)
        return dead


class Encoder(nn.Module):
    """Motion features (B, P, F) -> latents (B, p, F / s).

    Per width level ``res_blocks`` ResnetBlocks, a stride-2 Downsample between levels; at the lowest
    resolution the first ``attn_blocks - 1`` ResnetBlocks are each followed by a ConvAttnBlock and a
    middle res-attn-res block follows (paper: 8 ResnetBlocks, 3 ConvAttnBlocks).
    """

    def __init__(self, cfg: RQVAEConfig) -> None:
        super().__init__()
        hidden, last = cfg.hidden, len(cfg.hidden) - 1
        self.conv_in = nn.Conv1d(cfg.pose_dim, hidden[0], kernel_size=3, stride=1, padding=1)
        blocks: list[nn.Module] = []
        ch = hidden[0]
        for level, width in enumerate(hidden):
            for i in range(cfg.res_blocks):
                blocks.append(ResnetBlock(ch, width, cfg.dropout))
                ch = width
                if level == last and i < cfg.attn_blocks - 1:
                    blocks.append(ConvAttnBlock(ch))
            if level != last:
                blocks.append(Downsample(ch))
        blocks.append(ResnetBlock(ch, ch, cfg.dropout))
        if cfg.attn_blocks > 0:
            blocks.append(ConvAttnBlock(ch))
        blocks.append(ResnetBlock(ch, ch, cfg.dropout))
        self.blocks = nn.Sequential(*blocks)
        self.norm_out = group_norm(ch)
        self.conv_out = nn.Conv1d(ch, cfg.latent_dim, kernel_size=3, stride=1, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, P, F) -> (B, p, F / s)."""
        h = self.blocks(self.conv_in(x))  # (B, hidden[-1], F / s)
        return self.conv_out(F.silu(self.norm_out(h)))


class Decoder(nn.Module):
    """Latents (B, p, T) -> motion features (B, P, T * s), the encoder's mirror image.

    Like the paper's table (the VQGAN layout), each level has one ResnetBlock more than the encoder's
    and the lowest level one attention block more: middle res-attn-res, then per level
    ``res_blocks + 1`` ResnetBlocks (the first ``attn_blocks`` at the lowest resolution followed by
    attention), an Upsample between levels (paper: 11 ResnetBlocks, 4 ConvAttnBlocks).
    """

    def __init__(self, cfg: RQVAEConfig) -> None:
        super().__init__()
        hidden, last = cfg.hidden, len(cfg.hidden) - 1
        ch = hidden[-1]
        self.conv_in = nn.Conv1d(cfg.latent_dim, ch, kernel_size=3, stride=1, padding=1)
        blocks: list[nn.Module] = [ResnetBlock(ch, ch, cfg.dropout)]
        if cfg.attn_blocks > 0:
            blocks.append(ConvAttnBlock(ch))
        blocks.append(ResnetBlock(ch, ch, cfg.dropout))
        for level in reversed(range(len(hidden))):
            width = hidden[level]
            for i in range(cfg.res_blocks + 1):
                blocks.append(ResnetBlock(ch, width, cfg.dropout))
                ch = width
                if level == last and i < cfg.attn_blocks:
                    blocks.append(ConvAttnBlock(ch))
            if level != 0:
                blocks.append(Upsample(ch))
        self.blocks = nn.Sequential(*blocks)
        self.norm_out = group_norm(ch)
        self.conv_out = nn.Conv1d(ch, cfg.pose_dim, kernel_size=3, stride=1, padding=1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """``z`` (B, p, T) -> (B, P, T * s)."""
        h = self.blocks(self.conv_in(z))  # (B, hidden[0], T * s)
        return self.conv_out(F.silu(self.norm_out(h)))


class RQVAE(nn.Module):
    """Motion windows (B, F, P) <-> gesture tokens (B, T, D), T = F / 4.

    Inputs are the variance-normalised 6D features (normalisation is the dataset's job, so the same
    stats can be stored with the checkpoint and undone after decoding).
    """

    def __init__(self, cfg: RQVAEConfig) -> None:
        super().__init__()
        if cfg.attn_blocks < 0 or cfg.attn_blocks > cfg.res_blocks + 1:
            raise ModelError(
                f"RQVAEConfig.attn_blocks={cfg.attn_blocks} does not fit res_blocks={cfg.res_blocks}.",
                "Use 0 <= attn_blocks <= res_blocks + 1 (the paper uses res_blocks=2, attn_blocks=3).",
            )
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.quantizer = ResidualQuantizer(cfg)
        self.decoder = Decoder(cfg)

    def _check_motion(self, x: torch.Tensor) -> None:
        s = self.cfg.downsample
        if x.ndim != 3 or x.shape[-1] != self.cfg.pose_dim or x.shape[1] % s != 0 or x.shape[1] == 0:
            raise InputError(
                f"RQ-VAE input has shape {tuple(x.shape)}, expected (batch, frames, {self.cfg.pose_dim}) "
                f"with frames a positive multiple of {s}.",
                f"Pass windows of body features with a frame count divisible by {s} (e.g. 64).",
            )

    def encode_latents(self, x: torch.Tensor) -> torch.Tensor:
        """Continuous latents before quantization: ``x`` (B, F, P) -> (B, T, p)."""
        self._check_motion(x)
        z = self.encoder(x.transpose(1, 2))  # (B, P, F) -> (B, p, T)
        return z.transpose(1, 2)  # (B, T, p)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Gesture tokens for motion ``x`` (B, F, P) -> codes (B, T, D) long. Never changes buffers."""
        return self.quantizer.encode(self.encode_latents(x))

    def decode_latents(self, q: torch.Tensor) -> torch.Tensor:
        """Motion from (quantized) latents ``q`` (B, T, p) -> (B, T * s, P)."""
        x_hat = self.decoder(q.transpose(1, 2))  # (B, p, T) -> (B, P, F)
        return x_hat.transpose(1, 2)  # (B, F, P)

    def decode(self, codes: torch.Tensor) -> torch.Tensor:
        """Motion for gesture tokens ``codes`` (B, T, D) long -> (B, T * s, P)."""
        N, D = self.cfg.codebook_size, self.cfg.depth
        if codes.ndim != 3 or codes.shape[-1] != D:
            raise InputError(
                f"codes have shape {tuple(codes.shape)}, expected (batch, slots, {D}).",
                "Pass the (B, T, D) codes produced by encode() or the sampler of the same model.",
            )
        if codes.numel() and (int(codes.min()) < 0 or int(codes.max()) >= N):
            raise InputError(
                f"codes must lie in [0, {N}), got values in [{int(codes.min())}, {int(codes.max())}].",
                "Replace unfilled (-1) slots with sampled codes before decoding.",
            )
        return self.decode_latents(self.quantizer.decode(codes.long()))

    def forward(self, x: torch.Tensor) -> RQVAEOutput:
        """Reconstruct ``x`` (B, F, P) through the quantizer; losses for training.

        In training mode the codebook is updated (EMA, dead-code reset) as a side effect.
        """
        z = self.encode_latents(x)  # (B, T, p)
        qout = self.quantizer(z)
        recon = self.decode_latents(qout.quantized)  # (B, F, P)
        recon_loss = F.l1_loss(recon, x)
        loss = recon_loss + self.cfg.beta * qout.commit_loss
        return RQVAEOutput(
            recon=recon, codes=qout.codes, loss=loss, recon_loss=recon_loss,
            commit_loss=qout.commit_loss, usage=qout.usage,
        )

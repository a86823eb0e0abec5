"""The self-attention block shared by the temporal and the depth transformer.

One implementation for training and for cached sampling: ``forward(x, past)`` takes the keys and
values of the positions already seen (a ``KVCache``) and returns them extended by the new positions.
Nothing is cached inside the module, so the caller owns (and can drop, copy or batch) the cache.
The cache's buffers are preallocated for the whole sequence, so a sampling step writes its one new
position in place instead of copying the whole cache with ``torch.cat``; a cache may also carry a
prefix shared by groups of rows (a window's condition, the same for its K candidates), stored and
read once per group: at sampling, reading the keys / values is what a step's attention costs.

Layout (supplementary "SelfAttnBlock"): pre-LayerNorm, causal multi-head attention, attention and
residual dropout, then a 4x GELU MLP. The paper's separate query / key / value Linear layers are one
fused ``qkv`` Linear (rows: query, key, value), one matmul instead of three; checkpoints saved with
the separate ``query`` / ``key`` / ``value`` weights still load (``_fuse_qkv_weights``).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import ModelError


class KVCache:
    """Keys and values of one block's attention for the positions seen so far.

    k, v: (B, H, capacity, C/H) buffers; positions 0..length-1 are filled. ``append`` writes new
    positions after ``length`` and returns a longer cache on the same buffers, so a cache object
    never changes once made (appending twice to the same cache overwrites the first append).

    prefix: optional keys and values (Wp, H, F, C/H) that precede every row's own positions and are
    shared by groups of rows: with B = K * Wp, row k * Wp + j sees prefix row j (the condition of
    window j, the same for its K candidates). It is stored and read once per window, not per row.
    """

    __slots__ = ("k", "v", "length", "prefix")

    def __init__(self, k: Tensor, v: Tensor, length: int | None = None,
                 prefix: tuple[Tensor, Tensor] | None = None) -> None:
        self.k, self.v = k, v
        self.length = k.shape[2] if length is None else length
        self.prefix = prefix

    @classmethod
    def empty(cls, batch: int, heads: int, head_dim: int, capacity: int, like: Tensor) -> "KVCache":
        """Room for ``capacity`` positions of ``batch`` rows, dtype and device of ``like``."""
        shape = (batch, heads, capacity, head_dim)
        return cls(like.new_empty(shape), like.new_empty(shape), 0)

    @property
    def capacity(self) -> int:
        return self.k.shape[2]

    @property
    def keys(self) -> Tensor:
        return self.k[:, :, : self.length]  # (B, H, P, C/H) own positions, after the prefix

    @property
    def values(self) -> Tensor:
        return self.v[:, :, : self.length]  # (B, H, P, C/H)

    def append(self, k: Tensor, v: Tensor) -> "KVCache":
        """k, v (B, H, L, C/H) of L new positions -> the cache of P + L positions (same buffers)."""
        end = self.length + k.shape[2]
        if end > self.capacity:
            raise ModelError(f"KV cache of {self.capacity} positions cannot take {end}",
                             "preallocate the cache for the whole sequence")
        self.k[:, :, self.length: end] = k
        self.v[:, :, self.length: end] = v
        return KVCache(self.k, self.v, end, self.prefix)

    def cleared(self) -> "KVCache":
        """An empty cache on the same buffers (for the next sequence of the same batch)."""
        return KVCache(self.k, self.v, 0, self.prefix)

    def shared(self, candidates: int, capacity: int) -> "KVCache":
        """An empty cache for ``candidates`` rows per row of this one, which becomes their prefix.

        This cache (Wp, H, F, C/H) holds each window's condition; the result has K * Wp rows (row
        k * Wp + j sees prefix row j) and room for ``capacity`` own positions of each row.
        """
        wp, h, _, c = self.keys.shape
        out = KVCache.empty(candidates * wp, h, c, capacity, self.k)
        out.prefix = (self.keys.contiguous(), self.values.contiguous())
        return out


def _attend_with_prefix(q: Tensor, k: Tensor, v: Tensor, prefix: tuple[Tensor, Tensor]) -> Tensor:
    """Causal attention of q over [shared prefix, own keys], one softmax over both.

    q (B, H, L, C/H) the last L of the P own positions k, v (B, H, P, C/H); prefix keys / values
    (Wp, H, F, C/H), row j shared by rows k * Wp + j. Returns y (B, H, L, C/H). Sampling only (no
    attention dropout).
    """
    pk, pv = prefix
    b, h, length, c = q.shape
    wp, f, p = pk.shape[0], pk.shape[2], k.shape[2]
    kc = b // wp  # candidates per window
    scale = c ** -0.5

    def by_window(x: Tensor) -> Tensor:  # (K * Wp, H, L, X) -> (Wp, H, K * L, X)
        return x.view(kc, wp, h, length, -1).permute(1, 2, 0, 3, 4).reshape(wp, h, kc * length, -1)

    def by_row(x: Tensor) -> Tensor:  # (Wp, H, K * L, X) -> (K * Wp, H, L, X)
        return x.view(wp, h, kc, length, -1).permute(2, 0, 1, 3, 4).reshape(b, h, length, -1)

    # Scores against the prefix: the K candidates of a window share its prefix keys, so they are
    # the query rows of one matmul per (window, head).
    s_prefix = by_window(q) @ pk.transpose(-1, -2) * scale  # (Wp, H, K * L, F)
    s_own = q @ k.transpose(-1, -2) * scale  # (B, H, L, P)
    if length > 1:  # new position i (absolute P - L + i) sees own keys 0..P - L + i
        mask = torch.ones(length, p, dtype=torch.bool, device=q.device).tril(diagonal=p - length)
        s_own = s_own.masked_fill(~mask, float("-inf"))
    att = torch.softmax(torch.cat((s_prefix, by_window(s_own)), dim=-1), dim=-1)  # (Wp, H, K*L, F+P)
    y_prefix = by_row(att[..., :f] @ pv)  # (B, H, L, C/H)
    return y_prefix + by_row(att[..., f:].contiguous()) @ v  # (B, H, L, C/H)


def _fuse_qkv_weights(state_dict: dict, prefix: str, *args) -> None:
    """Load-time hook: a checkpoint's separate query / key / value Linear -> the fused ``qkv``."""
    names = [f"{prefix}{part}.{p}" for part in ("query", "key", "value") for p in ("weight", "bias")]
    if f"{prefix}qkv.weight" in state_dict or not all(n in state_dict for n in names):
        return
    for p in ("weight", "bias"):
        parts = [state_dict.pop(f"{prefix}{part}.{p}") for part in ("query", "key", "value")]
        state_dict[f"{prefix}qkv.{p}"] = torch.cat(parts, dim=0)  # (3C, C) / (3C,)


class CausalSelfAttention(nn.Module):
    """Multi-head self-attention in which a position attends to itself and to earlier positions."""

    def __init__(self, width: int, heads: int, dropout: float) -> None:
        super().__init__()
        if width % heads != 0:
            raise ModelError(f"transformer width {width} is not divisible by {heads} heads",
                             "choose a width that is a multiple of the number of heads")
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)  # query, key, value projections, fused
        self.proj = nn.Linear(width, width)
        self.attn_drop_p = dropout  # applied inside scaled_dot_product_attention
        self.resid_drop = nn.Dropout(dropout)
        self._register_load_state_dict_pre_hook(_fuse_qkv_weights)

    def forward(self, x: Tensor, past: KVCache | None = None) -> tuple[Tensor, KVCache]:
        """x (B, L, C) new positions; past the keys/values (B, H, P, C/H) of the P earlier ones.

        Returns y (B, L, C) and the present cache of P + L positions (past's buffers, or for no
        past a cache holding just the L new ones).
        """
        b, length, c = x.shape
        qkv = self.qkv(x).view(b, length, 3, self.heads, c // self.heads)  # (B, L, 3, H, C/H)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, H, L, C/H)
        if past is None:
            present = KVCache(k, v)
        else:
            present = past.append(k, v)  # written in place after the P cached positions
            k, v = present.keys, present.values  # (B, H, P + L, C/H)
        past_len = k.shape[2] - length
        drop = self.attn_drop_p if self.training else 0.0
        if present.prefix is not None:
            y = _attend_with_prefix(q, k, v, present.prefix)
        elif past_len == 0 and length == 1:
            y = v  # a lone position attends only to itself (softmax over one key = 1)
        elif past_len == 0:
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=drop, is_causal=True)
        elif length == 1:
            # One new position may see every cached one: no mask needed.
            y = F.scaled_dot_product_attention(q, k, v, dropout_p=drop)
        else:
            # is_causal aligns the triangle top-left, which is wrong once keys outnumber queries:
            # new query i sits at absolute position past_len + i and sees keys 0..past_len + i.
            mask = torch.ones(length, past_len + length, dtype=torch.bool, device=x.device)
            mask = mask.tril(diagonal=past_len)  # (L, P + L)
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=drop)
        y = y.transpose(1, 2).contiguous().view(b, length, c)  # (B, L, C)
        return self.resid_drop(self.proj(y)), present


class SelfAttentionBlock(nn.Module):
    """Pre-LN transformer block: x + attn(ln1(x)), then x + mlp(ln2(x))."""

    def __init__(self, width: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(width)
        self.attn = CausalSelfAttention(width, heads, dropout)
        self.ln2 = nn.LayerNorm(width)
        self.mlp = nn.Sequential(
            nn.Linear(width, 4 * width),
            nn.GELU(),
            nn.Linear(4 * width, width),
            nn.Dropout(dropout),
        )

    def forward(self, x: Tensor, past: KVCache | None = None) -> tuple[Tensor, KVCache]:
        """x (B, L, C), past of P positions -> y (B, L, C), present of P + L positions."""
        a, present = self.attn(self.ln1(x), past)
        x = x + a
        x = x + self.mlp(self.ln2(x))
        return x, present


def run_blocks(blocks: nn.ModuleList, x: Tensor,
               past: list[KVCache] | None = None) -> tuple[Tensor, list[KVCache]]:
    """Run a stack of blocks; ``past`` holds one cache per block (or None), the result likewise."""
    present = []
    for i, block in enumerate(blocks):
        x, kv = block(x, None if past is None else past[i])
        present.append(kv)
    return x, present


def empty_caches(blocks: nn.ModuleList, batch: int, capacity: int, like: Tensor) -> list[KVCache]:
    """One empty cache per block of the stack, room for ``capacity`` positions of ``batch`` rows."""
    caches = []
    for block in blocks:
        heads, width = block.attn.heads, block.attn.proj.in_features
        caches.append(KVCache.empty(batch, heads, width // heads, capacity, like))
    return caches

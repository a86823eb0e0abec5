"""The self-attention block shared by the temporal and the depth transformer.

One implementation for training and for cached sampling: ``forward(x, past_kv)`` takes the keys and
values of the positions already seen and returns them extended by the new positions. Nothing is
cached inside the module, so the caller owns (and can drop, copy or batch) the cache.

Layout (supplementary "SelfAttnBlock"): pre-LayerNorm, causal multi-head attention with separate
key / query / value / proj Linear layers, attention and residual dropout, then a 4x GELU MLP.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import ModelError

# Keys and values of one block's attention, each (B, H, P, C / H) for P positions seen so far.
KV = tuple[Tensor, Tensor]


class CausalSelfAttention(nn.Module):
    """Multi-head self-attention in which a position attends to itself and to earlier positions."""

    def __init__(self, width: int, heads: int, dropout: float) -> None:
        super().__init__()
        if width % heads != 0:
            raise ModelError(f"transformer width {width} is not divisible by {heads} heads",
                             "choose a width that is a multiple of the number of heads")
        self.heads = heads
        self.key = nn.Linear(width, width)
        self.query = nn.Linear(width, width)
        self.value = nn.Linear(width, width)
        self.proj = nn.Linear(width, width)
        self.attn_drop_p = dropout  # applied inside scaled_dot_product_attention
        self.resid_drop = nn.Dropout(dropout)

    def _split(self, x: Tensor) -> Tensor:
        b, length, c = x.shape
        return x.view(b, length, self.heads, c // self.heads).transpose(1, 2)  # (B, H, L, C/H)

    def forward(self, x: Tensor, past_kv: KV | None = None) -> tuple[Tensor, KV]:
        """x (B, L, C) new positions; past_kv keys/values (B, H, P, C/H) of the P earlier ones.

        Returns y (B, L, C) and the present keys/values (B, H, P + L, C/H).
        """
        b, length, c = x.shape
        q, k, v = self._split(self.query(x)), self._split(self.key(x)), self._split(self.value(x))
        if past_kv is not None:
            k = torch.cat((past_kv[0], k), dim=2)  # (B, H, P + L, C/H)
            v = torch.cat((past_kv[1], v), dim=2)
        present = (k, v)
        past_len = k.shape[2] - length
        drop = self.attn_drop_p if self.training else 0.0
        if past_len == 0:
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

    def forward(self, x: Tensor, past_kv: KV | None = None) -> tuple[Tensor, KV]:
        """x (B, L, C), past_kv (B, H, P, C/H) each -> y (B, L, C), present (B, H, P + L, C/H) each."""
        a, present = self.attn(self.ln1(x), past_kv)
        x = x + a
        x = x + self.mlp(self.ln2(x))
        return x, present


def run_blocks(blocks: nn.ModuleList, x: Tensor,
               past: list[KV] | None = None) -> tuple[Tensor, list[KV]]:
    """Run a stack of blocks; ``past`` holds one KV per block (or None), the result likewise."""
    present = []
    for i, block in enumerate(blocks):
        x, kv = block(x, None if past is None else past[i])
        present.append(kv)
    return x, present

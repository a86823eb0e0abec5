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
    """Keys and values of one block's attention for the positions seen so far, preallocated.

    The B rows of the batch form G groups of ``group`` rows: row r * G + j is member r of group j
    (for sampling: candidate r of window j). A group's members share its first ``prefix``
    positions (the window's condition), stored once; after the prefix the members' own positions
    interleave, own position s of member r at ``prefix + s * group + r``, so the filled positions
    ``prefix + length * group`` stay one contiguous run. A plain cache has G = B, group 1, prefix 0.

    k, v: (G, H, N, C/H) buffers. ``append`` writes new positions after the filled ones and returns
    a longer cache on the same buffers, so a cache object never changes once made (appending twice
    to the same cache overwrites the first append).
    """

    __slots__ = ("k", "v", "length", "group", "prefix", "member_mask")

    def __init__(self, k: Tensor, v: Tensor, length: int | None = None, group: int = 1,
                 prefix: int = 0, member_mask: Tensor | None = None) -> None:
        self.k, self.v = k, v
        self.group, self.prefix = group, prefix
        self.length = (k.shape[2] - prefix) // group if length is None else length
        # (group, N) bool: member r's query may see key n (the prefix and r's own positions).
        self.member_mask = member_mask

    @classmethod
    def empty(cls, batch: int, heads: int, head_dim: int, capacity: int, like: Tensor) -> "KVCache":
        """A plain cache with room for ``capacity`` positions of ``batch`` rows, dtype / device of ``like``."""
        shape = (batch, heads, capacity, head_dim)
        return cls(like.new_empty(shape), like.new_empty(shape), 0)

    @property
    def capacity(self) -> int:
        """Own positions per row that fit."""
        return (self.k.shape[2] - self.prefix) // self.group

    @property
    def filled(self) -> int:
        """Positions of the buffers in use: the prefix and every member's own positions."""
        return self.prefix + self.length * self.group

    @property
    def keys(self) -> Tensor:
        return self.k[:, :, : self.filled]  # (G, H, prefix + length * group, C/H)

    @property
    def values(self) -> Tensor:
        return self.v[:, :, : self.filled]

    def to_groups(self, x: Tensor) -> Tensor:
        """Rows (B, H, L, X) -> groups (G, H, L * group, X), member r of step i at i * group + r."""
        b, h, length, c = x.shape
        g = self.group
        return x.view(g, b // g, h, length, c).permute(1, 2, 3, 0, 4).reshape(b // g, h, length * g, c)

    def to_rows(self, x: Tensor) -> Tensor:
        """Groups (G, H, L * group, X) -> rows (B, H, L, X); the inverse of ``to_groups``."""
        n, h, lg, c = x.shape
        g = self.group
        return x.view(n, h, lg // g, g, c).permute(3, 0, 1, 2, 4).reshape(g * n, h, lg // g, c)

    def append(self, k: Tensor, v: Tensor) -> "KVCache":
        """k, v (B, H, L, C/H) of L new positions per row -> the cache L positions longer."""
        start, length = self.filled, self.length + k.shape[2]
        if length > self.capacity:
            raise ModelError(f"KV cache of {self.capacity} positions cannot take {length}",
                             "preallocate the cache for the whole sequence")
        end = self.prefix + length * self.group
        self.k[:, :, start:end] = self.to_groups(k)
        self.v[:, :, start:end] = self.to_groups(v)
        return KVCache(self.k, self.v, length, self.group, self.prefix, self.member_mask)

    def cleared(self, rows: int | None = None) -> "KVCache":
        """The cache without own positions, on the same buffers (the next sequence of the batch).

        ``rows``: a plain cache for only the first ``rows`` rows of the buffers (a smaller batch).
        """
        if rows is None:
            return KVCache(self.k, self.v, 0, self.group, self.prefix, self.member_mask)
        if self.group != 1 or self.prefix:
            raise ModelError("only a plain KV cache can be cut to fewer rows", "clear it whole")
        return KVCache(self.k[:rows], self.v[:rows], 0)

    def shared(self, group: int, capacity: int) -> "KVCache":
        """A cache for ``group`` members of each row of this plain one, whose keys become their prefix.

        This cache (G, H, F, C/H) holds each window's condition; the result has B = group * G rows
        (row r * G + j is member r of window j) and room for ``capacity`` own positions per row.
        """
        if self.group != 1 or self.prefix:
            raise ModelError("a shared prefix must come from a plain KV cache", "run the prefix alone")
        g, h, f, c = self.keys.shape
        size = f + capacity * group
        out = KVCache(self.k.new_empty(g, h, size, c), self.v.new_empty(g, h, size, c), 0, group, f)
        out.k[:, :, :f] = self.keys
        out.v[:, :, :f] = self.values
        if group > 1:  # with one member, every query sees every filled key: no mask
            device = self.k.device
            member = torch.arange(group, device=device)
            own = torch.arange(size - f, device=device) % group  # the member of each own position
            out.member_mask = torch.cat((torch.ones(group, f, dtype=torch.bool, device=device),
                                         own[None, :] == member[:, None]), dim=1)  # (group, size)
        return out

    def attention_mask(self, length: int) -> Tensor | None:
        """Which filled keys each of the L * group newest queries sees: (L * group, filled) or None.

        None when every query sees every filled key (one new position per row, one member).
        """
        if length == 1:
            return None if self.member_mask is None else self.member_mask[:, : self.filled]
        # Query of step i (own position length - L + i) sees the prefix and own positions <= its own.
        g, device = self.group, self.k.device
        step = torch.arange(self.filled - self.prefix, device=device) // g  # own position of each key
        query = self.length - length + torch.arange(length * g, device=device) // g
        mask = torch.cat((torch.ones(length * g, self.prefix, dtype=torch.bool, device=device),
                          step[None, :] <= query[:, None]), dim=1)  # (L * group, filled)
        if self.member_mask is not None:  # and only its own member's positions
            mask &= self.member_mask[:, : self.filled].repeat(length, 1)
        return mask


def _fuse_qkv_weights(state_dict: dict, prefix: str, *args) -> None:
    """Load-time hook: a checkpoint's separate query / key / value Linear -> the fused ``qkv``."""
    names = [f"{prefix}{part}.{p}" for part in ("query", "key", "value") for p in ("weight", "bias")]
    if f"{prefix}qkv.weight" in state_dict or not all(n in state_dict for n in names):
        return
    for p in ("weight", "bias"):
        parts = [state_dict.pop(f"{prefix}{part}.{p}") for part in ("query", "key", "value")]
        state_dict[f"{prefix}qkv.{p}"] = torch.cat(parts, dim=0)  # (3C, C) / (3C,)


_FEW_KEYS = 8  # up to this many keys, one query's attention is cheaper as elementwise products


def _attend_few(q: Tensor, k: Tensor, v: Tensor) -> Tensor:
    """Softmax attention of one query per row over a few keys, without masking.

    q (B, H, 1, C/H), k and v (B, H, L, C/H) -> (B, H, 1, C/H). The same as
    F.scaled_dot_product_attention up to float rounding, for the depth transformer's steps (L <= D
    keys): the attention kernel's fixed cost is several times these few multiply-adds
    (docs/performance.md, "Sampling and decoding internals").
    """
    w = torch.softmax((k * q).sum(-1, keepdim=True) * q.shape[-1] ** -0.5, dim=2)  # (B, H, L, 1)
    return (w * v).sum(2, keepdim=True)


def linear(layer: nn.Linear, x: Tensor) -> Tensor:
    """``layer(x)`` for x (..., in) -> (..., out).

    Without autograd (sampling, evaluation) through a contiguous (in, out) copy of the weight,
    made once per weight version: the product (rows, in) @ (in, out) is faster than F.linear's
    transposed view of the (out, in) weight for the few rows of a sampling step
    (docs/performance.md, "Sampling and decoding internals"), and equal to it up to float rounding. The copy costs the memory of
    the weight once more; with autograd the weight itself is used, so gradients are as usual.
    """
    w = layer.weight
    if torch.is_grad_enabled() or w.dim() != 2:
        return F.linear(x, w, layer.bias)
    key = (w._version, w.data_ptr(), w.device)
    cached = layer.__dict__.get("_weight_t")
    if cached is None or cached[0] != key:
        cached = (key, w.detach().t().contiguous())  # (in, out)
        layer.__dict__["_weight_t"] = cached
    x2 = x.reshape(-1, x.shape[-1])  # (rows, in)
    y = torch.mm(x2, cached[1]) if layer.bias is None else torch.addmm(layer.bias, x2, cached[1])
    return y.view(*x.shape[:-1], y.shape[-1])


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

    def keys_values(self, x: Tensor) -> KVCache:
        """Only the keys / values of positions x (B, L, C), as a plain cache (B, H, L, C/H) each."""
        b, length, c = x.shape
        kv = F.linear(x, self.qkv.weight[c:], self.qkv.bias[c:])  # (B, L, 2C) the key, value rows
        k, v = kv.view(b, length, 2, self.heads, c // self.heads).permute(2, 0, 3, 1, 4).unbind(0)
        return KVCache(k, v)

    def forward(self, x: Tensor, past: KVCache | None = None) -> tuple[Tensor, KVCache]:
        """x (B, L, C) new positions; past the keys/values of the P earlier ones (or None).

        Returns y (B, L, C) and the present cache of P + L positions (past's buffers, or for no
        past a plain cache holding just the L new ones, (B, H, L, C/H) each).
        """
        b, length, c = x.shape
        qkv = linear(self.qkv, x).view(b, length, 3, self.heads, c // self.heads)  # (B, L, 3, H, C/H)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (B, H, L, C/H)
        drop = self.attn_drop_p if self.training else 0.0
        if past is None:
            present = KVCache(k, v)
            if length == 1 and not drop:
                y = v  # a lone position attends only to itself (softmax over one key = 1)
            else:
                y = F.scaled_dot_product_attention(q, k, v, dropout_p=drop, is_causal=True)
        else:
            present = past.append(k, v)  # written in place after the cached positions
            if present.filled == 1 and not drop:
                y = v  # the first position of a plain cache, likewise
            elif length == 1 and present.group == 1 and present.filled <= _FEW_KEYS and not drop:
                y = _attend_few(q, present.keys, present.values)  # a depth step: a handful of keys
            else:
                # The L * group new queries of a group against its filled keys, in one call.
                y = F.scaled_dot_product_attention(present.to_groups(q), present.keys, present.values,
                                                   attn_mask=present.attention_mask(length),
                                                   dropout_p=drop)  # (G, H, L * group, C/H)
                y = present.to_rows(y)  # (B, H, L, C/H)
        y = y.transpose(1, 2).reshape(b, length, c)  # (B, L, C)
        return self.resid_drop(linear(self.proj, y)), present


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
        fc, act, out, drop = self.mlp  # the module layout checkpoints name (mlp.0, mlp.2)
        x = x + drop(linear(out, act(linear(fc, self.ln2(x)))))
        return x, present


def run_blocks(blocks: nn.ModuleList, x: Tensor,
               past: list[KVCache] | None = None) -> tuple[Tensor, list[KVCache]]:
    """Run a stack of blocks; ``past`` holds one cache per block (or None), the result likewise."""
    present = []
    for i, block in enumerate(blocks):
        x, kv = block(x, None if past is None else past[i])
        present.append(kv)
    return x, present


def prefix_caches(blocks: nn.ModuleList, x: Tensor) -> list[KVCache]:
    """The caches of a stack of blocks after positions x (B, L, C), without their outputs.

    The same keys / values as ``run_blocks``, but the last block computes only its keys and values:
    nothing reads its output at these positions.
    """
    caches = []
    for block in blocks[:-1]:
        x, kv = block(x)
        caches.append(kv)
    caches.append(blocks[-1].attn.keys_values(blocks[-1].ln1(x)))
    return caches


def empty_caches(blocks: nn.ModuleList, batch: int, capacity: int, like: Tensor) -> list[KVCache]:
    """One empty cache per block of the stack, room for ``capacity`` positions of ``batch`` rows."""
    caches = []
    for block in blocks:
        heads, width = block.attn.heads, block.attn.proj.in_features
        caches.append(KVCache.empty(batch, heads, width // heads, capacity, like))
    return caches

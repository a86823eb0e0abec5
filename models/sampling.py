"""Autoregressive sampling of gesture tokens (B, T, D) from an RQTransformer.

The batch is K candidates x Wp windows (row k * Wp + j: candidate k of window j), drawn with one
``torch.Generator`` so a seed reproduces the whole batch. Locked tokens (>= 0 in ``locked``) are
teacher forced: the locked code, not the sample, feeds the following steps, so a reroll keeps
everything but the free slots. The depth steps of a slot run only for the rows with a free token in
it (a slot locked in every row is not sampled at all: no depth steps, no random draws), and the
temporal steps end at the last slot with a free token.

With ``use_cache`` the speech prefix runs once per window (not per candidate) and every later step
feeds only its new position, reusing the keys/values returned by the attention blocks in caches
preallocated for the whole window (``attention.KVCache``: a window's prefix is stored once for its K
candidates). ``use_cache=False`` recomputes the whole sequence of every row at every step and is the
reference the cached path is tested against, token for token.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from ..errors import CancelledError, InputError
from .attention import KVCache, empty_caches
from .rq_transformer import RQTransformer


def top_k_filter(logits: Tensor, k: int | None) -> Tensor:
    """Keep the k largest logits of the last dim, set the rest to -inf. k <= 0 or None: no filter.

    logits (..., N) -> (..., N); k is clipped to N.
    """
    if k is None or k <= 0 or k >= logits.shape[-1]:
        return logits
    kth = torch.topk(logits, k, dim=-1).values[..., -1:]  # (..., 1) the k-th largest
    return logits.masked_fill(logits < kth, float("-inf"))


def _draw(logits: Tensor, locked: Tensor, top_k: int | None, temperature: float,
          generator: torch.Generator | None) -> Tensor:
    """One step for every row: logits (B, N), locked (B,) -> codes (B,) long."""
    # Scale by the temperature.
    logits = logits / temperature
    n = logits.shape[-1]
    if top_k is not None and 0 < top_k < n:
        # Keep only the top k candidates and draw among them: (B, k) instead of (B, N).
        logits, index = torch.topk(logits, top_k, dim=-1)  # (B, k) each, largest first
    else:
        index = None
    probs = torch.softmax(logits, dim=-1)  # (B, k or N)
    # Draw for every row given, locked or not (a row with a free token in the slot may have locked
    # ones too); rows whose slot is wholly locked are not given and draw nothing.
    code = torch.multinomial(probs, 1, generator=generator)  # (B, 1)
    code = (code if index is None else index.gather(1, code)).squeeze(1)  # (B,) code ids
    # A locked code overrides the sample and is what the next steps see.
    return torch.where(locked >= 0, locked, code)


def _repeat(x: Tensor, k: int) -> Tensor:
    """x (Wp, ...) -> (k * Wp, ...), row i * Wp + j = x[j]: the rows of k candidates."""
    return x.unsqueeze(0).expand(k, *x.shape).reshape(k * x.shape[0], *x.shape[1:])


@torch.no_grad()
def sample_codes(model: RQTransformer, cond: Tensor, locked: Tensor | None = None,
                 top_k: int | None = 10, temperature: float = 1.0,
                 generator: torch.Generator | None = None, use_cache: bool = True,
                 candidates: int = 1, guidance: float = 1.0,
                 stop: Callable[[], bool] | None = None) -> Tensor:
    """Sample ``candidates`` (K) takes of each of the Wp windows of ``cond``.

    ``guidance`` s != 1: classifier-free guidance, logits = uncond + s * (cond - uncond), with the
    model's learned "no speech" condition as uncond (a model trained with condition dropout);
    s > 1 follows the speech more than as trained, 0 ignores it. Costs a second batch.
    ``stop``: polled before every slot step; True raises CancelledError (a long request stops
    within one step, not at the end of its batch).

    cond (Wp, F, C) condition of each window (``model.condition``), shared by its K candidates;
    the batch is B = K * Wp rows, row k * Wp + j being candidate k of window j. locked (B, T, D)
    long, -1 = free, else the code to keep (None: all free, T = cfg.slots). The generator must live
    on the model's device. Returns codes (B, T, D) long.
    """
    cfg = model.cfg
    if candidates < 1:
        raise InputError(f"candidates must be >= 1, got {candidates}", "ask for at least one take")
    b = candidates * cond.shape[0]
    if locked is None:
        locked = torch.full((b, cfg.slots, cfg.depth), -1, dtype=torch.long, device=cond.device)
    if locked.dim() != 3 or locked.shape[0] != b or locked.shape[1] > cfg.slots \
            or locked.shape[2] != cfg.depth:
        raise InputError(f"locked must be ({b}, <= {cfg.slots}, {cfg.depth}), "
                         f"got {tuple(locked.shape)}", "use -1 for every free token")
    if locked.numel() and int(locked.max()) >= cfg.codebook_size:
        raise InputError(f"a locked code is >= the codebook size {cfg.codebook_size}",
                         "lock codes from the matching RQ-VAE")
    if temperature <= 0:
        raise InputError(f"temperature must be > 0, got {temperature}",
                         "use a small value such as 0.1 for near-greedy sampling")
    locked = locked.to(device=cond.device, dtype=torch.long)
    wp = cond.shape[0]
    guided = guidance != 1.0
    if guided:
        # Windows 0..Wp-1 with their speech, Wp..2Wp-1 the same windows without: rows
        # k * 2Wp + j, every candidate's guided twin Wp rows after it, with the same locks.
        cond = torch.cat((cond, model.unconditional(wp).to(cond.dtype)), 0)  # (2Wp, F, C)
        locked = locked.view(candidates, 1, wp, *locked.shape[1:]).expand(-1, 2, -1, -1, -1) \
            .reshape(2 * b, *locked.shape[1:])  # (2B, T, D)

    # Dropout would make the cached and uncached paths differ; sample in eval mode, then restore.
    # A loaded model is in eval mode already: switching every submodule each call costs a reroll 5 %.
    was_training = model.training
    if was_training:
        model.eval()
    try:
        with torch.inference_mode():  # less per-op bookkeeping than no_grad (docs/performance.md)
            codes = _sample(model, cond, locked, top_k, temperature, generator, use_cache, candidates,
                            guidance if guided else None, stop)
        if guided:
            codes = codes.view(candidates, 2, wp, *codes.shape[1:])[:, 0].reshape(b, *codes.shape[1:])
        return codes.clone()  # an ordinary tensor again, which callers may change in place
    finally:
        if was_training:
            model.train()


def _sample(model: RQTransformer, cond: Tensor, locked: Tensor, top_k: int | None,
            temperature: float, generator: torch.Generator | None, use_cache: bool,
            candidates: int, guidance: float | None = None,
            stop: Callable[[], bool] | None = None) -> Tensor:
    """The sampling loop of ``sample_codes`` (arguments checked there, model in eval mode).

    With ``guidance`` the windows of ``cond`` are Wp speech windows then the same Wp without speech
    (rows k * 2Wp + j); each draw combines a row's logits with its twin's and both keep the code.
    """
    b, t_slots, depth = locked.shape
    # Slots with a free token in some row; a slot locked in every row needs no depth steps,
    # and the temporal steps stop after the last free slot (nothing later reads them).
    codes = locked.clone()  # (B, T, D): the locked codes; free ones are filled slot by slot
    sampled = (locked < 0).any(2).any(0).tolist()  # (T,) bools
    if not any(sampled):
        return codes
    t_stop = max(t for t in range(t_slots) if sampled[t]) + 1
    # 1. The speech prefix, once per window: with the cache, run it once; its keys / values
    #    become the shared prefix of the K candidates' temporal caches, which are preallocated
    #    for the T slots. Without, expand the prefix itself (the reference recomputes it at
    #    every step).
    prefix = model.prefix_embeddings(cond)  # (Wp, F, W)
    aligned = model.aligned_inputs(prefix)  # (Wp, T, W) or None
    if aligned is not None:
        aligned = _repeat(aligned, candidates)  # (B, T, W): the rows of the K candidates
    temporal_past: list[KVCache] | None = None
    depth_caches: list[KVCache] = []
    if use_cache:
        window_kv = model.temporal_prefix(prefix)  # per block (Wp, H, F, W/H) keys and values
        # Per block (Wp, H, F + T * K, W/H): each window's prefix, then its K candidates' slots.
        temporal_past = [kv.shared(candidates, t_slots) for kv in window_kv]
        depth_caches = empty_caches(model.depth_blocks, b, depth, prefix)  # reused every slot
    else:
        prefix = _repeat(prefix, candidates)  # (B, F, W)
    for t in range(t_stop):
        if stop is not None and stop():
            raise CancelledError("Cancelled.", "")
        # 2. Temporal step -> context h_t of slot t (u_t = start or the summed codes of t - 1).
        if use_cache:
            u = model.temporal_inputs(codes, t, t + 1, aligned)  # (B, 1, W) only the new position
            out, temporal_past = model.temporal(u, temporal_past)
        else:
            u = model.temporal_inputs(codes, 0, t + 1, aligned)  # (B, t + 1, W) all slots so far
            out, _ = model.temporal(torch.cat((prefix, u), dim=1))  # (B, F + t + 1, W)
        h = out[:, -1]  # (B, W)
        if not sampled[t]:
            continue  # every row keeps its locked codes of slot t
        # 3. Depth steps within slot t, for the B' rows with a free token in it (the others keep
        #    their locked codes); each slot starts its depth caches empty.
        free = (locked[:, t] < 0).any(1)  # (B,)
        # Guided rows draw in twins, so they all step (the twins share their free pattern anyway).
        rows = None if guidance is not None or bool(free.all()) else free.nonzero().squeeze(1)  # (B',) or all
        slot = codes[:, t] if rows is None else codes[rows, t]  # (B', D) view, or a copy
        slot_locked = locked[:, t] if rows is None else locked[rows, t]  # (B', D)
        h_free = h if rows is None else h[rows]  # (B', W)
        depth_past = [c.cleared(len(h_free)) for c in depth_caches]
        for d in range(depth):
            if use_cache:
                v = model.depth_inputs(h_free, slot, d, d + 1)  # (B', 1, W)
                logits, depth_past = model.depth(v, depth_past)
            else:
                v = model.depth_inputs(h_free, slot, 0, d + 1)  # (B', d + 1, W)
                logits, _ = model.depth(v)
            # 4. (Guidance,) temperature, top-k, draw; a locked token replaces the draw.
            if guidance is None:
                slot[:, d] = _draw(logits[:, -1], slot_locked[:, d], top_k, temperature, generator)
            else:
                lg = logits[:, -1].view(candidates, 2, -1, logits.shape[-1])  # (K, 2, Wp, N)
                lg = lg[:, 1] + guidance * (lg[:, 0] - lg[:, 1])  # uncond + s (cond - uncond)
                lock = slot_locked[:, d].view(candidates, 2, -1)[:, 0].reshape(-1)  # (K * Wp,)
                drawn = _draw(lg.reshape(-1, lg.shape[-1]), lock, top_k, temperature, generator)
                slot[:, d] = drawn.view(candidates, 1, -1).expand(-1, 2, -1).reshape(-1)
        if rows is not None:
            codes[rows, t] = slot
    return codes

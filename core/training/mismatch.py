"""An auxiliary objective that makes the prior's motion depend on its own speech (issue 18).

Trained on one speaker's minute, a prior can meet the token likelihood without the speech: its
samples then time their motion no closer to their own speech than to another recording's, which is
what the listening measures (own speech minus mismatched speech) see. This objective asks that each
training window's motion be more likely under its own speech condition than under another window's
(the next one of the batch, which is shuffled), by a margin:

    hinge = mean over windows of max(0, margin - (NLL(motion | other speech) - NLL(motion | own)))

with the NLL per token (nats). The second pass shares the teacher-forced codes, so it costs one more
forward and backward of the prior per step; it needs no labels beyond the corpus itself.

Shapes: B windows, F frames, C condition features, T slots, D depths, N codes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def window_nll(logits: Tensor, codes: Tensor) -> Tensor:
    """Mean NLL per token of each window: logits (B, T, D, N), codes (B, T, D) -> (B,)."""
    b = codes.shape[0]
    per = F.cross_entropy(logits.flatten(0, 2), codes.flatten(), reduction="none")  # (B * T * D,)
    return per.view(b, -1).mean(1)


def hinge(own: Tensor, other: Tensor, margin: float) -> Tensor:
    """Mean of max(0, margin - (other - own)) over windows; own, other (B,) per-token NLLs."""
    return torch.relu(margin - (other - own)).mean()


def mismatched(cond: Tensor) -> Tensor:
    """cond (B, F, C) -> each window's condition replaced by the next window's (the last by the first)."""
    return cond.roll(1, dims=0)


def logits_and_hinge(model, cond: Tensor, codes: Tensor, margin: float) -> tuple[Tensor, Tensor]:
    """One teacher-forced pass over own and mismatched speech: (logits (B, T, D, N) under the own
    condition, the hinge). A batch of one window has nothing to mismatch: hinge 0."""
    b = codes.shape[0]
    if b < 2:
        return model(cond, codes), cond.new_zeros(())
    twice = torch.cat((codes, codes))                                              # (2B, T, D)
    both = model(torch.cat((cond, mismatched(cond))), twice)                       # (2B, T, D, N)
    nll = window_nll(both, twice).view(2, b)                                       # (2, B)
    # The caller's token NLL computes the own half's cross-entropy again rather than averaging
    # nll[0]: a mean of window means rounds differently, and the bundled prior's training is kept
    # bit for bit.
    return both[:b], hinge(nll[0], nll[1], margin)

"""RQ-Transformer prior over gesture tokens (B, T, D), conditioned on one window of speech.

Two levels, as kakaobrain's RQ-Transformer (Lee et al. 2022) and the paper's Methods:

* temporal (spatial) transformer, causal over [cond_1 .. cond_F, u_1 .. u_T]. The speech condition
  is a prefix, so every slot sees the whole window's speech (a gesture may anticipate a word).
  u_1 = start + PE_T(1); u_t = PE_T(t) + sum_d e(S_{t-1,d}). h_t = output at u_t's position.
  With ``aligned_condition`` u_t also gets A(mean of the prefix over slot t's s frames): the speech
  of the slot being predicted reaches it directly, not only through attention over the prefix
  (one minute of data does not teach attention where in the window "now" is).
* depth transformer, causal over the D codes of one slot:
  v_{t,1} = PE_D(1) + h_t; v_{t,d} = PE_D(d) + sum_{d'<d} e_D(S_{t,d'}); logits from a classifier.

``forward`` is teacher forced (one pass, the depth transformer batched over B * T). The pieces
``prefix_embeddings`` / ``temporal_prefix`` / ``temporal_inputs`` / ``temporal`` / ``depth_inputs`` /
``depth`` are what ``sampling.sample_codes`` runs step by step, with or without a KV cache.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..errors import InputError
from .attention import KVCache, SelfAttentionBlock, linear, prefix_caches, run_blocks
from .config import PriorConfig
from .encoders import AudioEncoder, TextEncoder
from .prosody import ProsodyFeatures


def starts_from_ids(word_ids: Tensor) -> Tensor:
    """word_ids (B, F) -> (B, F) bool: a word (not silence, id 0) whose id differs from the frame
    before (a window's first spoken frame counts as a start). Exact for training transcripts, whose
    words all have their own ids except a word said twice in a row; inference passes the starts it
    knows from the word times instead (Generator.condition)."""
    change = torch.ones_like(word_ids, dtype=torch.bool)
    change[:, 1:] = word_ids[:, 1:] != word_ids[:, :-1]
    return change & (word_ids != 0)


def token_nll(logits: Tensor, codes: Tensor) -> Tensor:
    """Mean negative log-likelihood of ``codes`` (B, T, D) under ``logits`` (B, T, D, N)."""
    return F.cross_entropy(logits.reshape(-1, logits.shape[-1]), codes.reshape(-1))


class RQTransformer(nn.Module):
    def __init__(self, cfg: PriorConfig) -> None:
        super().__init__()
        self.cfg = cfg
        w, n = cfg.width, cfg.codebook_size
        # Condition encoders.
        self.audio_encoder = AudioEncoder(cfg)
        # Prosody tracks beside the waveform encoder (models/prosody.py); none in the paper's model.
        self.prosody = ProsodyFeatures(cfg) if cfg.prosody else None
        self.text_encoder = TextEncoder(cfg)
        # The learned "no speech" condition that condition dropout trains and guidance contrasts with.
        self.null_cond = nn.Parameter(torch.zeros(1, cfg.frames, cfg.condition_features)) \
            if cfg.cond_dropout > 0 else None
        # Prefix: condition features -> width, plus a learned position per frame.
        self.cond_proj = nn.Linear(cfg.condition_features, w)
        self.cond_pos = nn.Parameter(torch.zeros(1, cfg.frames, w))
        # Temporal input: start embedding, token embedding e, learned PE_T.
        self.start = nn.Parameter(torch.zeros(1, 1, w))
        self.temporal_tok = nn.Embedding(n, w)
        self.temporal_pos = nn.Parameter(torch.zeros(1, cfg.slots, w))
        # Depth input: its own token embedding e_D and learned PE_D.
        self.depth_tok = nn.Embedding(n, w)
        self.depth_pos = nn.Parameter(torch.zeros(1, cfg.depth, w))
        self.drop = nn.Dropout(cfg.dropout)
        self.temporal_blocks = nn.ModuleList(
            SelfAttentionBlock(w, cfg.heads, cfg.dropout) for _ in range(cfg.temporal_layers))
        # Final LayerNorm of the pre-LN temporal stack (nanoGPT's ln_f), so h_t is normalised.
        self.temporal_ln = nn.LayerNorm(w)
        self.depth_blocks = nn.ModuleList(
            SelfAttentionBlock(w, cfg.heads, cfg.dropout) for _ in range(cfg.depth_layers))
        self.classifier = nn.Sequential(nn.LayerNorm(w), nn.Linear(w, n))
        self._init_transformer()
        # Speaker (style) embedding added to every frame of the condition, one row per speaker (one
        # for a single-speaker corpus); zero at the start, so an untrained row changes nothing.
        # Registered last and drawing no random numbers: the other parameters, their order and
        # initialisation are those of a model without speakers (which has none: older checkpoints).
        self.speaker_emb = nn.Embedding(len(cfg.speakers), cfg.condition_features) if cfg.speakers else None
        if self.speaker_emb is not None:
            nn.init.zeros_(self.speaker_emb.weight)
        # Aligned condition A (W -> W), registered after everything a model without it has, for the
        # same reason; zero at the start, so training begins from the paper's model and grows the path.
        self.aligned_proj = nn.Linear(w, w) if cfg.aligned_condition else None
        if self.aligned_proj is not None:
            nn.init.zeros_(self.aligned_proj.weight)
            nn.init.zeros_(self.aligned_proj.bias)

    def _init_transformer(self) -> None:
        # GPT-2 init for the transformer parts; the encoders keep PyTorch's conv defaults.
        for part in (self.cond_proj, self.temporal_tok, self.depth_tok, self.temporal_blocks,
                     self.depth_blocks, self.classifier):
            for m in part.modules():
                if isinstance(m, (nn.Linear, nn.Embedding)):
                    nn.init.normal_(m.weight, mean=0.0, std=0.02)
                if isinstance(m, nn.Linear) and m.bias is not None:
                    nn.init.zeros_(m.bias)
        for p in (self.cond_pos, self.start, self.temporal_pos, self.depth_pos):
            nn.init.normal_(p, mean=0.0, std=0.02)

    def set_word_vectors(self, matrix: np.ndarray | Tensor) -> None:
        """Initialise the text encoder's embedding from a (V, word_dim) FastText matrix."""
        self.text_encoder.set_word_vectors(matrix)

    # ----------------------------------------------------------------------------------------------
    # Condition and the pieces of one pass

    def condition(self, wav: Tensor, word_ids: Tensor, speaker: Tensor | None = None,
                  word_starts: Tensor | None = None) -> Tensor:
        """wav (B, S), word_ids (B, F) long, speaker (B,) long (None: speaker 0) -> condition
        (B, F, cfg.condition_features). The speaker embedding is part of the condition, so condition
        dropout and guidance's "no speech" branch leave out the speaker too. ``word_starts`` (B, F)
        0/1 (``cfg.word_starts`` only; None: :func:`starts_from_ids`)."""
        if self.cfg.word_starts and word_starts is None:
            word_starts = starts_from_ids(word_ids)  # before word dropout hides which word is which
        if self.training and self.cfg.word_dropout > 0:
            word_ids = self._unknown_words(word_ids)
        parts = [self.audio_encoder(wav)]
        if self.prosody is not None:
            parts.append(self.prosody(wav))
        parts.append(self.text_encoder(word_ids, word_starts))  # the encoder reads starts only with cfg.word_starts
        cond = torch.cat(parts, dim=-1)  # (B, F, C)
        if self.speaker_emb is not None:
            if speaker is None:
                speaker = torch.zeros(cond.shape[0], dtype=torch.long, device=cond.device)
            cond = cond + self.speaker_emb(speaker).unsqueeze(1)  # (B, 1, C) over every frame
        return cond

    def _unknown_words(self, word_ids: Tensor) -> Tensor:
        """Word dropout (training): each word (a run of frames with one id) becomes <unk> (id 1) with
        p = cfg.word_dropout; silence (PAD, id 0) stays silence. Trained on one speaker's words only,
        the prior never saw <unk>, which is most of what new speech is made of; hiding words as
        silence instead taught it to move in pauses (issue 18's notes)."""
        change = torch.ones_like(word_ids, dtype=torch.bool)
        change[:, 1:] = word_ids[:, 1:] != word_ids[:, :-1]
        run = change.long().cumsum(dim=1) - 1                                        # (B, F) run of each frame
        draw = torch.rand(word_ids.shape, device=word_ids.device)                   # (B, F) one draw per run start
        hide = draw.gather(1, run) < self.cfg.word_dropout
        return torch.where(hide & (word_ids != 0), torch.ones_like(word_ids), word_ids)

    def speaker_index(self, name: str | None) -> int:
        """Row of speaker ``name`` (None: the first); InputError naming the known ones."""
        if name is None or (not self.cfg.speakers and name == "default"):
            return 0
        if name not in self.cfg.speakers:
            known = ", ".join(self.cfg.speakers) or "none (a model trained before speakers)"
            raise InputError(f"This model has no speaker '{name}'.", f"Known speakers: {known}.")
        return self.cfg.speakers.index(name)

    @property
    def guidable(self) -> bool:
        """Whether classifier-free guidance is possible (the model learned a "no speech" condition)."""
        return self.null_cond is not None

    def unconditional(self, batch: int) -> Tensor:
        """The learned "no speech" condition for ``batch`` windows: (batch, F, C)."""
        if self.null_cond is None:
            raise InputError("This model was trained without condition dropout, so it has no unconditional "
                             "branch for guidance.", "Use guidance 1 (none), or retrain the prior with "
                             "--set cond_dropout=0.1.")
        return self.null_cond.expand(batch, -1, -1)

    def drop_condition(self, cond: Tensor) -> Tensor:
        """Training only: replace each window's condition by the null one with p = cfg.cond_dropout."""
        if not self.training or self.null_cond is None:
            return cond
        keep = torch.rand(cond.shape[0], 1, 1, device=cond.device) >= self.cfg.cond_dropout  # (B, 1, 1)
        return torch.where(keep, cond, self.null_cond.to(cond.dtype))

    def prefix_embeddings(self, cond: Tensor) -> Tensor:
        """cond (B, F, C) -> temporal prefix (B, F, W)."""
        if cond.dim() != 3 or cond.shape[1:] != (self.cfg.frames, self.cfg.condition_features):
            raise InputError(
                f"condition must be (B, {self.cfg.frames}, {self.cfg.condition_features}), "
                f"got {tuple(cond.shape)}",
                "build it with RQTransformer.condition on windows of cfg.frames frames")
        return self.cond_proj(cond) + self.cond_pos  # (B, F, W)

    def aligned_inputs(self, prefix: Tensor) -> Tensor | None:
        """prefix (B, F, W) -> each slot's own-frames term of u, (B, T, W); None without
        ``aligned_condition``. Computed once per window, passed to :meth:`temporal_inputs`."""
        if self.aligned_proj is None:
            return None
        b, f, w = prefix.shape
        slots = self.cfg.slots
        return self.aligned_proj(prefix.reshape(b, slots, f // slots, w).mean(dim=2))  # (B, T, W)

    def temporal_inputs(self, codes: Tensor, start: int, stop: int, aligned: Tensor | None = None) -> Tensor:
        """u for slots start..stop-1 (0-based) from the codes of slots start-1..stop-2.

        codes (B, >= stop - 1, D) long -> (B, stop - start, W). Slot 0 takes the start embedding.
        ``aligned`` (B, T, W): :meth:`aligned_inputs` of the rows' prefixes (required with
        ``aligned_condition``, else None).
        """
        b = codes.shape[0]
        emb = self.temporal_tok(codes[:, max(start - 1, 0): stop - 1]).sum(dim=2)  # (B, L', W)
        if start == 0:
            emb = torch.cat((self.start.expand(b, -1, -1), emb), dim=1)  # (B, L, W)
        u = emb + self.temporal_pos[:, start:stop]
        if (aligned is None) != (self.aligned_proj is None):
            raise ValueError("temporal_inputs needs aligned_inputs(prefix) exactly when cfg.aligned_condition is set")
        return u if aligned is None else u + aligned[:, start:stop]

    def temporal(self, x: Tensor, past: list[KVCache] | None = None) -> tuple[Tensor, list[KVCache]]:
        """Temporal transformer on new positions x (B, L, W) after ``past`` -> (B, L, W), present."""
        x, present = run_blocks(self.temporal_blocks, self.drop(x), past)
        return self.temporal_ln(x), present

    def temporal_prefix(self, prefix: Tensor) -> list[KVCache]:
        """The temporal caches after the prefix (B, F, W), for sampling: its outputs are not needed."""
        return prefix_caches(self.temporal_blocks, self.drop(prefix))

    def depth_inputs(self, h: Tensor, slot_codes: Tensor, start: int, stop: int) -> Tensor:
        """v for depths start..stop-1 (0-based) of one slot.

        h (B', W) temporal context; slot_codes (B', >= stop - 1) long codes of this slot ->
        (B', stop - start, W). v_0 = h + PE_D(0); v_d = PE_D(d) + sum_{d' < d} e_D(S_d').
        """
        cum = self.depth_tok(slot_codes[:, : max(stop - 1, 0)]).cumsum(dim=1)  # (B', stop-1, W)
        v = torch.cat((h.unsqueeze(1), cum), dim=1)[:, start:stop]  # (B', stop - start, W)
        return v + self.depth_pos[:, start:stop]

    def depth(self, v: Tensor, past: list[KVCache] | None = None) -> tuple[Tensor, list[KVCache]]:
        """Depth transformer on new positions v (B', L, W) -> logits (B', L, N), present."""
        x, present = run_blocks(self.depth_blocks, self.drop(v), past)
        norm, head = self.classifier
        return linear(head, norm(x)), present

    # ----------------------------------------------------------------------------------------------
    # Teacher-forced pass

    def forward(self, cond: Tensor, codes: Tensor) -> Tensor:
        """cond (B, F, C), codes (B, T, D) long -> logits (B, T, D, N) of p(S_{t,d} | earlier, cond)."""
        b, t, d = codes.shape
        if t > self.cfg.slots or d != self.cfg.depth:
            raise InputError(f"codes must be (B, <= {self.cfg.slots}, {self.cfg.depth}), "
                             f"got {tuple(codes.shape)}", "encode windows with the matching RQ-VAE")
        prefix = self.prefix_embeddings(self.drop_condition(cond))  # (B, F, W)
        u = self.temporal_inputs(codes, 0, t, self.aligned_inputs(prefix))  # (B, T, W)
        x, _ = self.temporal(torch.cat((prefix, u), dim=1))  # (B, F + T, W)
        h = x[:, prefix.shape[1]:].reshape(b * t, -1)  # (B * T, W)
        v = self.depth_inputs(h, codes.reshape(b * t, d), 0, d)  # (B * T, D, W)
        logits, _ = self.depth(v)  # (B * T, D, N)
        return logits.view(b, t, d, -1)

    def loss(self, cond: Tensor, codes: Tensor) -> Tensor:
        """Mean negative log-likelihood over all (t, d) of the batch."""
        return token_nll(self(cond, codes), codes)

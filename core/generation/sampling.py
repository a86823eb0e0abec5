"""Token sampling: a clip's (K, num_slots, D) codes in two passes of chunked windows, with beat search.

Step 2 of generation (core/generation/generator.py): even windows first, then odd windows with
their overlap slots locked; each pass runs in chunks of windows, candidates x beat choices x
windows of a chunk in one batch. Only windows that hold a free slot are conditioned and sampled,
so a reroll of one slot costs one window, not the clip.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ...models.rq_transformer import RQTransformer
from ...models.sampling import sample_codes
from ...sampling_settings import SamplingSettings
from ..motion.windows import WindowPlan
from ..speech.words import Word
from .beat_search import BeatSearch
from .callbacks import Cancelled, Progress
from .decoding import chunk_windows
from .speech_gain import SpeechGain

# Rows (candidates x beat choices x windows) of one sampling batch: beat search multiplies a
# window's rows by its choices (5 takes x 4 = 20), and a batch of few windows pays the per-step
# overhead more often; 256 rows keep the KV caches small (docs/performance.md, "Sampling and
# decoding internals").
SAMPLE_ROWS = 256

# (wav, words, plan, windows, speaker row, heard gain) -> (len(windows), F, C) speech condition
# (Generator.condition)
Condition = Callable[[np.ndarray, list[Word], WindowPlan, list[int], int, float], torch.Tensor]


class Sampler:
    """The sampling half of a loaded model: the prior, run window by window over a clip's slot grid."""

    def __init__(self, prior: RQTransformer, condition: Condition, beats: BeatSearch, device: torch.device,
                 use_cache: bool = True) -> None:
        self.prior = prior
        self.condition = condition
        self.beats = beats
        self.device = device
        self.use_cache = use_cache  # KV cache in sampling; False only to benchmark against
        self.window_slots = prior.cfg.slots
        self.depth = prior.cfg.depth

    @torch.no_grad()
    def sample(self, wav: np.ndarray, words: list[Word], plan: WindowPlan, settings: SamplingSettings,
               speaker: int = 0, locked: np.ndarray | None = None, progress: Progress | None = None,
               cancelled: Cancelled | None = None, gain: SpeechGain = SpeechGain(),
               heard: float = 1.0) -> np.ndarray:
        """Token stacks (K, num_slots, D) as spoken by speaker row ``speaker``; ``heard``: the factor
        the condition hears the audio at (Generator.heard_gain); ``locked`` (K,
        num_slots, D) with -1 where free; ``gain``: the request's speech-activity gain, for beat search's scoring
        beat search scores with. ``settings.guidance`` is used as given (the caller has decided it:
        Generator.effective_guidance).

        Each chunk is sampled up to its last free slot (everything after it is locked). One
        generator runs through the chunks in order, so a seed gives the same tokens.
        """
        k, t, d = settings.candidates, self.window_slots, self.depth
        tokens = torch.full((k, plan.padded_slots, d), -1, dtype=torch.long)
        if locked is not None:
            tokens[:, : plan.num_slots] = torch.from_numpy(np.asarray(locked, dtype=np.int64))
        # Padding slots beyond the audio are never sampled: decode repeats the last real slot there.
        tokens[:, plan.num_slots:] = 0
        gen = torch.Generator(device=self.device).manual_seed(settings.seed)
        per_chunk = chunk_windows(k * settings.beat_choices, SAMPLE_ROWS)
        passes = plan.passes()
        for i, pass_windows in enumerate(passes):
            # Windows of this pass with a free slot, recomputed: the pass before filled some.
            free = (tokens < 0).any(dim=(0, 2))  # (padded_slots,) bool
            wins = [w for w in pass_windows if bool(free[plan.starts[w]:plan.starts[w] + t].any())]
            chunks = [wins[j:j + per_chunk] for j in range(0, len(wins), per_chunk)]
            for n, chunk in enumerate(chunks):
                if progress:
                    progress(0.1 + 0.7 * (i + n / len(chunks)) / len(passes),
                             f"sampling tokens (pass {i + 1}/{len(passes)}, part {n + 1}/{len(chunks)})")
                self._sample_chunk(wav, words, plan, settings, speaker, tokens, chunk, free, gen, cancelled, gain,
                                   heard)
        return tokens[:, : plan.num_slots].numpy()

    def _sample_chunk(self, wav: np.ndarray, words: list[Word], plan: WindowPlan, settings: SamplingSettings,
                      speaker: int, tokens: torch.Tensor, wins: list[int], free: torch.Tensor, gen: torch.Generator,
                      cancelled: Cancelled | None = None, gain: SpeechGain = SpeechGain(),
                      heard: float = 1.0) -> None:
        """Sample the free tokens of windows ``wins`` (one batch) into ``tokens`` (K, padded_slots, D).

        ``free`` (padded_slots,) bool: the slots free in some candidate when this pass began (the
        windows of one pass never share a slot, so it holds for every chunk of the pass).
        Each take's window is sampled ``settings.beat_choices`` times and the sample whose beats
        best fit the speech's onsets is kept (:meth:`BeatSearch.best`).
        """
        k, t, d = settings.candidates, self.window_slots, self.depth
        n = settings.beat_choices
        # Slots to run in each window: up to the last free one of the chunk.
        run = 1 + max(int(np.flatnonzero(free[plan.starts[w]:plan.starts[w] + t].numpy())[-1]) for w in wins)
        cond = self.condition(wav, words, plan, wins, speaker, heard)  # (Wc, F, C)
        # Batch = (candidates x choices) x windows of this chunk: (K * n * Wc, ...), row c * Wc + j
        # with c = take * n + choice.
        starts = [plan.starts[w] for w in wins]
        lock = torch.stack([tokens[:, s:s + run] for s in starts], 1)  # (K, Wc, run, D)
        lock = lock.repeat_interleave(n, 0).reshape(k * n * len(wins), run, d)
        # cond (Wc, F, C): one condition per window, its prefix run once and shared by the k candidates.
        codes = sample_codes(self.prior, cond, lock.to(self.device), top_k=settings.top_k,
                             temperature=settings.temperature, generator=gen, use_cache=self.use_cache,
                             candidates=k * n, guidance=settings.guidance,
                             stop=cancelled).cpu().reshape(k, n, len(wins), run, d)
        if n > 1:
            best = torch.from_numpy(self.beats.best(wav, plan, tokens.numpy(), codes.numpy(), starts, free.numpy(),
                                                    run, cancelled, gain))  # (K, Wc)
            codes = codes[torch.arange(k)[:, None], best, torch.arange(len(wins))[None]]  # (K, Wc, run, D)
        else:
            codes = codes[:, 0]
        for j, s in enumerate(starts):
            tokens[:, s:s + run] = codes[:, j]

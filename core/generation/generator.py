"""Generation: speech (+ words) -> K candidate takes of SMPL-X body motion and their token slots.

Pipeline for a clip of ``num_slots`` 0.2 s slots (core/motion/windows.py explains the window plan):

1. condition: for each window, its 3.2 s of audio and the word at each 20 fps frame -> (W', F, C)
2. tokens: sample (K, num_slots, D) codes in two passes (even windows, then odd windows with
   their overlap slots locked); each pass runs in chunks of windows, candidates x windows of a
   chunk in one batch
3. decode: RQ-VAE decoder per window -> (K, W', F, 126) normalised -> de-normalise -> blend windows
4. rotations: 6D -> quaternions (K, M, 21, 4) -> slerp to the requested rate

Memory is flat in clip length apart from the output (K, N, 21, 4) itself: steps 1-2 hold one chunk
of windows at a time (its condition, its batch and KV caches), steps 3-4 decode one chunk of output
frames at a time into the preallocated output. Requests that cannot fit are refused up front
(:func:`check_take_size`). A cancel is seen between chunks and between sampling steps.

A reroll is the same pipeline with every token locked except the chosen slots, and it is local:
step 1-2 run only for windows that hold a free slot (up to the last free slot), steps 3-4 only for
the windows that cover the output frames asked for (the slot and its cross-fade). So a one-slot
reroll costs the same on a 10 s or a 10 min clip.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ...models.checkpoint import model_id
from ...models.sampling import sample_codes
from ..speech.audio import SAMPLE_RATE, slice_audio
from ...errors import CancelledError, InputError, ModelError
from ...limits import check
from ...sampling_settings import SamplingSettings
from .beat_search import Onsets, beat_scores
from .speech_gain import QUIET_GAIN, apply_speech_dynamics, speech_activity, word_spans
from ..motion.clip import Motion, continuous_quats, output_positions, quats_at, smooth_frames
from . import finger_model as hand_model
from ..motion.rotations import aa_to_quat, matrix_to_quat, quat_to_aa, quat_to_matrix, sixd_to_matrix
from .model_folder import load_prior, load_vae
from ..motion.skeleton import forward_kinematics
from ..speech.words import Word, words_to_frames
from ..motion.windows import (MODEL_FPS, SLOT_FRAMES, SLOT_SECONDS, WindowPlan, blend_windows, num_slots_for, plan_windows)

log = logging.getLogger(__name__)

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "models" / "pretrained" / "default"
Progress = Callable[[float, str], None]  # (fraction done, message); may raise CancelledError
Cancelled = Callable[[], bool]           # True once the caller wants the work stopped

# Rows (candidates x windows) of one decoding batch. Bounds the memory of a chunk (decoder
# activations) and the time between cancel checks. Both are constants (not a function of free
# memory or device) so a seed gives the same takes everywhere.
CHUNK_ROWS = 64
# Rows (candidates x beat choices x windows) of one sampling batch: beat search multiplies a
# window's rows by its choices (5 takes x 4 = 20), and at 64 a chunk held only 3 windows, paying the
# per-step overhead 4x as often (15% slower on the paper-size model). KV caches stay under ~0.3 GB.
SAMPLE_ROWS = 256


@dataclass
class GeneratedMotion:
    """What a generate or reroll call returns: K takes' motion over frames ``first_frame ..`` and
    their tokens over the whole clip."""

    quats: np.ndarray          # (K, N, 21, 4) float32 body joint local rotations (w, x, y, z) at ``fps``
    tokens: np.ndarray         # (K, num_slots, D) int64 token stacks on the global slot grid (whole clip)
    fps: float
    seed: int
    model_id: str
    duration: float            # seconds of audio covered
    words: list[Word] = field(default_factory=list)
    first_frame: int = 0       # output frame index of quats[:, 0] (a local reroll returns a span)
    guidance: float = 1.0      # the guidance sampling used (Generator.effective_guidance)
    speaker: str | None = None  # the speaker (style) sampled (Generator.speaker_name); None: no speakers
    hands: np.ndarray | None = None  # (K, N, 30, 3) float32 finger offsets from the relaxed hand
                                     # (SMPL-X joints 25-54, axis-angle), None for a model without hands.json

    @property
    def num_frames(self) -> int:
        return int(self.quats.shape[1])

    def motion(self, k: int) -> Motion:
        """Candidate ``k`` (0-based) as SMPL-X motion: body joints from the model, the rest at rest."""
        motion = Motion.from_body_quats(self.quats[k], self.fps)
        if self.hands is not None:
            motion.poses[:, 25:55] = self.hands[k]
        return motion


class Generator:
    """A loaded model (RQ-VAE + RQ-Transformer + vocabulary + normalisation), ready to sample."""

    def __init__(self, model_dir: str | Path | None = None, device: str = "cpu", use_cache: bool = True,
                 threads: int | None = 1) -> None:
        self.use_cache = use_cache  # KV cache in sampling; False only to benchmark against
        # Sampling runs many small sequential steps. One CPU thread never thrashes when Blender or
        # another process shares the cores; several do (measured on this 2-core machine, 60 s of
        # speech x 5 takes: idle, 0.83 s with 1 thread and 0.58 s with 2; busy, 1.8 s with 1 thread
        # and 80 s with 2). So 1 by default; ``threads=None`` leaves torch's setting alone.
        if threads:
            torch.set_num_threads(threads)
        self.model_dir = Path(model_dir) if model_dir else DEFAULT_MODEL
        if not (self.model_dir / "prior.json").is_file():
            raise ModelError(f"No trained model in {self.model_dir}.",
                             "Give --model a folder written by 'speech-gestures train-prior', or omit it for the bundled default.")
        self.device = torch.device(_pick_device(device))
        # Both load functions validate the folder (finite weights and statistics, shapes that fit
        # together, a prior trained on this VAE) and raise ModelErrors naming the file.
        self.vae, self.norm = load_vae(self.model_dir)
        self.prior, self.vocab = load_prior(self.model_dir, self.vae)
        self.vae.to(self.device)
        self.prior.to(self.device)
        self.hands = hand_model.load(self.model_dir)  # finger motion from the arms, or None
        self.id = model_id(self.model_dir)
        cfg = self.prior.cfg
        # Speaker (style) names, one embedding row each ([] for a model from before speakers). Which
        # one a request uses is its settings.speaker, so one loaded model serves every speaker.
        self.speakers: list[str] = list(cfg.speakers)
        self.window_slots = cfg.slots
        self.decode_overlap = cfg.slots // 2  # see decode()
        # The model's mean pose (its feature normalisation) for core/generation/speech_gain.py, (21, 4) wxyz.
        self.mean_pose = matrix_to_quat(sixd_to_matrix(self.norm.mean.reshape(21, 6).astype(np.float64)))
        self.quiet_gain = QUIET_GAIN
        self._onsets = Onsets()  # the last recording's onsets, for beat-aware sampling (core/generation/beat_search.py)
        self.depth = cfg.depth
        self.window_samples = int(round(cfg.frames / MODEL_FPS * SAMPLE_RATE))

    # -- 1. condition ---------------------------------------------------------------------------
    @torch.no_grad()
    def condition(self, wav: np.ndarray, words: list[Word], plan: WindowPlan, windows: list[int],
                  speaker: int = 0) -> torch.Tensor:
        """(len(windows), F, C) speech condition of the given windows of ``plan``, as spoken by
        speaker row ``speaker`` (:meth:`speaker_index`)."""
        frames = self.window_slots * SLOT_FRAMES
        # Only the words the chunk can hear: words_to_frames scans its whole list per window.
        t_a = plan.starts[windows[0]] * SLOT_SECONDS
        t_b = plan.starts[windows[-1]] * SLOT_SECONDS + self.window_samples / SAMPLE_RATE
        words = [w for w in words if w.end > t_a and w.start < t_b]
        wins, ids = [], []
        for w in windows:
            t0 = plan.starts[w] * SLOT_SECONDS
            wins.append(slice_audio(wav, t0, t0 + self.window_samples / SAMPLE_RATE)[: self.window_samples])
            ids.append(self.vocab.encode(words_to_frames(words, frames, MODEL_FPS, start=t0)))
        wav_t = torch.from_numpy(np.stack(wins).astype(np.float32)).to(self.device)   # (W', S)
        ids_t = torch.from_numpy(np.stack(ids)).to(self.device)                      # (W', F)
        speakers = torch.full((len(windows),), speaker, dtype=torch.long, device=self.device)  # (W',)
        return self.prior.condition(wav_t, ids_t, speakers)

    def speaker_index(self, name: str | None) -> int:
        """Embedding row of speaker ``name`` (None: the first); InputError naming the known ones."""
        return self.prior.speaker_index(name)

    def speaker_name(self, name: str | None) -> str | None:
        """The speaker a request for ``name`` samples (None: the model's first), None for a model
        without speakers; InputError for a name the model does not know."""
        index = self.speaker_index(name)
        return self.speakers[index] if self.speakers else None

    def effective_guidance(self, settings: SamplingSettings) -> float:
        """The guidance sampling uses: the asked one, or 1 (none) for a model trained without
        condition dropout, which has no unconditional branch (logged, and reported in the result)."""
        if self.prior.guidable or settings.guidance == 1.0:
            return settings.guidance
        log.info("model %s has no unconditional branch: sampling without guidance (asked %g)", self.id,
                 settings.guidance)
        return 1.0

    # -- 2. tokens ------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, wav: np.ndarray, words: list[Word], plan: WindowPlan, settings: SamplingSettings,
               locked: np.ndarray | None = None, progress: Progress | None = None,
               cancelled: Cancelled | None = None, spans: np.ndarray | None = None) -> np.ndarray:
        """Token stacks (K, num_slots, D); ``locked`` (K, num_slots, D) with -1 where free;
        ``spans``: ``word_spans(words)``, for the speech dynamics beat search scores with.

        Only windows that hold a free slot are conditioned and sampled, each chunk up to its last
        free slot (everything after it is locked): a reroll of one slot costs one window, not the
        clip. One generator runs through the chunks in order, so a seed gives the same tokens.
        """
        k, t, d = settings.candidates, self.window_slots, self.depth
        settings = settings.replace(guidance=self.effective_guidance(settings))  # decided (and logged) once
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
                self._sample_chunk(wav, words, plan, settings, tokens, chunk, free, gen, cancelled, spans)
        return tokens[:, : plan.num_slots].numpy()

    def _sample_chunk(self, wav: np.ndarray, words: list[Word], plan: WindowPlan, settings: SamplingSettings,
                      tokens: torch.Tensor, wins: list[int], free: torch.Tensor, gen: torch.Generator,
                      cancelled: Cancelled | None = None, spans: np.ndarray | None = None) -> None:
        """Sample the free tokens of windows ``wins`` (one batch) into ``tokens`` (K, padded_slots, D).

        ``free`` (padded_slots,) bool: the slots free in some candidate when this pass began (the
        windows of one pass never share a slot, so it holds for every chunk of the pass).
        Each take's window is sampled ``settings.beat_choices`` times and the sample whose beats
        best fit the speech's onsets is kept (:meth:`_best_by_beats`).
        """
        k, t, d = settings.candidates, self.window_slots, self.depth
        n = settings.beat_choices
        # Slots to run in each window: up to the last free one of the chunk.
        run = 1 + max(int(np.flatnonzero(free[plan.starts[w]:plan.starts[w] + t].numpy())[-1]) for w in wins)
        cond = self.condition(wav, words, plan, wins, self.speaker_index(settings.speaker))  # (Wc, F, C)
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
            best = self._best_by_beats(wav, plan, tokens, codes, starts, free, run, cancelled, spans)  # (K, Wc)
            codes = codes[torch.arange(k)[:, None], best, torch.arange(len(wins))[None]]  # (K, Wc, run, D)
        else:
            codes = codes[:, 0]
        for j, s in enumerate(starts):
            tokens[:, s:s + run] = codes[:, j]

    def _best_by_beats(self, wav: np.ndarray, plan: WindowPlan, tokens: torch.Tensor, codes: torch.Tensor,
                       starts: list[int], free: torch.Tensor, run: int,
                       cancelled: Cancelled | None = None, spans: np.ndarray | None = None) -> torch.Tensor:
        """(K, Wc) index of the best-aligned of the n samples ``codes`` (K, n, Wc, run, D) of each
        take's window (core/generation/beat_search.py); ``spans``: the words' (W, 2) times, for the speech dynamics.

        Each sample is scored against the recording's onsets as the take will move there: decoded
        in the take's context (the half-overlapping decoding windows around it, blended, as
        :meth:`decode` does for the whole take) and scored over its window's frames, when every
        token that decoding reads outside the sample is already decided (a generation's second
        pass, every reroll). Else (a generation's first pass, whose neighbours are not sampled
        yet) its window is decoded alone and scored on its free slots' frames, two wider on each
        side. Scoring in context raised the held-out beat gain at 4 choices from 0.011 to 0.021
        (model card). Deterministic given the tokens and the audio, so a local reroll chooses as
        the whole take's reroll does. ``cancelled`` is polled between windows (a chunk of 256 rows
        takes tenths of a second to score).
        """
        k, n, wc = codes.shape[:3]
        t = self.window_slots
        total = plan.num_slots * SLOT_FRAMES
        onsets = self._onsets.of(wav)
        scores = np.zeros((k, n, wc))
        for j, s in enumerate(starts):  # one window at a time: its k x n samples
            _stop_if(cancelled)
            frames = (s * SLOT_FRAMES, min(total, (s + t) * SLOT_FRAMES))  # the window's model frames
            r0, r1 = self.decode_reads(plan, frames)
            known = torch.cat([tokens[:, r0:s], tokens[:, s + run:r1]], 1)  # the context, outside the sample
            in_context = bool((known >= 0).all())
            if in_context:
                ctx = tokens[:, None, r0:r1].expand(k, n, r1 - r0, self.depth).clone()  # (K, n, L, D)
                # ``run`` is the chunk's: near the clip's end it reaches past what this window reads.
                ctx[:, :, s - r0:s - r0 + run] = codes[:, :, j, :r1 - s]
                q = self.decode(ctx.reshape(k * n, r1 - r0, self.depth).numpy(), plan, frames, first_slot=r0)
            else:  # decoded alone, as a clip of one window: the sample, then the locked slots after ``run``
                rest = tokens[:, None, s + run:s + t].expand(k, n, t - run, self.depth)
                alone = torch.cat([codes[:, :, j], rest], 2).reshape(k * n, t, self.depth).numpy()  # (kn, t, D)
                q = self.decode(alone, plan_windows(t, t), (0, frames[1] - frames[0]))
            # The take's speech dynamics, as _decode_span applies them (they set which minima pass
            # the beat threshold in quiet stretches), then the body on a resting root.
            act = speech_activity(wav, total, MODEL_FPS, frames=frames, words=spans)  # (F,)
            q = apply_speech_dynamics(q, self.mean_pose, act, self.quiet_gain)
            local = np.empty((k * n, q.shape[1], 22, 3, 3), np.float32)  # root + body: the joints beats use
            local[:, :, 0] = np.eye(3, dtype=np.float32)
            local[:, :, 1:] = quat_to_matrix(q)
            if in_context:  # the window's frames, which the sample moves (the decoder spreads it)
                span = (0, q.shape[1])
            else:  # its free slots' frames, two wider each side: the frames it decides
                slots = np.flatnonzero(free[s:s + run].numpy())
                span = (max(0, int(slots[0]) * SLOT_FRAMES - 2), min(q.shape[1], (int(slots[-1]) + 1) * SLOT_FRAMES + 2))
            scores[:, :, j] = beat_scores(forward_kinematics(local), MODEL_FPS, onsets - s * SLOT_SECONDS,
                                          span).reshape(k, n)
        return torch.from_numpy(scores.argmax(1))

    # -- 3. + 4. decode ---------------------------------------------------------------------------
    def _decoding(self, plan: WindowPlan, m0: int, m1: int) -> tuple[WindowPlan, list[int], int, int, int, int]:
        """What decoding model frames [m0, m1) of ``plan``'s clip takes: (decoding plan, its windows
        covering the frames and their smoothing margin, e0, e1 the frames decoded, r0, r1 the
        global slots those windows read)."""
        t = self.window_slots
        # Decoding windows are not the sampling windows: they overlap by half a window, so every
        # frame is the raised-cosine blend of two decodings and none comes from the edge of a
        # window, where a decoder sees only one side of the motion (a hitch every 2.8 s otherwise).
        # Tokens sit on one global slot grid, so any window placement decodes the same take.
        dplan = plan_windows(plan.num_slots, t, self.decode_overlap)
        # Decode SMOOTH_FRAMES beyond the frames wanted, so their smoothing sees real neighbours
        # (a local reroll then gives exactly the whole take's frames).
        total = plan.num_slots * SLOT_FRAMES
        e0, e1 = max(0, m0 - SMOOTH_FRAMES), min(total, m1 + SMOOTH_FRAMES)
        windows = dplan.windows_covering(e0 // SLOT_FRAMES, -(-e1 // SLOT_FRAMES))
        r0, r1 = dplan.starts[windows[0]], min(plan.num_slots, dplan.starts[windows[-1]] + t)
        return dplan, windows, e0, e1, r0, r1

    def decode_reads(self, plan: WindowPlan, frames: tuple[int, int]) -> tuple[int, int]:
        """[first, end) global slots whose tokens decoding model frames ``frames`` reads."""
        return self._decoding(plan, *frames)[4:]

    @torch.no_grad()
    def decode(self, tokens: np.ndarray, plan: WindowPlan, frames: tuple[int, int] | None = None,
               first_slot: int = 0) -> np.ndarray:
        """(K, S, D) tokens of global slots ``first_slot ..`` -> (K, m1 - m0, 21, 4) quaternions at
        the model rate.

        ``frames`` = (m0, m1): the model frames wanted (default all, ``num_slots * 4``); only the
        windows that cover them are decoded, so a reroll's splice costs one or two windows.
        ``tokens`` need hold only the slots :meth:`decode_reads` names (beat search decodes a
        sample in its take's context that way); by default it is the whole clip's.
        """
        k, t = tokens.shape[0], self.window_slots
        m0, m1 = frames if frames is not None else (0, plan.num_slots * SLOT_FRAMES)
        dplan, windows, e0, e1, r0, r1 = self._decoding(plan, m0, m1)
        if r0 < first_slot or r1 > first_slot + tokens.shape[1]:
            raise ValueError(f"decoding frames {m0}..{m1} reads slots {r0}..{r1}, tokens hold "
                             f"{first_slot}..{first_slot + tokens.shape[1]}")
        # The windows' tokens; padding slots beyond the audio repeat the last real slot, so the
        # decoder sees no jump.
        last = plan.num_slots - 1 - first_slot
        wins = np.stack([tokens[:, np.minimum(np.arange(dplan.starts[w], dplan.starts[w] + t) - first_slot, last)]
                         for w in windows], 1)  # (K, W', T, D)
        # Each distinct window decoded once: beat search decodes a window's n samples in their take's
        # context, where the decoding windows beside the sample hold the same tokens for all n.
        flat = np.ascontiguousarray(wins, np.int64).reshape(k * len(windows), t * self.depth)
        distinct, back = np.unique(flat, axis=0, return_inverse=True)
        x = self.vae.decode(torch.from_numpy(distinct.reshape(-1, t, self.depth)).to(self.device))
        x = self.norm.denormalize(x.cpu().numpy())[back.reshape(-1)].reshape(k, len(windows), t * SLOT_FRAMES, -1)
        span0 = dplan.starts[windows[0]] * SLOT_FRAMES
        feats = np.stack([blend_windows(x[i], dplan, windows=windows) for i in range(k)])[:, e0 - span0: e1 - span0]
        feats = smooth_frames(feats, SMOOTH_SIGMA)[:, m0 - e0: m1 - e0]  # (K, m1 - m0, 126)
        mats = sixd_to_matrix(feats.reshape(k, m1 - m0, 21, 6).astype(np.float64))   # (K, M, 21, 3, 3)
        return matrix_to_quat(mats).astype(np.float32)

    def _plan(self, wav: np.ndarray, fps: float, num_frames: int | None,
              candidates: int) -> tuple[float, int, WindowPlan]:
        """(duration in s, output frame count, window plan) of a clip; InputError if it cannot fit."""
        duration = len(wav) / SAMPLE_RATE
        num_frames = check_take_size(duration, candidates, fps, num_frames)
        return duration, num_frames, plan_windows(num_slots_for(duration), self.window_slots)

    def _takes(self, wav: np.ndarray, words: list[Word], plan: WindowPlan, duration: float,
               settings: SamplingSettings, fps: float, num_frames: int, span: tuple[int, int],
               locked: np.ndarray | None, progress: Progress | None,
               cancelled: Cancelled | None) -> GeneratedMotion:
        """Steps 1-4 of the module docstring; output frames ``span`` = [first, end) at ``fps``."""
        speaker = self.speaker_name(settings.speaker)  # an unknown name fails here, before any work
        _report(progress, 0.02, "encoding speech")
        spans = word_spans(words)  # when the transcript says someone speaks (the speech dynamics)
        tokens = self.sample(wav, words, plan, settings, locked=locked, progress=progress, cancelled=cancelled,
                             spans=spans)
        quats, hands = self._decode_span(wav, spans, tokens, plan, fps, span, progress, cancelled)
        _report(progress, 1.0, "done")
        return GeneratedMotion(quats, tokens, fps, settings.seed, self.id, duration, list(words), first_frame=span[0],
                               guidance=self.effective_guidance(settings), hands=hands, speaker=speaker)

    def _decode_span(self, wav: np.ndarray, spans: np.ndarray, tokens: np.ndarray, plan: WindowPlan, fps: float,
                     span: tuple[int, int], progress: Progress | None,
                     cancelled: Cancelled | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Steps 3-4 for output frames ``span`` = [first, end): (K, end - first, 21, 4) float32, and
        the finger offsets (K, end - first, 30, 3) float32 when the model has a finger model.

        After decoding, the motion's amplitude follows the speech activity (core/generation/speech_gain.py: of
        the audio, and of the words' ``spans`` (W, 2) seconds, ``word_spans``) and the fingers are
        predicted from the final arm motion (core/generation/finger_model.py).

        Decoded in chunks of about CHUNK_ROWS windows' worth of frames, each written into the
        output; a chunk starts on a model frame its predecessor also decoded, so the sign
        continuity of the quaternions carries across chunks and the result equals one decode of
        the whole span.
        """
        k = tokens.shape[0]
        first, end = span
        total = plan.num_slots * SLOT_FRAMES  # model frames of the clip
        out = np.empty((k, end - first, 21, 4), np.float32)
        hands = None if self.hands is None else np.empty((k, end - first, 30, 3), np.float32)

        # Output frames per chunk: the model frames of chunk_windows(k) window strides, at fps.
        step = max(1, int(chunk_windows(k) * plan.stride * SLOT_FRAMES * fps / MODEL_FPS))
        prev: tuple[int, np.ndarray] | None = None  # (first model frame, its sign-continuous rotations)
        for a in range(first, end, step):
            _stop_if(cancelled)  # between decode chunks (a chunk takes < 0.1 s)
            b = min(a + step, end)
            _report(progress, 0.85 + 0.14 * (a - first) / (end - first), "decoding motion")
            m0, m1, pos = output_positions(a, b, fps, total)
            if prev is not None and m0 > prev[0] + prev[1].shape[1] - 1:
                # Below 20 fps a chunk may skip model frames: start at the last one decoded before.
                pos, m0 = pos + m0 - (prev[0] + prev[1].shape[1] - 1), prev[0] + prev[1].shape[1] - 1
            # (K, M, 21, 4); ref (K, 21, 4): model frame m0 as the chunk before decoded it.
            decoded = _finite(self.decode(tokens, plan, (m0, m1)))  # (K, M, 21, 4)
            activity = speech_activity(wav, total, MODEL_FPS, frames=(m0, m1), words=spans)  # (M,): local, as the whole clip's
            decoded = apply_speech_dynamics(decoded, self.mean_pose, activity, self.quiet_gain)
            q20 = continuous_takes(decoded, None if prev is None else prev[1][:, m0 - prev[0]])
            out[:, a - first:b - first] = np.stack([quats_at(q, pos) for q in q20])
            if hands is not None:  # fingers follow the (final) arm motion, at the model rate
                h20 = np.stack([aa_to_quat(self.hands.predict(q)) for q in q20])  # (K, M, 30, 4)
                hands[:, a - first:b - first] = np.stack([quat_to_aa(quats_at(continuous_quats(h), pos))
                                                          for h in h20])
            prev = (m0, q20)
        return out, hands

    def generate(self, wav: np.ndarray, words: list[Word], settings: SamplingSettings = SamplingSettings(),
                 fps: float = 30.0, num_frames: int | None = None,
                 progress: Progress | None = None, cancelled: Cancelled | None = None) -> GeneratedMotion:
        """K candidate takes for the whole of ``wav`` (16 kHz mono); frame i of the output is at i / fps.

        ``cancelled``: polled between chunks and sampling steps; True stops with CancelledError.
        """
        t0 = time.monotonic()
        duration, num_frames, plan = self._plan(wav, fps, num_frames, settings.candidates)
        takes = self._takes(wav, words, plan, duration, settings, fps, num_frames, (0, num_frames), None, progress,
                            cancelled)
        log.info("generated %d takes of %.1f s in %.2f s", settings.candidates, duration, time.monotonic() - t0)
        return takes

    def reroll(self, wav: np.ndarray, words: list[Word], tokens: np.ndarray, slots: list[int],
               settings: SamplingSettings, fps: float = 30.0, num_frames: int | None = None,
               frames: tuple[int, int] | None = None, progress: Progress | None = None,
               cancelled: Cancelled | None = None) -> GeneratedMotion:
        """Resample the D tokens of ``slots`` of one take (tokens (num_slots, D)), all others kept
        (``settings.candidates`` is ignored: a reroll makes one take).

        ``frames`` = [first, end): the output frames wanted (default the whole take). Only the
        windows holding the slots are sampled and only those covering ``frames`` decoded.
        """
        settings = settings.replace(candidates=1)  # a reroll makes one take
        duration, num_frames, plan = self._plan(wav, fps, num_frames, 1)
        tokens = np.asarray(tokens, dtype=np.int64)
        if tokens.shape != (plan.num_slots, self.depth):
            raise InputError(f"The stored tokens have shape {tokens.shape}, but this audio needs "
                             f"({plan.num_slots}, {self.depth}).",
                             "The audio or the model changed since this take was generated; generate a new take.")
        bad = [s for s in slots if not 0 <= s < plan.num_slots]
        if bad or not slots:
            raise InputError(f"Slot(s) {bad or slots} are outside this take (0..{plan.num_slots - 1}).",
                             "Pick a slot inside the strip's range.")
        span = (0, num_frames) if frames is None else (int(frames[0]), int(frames[1]))
        if not 0 <= span[0] < span[1] <= num_frames:
            raise InputError(f"frames {list(span)} are not a range inside the take's {num_frames} frames.",
                             "Ask for [first, end) with 0 <= first < end <= num_frames.")
        locked = tokens.copy()
        locked[list(slots)] = -1
        return self._takes(wav, words, plan, duration, settings, fps, num_frames, span, locked[None], progress,
                           cancelled)


SMOOTH_SIGMA = 1.0   # frames at 20 fps: the decoder's frame-to-frame noise, not gestures (0.05 s)
SMOOTH_FRAMES = 3    # the smoothing kernel's half width


def output_quats(q20: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Model-rate rotations (K, M, 21, 4) -> (K, len(pos), 21, 4) float32 at the output positions
    (core.motion.clip.output_positions), sign-continuous along time so keys never interpolate through a
    spurious turn (decoded quaternions come from matrices, w >= 0 per frame)."""
    return np.stack([quats_at(q, pos) for q in continuous_takes(q20)]).astype(np.float32)


def continuous_takes(q20: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """(K, M, 21, 4) rotations made sign-continuous along time per take; with ``ref`` (K, 21, 4),
    the same rotations as frame 0 from an earlier chunk, frame 0 takes ref's signs (so chunks join)."""
    q = np.stack([continuous_quats(t) for t in q20])
    if ref is not None:
        q *= np.where(np.sum(q[:, 0] * ref, axis=-1) < 0, -1.0, 1.0)[:, None, :, None].astype(q.dtype)
    return q


def _finite(q: np.ndarray) -> np.ndarray:
    """``q`` unchanged if every value is finite; a take with NaN or infinity is never returned."""
    if not np.isfinite(q).all():
        raise ModelError(f"The model produced motion that is not finite ({int((~np.isfinite(q)).sum())} values "
                         "are NaN or infinite).",
                         "The model folder is damaged or was trained badly: retrain it or reinstall / re-download it.")
    return q


def _stop_if(cancelled: Cancelled | None) -> None:
    """CancelledError once the caller has asked to stop (polled between units of work)."""
    if cancelled is not None and cancelled():
        raise CancelledError("Cancelled.", "")


def _report(progress: Progress | None, frac: float, msg: str) -> None:
    if progress:
        progress(frac, msg)


def chunk_windows(rows_per_window: int, rows: int = CHUNK_ROWS) -> int:
    """Windows per batch of at most ``rows`` rows (at least one window) when each window takes
    ``rows_per_window`` rows: the takes to decode, or takes x beat choices to sample."""
    return max(1, rows // rows_per_window)


def memory_budget() -> int:
    """Bytes a request's clip-length-dependent arrays may take: half the machine's memory, or
    ``SG_MEMORY_BUDGET_MB`` when set (for a machine shared with other work)."""
    env = os.environ.get("SG_MEMORY_BUDGET_MB", "").strip()
    if env:
        try:
            return int(float(env) * 2**20)
        except ValueError:
            log.warning("SG_MEMORY_BUDGET_MB=%r is not a number; using half the machine's memory", env)
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (ValueError, OSError, AttributeError):
        return 4 << 30


def check_take_size(seconds: float, candidates: int, fps: float, num_frames: int | None) -> int:
    """The output frame count of a request for ``seconds`` of audio, checked before any work.

    ``num_frames``: None / 0 = enough frames at ``fps`` to cover the audio; more than that plus
    one slot (rounding of a strip's frame range) is refused: frames past the audio would only
    hold the last pose. Refuses too, with the numbers, audio longer than LIMITS["seconds"] and
    what the output and the audio would need beyond the memory budget. Chunked generation keeps
    everything else flat in clip length.
    """
    fps = check("fps", fps)
    if not seconds > 0:
        raise InputError("The audio is empty.", "Use a speech recording of at least 0.2 s.")
    check("seconds", seconds, label=f"The audio range ({seconds:.1f} s) in seconds")
    covering = max(1, int(np.ceil(seconds * fps - 1e-6)))
    if num_frames is None or num_frames == 0:
        frames = covering
    else:
        limit = covering + int(np.ceil(SLOT_SECONDS * fps))
        if isinstance(num_frames, bool) or not isinstance(num_frames, (int, float)) \
                or not float(num_frames).is_integer() or not 1 <= num_frames <= limit:
            raise InputError(f"num_frames must be a whole number from 1 to {limit} for {seconds:.2f} s of audio "
                             f"at {fps:g} fps (or 0 for the audio's length), not {num_frames!r}.",
                             "Ask for the frames the audio covers, or widen the audio range (end).")
        frames = int(num_frames)
    # Clip-length-dependent arrays: the audio (the file and its slice, float32), the output
    # quaternions (K, N, 21, 4) float32 and one more copy of them while they are written out.
    need = int(seconds * SAMPLE_RATE * 4 * 2 + candidates * frames * 21 * 4 * 4 * 2)
    budget = memory_budget()
    if need > budget:
        raise InputError(f"{candidates} take(s) of {seconds:.0f} s at {fps:g} fps need about {need / 2**30:.1f} GB, "
                         f"more than the {budget / 2**30:.1f} GB memory budget.",
                         "Ask for fewer takes, a lower frame rate or a shorter audio range "
                         "(or raise SG_MEMORY_BUDGET_MB).")
    return frames


def _pick_device(device: str) -> str:
    """'cpu', 'gpu'/'cuda' or 'auto' (GPU when there is one) -> a torch device name."""
    want_gpu = device in ("gpu", "cuda") or (device == "auto" and torch.cuda.is_available())
    if want_gpu and not torch.cuda.is_available():
        log.warning("GPU requested but CUDA is not available: using the CPU")
        return "cpu"
    return "cuda" if want_gpu else "cpu"

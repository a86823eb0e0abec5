"""Generation: speech (+ words) -> K candidate takes of SMPL-X body motion and their token slots.

Pipeline for a clip of ``num_slots`` 0.2 s slots (core/windows.py explains the window plan):

1. condition: for each window, its 3.2 s of audio and the word at each 20 fps frame -> (W, F, C)
2. tokens: sample (K, num_slots, D) codes in two batched passes (even windows, then odd windows with
   their overlap slots locked), candidates and windows in one batch each pass
3. decode: RQ-VAE decoder per window -> (K, W, F, 126) normalised -> de-normalise -> blend windows
4. rotations: 6D -> quaternions (K, N20, 21, 4) -> slerp to the requested rate

A reroll is the same pipeline with every token locked except the chosen slots.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..models.checkpoint import load_json, load_module, model_id
from ..models.rq_transformer import RQTransformer
from ..models.sampling import sample_codes
from .audio import SAMPLE_RATE, slice_audio
from ..errors import InputError, ModelError
from .motion import Motion, continuous_quats, resample_quats
from .rotations import quat_to_aa, matrix_to_quat, sixd_to_matrix
from .train import load_vae
from .transcript import Word, words_to_frames
from .vocab import Vocabulary
from .windows import (MODEL_FPS, SLOT_FRAMES, SLOT_SECONDS, WindowPlan, blend_windows, num_slots_for,
                      plan_windows)

log = logging.getLogger(__name__)

DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "models" / "pretrained" / "default"
Progress = Callable[[float, str], None]  # (fraction done, message); may raise CancelledError


@dataclass
class Takes:
    """Result of a generate or reroll call."""

    quats: np.ndarray          # (K, N, 21, 4) float32 body joint local rotations (w, x, y, z) at ``fps``
    tokens: np.ndarray         # (K, num_slots, D) int64 token stacks on the global slot grid
    fps: float
    seed: int
    model_id: str
    duration: float            # seconds of audio covered
    words: list[Word] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return int(self.quats.shape[1])

    def motion(self, k: int) -> Motion:
        """Candidate ``k`` (0-based) as SMPL-X motion: body joints from the model, the rest at rest."""
        n = self.num_frames
        poses = np.zeros((n, 55, 3), np.float32)
        poses[:, 1:22] = quat_to_aa(self.quats[k].astype(np.float64)).astype(np.float32)
        return Motion(poses=poses, trans=np.zeros((n, 3), np.float32), fps=self.fps,
                      betas=np.zeros(300, np.float32), gender="neutral", model="smplx2020")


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
        self.vae, self.norm = load_vae(self.model_dir)
        self.prior, _ = load_module(self.model_dir, "prior", RQTransformer)
        self.prior.eval()
        self.vae.to(self.device)
        self.prior.to(self.device)
        self.vocab = Vocabulary.from_json(load_json(self.model_dir, "vocab.json"))
        self.id = model_id(self.model_dir)
        cfg = self.prior.cfg
        self.window_slots = cfg.slots
        self.depth = cfg.depth
        self.window_samples = int(round(cfg.frames / MODEL_FPS * SAMPLE_RATE))

    # -- 1. condition ---------------------------------------------------------------------------
    @torch.no_grad()
    def condition(self, wav: np.ndarray, words: list[Word], plan: WindowPlan) -> torch.Tensor:
        """(W, F, C) speech condition of every window of ``plan``."""
        frames = self.window_slots * SLOT_FRAMES
        wins, ids = [], []
        for s in plan.starts:
            t0 = s * SLOT_SECONDS
            wins.append(slice_audio(wav, t0, t0 + self.window_samples / SAMPLE_RATE)[: self.window_samples])
            ids.append(self.vocab.encode(words_to_frames(words, frames, MODEL_FPS, start=t0)))
        wav_t = torch.from_numpy(np.stack(wins).astype(np.float32)).to(self.device)   # (W, S)
        ids_t = torch.from_numpy(np.stack(ids)).to(self.device)                      # (W, F)
        return self.prior.condition(wav_t, ids_t)

    # -- 2. tokens ------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, cond: torch.Tensor, plan: WindowPlan, candidates: int, top_k: int, temperature: float,
               seed: int, locked: np.ndarray | None = None, progress: Progress | None = None) -> np.ndarray:
        """Token stacks (K, num_slots, D); ``locked`` (K, num_slots, D) with -1 where free."""
        k, t, d = candidates, self.window_slots, self.depth
        tokens = torch.full((k, plan.padded_slots, d), -1, dtype=torch.long)
        if locked is not None:
            tokens[:, : plan.num_slots] = torch.from_numpy(np.asarray(locked, dtype=np.int64))
        gen = torch.Generator(device=self.device).manual_seed(int(seed))
        passes = [p for p in plan.passes() if p]
        for i, wins in enumerate(passes):
            if progress:
                progress(0.1 + 0.7 * i / len(passes), f"sampling tokens (pass {i + 1}/{len(passes)})")
            # Batch = candidates x windows of this pass: (K * Wp, ...)
            starts = [plan.starts[w] for w in wins]
            lock = torch.stack([tokens[:, s:s + t] for s in starts], 1).reshape(k * len(wins), t, d)
            c = cond[wins]  # (Wp, F, C): one condition per window, shared by its k candidates
            codes = sample_codes(self.prior, c, lock.to(self.device), top_k=top_k, temperature=temperature,
                                 generator=gen, use_cache=self.use_cache,
                                 candidates=k).cpu().reshape(k, len(wins), t, d)
            for j, s in enumerate(starts):
                tokens[:, s:s + t] = codes[:, j]
        return tokens[:, : plan.num_slots].numpy()

    # -- 3. + 4. decode ---------------------------------------------------------------------------
    @torch.no_grad()
    def decode(self, tokens: np.ndarray, plan: WindowPlan) -> np.ndarray:
        """(K, num_slots, D) tokens -> (K, num_slots * 4, 21, 4) quaternions at the model rate."""
        k, t = tokens.shape[0], self.window_slots
        full = np.zeros((k, plan.padded_slots, self.depth), np.int64)
        full[:, : plan.num_slots] = tokens
        # Padding slots beyond the audio repeat the last real slot, so the decoder sees no jump.
        full[:, plan.num_slots:] = tokens[:, -1:]
        wins = np.stack([full[:, s:s + t] for s in plan.starts], 1)          # (K, W, T, D)
        x = self.vae.decode(torch.from_numpy(wins.reshape(-1, t, self.depth)).to(self.device))
        x = self.norm.denormalize(x.cpu().numpy()).reshape(k, len(plan.starts), t * SLOT_FRAMES, -1)
        feats = np.stack([blend_windows(x[i], plan) for i in range(k)])[:, : plan.num_slots * SLOT_FRAMES]
        mats = sixd_to_matrix(feats.reshape(k, -1, 21, 6).astype(np.float64))   # (K, N20, 21, 3, 3)
        return matrix_to_quat(mats).astype(np.float32)

    def _output(self, q20: np.ndarray, fps: float, num_frames: int) -> np.ndarray:
        """(K, N20, 21, 4) at the model rate -> (K, num_frames, 21, 4) at ``fps``, sign-continuous."""
        return np.stack([resample_quats(continuous_quats(q), MODEL_FPS, fps, num_frames)
                         for q in q20]).astype(np.float32)

    def _plan(self, wav: np.ndarray, fps: float, num_frames: int | None) -> tuple[float, int, WindowPlan]:
        """(duration in s, output frame count, window plan) of a clip."""
        duration = len(wav) / SAMPLE_RATE
        return duration, _output_frames(num_frames, duration, fps), plan_windows(num_slots_for(duration),
                                                                                self.window_slots)

    def _takes(self, wav: np.ndarray, words: list[Word], plan: WindowPlan, duration: float, candidates: int,
               top_k: int, temperature: float, seed: int, fps: float, num_frames: int,
               locked: np.ndarray | None, progress: Progress | None) -> Takes:
        """Steps 1-4 of the module docstring for ``candidates`` takes; ``locked`` (K, num_slots, D)."""
        _report(progress, 0.02, "encoding speech")
        cond = self.condition(wav, words, plan)
        tokens = self.sample(cond, plan, candidates, top_k, temperature, seed, locked=locked, progress=progress)
        _report(progress, 0.85, "decoding motion")
        quats = self._output(self.decode(tokens, plan), fps, num_frames)
        _report(progress, 1.0, "done")
        return Takes(quats, tokens, fps, seed, self.id, duration, list(words))

    def generate(self, wav: np.ndarray, words: list[Word], candidates: int = 4, top_k: int = 10,
                 temperature: float = 1.0, seed: int = 0, fps: float = 30.0, num_frames: int | None = None,
                 progress: Progress | None = None) -> Takes:
        """K candidate takes for the whole of ``wav`` (16 kHz mono); frame i of the output is at i / fps."""
        _check_sampling(candidates, top_k, temperature, fps)
        t0 = time.monotonic()
        duration, num_frames, plan = self._plan(wav, fps, num_frames)
        takes = self._takes(wav, words, plan, duration, candidates, top_k, temperature, seed, fps, num_frames,
                            None, progress)
        log.info("generated %d takes of %.1f s in %.2f s", candidates, duration, time.monotonic() - t0)
        return takes

    def reroll(self, wav: np.ndarray, words: list[Word], tokens: np.ndarray, slots: list[int], seed: int,
               top_k: int = 10, temperature: float = 1.0, fps: float = 30.0, num_frames: int | None = None,
               progress: Progress | None = None) -> Takes:
        """Resample the D tokens of ``slots`` of one take (tokens (num_slots, D)), all others kept."""
        _check_sampling(1, top_k, temperature, fps)
        duration, num_frames, plan = self._plan(wav, fps, num_frames)
        tokens = np.asarray(tokens, dtype=np.int64)
        if tokens.shape != (plan.num_slots, self.depth):
            raise InputError(f"The stored tokens have shape {tokens.shape}, but this audio needs "
                             f"({plan.num_slots}, {self.depth}).",
                             "The audio or the model changed since this take was generated; generate a new take.")
        bad = [s for s in slots if not 0 <= s < plan.num_slots]
        if bad or not slots:
            raise InputError(f"Slot(s) {bad or slots} are outside this take (0..{plan.num_slots - 1}).",
                             "Pick a slot inside the strip's range.")
        locked = tokens.copy()
        locked[list(slots)] = -1
        return self._takes(wav, words, plan, duration, 1, top_k, temperature, seed, fps, num_frames,
                           locked[None], progress)


def _report(progress: Progress | None, frac: float, msg: str) -> None:
    if progress:
        progress(frac, msg)


def _check_sampling(candidates: int, top_k: int, temperature: float, fps: float) -> None:
    if not 1 <= candidates <= 64:
        raise InputError(f"candidates must be between 1 and 64, not {candidates}.", "")
    if top_k < 0:
        raise InputError(f"top_k must be >= 0 (0 = no filter), not {top_k}.", "")
    if not temperature > 0:
        raise InputError(f"temperature must be > 0, not {temperature}.", "Try 1.0.")
    if not 1 <= fps <= 240:
        raise InputError(f"fps must be between 1 and 240, not {fps}.", "")


def _output_frames(num_frames: int | None, duration: float, fps: float) -> int:
    """Output frame count: ``num_frames``, or (None / 0) enough frames at ``fps`` to cover ``duration``."""
    if duration <= 0:
        raise InputError("The audio is empty.", "Use a speech recording of at least 0.2 s.")
    if num_frames and int(num_frames) < 0:
        raise InputError(f"num_frames must be >= 1 (or 0 / None for the audio's length), not {num_frames}.", "")
    return int(num_frames) if num_frames else max(1, int(np.ceil(duration * fps - 1e-6)))


def _pick_device(device: str) -> str:
    """'cpu', 'gpu'/'cuda' or 'auto' (GPU when there is one) -> a torch device name."""
    want_gpu = device in ("gpu", "cuda") or (device == "auto" and torch.cuda.is_available())
    if want_gpu and not torch.cuda.is_available():
        log.warning("GPU requested but CUDA is not available: using the CPU")
        return "cpu"
    return "cuda" if want_gpu else "cpu"

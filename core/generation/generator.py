"""Generation: speech (+ words) -> K candidate takes of SMPL-X body motion and their token slots.

Pipeline for a clip of ``num_slots`` 0.2 s slots (core/motion/windows.py explains the window plan):

1. condition (here): for each window, its 3.2 s of audio and the word at each 20 fps frame -> (W', F, C)
2. tokens (sampling.py, choosing among samples with beat_search.py): sample (K, num_slots, D)
   codes in two passes (even windows, then odd windows with their overlap slots locked); each
   pass runs in chunks of windows, candidates x windows of a chunk in one batch
3. decode (decoding.py): RQ-VAE decoder per window -> (K, W', F, 126) normalised -> de-normalise
   -> blend windows
4. rotations (decoding.py): 6D -> quaternions (K, M, 21, 4) -> slerp to the requested rate

Memory is flat in clip length apart from the output (K, N, 21, 4) itself: steps 1-2 hold one chunk
of windows at a time (its condition, its batch and KV caches), steps 3-4 decode one chunk of output
frames at a time into the preallocated output. Requests that cannot fit are refused up front
(take_size.py :func:`check_take_size`). A cancel is seen between chunks and between sampling steps.

A reroll is the same pipeline with every token locked except the chosen slots, and it is local:
step 1-2 run only for windows that hold a free slot (up to the last free slot), steps 3-4 only for
the windows that cover the output frames asked for (the slot and its cross-fade). So a one-slot
reroll costs the same on a 10 s or a 10 min clip.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ...errors import InputError, ModelError
from ...models.checkpoint import model_id
from ...sampling_settings import SamplingSettings
from ..motion.clip import Motion
from ..motion.windows import MODEL_FPS, SLOT_FRAMES, SLOT_SECONDS, WindowPlan, num_slots_for, plan_windows
from ..speech.audio import SAMPLE_RATE, slice_audio
from ..speech.words import Word, word_start_frames, words_to_frames
from . import finger_model
from .beat_search import BeatSearch
from .callbacks import Cancelled, Progress, report
from .decoding import Decoder
from .model_folder import load_prior, load_vae
from .sampling import Sampler
from .speech_gain import SpeechGain, level_gain, speech_level_db, word_spans
from .take_size import check_take_size

log = logging.getLogger(__name__)

DEFAULT_MODEL = Path(__file__).resolve().parents[2] / "models" / "pretrained" / "default"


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
        # ``use_cache``: KV cache in sampling; False only to benchmark against.
        # Sampling runs many small sequential steps. One CPU thread never thrashes when Blender or
        # another process shares the cores; several gain a little on an idle machine and lose many
        # times that on a busy one (docs/performance.md, "Threads"). So 1 by default;
        # ``threads=None`` leaves torch's setting alone.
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
        self.id = model_id(self.model_dir)
        cfg = self.prior.cfg
        # Speaker (style) names, one embedding row each ([] for a model from before speakers). Which
        # one a request uses is its settings.speaker, so one loaded model serves every speaker.
        self.speakers: list[str] = list(cfg.speakers)
        self.window_slots = cfg.slots
        self.depth = cfg.depth
        self.window_samples = int(round(cfg.frames / MODEL_FPS * SAMPLE_RATE))
        # Steps 3-4 (tokens -> motion, fingers from the arms when the folder has hands.json) and
        # step 2 (tokens, choosing among samples by their decoded beats).
        hands = finger_model.load(self.model_dir)  # None for a folder without hands.json
        self.decoder = Decoder(self.vae, self.norm, self.device, cfg.slots, cfg.depth, hands)
        self.sampler = Sampler(self.prior, self.condition, BeatSearch(self.decoder), self.device, use_cache)

    # -- 1. condition ---------------------------------------------------------------------------
    @torch.no_grad()
    def condition(self, wav: np.ndarray, words: list[Word], plan: WindowPlan, windows: list[int],
                  speaker: int = 0, heard: float = 1.0) -> torch.Tensor:
        """(len(windows), F, C) speech condition of the given windows of ``plan``, as spoken by
        speaker row ``speaker`` (:meth:`speaker_index`), the audio scaled by ``heard``
        (:meth:`heard_gain`)."""
        frames = self.window_slots * SLOT_FRAMES
        # Only the words the chunk can hear: words_to_frames scans its whole list per window.
        t_a = plan.starts[windows[0]] * SLOT_SECONDS
        t_b = plan.starts[windows[-1]] * SLOT_SECONDS + self.window_samples / SAMPLE_RATE
        words = [w for w in words if w.end > t_a and w.start < t_b]
        wins, ids, starts = [], [], []
        for w in windows:
            t0 = plan.starts[w] * SLOT_SECONDS
            wins.append(slice_audio(wav, t0, t0 + self.window_samples / SAMPLE_RATE)[: self.window_samples])
            ids.append(self.vocab.encode(words_to_frames(words, frames, MODEL_FPS, start=t0)))
            if self.prior.cfg.word_starts:
                starts.append(word_start_frames(words, frames, MODEL_FPS, start=t0))
        wav_t = torch.from_numpy((np.stack(wins) * np.float32(heard)).astype(np.float32)).to(self.device)  # (W', S)
        ids_t = torch.from_numpy(np.stack(ids)).to(self.device)                      # (W', F)
        speakers = torch.full((len(windows),), speaker, dtype=torch.long, device=self.device)  # (W',)
        # (W', F) where each word starts, from the word times: unknown words in a row stay apart
        starts_t = torch.from_numpy(np.stack(starts)).to(self.device) if starts else None
        return self.prior.condition(wav_t, ids_t, speakers, starts_t)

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

    def heard_gain(self, wav: np.ndarray, level: float | None = None) -> float:
        """The factor the prior hears the recording at: its speech level brought to the model's
        (cfg.heard_level_db; 0 = as recorded, 1). A prior trained on one minute reacts to loudness
        itself, so a quiet recording would otherwise get motion that ignores it
        (docs/performance.md, "Speech level"). Only the condition hears it; the speech dynamics
        work from the recording's own level. ``level``: the recording's speech_level_db, when the
        caller measured it."""
        target = self.prior.cfg.heard_level_db
        return 1.0 if target == 0.0 else level_gain(wav, target, level=level)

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
        settings = settings.replace(guidance=self.effective_guidance(settings))  # decided (and logged) once
        report(progress, 0.02, "encoding speech")
        # When the transcript says someone speaks, and how strongly motion calms outside speech;
        # the recording's speech level measured once for the gain and the level the prior hears.
        level = speech_level_db(wav, MODEL_FPS)
        gain = SpeechGain(word_spans(words), settings.speech_gain, level)
        tokens = self.sampler.sample(wav, words, plan, settings, self.speaker_index(settings.speaker), locked=locked,
                                     progress=progress, cancelled=cancelled, gain=gain,
                                     heard=self.heard_gain(wav, level))
        quats, hands = self.decoder.decode_span(wav, gain, tokens, plan, fps, span, progress, cancelled)
        report(progress, 1.0, "done")
        return GeneratedMotion(quats, tokens, fps, settings.seed, self.id, duration, list(words), first_frame=span[0],
                               guidance=settings.guidance, hands=hands, speaker=speaker)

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


def _pick_device(device: str) -> str:
    """'cpu', 'gpu'/'cuda' or 'auto' (GPU when there is one) -> a torch device name."""
    want_gpu = device in ("gpu", "cuda") or (device == "auto" and torch.cuda.is_available())
    if want_gpu and not torch.cuda.is_available():
        log.warning("GPU requested but CUDA is not available: using the CPU")
        return "cpu"
    return "cuda" if want_gpu else "cpu"

"""Training of the two stages: ``train_vae`` (RQ-VAE) and ``train_prior`` (RQ-Transformer).

Both write into one model folder (see models/checkpoint.py), log one CSV row per epoch, draw the
loss curves as a PNG, save a resumable checkpoint every epoch, and are seeded: the same data, config
and seed give the same weights on the same machine.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ...models.checkpoint import RESUME_HINT, load_part_meta, load_state, load_train_state, save_stage
from ...models.config import PriorConfig, RQVAEConfig
from ...models.rq_transformer import RQTransformer, token_nll
from ...models.rqvae import RQVAE
from .corpus import Corpus, WindowSource, open_corpus
from .energy_coupling import code_energy, coupling, slot_activity
from .mismatch import logits_and_hinge
from .distributed import (World, all_reduce_sum, barrier, global_batches, no_sync, process_group, rank_chunks, world_from_env, wrap)
from ..generation.model_folder import load_normalizer, load_vae, load_vocab, vae_fingerprint
from ...errors import DataError, InputError, ModelError
from ..evaluation.plot import plot_curves
from ..progress import ProgressBar
from ..speech.vocab import build_vocabulary, word_vectors
from ..motion.windows import MODEL_FPS

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainOptions:
    epochs: int = 100             # passes over the training windows
    batch_size: int = 32          # windows per step (paper: 128; our corpus is far smaller)
    lr: float = 5e-4              # AdamW learning rate (paper)
    weight_decay: float = 0.01    # AdamW weight decay
    seed: int = 0                 # seeds torch, numpy and the batch order
    train_fraction: float = 0.85  # first part of each take trains, the rest validates
    mirror: bool = True           # add left/right mirrored copies of the training takes
    window_step: int = 10         # frames between window starts (paper: 10 at 20 fps)
    resume: bool = False          # continue from the checkpoint in the output folder
    progress: bool = True         # draw a progress bar on stderr
    cache: str | None = None      # preprocessed corpus folder (None: beside the data, core/training/corpus.py)
    micro_batch: int = 0          # most windows per forward and rank, accumulating gradients up to
                                  # batch_size (0: the rank's whole share of a batch at once)
    device: str = "auto"          # "cpu", "cuda" (under torchrun cuda:<local rank>) or "auto": CUDA if any
    bf16: bool = True             # on CUDA: bf16 autocast of the forward (codebook search, EMA and
                                  # losses stay float32); never on CPU
    warmup_steps: int = 0         # learning rate rises linearly over this many optimizer steps (0: off)
    cosine: bool = False          # learning rate follows a cosine from lr to 0 over the remaining steps

    def __post_init__(self) -> None:
        check_epochs(self.epochs)


def check_epochs(epochs: int) -> None:
    # Zero epochs would write a stage's statistics without weights trained on them.
    if isinstance(epochs, bool) or not isinstance(epochs, int) or epochs < 1:
        raise InputError(f"--epochs must be a whole number of at least 1, not {epochs!r}.",
                         "To continue a trained stage, pass --resume with a larger --epochs.")


def apply_overrides(cfg, overrides: dict[str, str]):
    """Return ``cfg`` with string overrides (``{"hidden": "32,64,64"}``) parsed to each field's type."""
    fields = {f.name: f for f in dataclasses.fields(cfg)}
    values = {}
    for key, text in overrides.items():
        if key not in fields:
            raise InputError(f"Unknown config field '{key}' for {type(cfg).__name__}.",
                             f"Known fields: {', '.join(fields)}.")
        current = getattr(cfg, key)
        try:
            if isinstance(current, tuple):
                kind = type(current[0]) if current else str  # an empty tuple default holds names
                values[key] = tuple(kind(v) for v in text.split(",") if v != "")
            elif isinstance(current, bool):
                values[key] = text.lower() in ("1", "true", "yes")
            else:
                values[key] = type(current)(text)
        except ValueError as e:
            raise InputError(f"Config field '{key}' cannot be '{text}'.", f"Expected {type(current).__name__}.") from e
    return dataclasses.replace(cfg, **values)


def lr_factor(step: int, total: int, warmup: int = 0, cosine: bool = False) -> float:
    """Learning-rate multiplier of optimizer step ``step`` (0-based) of ``total``: linear warm-up over
    ``warmup`` steps, then 1 or (``cosine``) a half cosine that reaches 0 one step after the last."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    if not cosine:
        return 1.0
    t = min(1.0, max(0.0, (step - warmup) / max(1, total - warmup)))
    return 0.5 * (1.0 + math.cos(math.pi * t))


def _steps_per_epoch(n: int, batch_size: int, world_size: int) -> int:
    """Optimizer steps of one epoch (global_batches drops a last batch smaller than the world)."""
    return n // batch_size + (1 if n % batch_size >= max(1, world_size) else 0)


def _set_lr(optim: torch.optim.Optimizer, opts: TrainOptions, step: int, total: int) -> None:
    if opts.warmup_steps > 0 or opts.cosine:
        for g in optim.param_groups:
            g["lr"] = opts.lr * lr_factor(step, total, opts.warmup_steps, opts.cosine)


def training_device(opts: TrainOptions, world: World) -> torch.device:
    """The device of this process: ``opts.device``, a torchrun worker's own GPU (cuda:<local rank>)."""
    want = opts.device
    if want == "auto":
        want = "cuda" if torch.cuda.is_available() else "cpu"
    if want == "cpu":
        return torch.device("cpu")
    if not want.startswith("cuda"):
        raise InputError(f"--device must be cpu, cuda or auto, not {opts.device!r}.", "Use --device cuda or cpu.")
    if not torch.cuda.is_available():
        raise InputError("--device cuda: torch sees no CUDA GPU here.",
                         "Use --device cpu, or install a CUDA build of torch on a machine with a GPU.")
    dev = torch.device("cuda", world.local_rank) if want == "cuda" else torch.device(want)
    torch.cuda.set_device(dev)
    # TF32 matmuls / convolutions: float32 range, ~10-bit mantissa, several times faster on Ampere+.
    torch.backends.cuda.matmul.allow_tf32 = True
    torch.backends.cudnn.allow_tf32 = True
    return dev


def _autocast(device: torch.device, opts: TrainOptions):
    """bf16 autocast on CUDA when asked, nothing on CPU (the quantizer turns it off for its search)."""
    if device.type == "cuda" and opts.bf16:
        return torch.autocast(device_type="cuda", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def _to(x: np.ndarray, device: torch.device) -> torch.Tensor:
    """A batch array on ``device``; through pinned memory (asynchronous copy) to a GPU."""
    t = torch.from_numpy(x)
    return t.pin_memory().to(device, non_blocking=True) if device.type == "cuda" else t


def _seed_all(seed: int) -> torch.Generator:
    torch.manual_seed(seed)
    np.random.seed(seed)
    return torch.Generator().manual_seed(seed)


class _Objective(torch.nn.Module):
    """A model's training loss as ``forward``, so DistributedDataParallel sees the whole step."""

    def __init__(self, model: torch.nn.Module, loss) -> None:
        super().__init__()
        self.model, self.loss = model, loss

    def forward(self, *batch) -> torch.Tensor:
        return self.loss(self.model, *batch)


def _open(data, opts: TrainOptions, world: World) -> Corpus:
    """The preprocessed corpus: rank 0 brings the cache up to date, the other ranks then read it."""
    corpus = open_corpus(data, opts.cache, progress=opts.progress) if world.is_main else None
    barrier(world)
    return corpus or open_corpus(data, opts.cache, progress=False)


class _Run:
    """Per-epoch bookkeeping of one training stage: CSV log (appended to across resumed runs), loss
    plot, resumable checkpoint and progress bar."""

    def __init__(self, folder: Path, part: str, opts: TrainOptions, first_epoch: int) -> None:
        self.folder, self.part, self.opts = folder, part, opts
        self.csv = folder / f"{part}_log.csv"
        self.png = folder / f"{part}_loss.png"
        self.rows: list[dict] = []
        if opts.resume and self.csv.is_file():
            with self.csv.open() as f:
                self.rows = [dict(r) for r in csv.DictReader(f)][:first_epoch]
        self.bar = ProgressBar(opts.epochs - first_epoch, f"train-{part}") if opts.progress else None
        if first_epoch >= opts.epochs:
            log.warning("%s in %s is already trained for %d epochs; pass a larger --epochs to continue",
                        part, folder, first_epoch)

    def last_row(self) -> dict:
        """The last logged epoch (floats), what a resumed run with nothing left to do returns."""
        return {k: float(v) for k, v in self.rows[-1].items() if v not in ("", None)} if self.rows else {}

    def end_epoch(self, row: dict, model: torch.nn.Module, optim: torch.optim.Optimizer, cfg,
                  extra: dict, companions: dict, summary: str, world_size: int = 1) -> None:
        epoch = int(row["epoch"])
        log.info("%s epoch %d (world size %d): %s", self.part, epoch, world_size, summary)
        self.rows.append(row)
        with self.csv.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            w.writeheader()
            w.writerows(self.rows)
        last = epoch == self.opts.epochs
        if last or epoch % 10 == 0:  # the plot is for people: every 10 epochs is plenty
            curves = {k: [float(r[k]) for r in self.rows] for k in row if k.endswith("loss")}
            plot_curves(self.png, curves)
        # Weights, config, companion files (normalization.json / vocab.json) and training state as
        # one set: an interrupted save leaves the previous epoch's set (models/checkpoint.py).
        save_stage(self.folder, self.part, model, cfg, {"epoch": epoch, **extra}, companions,
                   optim, {"epoch": epoch, "seed": self.opts.seed, "world_size": world_size})
        if self.bar:
            self.bar.update(1, summary)
            if last:
                self.bar.close()


def _windows(corpus: Corpus, part: str, frames: int, opts: TrainOptions) -> np.ndarray:
    """Window rows of ``part``; for validation None (and a warning) when no part is one window long."""
    rows = corpus.windows(part, frames, opts.window_step, opts.train_fraction, opts.mirror)
    if part == "train" and not len(rows):
        raise DataError(f"The training takes are shorter than one window ({frames / MODEL_FPS:.1f} s).",
                        "Use longer takes.")
    if part == "val" and not len(rows):
        if corpus.ranges("val", opts.train_fraction):
            log.warning("no validation part is %.1f s long (one window): training without validation; "
                        "lower --train-fraction to get one", frames / MODEL_FPS)
        return None
    return rows


def _chunks(rows: np.ndarray, size: int = 256):
    for i in range(0, len(rows), size):
        yield rows[i:i + size]


def _optimizer(model: torch.nn.Module, opts: TrainOptions) -> torch.optim.Optimizer:
    return torch.optim.AdamW(model.parameters(), lr=opts.lr, betas=(0.9, 0.95), weight_decay=opts.weight_decay)


def _resuming(folder: Path, part: str, opts: TrainOptions) -> bool:
    """Whether this run continues a saved stage (``--resume`` and a training state to resume)."""
    return opts.resume and (folder / f"{part}.train.json").is_file()


def _start_epoch(folder: Path, part: str, model: torch.nn.Module, optim, opts: TrainOptions, cfg) -> int:
    if not opts.resume:
        return 0
    if not _resuming(folder, part, opts):
        log.info("no %s training state in %s: starting from scratch", part, folder)
        return 0
    # Weights and optimizer moments only fit the config they were trained with; say which fields
    # differ rather than let torch fail on a tensor size.
    saved = load_part_meta(folder, part)["config"]
    if saved != cfg:
        diff = ", ".join(f"{f.name}={getattr(saved, f.name)!r} (now {getattr(cfg, f.name)!r})"
                         for f in dataclasses.fields(cfg) if getattr(saved, f.name) != getattr(cfg, f.name))
        raise InputError(f"Cannot resume {part}: the checkpoint in {folder} was trained with {diff}.",
                         "Resume with the same --set options as the first run, or train without --resume.")
    info = load_train_state(folder, part, optim)
    model.load_state_dict(load_state(folder, part))
    log.info("resuming %s from epoch %d", part, info["epoch"])
    return int(info["epoch"])


@dataclass(frozen=True)
class _Stage:
    """What one training stage gives the epoch loop both share (:func:`_train_epochs`)."""

    part: str                                    # "rqvae" | "prior": its files and log lines
    folder: Path                                 # the model folder
    model: torch.nn.Module
    cfg: object                                  # the stage's config, saved with its weights
    loss: Callable                               # (model, *inputs) -> the step's loss(es)
    inputs: Callable[[np.ndarray, np.random.Generator | None], tuple]  # window rows, augmentation rng (None:
                                                 # validation, as recorded) -> the loss's inputs on the device
    backward: Callable[[torch.Tensor], torch.Tensor]  # the loss's output -> what is backpropagated
    logged: Callable[[torch.Tensor], object]     # the loss's output -> the numbers averaged per epoch
    columns: tuple[str, ...]                     # CSV columns of those numbers
    validate: Callable[[np.ndarray], dict]       # validation rows -> CSV columns
    summary: Callable[[dict], str]               # an epoch's row -> its log line and progress text
    meta: dict                                   # saved with every epoch's weights
    companions: dict                             # companion files saved with them (name -> text)
    batch_scope: Callable = contextlib.nullcontext  # around each optimizer step's micro-batches
    clip_norm: float | None = None               # gradient norm clipped to this before each step
    find_unused: bool = False                    # DDP: parameters a step may leave unused


def _train_epochs(stage: _Stage, opts: TrainOptions, world: World, device: torch.device, optim,
                  first: int, gen: torch.Generator, train: np.ndarray, val: np.ndarray | None) -> dict:
    """Epochs ``first`` .. ``opts.epochs`` of ``stage`` over the ``train`` window rows: batches in
    ``gen``'s order, each split over ranks and micro-batches with its gradients accumulated, the
    learning-rate schedule, and on rank 0 the CSV row, checkpoint and progress of every epoch.
    Returns the last epoch's row (on the other ranks {})."""
    main = world.is_main
    model = stage.model
    step = wrap(_Objective(model, stage.loss), world, device, find_unused=stage.find_unused)
    per_epoch = _steps_per_epoch(len(train), opts.batch_size, world.world_size)
    run = _Run(stage.folder, stage.part, opts, first) if main else None
    row: dict = run.last_row() if run else {}
    for epoch in range(first, opts.epochs):
        t0 = time.monotonic()
        model.train()
        sums, seen = np.zeros(len(stage.columns)), 0
        # Augmentation draws from (seed, epoch, rank): a resumed epoch sees the windows a run straight
        # through would have seen, and ranks draw different tempos for their different windows.
        augment = np.random.default_rng([opts.seed, epoch, world.rank])
        for i, idx in enumerate(global_batches(len(train), opts.batch_size, gen, world.world_size)):
            _set_lr(optim, opts, epoch * per_epoch + i, opts.epochs * per_epoch)
            optim.zero_grad(set_to_none=True)
            chunks = rank_chunks(idx, world, opts.micro_batch)
            with stage.batch_scope():
                for k, (chunk, weight) in enumerate(chunks):
                    with no_sync(step, k == len(chunks) - 1):
                        with _autocast(device, opts):
                            out = step(*stage.inputs(train[chunk], augment))
                        (stage.backward(out) * weight).backward()
                    sums += stage.logged(out) * len(chunk)
            if stage.clip_norm is not None:
                torch.nn.utils.clip_grad_norm_(model.parameters(), stage.clip_norm)
            optim.step()
            seen += len(idx)
        sums = all_reduce_sum(sums, world, device) / seen
        if main:
            row = {"epoch": epoch + 1, **{c: float(v) for c, v in zip(stage.columns, sums)}}
            if val is not None:
                row.update(stage.validate(val))
            row["seconds"] = time.monotonic() - t0
            run.end_epoch(row, model, optim, stage.cfg, stage.meta, stage.companions, stage.summary(row),
                          world.world_size)
        barrier(world)
    return row


# ---- stage 1 -------------------------------------------------------------------------------------

def train_vae(data: str | Path, out: str | Path, cfg: RQVAEConfig = RQVAEConfig(),
              opts: TrainOptions = TrainOptions()) -> dict:
    """Train the RQ-VAE on the triplets in ``data``; write rqvae.* and normalization.json to ``out``.

    Under torchrun every process trains on its share of each global batch (core/training/distributed.py);
    rank 0 logs and saves. Returns the last CSV row (floats).
    """
    out = Path(out)
    device = training_device(opts, world_from_env())
    with process_group(device) as world:
        return _train_vae(data, out, cfg, opts, world, device)


def _vae_loss(model: RQVAE, x: torch.Tensor) -> torch.Tensor:
    o = model(x)
    return torch.stack([o.loss, o.recon_loss.detach(), o.commit_loss.detach()])


def _train_vae(data, out: Path, cfg: RQVAEConfig, opts: TrainOptions, world: World, device: torch.device) -> dict:
    main = world.is_main
    if main:
        out.mkdir(parents=True, exist_ok=True)
    gen = _seed_all(opts.seed)
    corpus = _open(data, opts, world)
    # A resumed VAE keeps the statistics its weights were trained with; a fresh one fits them and
    # writes them with its first epoch's weights, never before.
    resuming = _resuming(out, "rqvae", opts)
    norm = load_normalizer(out, cfg.pose_dim) if resuming else corpus.normalizer(opts.train_fraction, opts.mirror)
    if main and not resuming and (out / "prior.json").is_file():
        log.warning("%s holds a prior trained on the RQ-VAE this run replaces; it will refuse to load "
                    "until you run train-prior again", out)
    train = _windows(corpus, "train", cfg.window_frames, opts)
    val = _windows(corpus, "val", cfg.window_frames, opts)
    source = WindowSource(corpus, norm, cfg.window_frames)
    if main:
        log.info("RQ-VAE: %d training windows, %d validation windows, %d takes, world size %d",
                 len(train), len(val) if val is not None else 0, len(corpus.takes), world.world_size)

    model = RQVAE(cfg).to(device)  # before the optimizer: its state follows the parameters' device
    optim = _optimizer(model, opts)
    first = _start_epoch(out, "rqvae", model, optim, opts, cfg)
    stage = _Stage(
        "rqvae", out, model, cfg, _vae_loss,
        inputs=lambda rows, _augment: (_to(source.batch(rows)["features"], device),),  # (B, F, 126)
        backward=lambda losses: losses[0],
        logged=lambda losses: losses.detach().float().cpu().numpy(),
        columns=("train_loss", "train_recon_loss", "commit"),
        validate=lambda rows: _vae_validation(model, source, rows, device),
        summary=lambda row: f"loss {row['train_loss']:.4f} val {row.get('val_recon_loss', float('nan')):.4f}",
        meta={"normalization": "normalization.json", "world_size": world.world_size},
        companions={"normalization.json": norm.to_json()},
        # one codebook update per global batch, however many micro-batches and ranks share it
        batch_scope=model.quantizer.accumulate_updates)
    return _train_epochs(stage, opts, world, device, optim, first, gen, train, val)


@torch.no_grad()
def _vae_validation(model: RQVAE, source: WindowSource, rows: np.ndarray, device: torch.device) -> dict:
    """Reconstruction L1 over the validation windows (in chunks) and codebook usage per depth."""
    model.eval()
    total, used = 0.0, None
    for chunk in _chunks(rows):
        o = model(_to(source.batch(chunk)["features"], device))
        total += o.recon_loss.item() * len(chunk)
        hits = torch.stack([torch.bincount(o.codes[..., d].flatten(), minlength=model.cfg.codebook_size) > 0
                            for d in range(o.codes.shape[-1])])  # (D, N)
        used = hits if used is None else used | hits
    usage = used.float().mean(1).tolist()
    return {"val_recon_loss": total / len(rows), **{f"usage_d{d + 1}": u for d, u in enumerate(usage)}}


# ---- stage 2 -------------------------------------------------------------------------------------

def train_prior(data: str | Path, model_dir: str | Path, cfg: PriorConfig | None = None,
                opts: TrainOptions = TrainOptions(), fasttext: str | Path | None = None) -> dict:
    """Train the RQ-Transformer on tokens of the trained RQ-VAE in ``model_dir``; write prior.* + vocab.json.

    Data-parallel under torchrun as :func:`train_vae`."""
    device = training_device(opts, world_from_env())
    with process_group(device) as world:
        return _train_prior(data, Path(model_dir), cfg, opts, fasttext, world, device)


def _prior_loss(model: RQTransformer, wav: torch.Tensor, ids: torch.Tensor, codes: torch.Tensor,
                speaker: torch.Tensor, energy: torch.Tensor | None = None) -> torch.Tensor:
    """Token NLL; with cfg.mismatch_weight > 0 plus the weighted hinge that the motion be likelier
    under its own speech than another window's (core/training/mismatch.py); with ``energy`` (N,)
    (cfg.energy_coupling > 0) minus the weighted correlation of the expected motion energy with the
    speech's loudness (core/training/energy_coupling.py)."""
    cfg = model.cfg
    cond = model.condition(wav, ids, speaker)
    if cfg.mismatch_weight > 0:
        logits, miss = logits_and_hinge(model, cond, codes, cfg.mismatch_margin)     # (B, T, D, N), ()
        loss = token_nll(logits, codes) + cfg.mismatch_weight * miss
    else:
        logits = model(cond, codes)                                                  # (B, T, D, N)
        loss = token_nll(logits, codes)
    if energy is not None:
        loudness = slot_activity(wav, codes.shape[1], cfg.energy_smoothing)          # (B, T)
        loss = loss - cfg.energy_coupling * coupling(logits, energy, loudness)
    return loss


def _train_prior(data, model_dir: Path, cfg: PriorConfig | None, opts: TrainOptions, fasttext, world: World,
                 device: torch.device) -> dict:
    main = world.is_main
    gen = _seed_all(opts.seed)
    vae, norm = load_vae(model_dir)
    vae.to(device)
    vcfg = vae.cfg
    corpus = _open(data, opts, world)
    train = _windows(corpus, "train", vcfg.window_frames, opts)
    val = _windows(corpus, "val", vcfg.window_frames, opts)

    # The vocabulary and its FastText vectors come from the training transcripts (or the user's
    # FastText file); both are stored in the checkpoint so inference never needs gensim.
    sentences = corpus.sentences(opts.train_fraction, opts.mirror)
    # Reuse the saved vocabulary only when there is a prior state to resume: a run stopped in its
    # first epoch left vocab.json but no weights, and a fresh model needs the word vectors.
    # The prior records which VAE it learnt the tokens of; a resumed prior must still see that one.
    fingerprint = vae_fingerprint(model_dir)
    resuming = _resuming(model_dir, "prior", opts) and (model_dir / "vocab.json").is_file()
    if resuming:
        recorded = load_part_meta(model_dir, "prior").get("vae")
        if recorded is not None and recorded != fingerprint:
            raise ModelError(f"Cannot resume the prior in {model_dir}: it was trained on another RQ-VAE "
                             "(the VAE was retrained since).", RESUME_HINT)
        vocab = load_vocab(model_dir)
        vectors = None
    else:
        # vocab.json is written with the prior's weights (end of each epoch), not now.
        # Every rank builds the same vocabulary and (seeded) vectors from the same transcripts.
        vocab = build_vocabulary(sentences)
        vectors = word_vectors(vocab, fasttext_path=fasttext, sentences=sentences, seed=opts.seed)
    # One speaker embedding row per speaker of the corpus (one for a single-speaker corpus); a prior
    # saved before speakers existed resumes without them.
    speakers = tuple(corpus.speakers)
    if resuming and not load_part_meta(model_dir, "prior")["config"].speakers:
        speakers = ()
    base = cfg or PriorConfig()
    cfg = dataclasses.replace(base, vocab_size=len(vocab), codebook_size=vcfg.codebook_size, depth=vcfg.depth,
                              slots=vcfg.window_frames // vcfg.downsample, frames=vcfg.window_frames,
                              speakers=speakers)
    model = RQTransformer(cfg)
    if vectors is not None:
        model.set_word_vectors(torch.from_numpy(vectors))
    model.to(device)  # before the optimizer: its state follows the parameters' device
    optim = _optimizer(model, opts)
    first = _start_epoch(model_dir, "prior", model, optim, opts, cfg)
    source = WindowSource(corpus, norm, vcfg.window_frames, audio=True, vocab=vocab, speakers=cfg.speakers)

    def tensors(rows: np.ndarray, augment: np.random.Generator | None = None):
        """(wav, word ids, codes, speaker) of windows; tokens from the frozen VAE, one batch at a time.
        With ``augment`` each window is read at a random tempo (cfg.tempo_augment; audio, words and
        motion stretched together), so the prior sees more tempos of the same speech-motion timing."""
        b = source.batch(rows, _tempos(cfg, len(rows), augment) if augment is not None else None)
        with torch.no_grad():
            codes = vae.encode(_to(b["features"], device))                      # (B, T, D)
        # (B, S), (B, F), (B, T, D), (B,)
        return _to(b["wav"], device), _to(b["ids"], device), codes, _to(b["speaker"], device)

    energy = None
    if cfg.energy_coupling > 0:  # the training windows' code energies, once (every rank the same)
        unmirrored = train[train[:, 2] == 0]
        energy = code_energy(vae, (source.batch(rows)["features"] for rows in _chunks(unmirrored)),
                             norm.mean, norm.std, device)
    if main:
        log.info("RQ-Transformer: %d training windows, vocabulary %d words, %d speakers, world size %d",
                 len(train), len(vocab), len(cfg.speakers), world.world_size)
    stage = _Stage(
        "prior", model_dir, model, cfg, functools.partial(_prior_loss, energy=energy), inputs=tensors,
        backward=lambda loss: loss,
        logged=lambda loss: loss.item(), columns=("train_loss",),
        validate=lambda rows: _prior_validation(model, tensors, rows),
        summary=lambda row: f"nll {row['train_loss']:.3f} val {row.get('val_loss', float('nan')):.3f}",
        meta={"vae": fingerprint, "world_size": world.world_size}, companions={"vocab.json": vocab.to_json()},
        clip_norm=1.0, find_unused=True)
    return _train_epochs(stage, opts, world, device, optim, first, gen, train, val)


def _tempos(cfg: PriorConfig, n: int, rng: np.random.Generator) -> np.ndarray | None:
    """(n,) log-uniform tempos in [1 / cfg.tempo_augment, cfg.tempo_augment]; None when it is off
    (no draw, so a model trained without it keeps its batches to the bit)."""
    if cfg.tempo_augment <= 1.0:
        return None
    return np.exp(rng.uniform(-np.log(cfg.tempo_augment), np.log(cfg.tempo_augment), n))


@torch.no_grad()
def _prior_validation(model: RQTransformer, tensors, rows: np.ndarray) -> dict:
    """Token NLL and accuracy over the validation windows, in chunks."""
    model.eval()
    nll = acc = 0.0
    for chunk in _chunks(rows):
        wav, ids, codes, speaker = tensors(chunk)
        logits = model(model.condition(wav, ids, speaker), codes)         # (B, T, D, N)
        nll += token_nll(logits, codes).item() * len(chunk)
        acc += (logits.argmax(-1) == codes).float().mean().item() * len(chunk)
    return {"val_loss": nll / len(rows), "val_accuracy": acc / len(rows)}

"""A training corpus that streams: preprocessed once into memory-mapped arrays per take.

``open_corpus(data)`` turns every (motion, audio, TextGrid) triplet of a data folder (flat or BEAT2
layout, core/training/dataset.py) into a cache folder:

    <cache>/manifest.json                     feature version, and per take: speaker, split, frames,
                                              samples and the source files (size, mtime, SHA-256)
    <cache>/takes/<take>/features.npy         (N, 126) float32 6D body rotations at 20 fps
    <cache>/takes/<take>/features_mirror.npy  (N, 126) float32 the left/right mirrored take
    <cache>/takes/<take>/wav.npy              (S,) float32 16 kHz mono, time 0 = frame 0
    <cache>/takes/<take>/frame_words.npy      (N,) int32 index into words.json "frame_vocab", -1 = silence
    <cache>/takes/<take>/words.json           the take's words (text, start, end) and frame_vocab

A take is processed again only when one of its source files changed (size or mtime differ and then
the SHA-256 differs too) or the feature version changed; a new take is added, a removed one dropped.

Training reads windows straight from the memory maps (:class:`WindowSource`): only the batch at hand
is copied into RAM, and at most ``MAX_OPEN_TAKES`` takes are mapped at a time, so the memory of a
training process does not grow with the corpus. The normalisation statistics come from one streaming
pass over the training frames (:meth:`Corpus.normalizer`).

Split: BEAT2's ``train_test_split.csv`` (columns ``id,type``; ``additional`` counts as train, as in
EMAGE; takes it does not list are left out) decides train / val / test per take when the data folder
or its parent holds one. Without it every take is split in time: the first ``train_fraction`` trains,
the rest validates (as :func:`core.training.dataset.load_split`).
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import os
import re
import shutil
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import DataError
from ..speech.audio import SAMPLE_RATE, load_audio, slice_audio
from ..motion.normalizer import Normalizer
from .dataset import Clip, find_triplets, take_warnings
from ..motion.clip import body_features, load_motion, mirror_poses, resample_motion
from ..progress import ProgressBar
from ..speech.transcript import load_transcript, transcript_span
from ..speech.words import Word, words_in, words_to_frames
from ..motion.windows import MODEL_FPS

log = logging.getLogger(__name__)

# Bump when preprocessing changes what it writes (features, resampling, word timing): every take of
# an older cache is then processed again.
FEATURE_VERSION = 1
MANIFEST = "manifest.json"
SPLIT_FILE = "train_test_split.csv"
CACHE_ENV = "SPEECH_GESTURES_CACHE"  # root of caches for read-only data folders
MAX_OPEN_TAKES = 8                   # takes memory-mapped at once by one WindowSource
DEFAULT_SPEAKER = "default"
# BEAT2 take names: <speaker id>_<name>_<session>_<...>, e.g. 2_scott_0_1_1
_BEAT2_NAME = re.compile(r"^(\d+)_([A-Za-z]+)_")


def speaker_of(take: str) -> str:
    """Speaker of a take from its BEAT2 file name (``2_scott_0_1_1`` -> ``2_scott``), else 'default'."""
    m = _BEAT2_NAME.match(take)
    return f"{m.group(1)}_{m.group(2)}" if m else DEFAULT_SPEAKER


def default_cache(data: str | Path) -> Path:
    """``<data>/.speech-gestures-cache`` when the data folder is writable, else a folder per data path
    under ``$SPEECH_GESTURES_CACHE`` (default ``~/.cache/speech-gestures/corpus``)."""
    data = Path(data).resolve()
    if os.access(data, os.W_OK):
        return data / ".speech-gestures-cache"
    root = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "speech-gestures" / "corpus")
    return root / f"{data.name}-{hashlib.sha1(str(data).encode()).hexdigest()[:10]}"


@dataclass(frozen=True)
class Take:
    """One preprocessed take as the manifest lists it."""

    name: str
    speaker: str
    split: str      # "train", "val" or "test" (split file), "time" (split in time), "none" (unlisted)
    frames: int     # N at MODEL_FPS (motion and audio cut to the shorter)
    samples: int    # S at SAMPLE_RATE


def read_split_file(path: Path) -> dict[str, str]:
    """``id -> train/val/test`` from a BEAT2 split file; ``additional`` rows count as train."""
    out = {}
    with path.open(newline="") as f:
        rows = csv.DictReader(f)
        if not rows.fieldnames or not {"id", "type"} <= set(rows.fieldnames):
            raise DataError(f"{path} has no 'id' and 'type' columns.", "Use BEAT2's train_test_split.csv layout: id,type.")
        for r in rows:
            kind = (r["type"] or "").strip().lower()
            out[r["id"].strip()] = "train" if kind == "additional" else kind
    return out


def _split_file(data: Path) -> Path | None:
    for folder in (data, data.parent):
        if (folder / SPLIT_FILE).is_file():
            return folder / SPLIT_FILE
    return None


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _source_record(path: Path, old: dict | None) -> dict:
    """Size, mtime and SHA-256 of a source file; the hash is reused while size and mtime match."""
    st = path.stat()
    rec = {"file": str(path.resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns}
    if old and old.get("size") == st.st_size and old.get("mtime_ns") == st.st_mtime_ns and old.get("file") == rec["file"]:
        rec["sha256"] = old["sha256"]
    else:
        rec["sha256"] = _sha256(path)
    return rec


def _save_npy(folder: Path, name: str, array: np.ndarray) -> None:
    np.save(folder / name, np.ascontiguousarray(array))


def _process_take(npz: Path, audio: Path, textgrid: Path, folder: Path) -> tuple[int, int]:
    """Write one take's arrays into ``folder`` (a fresh, empty folder); returns (frames, samples)."""
    motion = resample_motion(load_motion(npz), MODEL_FPS)
    feats = body_features(motion.poses)
    wav = load_audio(audio)
    notes: list[str] = []
    words = load_transcript(textgrid, warnings=notes)
    for msg in take_warnings(npz.stem, feats.shape[0] / MODEL_FPS, len(wav) / SAMPLE_RATE, words,
                             transcript_span(textgrid), notes):
        log.warning("%s", msg)
    n = min(feats.shape[0], int(len(wav) / SAMPLE_RATE * MODEL_FPS))  # motion and audio start together
    frame_words = words_to_frames(words, n, MODEL_FPS)
    vocab = sorted({w for w in frame_words if w is not None})
    index = {w: i for i, w in enumerate(vocab)}
    _save_npy(folder, "features.npy", feats[:n].astype(np.float32))
    _save_npy(folder, "features_mirror.npy", body_features(mirror_poses(motion.poses))[:n].astype(np.float32))
    _save_npy(folder, "wav.npy", wav.astype(np.float32))
    _save_npy(folder, "frame_words.npy", np.array([index[w] if w is not None else -1 for w in frame_words], np.int32))
    (folder / "words.json").write_text(json.dumps({
        "words": [[w.text, w.start, w.end] for w in words], "frame_vocab": vocab}))
    return n, int(len(wav))


def _write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))
    os.replace(tmp, path)


def _replace_dir(tmp: Path, final: Path) -> None:
    if final.exists():
        trash = final.with_name(f"{final.name}.old-{os.getpid()}")
        os.replace(final, trash)
        os.replace(tmp, final)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(tmp, final)


def open_corpus(data: str | Path, cache: str | Path | None = None, progress: bool = True) -> "Corpus":
    """Preprocess what is new or changed in ``data`` into ``cache`` (default :func:`default_cache`)
    and return the corpus. Takes the manifest already holds unchanged are not read again."""
    data = Path(data)
    triplets = find_triplets(data)
    root = Path(cache) if cache else default_cache(data)
    (root / "takes").mkdir(parents=True, exist_ok=True)
    manifest_path = root / MANIFEST
    try:
        manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    except ValueError:
        log.warning("%s is damaged: processing every take again", manifest_path)
        manifest = {}
    old_takes = manifest.get("takes", {}) if manifest.get("feature_version") == FEATURE_VERSION else {}
    split_path = _split_file(data)
    splits = read_split_file(split_path) if split_path else None

    takes: dict[str, dict] = {}
    todo = []
    for npz, audio, tg in triplets:
        old = old_takes.get(npz.stem, {})
        old_src = old.get("sources", {})
        sources = {kind: _source_record(p, old_src.get(kind)) for kind, p in
                   (("motion", npz), ("audio", audio), ("transcript", tg))}
        fresh = (bool(old) and all(old_src.get(k, {}).get("sha256") == v["sha256"] for k, v in sources.items())
                 and (root / "takes" / npz.stem / "frame_words.npy").is_file())
        entry = {"speaker": speaker_of(npz.stem), "sources": sources,
                 "split": (splits.get(npz.stem, "none") if splits is not None else "time")}
        if fresh:
            entry.update(frames=old["frames"], samples=old["samples"])
        else:
            todo.append((npz, audio, tg))
        takes[npz.stem] = entry
    if todo:
        log.info("preprocessing %d of %d takes into %s", len(todo), len(triplets), root)
    bar = ProgressBar(len(todo), "preprocess") if progress and todo else None
    for npz, audio, tg in todo:
        tmp = root / "takes" / f"{npz.stem}.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        try:
            frames, samples = _process_take(npz, audio, tg, tmp)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        _replace_dir(tmp, root / "takes" / npz.stem)
        takes[npz.stem].update(frames=frames, samples=samples)
        # The manifest after every take: an interrupted run keeps what it finished.
        _write_json_atomic(manifest_path, _manifest(takes, split_path, done=lambda k: "frames" in takes[k]))
        if bar:
            bar.update(1, npz.stem)
    if bar:
        bar.close()
    for gone in set(old_takes) - set(takes):
        shutil.rmtree(root / "takes" / gone, ignore_errors=True)
    _write_json_atomic(manifest_path, _manifest(takes, split_path))
    if splits is not None:
        unlisted = [k for k, v in takes.items() if v["split"] == "none"]
        if unlisted:
            log.warning("%d takes are not in %s and are left out (e.g. %s)", len(unlisted), split_path, unlisted[0])
    return Corpus(root, [Take(k, v["speaker"], v["split"], int(v["frames"]), int(v["samples"]))
                         for k, v in sorted(takes.items())], processed=[t[0].stem for t in todo])


def _manifest(takes: dict, split_path: Path | None, done=lambda k: True) -> dict:
    return {"format": "speech-gestures-corpus", "feature_version": FEATURE_VERSION,
            "split_file": str(split_path) if split_path else None,
            "takes": {k: v for k, v in sorted(takes.items()) if done(k)}}


class Corpus:
    """The preprocessed takes of one data folder (see the module docstring)."""

    def __init__(self, root: Path, takes: list[Take], processed: list[str] = ()) -> None:
        self.root = Path(root)
        self.takes = takes
        self.processed = list(processed)  # takes (re)processed by this open_corpus call

    def __repr__(self) -> str:
        return f"Corpus({len(self.takes)} takes in {self.root})"

    @property
    def speakers(self) -> list[str]:
        return sorted({t.speaker for t in self.takes})

    def take_dir(self, take: Take) -> Path:
        return self.root / "takes" / take.name

    def ranges(self, part: str, train_fraction: float) -> list[tuple[int, int, int]]:
        """(take index, first frame, end frame) of every take's ``part`` ("train" or "val")."""
        out = []
        for i, t in enumerate(self.takes):
            if t.split == "time":
                cut = int(round(t.frames * train_fraction))
                out.append((i, 0, cut) if part == "train" else (i, cut, t.frames))
            elif t.split == part:
                out.append((i, 0, t.frames))
        return out

    def windows(self, part: str, frames: int, step: int, train_fraction: float, mirror: bool) -> np.ndarray:
        """Window starts of ``part``: (M, 3) int64 rows (take index, first frame, mirrored 0/1).

        Per take the plain windows, then (training only, with ``mirror``) the mirrored ones.
        """
        rows = []
        for i, a, b in self.ranges(part, train_fraction):
            starts = np.arange(a, b - frames + 1, step, dtype=np.int64)
            for flip in ((0, 1) if mirror and part == "train" else (0,)):
                rows.append(np.stack([np.full_like(starts, i), starts, np.full_like(starts, flip)], 1))
        return np.concatenate(rows) if rows else np.zeros((0, 3), np.int64)

    def normalizer(self, train_fraction: float, mirror: bool) -> Normalizer:
        """Mean / std of the training frames (and their mirror images) in one streaming pass.

        Per take slice the mean and sum of squared deviations in float64, merged across slices
        (Chan et al.), so no more than one take is in memory.
        """
        n, mean, m2 = 0, None, None
        for i, a, b in self.ranges("train", train_fraction):
            for name in ("features.npy", "features_mirror.npy")[:2 if mirror else 1]:
                x = np.load(self.take_dir(self.takes[i]) / name, mmap_mode="r")[a:b].astype(np.float64)
                if len(x) == 0:
                    continue
                k, mu = len(x), x.mean(0)
                d2 = ((x - mu) ** 2).sum(0)
                if mean is None:
                    n, mean, m2 = k, mu, d2
                else:
                    delta = mu - mean
                    total = n + k
                    mean = mean + delta * k / total
                    m2 = m2 + d2 + delta ** 2 * n * k / total
                    n = total
        if not n:
            raise DataError("The corpus has no training frames.",
                        "Check the split file, or give takes longer than a window.")
        # Floor the std as Normalizer.fit does: some 6D components of near-static joints barely move.
        return Normalizer(mean.astype(np.float32), np.maximum(np.sqrt(m2 / n), 1e-2).astype(np.float32))

    def take_words(self, take: Take) -> list[Word]:
        meta = json.loads((self.take_dir(take) / "words.json").read_text())
        return [Word(t, s, e) for t, s, e in meta["words"]]

    def frame_vocab(self, take: Take) -> list[str]:
        return json.loads((self.take_dir(take) / "words.json").read_text())["frame_vocab"]

    def clip(self, index: int, first: int, end: int) -> Clip:
        """Frames ``[first, end)`` of take ``index`` as an in-memory clip (features, the audio and
        words from ``first`` on, times from there), the part of one take that evaluation holds at
        a time; the same clip core.training.dataset.split_clip makes of a whole take."""
        take = self.takes[index]
        d = self.take_dir(take)
        t0, t1 = first / MODEL_FPS, end / MODEL_FPS
        s0, s1 = int(round(t0 * SAMPLE_RATE)), int(round(t1 * SAMPLE_RATE))
        feats = np.array(np.load(d / "features.npy", mmap_mode="r")[first:end])
        wav = np.array(np.load(d / "wav.npy", mmap_mode="r")[s0:s1])
        return Clip(take.name, feats, wav, words_in(self.take_words(take), t0, t1))

    def sentences(self, train_fraction: float, mirror: bool) -> list[list[str]]:
        """Words of the training part of each take, once per training copy (plain and mirrored), as
        the in-memory path (core/training/dataset.py) gives them to the vocabulary and FastText."""
        out = []
        for i, a, b in self.ranges("train", train_fraction):
            t = self.takes[i]
            end = b / MODEL_FPS
            words = [w.text for w in self.take_words(t) if w.start < end and (a == 0 or w.end > a / MODEL_FPS)]
            out.extend([words] * (2 if mirror else 1))
        return out


class WindowSource:
    """Batches of windows read from a corpus' memory maps.

    ``batch(rows)`` takes rows of :meth:`Corpus.windows` and returns normalised features
    (B, F, 126) float32, and with ``audio`` the waveforms (B, F / 20 * 16000), with ``vocab`` the
    word ids (B, F) int64, with ``speakers`` (names) each window's speaker index (B,) int64 (a speaker
    not in the list gets 0). At most ``MAX_OPEN_TAKES`` takes are mapped at once (least recently used
    ones are closed), so the resident memory stays bounded whatever the corpus size.
    """

    def __init__(self, corpus: Corpus, norm: Normalizer, frames: int, audio: bool = False, vocab=None,
                 speakers: tuple[str, ...] | None = None) -> None:
        self.corpus, self.norm, self.frames = corpus, norm, frames
        self.audio, self.vocab = audio, vocab
        index = {name: i for i, name in enumerate(speakers or ())}
        self.speaker_of_take = np.array([index.get(t.speaker, 0) for t in corpus.takes], np.int64) \
            if speakers is not None else None
        self.samples = int(round(frames / MODEL_FPS * SAMPLE_RATE))
        self._open: OrderedDict[int, dict] = OrderedDict()

    def _maps(self, i: int) -> dict:
        if i in self._open:
            self._open.move_to_end(i)
            return self._open[i]
        take = self.corpus.takes[i]
        d = self.corpus.take_dir(take)
        maps = {"features": np.load(d / "features.npy", mmap_mode="r"),
                "features_mirror": np.load(d / "features_mirror.npy", mmap_mode="r")}
        if self.audio:
            maps["wav"] = np.load(d / "wav.npy", mmap_mode="r")
        if self.vocab is not None:
            maps["frame_words"] = np.load(d / "frame_words.npy", mmap_mode="r")
            # take-local word index -> model vocabulary id; the last entry (index -1) is silence
            maps["lookup"] = np.array([self.vocab.index(w) for w in self.corpus.frame_vocab(take)]
                                      + [self.vocab.index(None)], np.int64)
        self._open[i] = maps
        while len(self._open) > MAX_OPEN_TAKES:
            self._open.popitem(last=False)  # dropping the maps unmaps them
        return maps

    def _stretched(self, m: dict, motion: np.ndarray, a: int, tempo: float, audio: bool,
                   words: bool) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Window ``a`` read at ``tempo`` (> 1 faster): its F frames span F * tempo recorded frames,
        audio, words and motion stretched together, so their timing relation is kept at a new tempo.

        A faster window ends where the recorded one ends (it reads earlier frames, never later
        ones, so a time-split training part never reads its validation frames). Returns normalised
        features (F, 126), the audio (samples,) resampled to the window's length (its pitch moves
        with the tempo, as a higher or lower voice: a phase vocoder keeping the pitch cost more than
        the training step, docs/performance.md, "Training"), and the take-local word index of each
        frame (F,)."""
        F, n = self.frames, motion.shape[0]
        tempo = min(tempo, (a + F) / F)                 # a window near the take's start cannot reach back
        s0 = a + F - F * tempo if tempo > 1 else float(a)
        pos = np.clip(s0 + np.arange(F) * tempo, 0.0, n - 1)   # (F,) recorded frame positions
        i0 = np.floor(pos).astype(np.int64)
        i1 = np.minimum(i0 + 1, n - 1)
        frac = (pos - i0)[:, None]
        feats = self.norm.normalize((1 - frac) * motion[i0] + frac * motion[i1])
        wav = None
        if audio:
            t0 = s0 / MODEL_FPS
            src = np.asarray(slice_audio(m["wav"], t0, t0 + F * tempo / MODEL_FPS), np.float32)
            at = np.arange(self.samples) * (len(src) / self.samples)  # (samples,) positions in src
            wav = np.interp(at, np.arange(len(src)), src).astype(np.float32)
        fw = m["frame_words"][np.clip(np.round(pos).astype(np.int64), 0, len(m["frame_words"]) - 1)] if words else None
        return feats.astype(np.float32), wav, fw

    def batch(self, rows: np.ndarray, tempos: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The arrays of windows ``rows``; ``tempos`` (B,) > 0 reads each window at that tempo
        (:meth:`_stretched`; training augmentation), None or 1 as recorded."""
        F = self.frames
        feats = np.empty((len(rows), F, self.norm.mean.shape[0]), np.float32)
        wav = np.empty((len(rows), self.samples), np.float32) if self.audio else None
        ids = np.empty((len(rows), F), np.int64) if self.vocab is not None else None
        for j, (i, a, flip) in enumerate(np.asarray(rows).tolist()):
            m = self._maps(i)
            motion = m["features_mirror" if flip else "features"]
            if tempos is not None and tempos[j] != 1.0:
                feats[j], w, fw = self._stretched(m, motion, a, float(tempos[j]), wav is not None, ids is not None)
                if wav is not None:
                    wav[j] = w
                if ids is not None:
                    ids[j] = m["lookup"][fw]
                continue
            feats[j] = self.norm.normalize(motion[a:a + F])
            if wav is not None:
                t0 = a / MODEL_FPS
                wav[j] = slice_audio(m["wav"], t0, t0 + self.samples / SAMPLE_RATE)[:self.samples]
            if ids is not None:
                ids[j] = m["lookup"][m["frame_words"][a:a + F]]
        out = {"features": feats}
        if wav is not None:
            out["wav"] = wav
        if ids is not None:
            out["ids"] = ids
        if self.speaker_of_take is not None:
            out["speaker"] = self.speaker_of_take[np.asarray(rows)[:, 0]] if len(rows) else np.zeros(0, np.int64)
        return out

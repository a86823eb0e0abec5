"""Training data: (motion npz, speech audio, word alignment) triplets cut into model windows.

Shapes (model rate 20 fps, 16 kHz audio):
    Clip.features    (N, 126)  6D body rotations, not normalised
    Clip.wav         (S,)      float32 mono
    Clip.frame_words list of N words or None (silence)
    WindowSet.features (M, F, 126) normalised; .wav (M, F/20*16000); .frame_words M lists of F
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..speech.audio import SAMPLE_RATE, load_audio, slice_audio
from ...errors import DataError
from ..motion.normalizer import Normalizer
from ..motion.clip import body_features, load_motion, mirror_poses, resample_motion
from ..speech.input_checks import check_take_lengths, check_transcript_span, check_words
from ..speech.transcript import load_transcript, transcript_span
from ..speech.words import Word, words_in, words_to_frames
from ..motion.windows import MODEL_FPS

log = logging.getLogger(__name__)

# BEAT2 release layout: <root>/smplxflame_30/<stem>.npz, wave16k/<stem>.wav, textgrid/<stem>.TextGrid
BEAT2_DIRS = ("smplxflame_30", "wave16k", "textgrid")
AUDIO_EXTS = (".wav", ".flac", ".ogg", ".mp3")


@dataclass
class Clip:
    name: str
    features: np.ndarray                  # (N, 126) at MODEL_FPS
    wav: np.ndarray                       # (S,) at SAMPLE_RATE, time 0 = frame 0
    words: list[Word]
    frame_words: list[str | None] = field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return int(self.features.shape[0])


def find_triplets(folder: str | Path) -> list[tuple[Path, Path, Path]]:
    """(motion, audio, TextGrid) paths matched by file stem, in a flat folder or the BEAT2 layout."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"Training data folder {folder} does not exist.",
                        "Give a folder with <name>.npz + <name>.wav + <name>.TextGrid files, or a BEAT2 speaker folder.")
    if all((folder / d).is_dir() for d in BEAT2_DIRS):
        motion_dir, audio_dir, text_dir = (folder / d for d in BEAT2_DIRS)
    else:
        motion_dir = audio_dir = text_dir = folder
    triplets = []
    for npz in sorted(motion_dir.glob("*.npz")):
        audio = next((audio_dir / (npz.stem + e) for e in AUDIO_EXTS if (audio_dir / (npz.stem + e)).is_file()), None)
        tg = text_dir / (npz.stem + ".TextGrid")
        if audio is None or not tg.is_file():
            log.info("skipping %s: no matching audio or TextGrid", npz.name)
            continue
        triplets.append((npz, audio, tg))
    if not triplets:
        raise DataError(f"No (motion .npz, audio, .TextGrid) triplets with matching names in {folder}.",
                        "Each motion file needs audio and a TextGrid with the same stem (e.g. take1.npz, take1.wav, take1.TextGrid).")
    return triplets


def load_clip(npz: Path, audio: Path, textgrid: Path, mirror: bool = False) -> Clip:
    """Load one triplet at the model rate; ``mirror`` swaps left and right (augmentation)."""
    motion = resample_motion(load_motion(npz), MODEL_FPS)
    poses = mirror_poses(motion.poses) if mirror else motion.poses
    feats = body_features(poses)
    wav = load_audio(audio)
    notes: list[str] = []
    words = load_transcript(textgrid, warnings=notes)
    # Motion and audio of a take start together; use the shorter of the two.
    n = min(feats.shape[0], int(len(wav) / SAMPLE_RATE * MODEL_FPS))
    if not mirror:  # the mirrored copy is the same take: say it once
        for msg in take_warnings(npz.stem, feats.shape[0] / MODEL_FPS, len(wav) / SAMPLE_RATE, words,
                                 transcript_span(textgrid), notes):
            log.warning("%s", msg)
    clip = Clip(npz.stem + ("_mirror" if mirror else ""), feats[:n], wav, words)
    clip.frame_words = words_to_frames(words, n, MODEL_FPS)
    return clip


def take_warnings(name: str, motion_seconds: float, audio_seconds: float, words: list[Word],
                  transcript_seconds: float | None, parse_notes: list[str] = ()) -> list[str]:
    """What does not fit together in one training take (core/speech/input_checks.py), each line naming it:
    motion and audio lengths, a TextGrid made for another length, words outside the audio."""
    return (check_take_lengths(name, motion_seconds, audio_seconds)
            + check_transcript_span(name, transcript_seconds, audio_seconds)
            + [f"{name}: {m}" for m in [*parse_notes, *check_words(words, audio_seconds)]])


def split_clip(clip: Clip, train_fraction: float) -> tuple[Clip, Clip]:
    """Cut a clip in time: the first ``train_fraction`` for training, the rest for validation."""
    cut = int(round(clip.num_frames * train_fraction))
    t = cut / MODEL_FPS

    def part(a: int, b: int, suffix: str, t0: float) -> Clip:
        s0, s1 = int(round(a / MODEL_FPS * SAMPLE_RATE)), int(round(b / MODEL_FPS * SAMPLE_RATE))
        return Clip(clip.name + suffix, clip.features[a:b], clip.wav[s0:s1], words_in(clip.words, t0, b / MODEL_FPS),
                    clip.frame_words[a:b])

    return part(0, cut, "_train", 0.0), part(cut, clip.num_frames, "_val", t)


def load_split(folder: str | Path, train_fraction: float = 0.85, mirror: bool = True) -> tuple[list[Clip], list[Clip]]:
    """Train and validation clips of every triplet in ``folder``.

    Each take is split in time (first ``train_fraction`` trains), so even a single take gives a
    validation part. Mirrored copies are added to the training side only.
    """
    train, val = [], []
    for npz, audio, tg in find_triplets(folder):
        tr, va = split_clip(load_clip(npz, audio, tg), train_fraction)
        train.append(tr)
        if va.num_frames > 0:
            val.append(va)
        if mirror:
            train.append(split_clip(load_clip(npz, audio, tg, mirror=True), train_fraction)[0])
    return train, val


@dataclass
class WindowSet:
    features: np.ndarray               # (M, F, 126) normalised
    wav: np.ndarray                    # (M, S_w) float32, S_w = F / 20 * 16000
    frame_words: list[list[str | None]]  # M lists of F words

    def __len__(self) -> int:
        return int(self.features.shape[0])


def make_windows(clips: list[Clip], norm: Normalizer, frames: int = 64, step: int = 10) -> WindowSet:
    """Cut clips into ``frames``-long windows every ``step`` frames (the paper: 64 and 10 at 20 fps)."""
    feats, wavs, words = [], [], []
    samples = int(round(frames / MODEL_FPS * SAMPLE_RATE))
    for c in clips:
        for a in range(0, c.num_frames - frames + 1, step):
            feats.append(norm.normalize(c.features[a:a + frames]))
            t0 = a / MODEL_FPS
            wavs.append(slice_audio(c.wav, t0, t0 + samples / SAMPLE_RATE)[:samples])
            words.append(c.frame_words[a:a + frames])
    if not feats:
        raise DataError(f"The training clips are shorter than one window ({frames / MODEL_FPS:.1f} s).",
                        "Use longer takes.")
    return WindowSet(np.stack(feats), np.stack(wavs).astype(np.float32), words)

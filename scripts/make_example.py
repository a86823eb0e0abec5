"""Synthesise the example speech shipped in examples/ (our own text, espeak-ng voice).

Each word is synthesised on its own and the clips are joined with short gaps (longer after commas
and sentence ends), so the word timings written to the TextGrid are exact by construction.

Needs espeak-ng (Debian: apt-get install espeak-ng); nothing else in the project does.

Usage:  python scripts/make_example.py [--out examples] [--espeak /usr/bin/espeak-ng]
Writes: example_speech.wav (16 kHz mono PCM16), example_speech.txt (plain transcript),
        example_speech.TextGrid (long format, tier "words", silences as empty intervals).
"""

from __future__ import annotations

import argparse
import logging
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import soundfile as sf

from speech_gestures.core.speech.audio import SAMPLE_RATE, load_audio
from speech_gestures.core.speech.transcript import format_textgrid
from speech_gestures.core.speech.words import Word

log = logging.getLogger("make_example")

TEXT = (
    "Hi there, and welcome to the gesture studio. "
    "When I talk about something big, my hands open wide. "
    "Then I count one, two, three, and keep the beat. "
    "Now it is your turn: load your own voice and give it a try!"
)

LEAD_S = 0.40  # silence before the first word
WORD_GAP_S = 0.06  # between words of a phrase
COMMA_GAP_S = 0.22  # after a comma
SENTENCE_GAP_S = 0.55  # after . ! ?
TAIL_S = 0.50  # silence after the last word
SPEED_WPM = 210  # espeak-ng speaking rate
VOICE = "en-us"


def synth_word(espeak: str, word: str, tmp: Path) -> np.ndarray:
    """One word as a trimmed 16 kHz mono float32 clip."""
    path = tmp / "word.wav"
    subprocess.run([espeak, "-v", VOICE, "-s", str(SPEED_WPM), "-w", str(path), word],
                   check=True, capture_output=True)
    wav = load_audio(path, sr=SAMPLE_RATE)
    # espeak pads every utterance with silence; cut it so the word's interval is its sound.
    env = np.abs(wav)
    loud = np.flatnonzero(env > 0.02 * env.max())
    a = max(loud[0] - int(0.01 * SAMPLE_RATE), 0)
    b = min(loud[-1] + int(0.02 * SAMPLE_RATE), len(wav))
    return wav[a:b]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "examples")
    parser.add_argument("--espeak", default=shutil.which("espeak-ng") or "/usr/bin/espeak-ng")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    tokens = TEXT.split()
    pieces: list[np.ndarray] = [np.zeros(int(LEAD_S * SAMPLE_RATE), np.float32)]
    words: list[Word] = []
    pos = len(pieces[0])  # running position in samples, so word times match the wav exactly
    with tempfile.TemporaryDirectory() as tmp:
        for i, tok in enumerate(tokens):
            spoken = tok.strip(",.!?:")
            clip = synth_word(args.espeak, spoken, Path(tmp))
            words.append(Word(spoken, pos / SAMPLE_RATE, (pos + len(clip)) / SAMPLE_RATE))
            pieces.append(clip)
            last = i == len(tokens) - 1
            gap = TAIL_S if last else SENTENCE_GAP_S if tok[-1] in ".!?" else \
                COMMA_GAP_S if tok[-1] in ",:" else WORD_GAP_S
            pieces.append(np.zeros(int(round(gap * SAMPLE_RATE)), np.float32))
            pos += len(clip) + len(pieces[-1])
    wav = np.concatenate(pieces)
    duration = len(wav) / SAMPLE_RATE
    wav *= 0.8 / max(float(np.abs(wav).max()), 1e-6)

    args.out.mkdir(parents=True, exist_ok=True)
    sf.write(args.out / "example_speech.wav", wav, SAMPLE_RATE, subtype="PCM_16")
    (args.out / "example_speech.txt").write_text(TEXT + "\n", encoding="utf-8")
    (args.out / "example_speech.TextGrid").write_text(format_textgrid(words, duration),
                                                       encoding="utf-8")
    log.info("Wrote %s: %d words, %.2f s", args.out, len(words), duration)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""A fixed request gives the tokens and rotations it gave when tests/fixtures/reference_request.npz
was recorded: restructuring code must not change what a seed generates.

The fixture was recorded with the bundled model on the first 8 s of the bundled example: generate 2
takes (seed 7, beat search 2, top-k 10), then reroll slots 5 and 6 of take 2 (seed 11). Record it
again only for a change meant to alter the takes (a retrained default model, another sampling
rule) by running this file, and say so in the commit. Recorded again for: the C1 spline between
model frames (rotations changed by at most 0.007, tokens unchanged); the default prior retrained
to follow the speech by itself, with 0.075 s smoothing of the decoded motion (issue 18); the
prior hearing every recording at its speech level of -17 dBFS (issue 18, tokens changed); the
default prior retrained with the mismatch objective (issue 18, training seed 5).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from speech_gestures.core.generation.generator import Generator
from speech_gestures.core.speech.audio import load_audio
from speech_gestures.core.speech.transcript import load_transcript
from speech_gestures.sampling_settings import SamplingSettings

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "reference_request.npz"


def _request():
    """(generated, rerolled) of the fixed request."""
    wav = load_audio(REPO / "examples" / "example_speech.wav")[: 16000 * 8]
    words = [w for w in load_transcript(REPO / "examples" / "example_speech.TextGrid", wav) if w.start < 8]
    settings = SamplingSettings(candidates=2, seed=7, beat_choices=2, top_k=10, temperature=1.0,
                                speech_gain=1.0)  # as recorded (the default was 1 then)
    gen = Generator()
    out = gen.generate(wav, words, settings, fps=30.0)
    return out, gen.reroll(wav, words, out.tokens[1], [5, 6], settings.replace(seed=11), fps=30.0)


def test_fixed_request_reproduces_the_recorded_tokens_and_rotations():
    out, rerolled = _request()
    ref = np.load(FIXTURE)
    np.testing.assert_array_equal(out.tokens, ref["tokens"])
    np.testing.assert_array_equal(rerolled.tokens, ref["reroll_tokens"])
    # The reroll changed the slots it was asked for and only those.
    changed = np.flatnonzero((rerolled.tokens[0] != out.tokens[1]).any(-1))
    assert set(changed) <= {5, 6} and len(changed) > 0
    np.testing.assert_allclose(out.quats, ref["quats"], atol=1e-5)
    np.testing.assert_allclose(out.hands, ref["hands"], atol=1e-5)
    np.testing.assert_allclose(rerolled.quats, ref["reroll_quats"], atol=1e-5)


if __name__ == "__main__":  # record the fixture again: python tests/generation/test_reference_request.py
    out, rerolled = _request()
    np.savez_compressed(FIXTURE, tokens=out.tokens, quats=out.quats, hands=out.hands,
                        reroll_tokens=rerolled.tokens, reroll_quats=rerolled.quats)
    print("recorded", FIXTURE)

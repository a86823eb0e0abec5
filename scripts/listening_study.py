"""Does the motion listen? Independent coupling measures (core/evaluation/coupling.py) of generated
takes on held-out recordings, per setting, beside real BEAT2 mocap, with the wall time of each.

    .venv/bin/python scripts/listening_study.py [--model DIR] [--seeds 0 1 2] [--takes 3] \
        [--config beat=1,gain=1 --config beat=8,gain=1 ...] [--json out.json] \
        [--audio A.wav --transcript A.TextGrid --audio B.wav --transcript B.TextGrid ...] \
        [--real take.npz take.wav]

A config sets ``beat`` (beat search choices), ``gain`` (speech-activity gain strength, 0 = the
model's motion alone), ``guidance`` ("Follow speech", classifier-free guidance; 1 = none),
``temperature`` and ``top_k`` (sampling; defaults 1 and 10, the product's). Each
clip is scored against its own speech and, as the mismatched speech, the next clip's. Held-out
recordings (``--audio`` with a timed ``--transcript`` each; by default the three BEAT2 clips without
motion and the MFA corpus recording, none of which trains the bundled model). The real reference
(``--real``; by default the one BEAT2 clip with motion, 2_scott_0_1_1, the training clip) is scored
against its own speech and the first recording's. To pick among training runs, select on some
recordings and confirm on others.

Voicing coupling and the pitch / energy accent gains (``coupling(..., prosody=True)``) are on unless
``--no-prosody``: their pitch tracking costs about 5 s per minute of each recording, once.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
HELD_OUT = [("beat2/2_scott_0_2_2.wav", "beat2/2_scott_0_2_2.TextGrid"),
            ("beat2/2_scott_0_3_3.wav", "beat2/2_scott_0_3_3.TextGrid"),
            ("beat2/2_scott_0_4_4.wav", "beat2/2_scott_0_4_4.TextGrid"),
            ("speech/acoustic_corpus.wav", "speech/acoustic_corpus.TextGrid")]
FPS = 30.0


def _config(text: str) -> dict:
    out = {"beat": 1, "gain": 1.0, "guidance": 1.0, "temperature": 1.0, "top_k": 10}
    for part in text.split(","):
        key, _, value = part.partition("=")
        key = key.strip()
        if key not in out:
            raise SystemExit(f"--config {text!r}: unknown key {key!r} (use {', '.join(out)})")
        out[key] = int(value) if key in ("beat", "top_k") else float(value)
    return out


def main(argv: list[str] | None = None) -> int:
    from speech_gestures.core.evaluation.coupling import coupling
    from speech_gestures.core.generation.generator import Generator
    from speech_gestures.core.motion.clip import load_motion, resample_motion
    from speech_gestures.core.speech.audio import load_audio
    from speech_gestures.core.speech.transcript import load_transcript
    from speech_gestures.sampling_settings import SamplingSettings

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", default=None)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--takes", type=int, default=3)
    p.add_argument("--config", action="append", default=None)
    p.add_argument("--json", default=None)
    p.add_argument("--audio", action="append", default=None,
                   help="a held-out recording (two or more; default: the project's four)")
    p.add_argument("--transcript", action="append", default=None,
                   help="its timed transcript (TextGrid, SRT, JSON), one per --audio, in the same order")
    p.add_argument("--real", nargs=2, metavar=("MOTION_NPZ", "AUDIO"), default=None,
                   help="real motion and its speech (and a TextGrid beside the audio) for the reference row "
                        "(default: BEAT2 2_scott_0_1_1)")
    p.add_argument("--no-prosody", action="store_true", help="skip the voicing and accent measures (pitch tracking)")
    a = p.parse_args(argv)
    prosody = not a.no_prosody
    if a.audio is not None and (len(a.audio) < 2 or len(a.transcript or []) != len(a.audio)):
        p.error("give two or more --audio, each with its --transcript")
    configs = [_config(c) for c in (a.config or ["beat=1,gain=1", "beat=1,gain=0", "beat=8,gain=1", "beat=8,gain=0"])]

    pairs = list(zip(a.audio, a.transcript)) if a.audio else [(DATA / w, DATA / g) for w, g in HELD_OUT]
    clips = []
    for wav_path, grid_path in pairs:
        wav = load_audio(wav_path)
        clips.append((Path(wav_path).stem, wav, load_transcript(grid_path, wav)))

    real_npz, real_audio = (Path(x) for x in (a.real or (DATA / "beat2/2_scott_0_1_1.npz",
                                                          DATA / "beat2/2_scott_0_1_1.wav")))
    real_wav = load_audio(real_audio)
    real_words = load_transcript(real_audio.with_suffix(".TextGrid"), real_wav)
    real = resample_motion(load_motion(real_npz), FPS)
    real_scores = coupling(real.poses, FPS, real_wav, real_words, clips[0][1], clips[0][2], prosody=prosody)
    print(f"real {real_npz.stem}:", json.dumps({k: round(v, 4) for k, v in real_scores.items()}))

    gen = Generator(a.model)
    rows = []
    for cfg in configs:
        t_total, per = 0.0, []
        for seed in a.seeds:
            for i, (name, wav, words) in enumerate(clips):
                _, other_wav, other_words = clips[(i + 1) % len(clips)]
                settings = SamplingSettings(candidates=a.takes, seed=seed, beat_choices=cfg["beat"],
                                            speech_gain=cfg["gain"], guidance=cfg["guidance"],
                                            temperature=cfg["temperature"], top_k=cfg["top_k"])
                t0 = time.perf_counter()
                takes = gen.generate(wav, words, settings, fps=FPS)
                t_total += time.perf_counter() - t0
                for k in range(a.takes):
                    s = coupling(takes.motion(k).poses, FPS, wav, words, other_wav, other_words, prosody=prosody)
                    per.append({"clip": name, "seed": seed, **s})
        keys = [k for k in per[0] if k not in ("clip", "seed")]
        mean = {k: float(np.nanmean([r[k] for r in per])) for k in keys}
        seed_means = {k: [float(np.nanmean([r[k] for r in per if r["seed"] == s])) for s in a.seeds] for k in keys}
        rows.append({"config": cfg, "mean": mean, "seed_means": seed_means, "generate_s": t_total, "per_take": per})
        print(f"{cfg}  generate {t_total:.1f} s  "
              + "  ".join(f"{k} {v:.4f}" for k, v in mean.items()), flush=True)
    print("\nratios to real: wrist_jerk, arm_speed; real words/pauses speed "
          f"{real_scores['words_pause_speed']:.2f}, by arm angles {real_scores['words_pause_turn']:.2f}")
    for r in rows:
        m = r["mean"]
        print(f"{r['config']}: jerk x{m['wrist_jerk'] / real_scores['wrist_jerk']:.2f}, "
              f"arm speed x{m['arm_speed'] / real_scores['arm_speed']:.2f}, words/pauses {m['words_pause_speed']:.2f}, "
              f"by arm angles {m['words_pause_turn']:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"real": real_scores, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

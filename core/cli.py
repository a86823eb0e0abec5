"""Command line tool: ``speech-gestures <command>`` (also ``python -m speech_gestures``).

Commands: generate, align, transcribe, train-vae, train-prior, train-fgd, train-hands, evaluate,
evaluate-listening, engine. User errors print one clear message (what was wrong, what to do) and
exit with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

from ..errors import InputError, SpeechGesturesError
from ..limits import check, check_config, range_text
from ..sampling_settings import SamplingSettings, add_sampling_arguments, settings_from_arguments

log = logging.getLogger("speech_gestures")


CACHE_HELP = ("preprocessed corpus folder (default: .speech-gestures-cache in the data folder, or under "
              "~/.cache/speech-gestures when that is read-only)")


def _overrides(pairs: list[str]) -> dict[str, str]:
    out = {}
    for p in pairs or []:
        if "=" not in p:
            raise InputError(f"--set expects key=value, not '{p}'.", "Example: --set temporal_layers=4")
        k, v = p.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _is_main() -> bool:
    """Rank 0 of a torchrun launch, or a plain process."""
    return int(os.environ.get("RANK", 0)) == 0


def _train_options(a: argparse.Namespace):
    from .training.trainer import TrainOptions
    return TrainOptions(epochs=a.epochs, batch_size=check("batch_size", a.batch_size, "--batch-size"),
                        lr=check("lr", a.lr, "--lr"), seed=check("seed", a.seed, "--seed"),
                        train_fraction=check("train_fraction", a.train_fraction, "--train-fraction"),
                        mirror=not a.no_mirror, resume=a.resume,
                        cache=a.cache, micro_batch=a.micro_batch, device=a.device, bf16=not a.no_bf16,
                        warmup_steps=a.warmup_steps, cosine=a.cosine,
                        progress=not a.quiet)


def _config(cfg, pairs: list[str]):
    """``cfg`` with the ``--set`` overrides, each field checked against limits.CONFIG_LIMITS."""
    from .training.trainer import apply_overrides
    cfg = apply_overrides(cfg, _overrides(pairs))
    check_config(cfg)
    return cfg


def cmd_generate(a: argparse.Namespace) -> int:
    from .speech.audio import load_audio
    from .generation.generator import Generator
    from .generation.take_request import read_speech, sample_takes
    from .motion.clip import save_motion
    from .output_files import OutputSet
    from .progress import ProgressBar

    # Every option and the output folder are checked before any work (a 20-minute clip takes a minute).
    settings = settings_from_arguments(a)
    fps = check("fps", a.fps, "--fps")
    threads = check("threads", a.threads, "--threads")
    # The run's files are staged and replace the earlier run's as a set (core/output_files.py).
    with OutputSet(a.out, ("candidate_*.npz", "tokens.json"), "tokens.json", "--out") as staging:
        t0 = time.monotonic()
        notes: list[str] = []  # what does not fit the audio or the model: shown, not fatal
        if not a.transcript:
            log.warning("no transcript given (--no-asr): generating from the audio alone" if a.no_asr else
                        "no transcript given: recognising the words in the audio (--no-asr: from the audio alone)")
        speech = read_speech(load_audio(a.audio), settings, fps, transcript=a.transcript,
                             recognise=not a.no_asr, notes=notes)
        log.info("%d words, times %s", len(speech.words), speech.word_source)
        t_inputs = time.monotonic()
        gen = Generator(a.model, a.device, threads=threads)
        gen.speaker_name(settings.speaker)  # an unknown --speaker fails now, naming the model's speakers
        for msg in notes + speech.warnings(gen):
            log.warning("%s", msg)
        t_load = time.monotonic()
        bar = None if a.quiet else ProgressBar(100, "generating")
        takes = sample_takes(gen, speech, settings, fps, all_words=True,
                             progress=bar and (lambda f, msg: bar.show(f, msg)))
        if bar:
            bar.close()
        speech_source = speech.word_source
        del speech  # its audio is not needed any more: the takes' conversion below has the memory
        for k in range(settings.candidates):
            save_motion(staging / f"candidate_{k + 1}.npz", takes.motion(k))
        tokens = {
            "model": takes.model_id, "seed": takes.seed, "candidates": settings.candidates, "top_k": settings.top_k,
            "temperature": settings.temperature, "guidance": takes.guidance, "beat_choices": settings.beat_choices,
            "speech_gain": settings.speech_gain, "fps": takes.fps,
            "num_frames": takes.num_frames, "slot_seconds": 0.2, "num_slots": int(takes.tokens.shape[1]),
            "depth": int(takes.tokens.shape[2]), "audio": str(Path(a.audio).resolve()),
            "speaker": takes.speaker, "word_source": speech_source,
            "tokens": {f"candidate_{k + 1}": takes.tokens[k].tolist() for k in range(settings.candidates)},
        }
        (staging / "tokens.json").write_text(json.dumps(tokens))
    t1 = time.monotonic()
    print(f"wrote {settings.candidates} takes of {takes.duration:.1f} s ({takes.num_frames} frames at {takes.fps:g} fps) "
          f"to {Path(a.out)}  [audio and transcript {t_inputs - t0:.1f} s, model load {t_load - t_inputs:.1f} s, "
          f"generation {t1 - t_load:.1f} s]")
    return 0


def _words_out(out: str, audio: str) -> Path:
    """``--out`` of align / transcribe, checked before any work: a suffix the transcript writers
    know, in a folder we can write to (made if missing); and the audio file is there."""
    from ..errors import AudioError
    from .output_files import prepare_folder
    from .speech.transcript import WRITABLE_SUFFIXES

    path = Path(out)
    example = f"For example --out {Path(audio).with_suffix('.TextGrid').name}."
    if path.is_dir():
        raise InputError(f"--out {out} is a folder.", "Give the path of the transcript file to write. " + example)
    if path.suffix.lower() not in {x.lower() for x in WRITABLE_SUFFIXES}:
        raise InputError(f"--out {out} must end in {', '.join(WRITABLE_SUFFIXES)} (the format is taken from it).",
                         example)
    if not Path(audio).is_file():
        raise AudioError(f"Audio file not found: {audio}", "Check the --audio path.")
    prepare_folder(path.parent, "The folder of --out")
    return path


def _timed_words_file(a: argparse.Namespace, label: str, **source) -> int:
    """align / transcribe: the words ``timed_words(**source)`` gives on ``--audio`` (what Generate
    uses), written to ``--out`` in its suffix's format, whole or not at all."""
    from .generation.take_request import timed_words
    from .output_files import write_file_atomic
    from .progress import ProgressBar
    from .speech.audio import SAMPLE_RATE, load_audio
    from .speech.transcript import format_words

    out = _words_out(a.out, a.audio)
    wav = load_audio(a.audio)
    notes: list[str] = []
    bar = None if a.quiet else ProgressBar(100, label)
    words = timed_words(wav, notes=notes, progress=bar and (lambda f, msg: bar.show(f)), **source)
    if bar:
        bar.close()
    for msg in notes:
        log.warning("%s", msg)
    if source.get("recognise") and words.source != "recognised":
        raise InputError("Speech recognition is not available here: " + " ".join(notes),
                         "pip install pocketsphinx==5.1.1 into this Python.")
    seconds = len(wav) / SAMPLE_RATE
    body = format_words(words, out.suffix, seconds, words.source).encode("utf-8")
    write_file_atomic(out, lambda f: f.write(body), "the transcript")
    if not a.quiet:
        print(f"wrote {len(words)} words ({words.source}) of {seconds:.1f} s to {out}")
    return 0


def cmd_align(a: argparse.Namespace) -> int:
    return _timed_words_file(a, "aligning", transcript=a.transcript)


def cmd_transcribe(a: argparse.Namespace) -> int:
    return _timed_words_file(a, "recognising", recognise=True)


def cmd_train_vae(a: argparse.Namespace) -> int:
    from ..models.config import RQVAEConfig
    from .training.trainer import train_vae

    opts = _train_options(a)
    row = train_vae(a.data, a.out, _config(RQVAEConfig(), a.set), opts)
    if _is_main():
        print(f"RQ-VAE trained: {json.dumps({k: round(float(v), 5) for k, v in row.items()})} -> {a.out}")
    return 0


def cmd_train_prior(a: argparse.Namespace) -> int:
    from ..models.config import PriorConfig
    from .training.trainer import train_prior

    opts = _train_options(a)
    row = train_prior(a.data, a.model, _config(PriorConfig(), a.set), opts, fasttext=a.fasttext)
    if _is_main():
        print(f"RQ-Transformer trained: {json.dumps({k: round(float(v), 5) for k, v in row.items()})} -> {a.model}")
    return 0


def cmd_train_fgd(a: argparse.Namespace) -> int:
    from .training.fgd_trainer import train_fgd
    if not _is_main():  # the FGD autoencoder is small: under torchrun rank 0 trains it alone
        log.info("train-fgd runs on rank 0 only")
        return 0
    path = train_fgd(a.data, a.out, epochs=a.epochs, seed=check("seed", a.seed, "--seed"),
                     train_fraction=check("train_fraction", a.train_fraction, "--train-fraction"), cache=a.cache)
    print(f"FGD feature autoencoder -> {path}")
    return 0


def cmd_train_hands(a: argparse.Namespace) -> int:
    from .generation import finger_model

    if not (Path(a.model) / "prior.json").is_file() and not (Path(a.model) / "rqvae.json").is_file():
        raise InputError(f"{a.model} is not a model folder.", "Give --model the folder train-vae wrote.")
    model, stats = finger_model.fit(a.motion, components=a.components, ridge=a.ridge)
    path = finger_model.save(a.model, model)
    print(f"finger model: {json.dumps(stats)} -> {path}")
    return 0


def cmd_evaluate_listening(a: argparse.Namespace) -> int:
    from .evaluation.listening import evaluate_listening, format_listening, load_clip

    transcripts = list(a.transcript or [])
    if transcripts and len(transcripts) != len(a.audio):
        raise InputError(f"{len(a.audio)} --audio but {len(transcripts)} --transcript given.",
                         "Give one --transcript per --audio, in the same order, or none (a TextGrid beside each "
                         "audio file is used when there is one).")
    clips = [load_clip(audio, transcripts[i] if transcripts else None) for i, audio in enumerate(a.audio)]
    settings = settings_from_arguments(a)
    result = evaluate_listening(a.model, clips, a.real, settings)
    print(format_listening(result))
    out = Path(a.json) if a.json else (Path(a.model) if a.model else Path.cwd()) / "listening.json"
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0


def cmd_evaluate(a: argparse.Namespace) -> int:
    from .evaluation.evaluate import evaluate, format_table
    settings = settings_from_arguments(a)
    result = evaluate(a.model, a.data, settings, fgd_dir=a.fgd,
                      train_fraction=check("train_fraction", a.train_fraction, "--train-fraction"), cache=a.cache)
    print(format_table(result))
    out = Path(a.json) if a.json else Path(a.model) / "evaluation.json"
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0


def cmd_engine(a: argparse.Namespace) -> int:
    from .engine.server import serve
    return serve()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="speech-gestures", description="Speech to co-speech gesture motion (SMPL-X).")
    p.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = p.add_subparsers(dest="command", required=True)

    g = sub.add_parser("generate", help="generate candidate takes for a speech recording")
    g.add_argument("--audio", required=True, help="speech audio (wav, flac, ogg, mp3)")
    g.add_argument("--transcript", help="TextGrid, SRT, WebVTT, JSON word timestamps or plain text")
    g.add_argument("--model", help="model folder (default: the bundled model)")
    add_sampling_arguments(g)
    g.add_argument("--fps", type=float, default=30.0, help=f"output frame rate ({range_text('fps')}, default 30)")
    g.add_argument("--device", default="cpu", choices=["cpu", "gpu", "auto"], help="where to run the model")
    g.add_argument("--threads", type=int, default=1,
                   help=f"CPU threads ({range_text('threads')}; default 1: as fast on a busy machine, never "
                        "thrashes; 0 = torch's default)")
    g.add_argument("--out", required=True, help="output folder (an earlier run's candidate files there are replaced)")
    g.add_argument("--no-asr", action="store_true",
                   help="without --transcript, generate from the audio alone (default: recognise the words)")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_generate)

    al = sub.add_parser("align", help="the word times Generate uses for a transcript: plain text aligned to the audio")
    al.add_argument("--audio", required=True, help="speech audio (wav, flac, ogg, mp3)")
    al.add_argument("--transcript", required=True, help="plain text (.txt, .lab) or any transcript Generate reads")
    al.add_argument("--out", required=True, help="transcript to write: .TextGrid, .srt or .json (by its suffix)")
    al.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    al.set_defaults(func=cmd_align)

    tr = sub.add_parser("transcribe", help="recognise the words of a recording, with their times")
    tr.add_argument("--audio", required=True, help="speech audio (wav, flac, ogg, mp3)")
    tr.add_argument("--out", required=True, help="transcript to write: .TextGrid, .srt or .json (by its suffix)")
    tr.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    tr.set_defaults(func=cmd_transcribe)

    def train_args(q, epochs: int) -> None:
        q.add_argument("--data", required=True, help="folder of <name>.npz/.wav/.TextGrid triplets or BEAT2 layout")
        q.add_argument("--epochs", type=int, default=epochs)
        q.add_argument("--batch-size", type=int, default=32, help=f"windows per step ({range_text('batch_size')})")
        q.add_argument("--lr", type=float, default=5e-4, help=f"learning rate ({range_text('lr')})")
        q.add_argument("--seed", type=int, default=0, help=f"random seed ({range_text('seed')})")
        q.add_argument("--train-fraction", type=float, default=0.85,
                       help=f"first part of each take that trains ({range_text('train_fraction')})")
        q.add_argument("--no-mirror", action="store_true", help="no left/right mirror augmentation")
        q.add_argument("--resume", action="store_true", help="continue from the checkpoint in the folder")
        q.add_argument("--quiet", action="store_true", help="no progress bar")
        q.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a config field")
        q.add_argument("--cache", help=CACHE_HELP)
        q.add_argument("--micro-batch", type=int, default=0,
                       help="most windows per forward and process; gradients accumulate up to --batch-size "
                            "(default 0: a process's whole share of a batch)")
        q.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                       help="where to train (default auto: CUDA when available; under torchrun each process "
                            "takes the GPU of its local rank)")
        q.add_argument("--no-bf16", action="store_true", help="on CUDA, train in float32 instead of bf16 autocast")
        q.add_argument("--warmup-steps", type=int, default=0, help="linear learning-rate warm-up steps (default 0)")
        q.add_argument("--cosine", action="store_true", help="cosine learning-rate decay to 0 over the run")

    v = sub.add_parser("train-vae", help="train the RQ-VAE (stage 1)")
    train_args(v, 200)
    v.add_argument("--out", required=True, help="model folder to write")
    v.set_defaults(func=cmd_train_vae)

    t = sub.add_parser("train-prior", help="train the RQ-Transformer (stage 2) on a trained RQ-VAE")
    train_args(t, 200)
    t.add_argument("--model", required=True, help="model folder holding the trained RQ-VAE")
    t.add_argument("--fasttext", help="FastText .bin or .vec word vectors (default: train on the transcripts)")
    t.set_defaults(func=cmd_train_prior)

    f = sub.add_parser("train-fgd", help="train the feature autoencoder used for FGD on the data at hand")
    f.add_argument("--data", required=True)
    f.add_argument("--out", required=True, help="folder for fgd.safetensors / fgd.json")
    f.add_argument("--epochs", type=int, default=300)
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--train-fraction", type=float, default=0.85)
    f.add_argument("--cache", help=CACHE_HELP)
    f.set_defaults(func=cmd_train_fgd)

    e = sub.add_parser("evaluate", help="evaluate a model on the validation part of a data folder")
    e.add_argument("--model", required=True)
    e.add_argument("--data", required=True)
    e.add_argument("--fgd", help="FGD autoencoder folder (default: <model>/fgd, trained if missing)")
    add_sampling_arguments(e, SamplingSettings(candidates=5))
    e.add_argument("--train-fraction", type=float, default=0.85)
    e.add_argument("--cache", help=CACHE_HELP)
    e.add_argument("--json", help="where to write the JSON (default: <model>/evaluation.json)")
    e.set_defaults(func=cmd_evaluate)

    h = sub.add_parser("train-hands", help="fit the finger model (fingers from arm motion) on mocap with fingers")
    h.add_argument("--model", required=True, help="model folder to add hands.json to")
    h.add_argument("--motion", required=True, action="append", help="SMPL-X .npz with finger mocap; repeat for more")
    h.add_argument("--components", type=int, default=8, help="principal finger poses (default 8)")
    h.add_argument("--ridge", type=float, default=1.0, help="ridge penalty (default 1)")
    h.set_defaults(func=cmd_train_hands)

    li = sub.add_parser("evaluate-listening",
                        help="measure how the motion follows the speech (silences, pauses, beats, seams) on any speech")
    li.add_argument("--model", help="model folder (default: the bundled model)")
    li.add_argument("--audio", required=True, action="append", help="speech recording; give two or more")
    li.add_argument("--transcript", action="append",
                    help="transcript of each --audio, in order (default: a TextGrid beside the audio, if any)")
    li.add_argument("--real", required=True, help="a real SMPL-X motion file (BEAT2 .npz) to compare speeds with")
    add_sampling_arguments(li, SamplingSettings(candidates=3))
    li.add_argument("--json", help="where to write the JSON (default: <model>/listening.json)")
    li.set_defaults(func=cmd_evaluate_listening)

    s = sub.add_parser("engine", help="run the engine process (JSON lines on stdin/stdout)")
    s.set_defaults(func=cmd_engine)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # Under torchrun only rank 0 logs (and prints results); the other ranks say only what went wrong.
    rank = int(os.environ.get("RANK", 0))
    level = logging.DEBUG if args.verbose else logging.INFO
    logging.basicConfig(level=level if rank == 0 else logging.WARNING, format="%(levelname)s %(message)s",
                        stream=sys.stderr)
    # gensim logs every FastText epoch at INFO; our own log lines say what matters.
    logging.getLogger("gensim").setLevel(logging.WARNING)
    try:
        return args.func(args)
    except SpeechGesturesError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

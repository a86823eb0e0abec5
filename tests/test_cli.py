"""The command line's output files and options (issue 10, items 3, 4, 8 and its "Also"): a run's
files replace the earlier run's as a set, nothing is half-written, output paths and option ranges
are checked before any work, and long runs show progress."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from speech_gestures.core.cli import main
from speech_gestures.limits import range_text

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture()
def generate_args(tiny_model, shared_data):
    def args(out: Path, candidates: int = 2, audio: str = "61-70968-0000.flac", transcript="61-70968-0000.TextGrid"):
        return ["generate", "--audio", str(shared_data / "speech" / audio),
                "--transcript", str(shared_data / "speech" / transcript), "--model", str(tiny_model),
                "--candidates", str(candidates), "--out", str(out)]
    return args


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_a_second_run_replaces_the_first_runs_files_and_nothing_else(generate_args, tmp_path):
    out = tmp_path / "takes"
    assert main(generate_args(out, candidates=5)) == 0
    (out / "notes.txt").write_text("mine")  # the user's own files: never touched, even named like ours
    (out / "candidate_best.npz").write_bytes((out / "candidate_4.npz").read_bytes())
    os.rename(out / "candidate_5.npz", out / "candidate_3_keep.npz")
    assert main(generate_args(out, candidates=2)) == 0
    # No candidates 3-4 of the first run beside a tokens.json that lists 2; no staging folder left;
    # the record of what runs of ours wrote (core/output_files.py) is the one file we add.
    assert listing(out) == [".speech_gestures-files.json", "candidate_1.npz", "candidate_2.npz",
                            "candidate_3_keep.npz", "candidate_best.npz", "notes.txt", "tokens.json"]
    import json
    assert sorted(json.loads((out / "tokens.json").read_text())["tokens"]) == ["candidate_1", "candidate_2"]


def test_tokens_json_records_the_sampling_settings_and_speech_gain_shapes_only_the_motion(generate_args, tmp_path):
    import json

    import numpy as np

    runs = {}
    for gain in ("0", "1"):
        out = tmp_path / f"gain{gain}"
        assert main(generate_args(out, candidates=1) + ["--seed", "4", "--speech-gain", gain]) == 0
        runs[gain] = (json.loads((out / "tokens.json").read_text()), np.load(out / "candidate_1.npz")["poses"])
    (calm, calm_poses), (free, free_poses) = runs["1"], runs["0"]
    assert (free["speech_gain"], calm["speech_gain"], calm["beat_choices"]) == (0.0, 1.0, 1)
    assert free["tokens"] == calm["tokens"] and np.abs(free_poses - calm_poses).max() > 1e-3


@pytest.mark.slow
def test_a_failed_write_leaves_the_earlier_run_as_it_was(generate_args, tmp_path):
    out = tmp_path / "takes"
    assert main(generate_args(out, candidates=2)) == 0  # 4.9 s: files of about 100 kB
    before = {name: (out / name).read_bytes() for name in listing(out)}

    def small_files() -> None:  # a real write failure: files above 200 kB fail with EFBIG
        import signal
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    # 26.7 s of speech: each candidate file is about 530 kB, so the first one cannot be written.
    cmd = [sys.executable, "-m", "speech_gestures", *generate_args(out, candidates=3, audio="acoustic_corpus.wav",
                                                                    transcript="acoustic_corpus.TextGrid")]
    proc = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=small_files, timeout=600,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert proc.returncode == 2, proc.stderr
    assert "Could not write" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert {name: (out / name).read_bytes() for name in listing(out)} == before  # untouched, no leftovers


def test_output_paths_are_checked_before_the_work(generate_args, tmp_path, capsys):
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    cases = [(a_file, "is a file, not a folder"), (a_file / "sub", "is a file")]
    if not os.access("/sys", os.W_OK) or not _writable(Path("/sys")):
        cases.append((Path("/sys/speech_gestures_out"), "Cannot write"))
    for out, message in cases:
        argv = generate_args(out)
        argv[argv.index("--audio") + 1] = str(tmp_path / "missing.wav")  # reached only if --out passed
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and "--out" in err and message in err and "Traceback" not in err, err


def _writable(folder: Path) -> bool:
    try:
        (folder / ".sg_probe").mkdir()
    except OSError:
        return False
    (folder / ".sg_probe").rmdir()
    return True


@pytest.mark.parametrize("argv, option, name", [
    (["--seed", str(2**64)], "seed", "seed"), (["--threads", "-1"], "--threads", "threads"),
    (["--threads", "1000"], "--threads", "threads"), (["--fps", "0"], "--fps", "fps"),
])
def test_generate_options_out_of_range_say_the_range(generate_args, tmp_path, capsys, argv, option, name):
    assert main(generate_args(tmp_path / "o") + argv) == 2
    err = capsys.readouterr().err
    assert f"{option} must be" in err and range_text(name) in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()  # refused before anything was written


@pytest.mark.parametrize("argv, message", [
    (["--batch-size", "0"], f"--batch-size must be a whole number {range_text('batch_size')}"),
    (["--lr", "nan"], f"--lr must be a number {range_text('lr')}"),
    (["--seed", str(2**64)], f"--seed must be a whole number {range_text('seed')}"),
    (["--train-fraction", "0"], f"--train-fraction must be a number {range_text('train_fraction')}"),
    (["--set", "depth=0"], "Config field 'depth' must be a whole number from 1 to 16, not 0"),
    (["--set", "hidden=32,0"], "Config field 'hidden' must be"),
    (["prior", "--set", "width=100", "--set", "heads=8"], "must be a multiple of 'heads'"),
    (["prior", "--set", "temporal_layers=0"], "Config field 'temporal_layers' must be a whole number from 1"),
    (["prior", "--set", "mismatch_weight=-1"], "Config field 'mismatch_weight' must be a number from 0 to 10, not -1"),
    (["prior", "--set", "mismatch_margin=nan"], "Config field 'mismatch_margin' must be a number from 0 to 10"),
])
def test_training_options_out_of_range_say_the_range(shared_data, tmp_path, capsys, argv, message):
    # Checked before the data or the model folder is read (both would be fine here).
    stage = ["train-prior", "--model", str(tmp_path / "m")] if argv[:1] == ["prior"] else \
        ["train-vae", "--out", str(tmp_path / "m")]
    argv = [x for x in argv if x != "prior"]
    rc = main([*stage, "--data", str(shared_data / "beat2"), "--epochs", "1", "--quiet", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err, err


def test_progress_is_shown_and_model_load_is_timed_alone(generate_args, tmp_path, capsys):
    assert main(generate_args(tmp_path / "o")) == 0
    captured = capsys.readouterr()
    assert "generating [" in captured.err and "100/100" in captured.err, captured.err
    assert "sampling tokens" in captured.err
    # Audio loading and transcript timing are their own figure, not part of "model load".
    assert "audio and transcript" in captured.out and "model load" in captured.out, captured.out
    assert main(generate_args(tmp_path / "q") + ["--quiet"]) == 0
    assert "generating [" not in capsys.readouterr().err


# ---- issue 16: align and transcribe; Generate without a transcript hears the words ----

def _speech_slice(shared_data: Path, folder: Path, seconds: float = 13.8, clip: str = "2_scott_0_2_2"):
    """(wav, plain-text .txt, reference words) of the first ``seconds`` of a BEAT2 recording (cut in a
    pause), the text being its forced-aligned TextGrid's words."""
    import soundfile as sf

    from speech_gestures.core.speech.transcript import load_transcript

    data, sr = sf.read(shared_data / "beat2" / f"{clip}.wav", dtype="float32")
    wav = folder / f"{clip}_start.wav"
    sf.write(wav, data[: int(seconds * sr)], sr, subtype="PCM_16")
    ref = [w for w in load_transcript(shared_data / "beat2" / f"{clip}.TextGrid") if w.end <= seconds]
    txt = folder / f"{clip}_start.txt"
    txt.write_text(" ".join(w.text for w in ref) + "\n")
    return wav, txt, ref


def test_align_writes_the_times_generate_uses(shared_data, tmp_path, capsys):
    from speech_gestures.core.evaluation.word_accuracy import start_errors, summary
    from speech_gestures.core.generation.take_request import read_speech
    from speech_gestures.core.speech.audio import load_audio
    from speech_gestures.core.speech.transcript import load_transcript
    from speech_gestures.sampling_settings import SamplingSettings

    wav, txt, ref = _speech_slice(shared_data, tmp_path)
    generate_uses = read_speech(load_audio(wav), SamplingSettings(), 30.0, transcript=str(txt), notes=[])
    assert generate_uses.word_source == "aligned"
    for suffix in (".TextGrid", ".srt", ".json"):
        out = tmp_path / "out" / f"words{suffix}"
        assert main(["align", "--audio", str(wav), "--transcript", str(txt), "--out", str(out)]) == 0
        assert "(aligned)" in capsys.readouterr().out
        back = load_transcript(out)
        assert [w.text for w in back] == [w.text for w in ref]
        # The file holds Generate's times (to the millisecond the formats keep).
        assert max(abs(a.start - b.start) + abs(a.end - b.end) for a, b in zip(back, generate_uses.words)) < 2e-3
    got = summary(start_errors(back, ref))
    assert got["median_ms"] <= 40 and got["within_100"] >= 0.8, got
    assert '"source": "aligned"' in (tmp_path / "out" / "words.json").read_text()


def test_transcribe_writes_the_recognised_words_with_their_times(shared_data, tmp_path, capsys):
    from speech_gestures.core.evaluation.word_accuracy import start_errors, word_error_rate
    from speech_gestures.core.speech.transcript import load_transcript

    wav, _, ref = _speech_slice(shared_data, tmp_path)
    out = tmp_path / "heard.TextGrid"
    assert main(["transcribe", "--audio", str(wav), "--out", str(out), "--quiet"]) == 0
    heard = load_transcript(out)
    wer = word_error_rate([w.text for w in heard], [w.text for w in ref])
    print(f"word error rate {wer:.2f} on {len(ref)} words")
    assert wer <= 0.6
    err = start_errors(heard, ref)  # the words it got right are where the forced aligner put them
    assert len(err) >= 0.4 * len(ref) and float(np.median(err)) <= 0.05


def test_align_and_transcribe_refuse_bad_arguments_before_any_work(shared_data, tmp_path, capsys):
    audio = str(shared_data / "speech" / "mfa_michael.flac")
    text = tmp_path / "t.txt"
    text.write_text("montreal forced aligner")
    cases = [
        (["transcribe", "--audio", audio, "--out", str(tmp_path / "x.docx")], "must end in .TextGrid, .srt, .json"),
        (["align", "--audio", audio, "--transcript", str(text), "--out", str(tmp_path / "x.txt")], "must end in"),
        (["transcribe", "--audio", str(tmp_path / "missing.wav"), "--out", str(tmp_path / "x.srt")],
         "Audio file not found"),
        (["align", "--audio", audio, "--transcript", str(tmp_path / "missing.txt"), "--out", str(tmp_path / "x.srt")],
         "Transcript file not found"),
        (["transcribe", "--audio", audio, "--out", str(tmp_path)], "is a folder"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.txt"]  # nothing written


def test_generate_records_where_its_word_times_came_from(tiny_model, shared_data, tmp_path, caplog):
    """tokens.json's word_source: recognised without a transcript (with a log line saying so), none
    with --no-asr, aligned for plain text, textgrid for a TextGrid."""
    import json
    import logging

    wav, txt, _ = _speech_slice(shared_data, tmp_path, seconds=7.3)
    grid = tmp_path / "words.TextGrid"
    assert main(["align", "--audio", str(wav), "--transcript", str(txt), "--out", str(grid), "--quiet"]) == 0
    base = ["generate", "--audio", str(wav), "--model", str(tiny_model), "--candidates", "1", "--quiet"]
    for extra, source in (([], "recognised"), (["--no-asr"], "none"), (["--transcript", str(txt)], "aligned"),
                          (["--transcript", str(grid)], "textgrid")):
        out = tmp_path / source
        with caplog.at_level(logging.INFO):
            assert main(base + extra + ["--out", str(out)]) == 0
        assert json.loads((out / "tokens.json").read_text())["word_source"] == source
        if source == "recognised":
            assert any("recognising the words in the audio" in r.message for r in caplog.records)
        caplog.clear()

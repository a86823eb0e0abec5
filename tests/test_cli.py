"""The command line's output files and options (issue 10, items 3, 4, 8 and its "Also"): a run's
files replace the earlier run's as a set, nothing is half-written, output paths and option ranges
are checked before any work, and long runs show progress."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path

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

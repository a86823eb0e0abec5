"""Output sets (core/output_files.py, issue 19): only files a run of ours wrote are ever replaced,
one run at a time writes into a folder, and the staging entries of a killed run are cleaned by the
next one (never a live one's, never the user's)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from speech_gestures.core.output_files import OutputSet, remove_stale_partials, write_file_atomic
from speech_gestures.errors import InputError

OWNED = ("candidate_*.npz", "tokens.json")


def run_set(out: Path, n: int, tag: str = "new") -> list[Path]:
    """One run of the CLI's kind: ``n`` candidate files and a tokens.json that lists them."""
    with OutputSet(out, OWNED, "tokens.json", "--out") as staging:
        for k in range(n):
            (staging / f"candidate_{k + 1}.npz").write_text(f"{tag} {k + 1}")
        (staging / "tokens.json").write_text(json.dumps({"tokens": {f"candidate_{k + 1}": [] for k in range(n)}}))
    return sorted(p.name for p in out.iterdir() if not p.name.startswith("."))


def old(path: Path, seconds: float = 3600) -> None:
    """Date ``path`` back: a staging entry younger than a minute is never taken as stale."""
    t = time.time() - seconds
    os.utime(path, (t, t))


def test_the_users_own_candidate_files_are_never_removed(tmp_path):
    out = tmp_path / "takes"
    assert run_set(out, 5, "first") == [*(f"candidate_{k}.npz" for k in range(1, 6)), "tokens.json"]
    (out / "candidate_best.npz").write_text("mine")
    (out / "candidate_3_keep.npz").write_text("mine too")
    (out / "candidate_5.npz").write_text("edited by the user")  # not the file we wrote any more
    assert run_set(out, 2) == ["candidate_1.npz", "candidate_2.npz", "candidate_3_keep.npz", "candidate_5.npz",
                               "candidate_best.npz", "tokens.json"]
    assert (out / "candidate_best.npz").read_text() == "mine"
    assert (out / "candidate_5.npz").read_text() == "edited by the user"
    assert (out / "candidate_1.npz").read_text() == "new 1"
    # A third run still knows its own: candidate_2 of the second run goes, the user's stay.
    assert run_set(out, 1) == ["candidate_1.npz", "candidate_3_keep.npz", "candidate_5.npz",
                               "candidate_best.npz", "tokens.json"]


def test_a_folder_from_before_the_record_loses_only_what_its_manifest_lists(tmp_path):
    out = tmp_path / "takes"
    out.mkdir()
    for k in (1, 2, 3):
        (out / f"candidate_{k}.npz").write_text("old run")
    (out / "tokens.json").write_text(json.dumps({"tokens": {f"candidate_{k}": [] for k in (1, 2, 3)}}))
    (out / "candidate_best.npz").write_text("mine")
    assert run_set(out, 1) == ["candidate_1.npz", "candidate_best.npz", "tokens.json"]


def test_a_second_run_into_the_same_folder_fails_at_once_and_changes_nothing(tmp_path):
    out = tmp_path / "takes"
    run_set(out, 2, "first")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # A real second process holds the folder (as a running `generate` does) until told to stop.
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys
        from speech_gestures.core.output_files import OutputSet
        with OutputSet({str(out)!r}, ("candidate_*.npz", "tokens.json"), "tokens.json", "--out") as staging:
            (staging / "candidate_1.npz").write_text("other run")
            print("holding", flush=True)
            sys.stdin.readline()
        """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "holding\n"
        with pytest.raises(InputError, match="Another run is writing into --out") as err:
            OutputSet(out, OWNED, "tokens.json", "--out")
        assert "another folder" in err.value.hint
        assert {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".partial-")} == before
    finally:
        holder.communicate("done\n", timeout=30)
    assert holder.returncode == 0
    assert (out / "candidate_1.npz").read_text() == "other run"
    assert run_set(out, 1) == ["candidate_1.npz", "tokens.json"]  # the folder is free again


def test_a_killed_runs_staging_folder_is_removed_by_the_next_run(tmp_path):
    out = tmp_path / "takes"
    out.mkdir()
    victim = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import time
        from speech_gestures.core.output_files import OutputSet, write_file_atomic
        s = OutputSet({str(out)!r}, ("candidate_*.npz", "tokens.json"), "tokens.json", "--out")
        (s.staging / "candidate_1.npz").write_bytes(b"x" * 1000)
        def write(f):  # as the engine writing a big npz when it is killed
            f.write(b"y" * 1000)
            f.flush()
            print("writing", flush=True)
            time.sleep(600)
        write_file_atomic({str(out / 'take.npz')!r}, write)
        """)], stdout=subprocess.PIPE, text=True)
    assert victim.stdout.readline() == "writing\n"
    os.kill(victim.pid, signal.SIGKILL)
    victim.wait(timeout=30)
    left = sorted(p.name for p in out.iterdir())
    assert len(left) == 2 and all(n.startswith(".partial-") for n in left), left
    # The user's own dot files, even ones that look a bit like ours, are never touched.
    (out / ".partial-notes.txt").write_text("mine")
    (out / ".partial-abcdefghijk").write_text("mine")
    for name in left:
        old(out / name, 30)
    assert remove_stale_partials(out) == []  # too young: its writer may be about to lock it
    for name in left:
        old(out / name)
    run_set(out, 1)
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".partial-")) == [
        ".partial-abcdefghijk", ".partial-notes.txt"]


def test_a_live_runs_staging_entries_are_left_alone(tmp_path):
    out = tmp_path / "takes"
    with OutputSet(out, OWNED, "tokens.json", "--out") as staging:
        (staging / "candidate_1.npz").write_text("live")
        old(staging)
        # Another writer (the engine's atomic write) into the same folder meanwhile:
        write_file_atomic(out / "take.npz", lambda f: f.write(b"z"))
        assert staging.is_dir() and (staging / "candidate_1.npz").read_text() == "live"
    assert (out / "candidate_1.npz").read_text() == "live" and (out / "take.npz").read_bytes() == b"z"


def test_written_files_get_the_umasks_mode_not_mkstemps_0600(tmp_path):
    old_mask = os.umask(0o027)
    try:
        path = write_file_atomic(tmp_path / "take.npz", lambda f: f.write(b"npz"))
        run_set(tmp_path / "takes", 1)
    finally:
        os.umask(old_mask)
    assert path.stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "takes" / ".speech_gestures-files.json").stat().st_mode & 0o777 == 0o640

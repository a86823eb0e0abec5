"""Output files written as a set: checked before the work, staged, then moved into place.

A generation's files (the CLI's ``candidate_N.npz`` + ``tokens.json``, the batch command's
exported takes, the engine's ``.npz``) must never be half-written, mixed with an earlier run's, or
fail to write after minutes of work. So:

1. before the work, :func:`prepare_folder` makes the target folder (with its parents) and a
   staging folder inside it; a path that is a file, under a file, or not writable is an InputError
   then, not a traceback after generating;
2. the run writes its files into the staging folder (same filesystem, so moving them is a rename);
3. on success the earlier run's files that this run does not replace are removed, then the new
   files are renamed into place, the manifest (e.g. ``tokens.json``) last, so a folder whose manifest
   is there holds exactly that run; on failure the staging folder is removed and the target is as it was.
   "The earlier run's files" are only those a run of ours wrote and recorded (``_RECORD``: name,
   size and mtime, so a file the user has since replaced is not ours any more) and that match the
   caller's patterns (e.g. ``candidate_*.npz``): a user's ``candidate_best.npz`` is never touched.

Two runs into one folder at once would mix their files, so a run holds an exclusive lock on the
folder from :class:`OutputSet` to its commit; a second one fails at once with an InputError.
Staging entries (``.partial-*``) are locked by the process writing them: one whose lock is free
(its writer was killed, even by SIGKILL) and that is older than ``_STALE_AFTER_S`` is removed by
the next run (:func:`remove_stale_partials`); nothing else of the folder is.
No numpy, no torch, no bpy: the CLI, the engine and the Blender batch command share it.
"""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shutil
import tempfile
import time
from pathlib import Path
from typing import BinaryIO, Callable

from ..errors import InputError
from ..file_modes import give_default_mode

try:  # POSIX; Windows has no flock, and there a staging entry is stale by age alone
    import fcntl
except ImportError:  # pragma: no cover - not on the Linux/macOS test machines
    fcntl = None

_STAGING_PREFIX = ".partial-"
# What tempfile.mkstemp / mkdtemp make with our prefix: 8 characters of [a-z0-9_], then the suffix.
_STAGING_NAME = re.compile(r"\.partial-[a-z0-9_]{8}(\.[A-Za-z0-9]{1,8})?")
# A staging entry younger than this is never removed: its writer may be between creating and locking it.
_STALE_AFTER_S = 60.0
# Without flock an entry can't be asked whether its writer lives: only a day-old one is taken as stale.
_STALE_UNLOCKED_AFTER_S = 24 * 3600.0
# The record of the files runs of ours wrote into a folder (name -> [size, mtime_ns]).
_RECORD = ".speech_gestures-files.json"


def prepare_folder(folder: str | os.PathLike, what: str) -> Path:
    """``folder`` made (with its parents) and writable, as an absolute path; else InputError.

    ``what`` names the option in messages (e.g. "--out"). A real write is the only reliable check
    (permissions, read-only filesystems, root), so a probe file is created and removed.
    """
    folder = Path(folder).expanduser().absolute()
    hint = f"Give {what} a folder you can write to (it is made if missing)."
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{what} {folder} is a file, not a folder.", hint)
    for parent in folder.parents:
        if parent.exists() and not parent.is_dir():
            raise InputError(f"{what} {folder} cannot be made: {parent} is a file.", hint)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=_STAGING_PREFIX, dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(f"Cannot write to {what} {folder}: {e.strerror or e}.", hint) from None
    return folder


def write_file_atomic(path: str | os.PathLike, write: Callable[[BinaryIO], None], what: str = "the output") -> Path:
    """Write ``path`` through ``write(file)`` into a temporary file beside it, then rename it into
    place: a reader sees the old file or the whole new one, never a part."""
    path = Path(path)
    remove_stale_partials(path.parent)  # a killed writer's file (e.g. a 64 MB part of an npz) goes now
    try:
        fd, tmp = tempfile.mkstemp(prefix=_STAGING_PREFIX, suffix=path.suffix, dir=path.parent)
    except OSError as e:  # a read-only or missing folder: the user's to fix, no traceback
        raise InputError(f"Could not write {what} {path}: {e.strerror or e}.",
                         "Choose a folder you can write to.") from None
    _try_lock(fd)  # held until the file is closed: a later run sees it is being written
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        give_default_mode(tmp)  # mkstemp's 0600 would hide the file from the user's group
        os.replace(tmp, path)
    except OSError as e:
        _unlink(Path(tmp))
        raise InputError(f"Could not write {what} {path}: {e.strerror or e}.",
                         "Free some disk space or choose another folder.") from None
    except BaseException:
        _unlink(Path(tmp))
        raise
    return path


class OutputSet:
    """Stage a run's files and move them into ``folder`` as a set (module docstring).

    ``owned``: glob patterns of the files a run of this kind writes (of an earlier run's files, those
    matching and recorded as ours are removed when this one succeeds); ``manifest``: the file moved
    in last. The folder is locked from here to the commit or discard.

        with OutputSet(out, ("candidate_*.npz", "tokens.json"), "tokens.json", "--out") as staging:
            ... write into staging ...
        # now out holds exactly this run's candidate files and its tokens.json
    """

    def __init__(self, folder: str | os.PathLike, owned: tuple[str, ...], manifest: str | None = None,
                 what: str = "the output folder") -> None:
        self.owned = owned
        self.manifest = manifest
        self.what = what
        existed = Path(folder).expanduser().absolute().exists()
        self.folder = prepare_folder(folder, what)  # checked now, before the caller's work
        self._made_folder = not existed
        self._folder_fd = _lock_folder(self.folder, what)  # a second run into it fails now
        self._staging_fd: int | None = None
        try:
            remove_stale_partials(self.folder)
            self.staging = Path(tempfile.mkdtemp(prefix=_STAGING_PREFIX, dir=self.folder))
            if fcntl is not None:  # Windows cannot open a folder as a file (nor flock it)
                self._staging_fd = os.open(self.staging, os.O_RDONLY)
                _try_lock(self._staging_fd)
        except BaseException:
            self._release()
            raise
        self.written: list[Path] = []  # final paths, after commit

    def __enter__(self) -> Path:
        return self.staging

    def __del__(self) -> None:  # never committed nor discarded (an unexpected error): unlock anyway
        if hasattr(self, "_folder_fd"):
            self._release()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
            return
        self.discard()
        if isinstance(exc, OSError):  # disk full, file too large, ...: the user's to fix, no traceback
            raise InputError(f"Could not write the files into {self.what} {self.folder}: {exc.strerror or exc}. "
                             "Nothing was changed there.", "Free some disk space or choose another folder.") from None

    def discard(self) -> None:
        """Drop the staged files; the folder is left as it was (removed if this run made it)."""
        shutil.rmtree(self.staging, ignore_errors=True)
        self._release()
        if self._made_folder:
            try:
                self.folder.rmdir()  # only when empty
            except OSError:
                pass

    def _release(self) -> None:
        """Close (and so unlock) the staging folder and the output folder; idempotent."""
        for name in ("_staging_fd", "_folder_fd"):
            fd = getattr(self, name)
            if fd is not None:
                os.close(fd)
                setattr(self, name, None)

    def commit(self) -> list[Path]:
        """Replace the earlier run's owned files with the staged ones; returns the final paths."""
        new = sorted(p.name for p in self.staging.iterdir())
        order = [n for n in new if n != self.manifest] + [n for n in new if n == self.manifest]
        record = _read_record(self.folder)
        try:
            # The old manifest goes first and the new one comes last: a folder that has a manifest
            # holds the whole run it lists. Files the new run replaces are renamed over; of the
            # others only those an earlier run of ours wrote are removed (module docstring).
            ours = self._earlier_runs_files(record)
            stale = [p for p in self.folder.iterdir() if p.is_file() and not p.is_symlink()
                     and any(fnmatch.fnmatchcase(p.name, pat) for pat in self.owned)
                     and (p.name in ours or p.name == self.manifest and p.name in new)]
            stale.sort(key=lambda p: p.name != self.manifest)
            for p in stale:
                if p.name not in new or p.name == self.manifest:
                    p.unlink()
                    record.pop(p.name, None)
            for name in order:
                os.replace(self.staging / name, self.folder / name)
        except OSError as e:
            self.discard()
            raise InputError(f"Could not move the new files into {self.what} {self.folder}: {e.strerror or e}.",
                             "Check the folder's permissions and free space, then run again.") from None
        shutil.rmtree(self.staging, ignore_errors=True)
        self.written = [self.folder / n for n in new]
        _write_record(self.folder, record, self.written)
        self._release()
        return self.written

    def _earlier_runs_files(self, record: dict[str, list[int]]) -> set[str]:
        """Names in the folder that a run of ours wrote and that are unchanged since.

        A folder written before the record existed has none: there the old manifest's names are
        taken (e.g. tokens.json's ``"tokens": {"candidate_1": ...}``), and nothing else.
        """
        if record or not self.manifest:
            return {n for n, (size, mtime_ns) in record.items() if _stat_key(self.folder / n) == [size, mtime_ns]}
        return _names_in_manifest(self.folder / self.manifest)


def write_npz(file: BinaryIO, **arrays) -> None:
    """``np.savez(file, **arrays)`` (uncompressed, never pickled), but the zip is closed even when a
    write fails: numpy's own leaves it open, and its clean-up later prints a traceback of its own
    ("Exception ignored in ZipFile.__del__") after we have reported the error."""
    import zipfile

    import numpy as np

    with zipfile.ZipFile(file, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, value in arrays.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as fid:  # as numpy does (gh-10776)
                np.lib.format.write_array(fid, np.asanyarray(value), allow_pickle=False)


def remove_stale_partials(folder: str | os.PathLike) -> list[Path]:
    """Remove the staging entries (``.partial-*``) a killed run left in ``folder``; returns them.

    Only names exactly as :mod:`tempfile` makes them with our prefix, never a link, never one
    younger than ``_STALE_AFTER_S``, and only when its writer's lock is free (the writer is gone:
    the kernel drops a dead process's locks, even after SIGKILL). Anything else is left alone.
    """
    folder = Path(folder)
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed  # the caller's own write reports an unusable folder
    now = time.time()
    for entry in entries:
        if not _STAGING_NAME.fullmatch(entry.name) or entry.is_symlink():
            continue
        try:
            age = now - entry.stat(follow_symlinks=False).st_mtime
            if age < _STALE_AFTER_S:
                continue
            if fcntl is None:
                if age >= _STALE_UNLOCKED_AFTER_S:
                    _remove_entry(Path(entry.path))
                    removed.append(Path(entry.path))
                continue
            fd = os.open(entry.path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
        except OSError:
            continue  # gone meanwhile, or not ours to open
        try:
            if _try_lock(fd):  # its writer is gone
                _remove_entry(Path(entry.path))
                removed.append(Path(entry.path))
        finally:
            os.close(fd)
    return removed


def _try_lock(fd: int) -> bool:
    """Take an exclusive lock on ``fd`` without waiting: False when another process holds one.
    Where there is no flock (Windows) it says True and locks nothing."""
    if fcntl is None:
        return True
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _lock_folder(folder: Path, what: str) -> int | None:
    """An open, exclusively locked descriptor of ``folder`` (None without flock); InputError when
    another run holds it. The folder itself is locked, so no lock file is left in the user's folder."""
    if fcntl is None:
        return None
    fd = os.open(folder, os.O_RDONLY)
    if not _try_lock(fd):
        os.close(fd)
        raise InputError(f"Another run is writing into {what} {folder} now.",
                         "Wait for it to finish, or give this run another folder.")
    return fd


def _remove_entry(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    else:
        _unlink(path)


def _stat_key(path: Path) -> list[int] | None:
    """[size, mtime_ns] of a plain file, None if missing or not one: what the record compares."""
    try:
        st = path.lstat()
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns] if os.path.isfile(path) and not path.is_symlink() else None


def _read_record(folder: Path) -> dict[str, list[int]]:
    """The folder's record of our files ({} when missing or damaged: then nothing counts as ours)."""
    try:
        data = json.loads((folder / _RECORD).read_text(encoding="utf-8"))
        files = data["files"]
        return {str(n): [int(v[0]), int(v[1])] for n, v in files.items()
                if isinstance(v, list) and len(v) == 2 and "/" not in str(n) and "\\" not in str(n)}
    except (OSError, ValueError, KeyError, TypeError, AttributeError, IndexError):
        return {}


def _write_record(folder: Path, record: dict[str, list[int]], written: list[Path]) -> None:
    """Record ``written`` beside the earlier entries that still hold. A record that cannot be
    written loses nothing: the next run just leaves these files alone."""
    files = {n: v for n, v in record.items() if _stat_key(folder / n) == v}
    for p in written:
        key = _stat_key(p)
        if key is not None:
            files[p.name] = key
    data = json.dumps({"about": "files written by Speech Gestures runs; only these are ever replaced",
                       "files": files}, indent=1).encode()
    try:
        write_file_atomic(folder / _RECORD, lambda f: f.write(data), "the record of written files")
    except InputError:
        pass


def _names_in_manifest(path: Path) -> set[str]:
    """File names an old manifest lists: its keys and string values two levels deep, with and
    without a ``.npz`` ending (tokens.json names its takes ``candidate_N``)."""
    try:
        if path.stat().st_size > 256 * 1024 * 1024:
            return set()
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    names: set[str] = set()
    for value in (data.values() if isinstance(data, dict) else []):
        if isinstance(value, dict):
            names.update(str(k) for k in value)
        elif isinstance(value, str):
            names.add(value)
    return names | {f"{n}.npz" for n in names}


def _unlink(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass

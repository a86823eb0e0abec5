"""Output files written as a set: checked before the work, staged, then moved into place.

A generation's files (the CLI's ``candidate_N.npz`` + ``tokens.json``, the batch command's
exported takes, the engine's ``.npz``) must never be half-written, mixed with an earlier run's, or
fail to write after minutes of work. So:

1. before the work, :func:`prepare_folder` makes the target folder (with its parents) and a
   staging folder inside it; a path that is a file, under a file, or not writable is an InputError
   then, not a traceback after generating;
2. the run writes its files into the staging folder (same filesystem, so moving them is a rename);
3. on success the earlier run's files that this run does not replace are removed (only names the
   caller owns, e.g. ``candidate_*.npz``, never anything else in the folder), then the new files
   are renamed into place, the manifest (e.g. ``tokens.json``) last, so a folder whose manifest is
   there holds exactly that run; on failure the staging folder is removed and the target is as it was.
No numpy, no torch, no bpy: the CLI, the engine and the Blender batch command share it.
"""

from __future__ import annotations

import fnmatch
import os
import shutil
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable

from ..errors import InputError

_STAGING_PREFIX = ".partial-"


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
    fd, tmp = tempfile.mkstemp(prefix=_STAGING_PREFIX, suffix=path.suffix, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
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

    ``owned``: glob patterns of the files a run of this kind writes (an earlier run's matching
    files are removed when this one succeeds); ``manifest``: the file moved in last.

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
        self.staging = Path(tempfile.mkdtemp(prefix=_STAGING_PREFIX, dir=self.folder))
        self.written: list[Path] = []  # final paths, after commit

    def __enter__(self) -> Path:
        return self.staging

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
        if self._made_folder:
            try:
                self.folder.rmdir()  # only when empty
            except OSError:
                pass

    def commit(self) -> list[Path]:
        """Replace the earlier run's owned files with the staged ones; returns the final paths."""
        new = sorted(p.name for p in self.staging.iterdir())
        order = [n for n in new if n != self.manifest] + [n for n in new if n == self.manifest]
        try:
            # The old manifest goes first and the new one comes last: a folder that has a manifest
            # holds the whole run it lists. Files the new run replaces are renamed over.
            stale = [p for p in self.folder.iterdir() if p.is_file()
                     and any(fnmatch.fnmatchcase(p.name, pat) for pat in self.owned)]
            stale.sort(key=lambda p: p.name != self.manifest)
            for p in stale:
                if p.name not in new or p.name == self.manifest:
                    p.unlink()
            for name in order:
                os.replace(self.staging / name, self.folder / name)
        except OSError as e:
            self.discard()
            raise InputError(f"Could not move the new files into {self.what} {self.folder}: {e.strerror or e}.",
                             "Check the folder's permissions and free space, then run again.") from None
        shutil.rmtree(self.staging, ignore_errors=True)
        self.written = [self.folder / n for n in new]
        return self.written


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


def _unlink(path: Path) -> None:
    try:
        path.unlink()
    except OSError:
        pass

"""Permissions of the files we write: what a plain ``open(path, "w")`` would give (0666 less the umask).

A leaf module (standard library only) at the package root: model folders (models/checkpoint.py) and
output files (core/output_files.py) are written through temporary files, and ``tempfile.mkstemp``
makes those 0600, so a model folder or a take shared with another account could not be read.
"""

from __future__ import annotations

import os


def umask() -> int:
    """The process's umask, read without changing it where the system tells it (Linux); else set
    and restored at once (os.umask is the only portable reader)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def give_default_mode(path: str | os.PathLike) -> None:
    """Set ``path``'s permissions to those of a file newly made by ``open`` (0666 & ~umask)."""
    os.chmod(path, 0o666 & ~umask())

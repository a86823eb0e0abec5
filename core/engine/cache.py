"""The engine's caches (core/engine/server.py): bounded, least recently used first out, and keyed by
what a model folder holds now, not by its path.

A model retrained in place while the engine runs must not keep generating with the old weights
under the folder's name, so a model's key carries the identity of each of its files (size,
modification time, inode: a save renames new files in, see models/checkpoint.py). Twelve model
folders must not stay loaded for good (+21 MB each), nor four 3-hour recordings (0.7 GB each):
both caches drop their least recently used entries beyond a count or a byte total.
No torch: the keys are file metadata only.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path
from typing import Any, Hashable

# Files whose change means another model (the model folder's parts, models/checkpoint.py).
MODEL_FILES = ("rqvae.json", "rqvae.safetensors", "normalization.json", "prior.json", "prior.safetensors",
               "vocab.json", "hands.json")
MODELS_KEPT = 4          # loaded models kept between requests (a few MB to a few hundred MB each)
AUDIO_BYTES_KEPT = 1 << 30  # decoded recordings kept: 1 GB is 4.6 h of 16 kHz float32


def model_cache_key(model: str, device: str) -> tuple:
    """The engine's key of a loaded model: folder, device and the version of each of its files
    ("" = the bundled model, which an engine does not see change)."""
    if not model:
        return ("", device)
    folder = Path(model).expanduser().absolute()
    version = []
    for name in MODEL_FILES:
        try:
            st = os.stat(folder / name)
            version.append((name, st.st_size, st.st_mtime_ns, st.st_ino))
        except OSError:
            version.append((name, None))  # missing now: Generator says so, or the folder has none
    return (str(folder), device, tuple(version))


def audio_cache_key(path: str) -> tuple | None:
    """(path, size, mtime) of an audio file, None when it cannot be stat'ed (load_audio says why)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (path, st.st_size, st.st_mtime_ns, st.st_ino)


class LRUCache:
    """At most ``max_items`` entries and ``max_bytes`` bytes (each None: no bound); the least
    recently used go first. An entry larger than ``max_bytes`` alone is not kept."""

    def __init__(self, max_items: int | None = None, max_bytes: int | None = None) -> None:
        self.max_items = max_items
        self.max_bytes = max_bytes
        self._items: OrderedDict[Hashable, tuple[Any, int]] = OrderedDict()
        self.nbytes = 0

    def __len__(self) -> int:
        return len(self._items)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._items

    def get(self, key: Hashable, default: Any = None) -> Any:
        if key not in self._items:
            return default
        self._items.move_to_end(key)
        return self._items[key][0]

    def put(self, key: Hashable, value: Any, nbytes: int = 0) -> Any:
        """Keep ``value`` (``nbytes`` large) as the most recent entry; returns it."""
        self.pop(key)
        if self.max_bytes is not None and nbytes > self.max_bytes:
            return value
        self._items[key] = (value, nbytes)
        self.nbytes += nbytes
        while self._items and ((self.max_items is not None and len(self._items) > self.max_items)
                               or (self.max_bytes is not None and self.nbytes > self.max_bytes)):
            self.pop(next(iter(self._items)))
        return value

    def pop(self, key: Hashable) -> Any:
        entry = self._items.pop(key, None)
        if entry is None:
            return None
        self.nbytes -= entry[1]
        return entry[0]

    def drop_other_versions(self, key: tuple) -> None:
        """Forget entries of the same folder and device as ``key`` but another version (a model
        retrained in place): their memory goes now, not when they age out."""
        for k in [k for k in self._items if k[:2] == key[:2] and k != key]:
            self.pop(k)

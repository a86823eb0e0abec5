"""The Blender session's engine process: which Python runs it (from the preferences) and its client.

- :func:`client` returns the session's :class:`~..core.engine.client.EngineClient`, made on first
  use from the preferences (engine Python, bundled wheels, threads) and remade when the engine
  Python or the thread count changes. A crashed engine is reported as an EngineError on the request it was serving and
  restarts by itself on the next request.
- :func:`stop` stops the process (the jobs module calls it on unregister and at interpreter exit,
  after releasing the jobs that wait for it).
- :func:`engine_params` are the ``model`` / ``device`` parameters of every request.

Nothing here imports torch: the engine is another process (docs/design.md, "One engine process").
"""

from __future__ import annotations

import logging
import os
import sys

import bpy

from ...core.engine.client import EngineClient
from ...core.engine.protocol import THREADS_ENV
from ...errors import ModelError
from ..preferences import get_preferences

log = logging.getLogger(__name__)

_client: EngineClient | None = None
_client_key: tuple | None = None  # (python, extra_paths, threads) the client was made with


def wheels_site_packages() -> str | None:
    """Folder where Blender installed the extension wheels (torch CPU etc.), or None.

    Blender extracts the wheels of every extension's manifest into
    ``<user extensions>/.local/lib/pythonX.Y/site-packages`` and puts it on ``sys.path``
    (addon_utils ``_initialize_extensions_site_packages``; proved in tests/blender/test_install.py).
    """
    tail = os.path.join(".local", "lib", f"python{sys.version_info.major}.{sys.version_info.minor}", "site-packages")
    try:
        path = os.path.join(bpy.utils.user_resource("EXTENSIONS"), tail)
        if os.path.isdir(path):
            return path
    except (AttributeError, TypeError, ValueError):  # not a Blender that knows extensions
        pass
    # Fallback: the folder Blender itself put on sys.path (e.g. a system extensions repository).
    marker = os.sep + tail
    for entry in sys.path:
        entry = entry.rstrip(os.sep)
        if entry.endswith(marker) and os.sep + "extensions" + os.sep in entry and os.path.isdir(entry):
            return entry
    return None


def engine_python(context: bpy.types.Context | None = None) -> tuple[str, tuple[str, ...]]:
    """(interpreter, extra sys.path folders) the engine runs with, from the preferences.

    Blender's own Python gets the bundled wheels on its path; a Python the user named brings its
    own packages (a CUDA environment must not see Blender's CPU torch).
    """
    prefs = get_preferences(context)
    python = bpy.path.abspath(prefs.engine_python) if prefs is not None and prefs.engine_python else ""
    if python:
        return os.path.normpath(python), ()
    site = wheels_site_packages()
    return sys.executable, ((site,) if site else ())


def engine_params(context: bpy.types.Context | None = None) -> dict[str, str]:
    """``model`` and ``device`` request parameters from the preferences ("" model = bundled default)."""
    prefs = get_preferences(context)
    model = bpy.path.abspath(prefs.model_dir) if prefs is not None and prefs.model_dir else ""
    if model:
        model = os.path.normpath(model)
        if not os.path.isdir(model):
            raise ModelError(f"The model folder in the preferences does not exist: {model}.",
                             "Fix it in Edit > Preferences > Add-ons > Speech Gestures, "
                             "or clear it to use the bundled model.")
    device = (prefs.device if prefs is not None else "AUTO").lower()
    return {"model": model, "device": device}


def engine_threads(context: bpy.types.Context | None = None) -> int:
    """The engine's CPU threads from the preferences (1 without them)."""
    prefs = get_preferences(context)
    return max(1, int(prefs.engine_threads)) if prefs is not None else 1


def client(context: bpy.types.Context | None = None) -> EngineClient:
    """The session's engine client (its process starts on the first request; remade when the
    engine Python or its thread count changes)."""
    global _client, _client_key
    python, extra = engine_python(context)
    threads = engine_threads(context)
    key = (python, extra, threads)
    if _client is not None and _client_key != key:
        log.info("engine settings changed: restarting the engine with %s, %d thread(s)", python, threads)
        _client.stop()
        _client = None
    if _client is None:
        _client = EngineClient(python=python, extra_paths=extra, env={THREADS_ENV: str(threads)})
        _client_key = key
    return _client


def stop() -> None:
    """Stop the engine process (if any); the next request starts a new one."""
    global _client, _client_key
    if _client is not None:
        try:
            _client.stop()
        except Exception:  # shutting down: never let this raise into Blender's exit
            log.exception("stopping the engine failed")
    _client, _client_key = None, None

"""The persistent compilation cache: compiled XLA programs kept between processes.

A fit compiles a few XLA programs (seconds of CPU); JAX's persistent cache stores the
executables on disk, so a second process with the same programs loads them instead.

Where: ``$PHONGFIT_CACHE_DIR``, else ``$XDG_CACHE_HOME/phongfit``, else
``~/.cache/phongfit``; the executables are in its ``xla/`` folder.  An empty
``PHONGFIT_CACHE_DIR`` (or ``phongfit --no-cache``) turns the cache off.

Policy:

* **on for phongfit's own processes**: the ``phongfit`` command and its server call
  :func:`enable_cache`; a library user opts in with ``phongfit.enable_cache()`` (it sets
  JAX's process-wide cache options, which a library should not do on import).
* **bounded**: at most ``PHONGFIT_CACHE_MAX_MB`` (default 1024) MiB; JAX evicts the
  least recently used entries when a write would exceed it (its ``-atime`` records,
  under a file lock).
* **concurrent processes**: every read and write of an entry holds the cache folder's
  lock (``filelock``), so a reader never sees a half-written entry.
* **never fatal**: an unusable folder (not creatable, not writable) or an unreadable
  entry gives one warning on stderr, then the process continues uncached; the entries
  of a corrupt cache are removed so the next process rebuilds them.
* programs that compile in under ``MIN_COMPILE_S`` are not stored (reading an entry
  costs a few milliseconds too).

Beside ``xla/``, ``programs/`` keeps the fit's compiled programs in a form that loads
without tracing phongfit's Python code (:mod:`phongfit._fit._stored`; a few MiB, one entry
per program and image size, outside the size bound above: delete the folder to reclaim
it).  That store needs no process-wide JAX setting, so it is **on in library processes
too** (:func:`programs_dir`: a script's second run loads its fits' programs instead of
compiling them), off with the cache (an empty ``PHONGFIT_CACHE_DIR``, ``--no-cache``) or
with ``PHONGFIT_STORED_PROGRAMS=0``.
"""

from __future__ import annotations

import os
import sys
import tempfile
import warnings
from pathlib import Path

ENV_DIR = "PHONGFIT_CACHE_DIR"
ENV_MAX_MB = "PHONGFIT_CACHE_MAX_MB"
DEFAULT_MAX_MB = 1024
MIN_COMPILE_S = 0.05
SUBDIR = "xla"
PROGRAMS = "programs"

_state: dict = {"dir": None, "warned": False, "hooked": False, "off": False}


def cache_root() -> Path | None:
    """The cache folder from the environment (None: the cache is off)."""
    value = os.environ.get(ENV_DIR)
    if value is not None:
        return Path(value).expanduser() if value.strip() else None
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "phongfit"


def max_bytes() -> int:
    """The size bound in bytes (``PHONGFIT_CACHE_MAX_MB``, default 1024 MiB)."""
    try:
        mb = float(os.environ.get(ENV_MAX_MB, DEFAULT_MAX_MB))
    except ValueError:
        mb = DEFAULT_MAX_MB
    return max(int(mb * 2 ** 20), 1)


def active_dir() -> Path | None:
    """The folder of the executables when this process caches, else None."""
    return _state["dir"]


def warn(message: str) -> None:
    """The cache's one warning per process (later ones are dropped)."""
    if not _state["warned"]:
        _state["warned"] = True
        print(f"phongfit: warning: {message}", file=sys.stderr)


def _usable(folder: Path) -> str | None:
    """None when ``folder`` can be created and written, else why not."""
    try:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".probe-"):
            pass
    except OSError as e:
        return f"{e.strerror or e}"
    return None


def enable_cache(root: str | os.PathLike | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on in ``root`` (default: :func:`cache_root`).

    Returns the executables' folder, or None when the cache is off or unusable (one
    warning, never an exception).  Call before the first compilation; later calls are
    no-ops."""
    if _state["dir"] is not None:
        return _state["dir"]
    base = Path(root) if root is not None else cache_root()
    if base is None:
        return None
    folder = base / SUBDIR
    why = _usable(folder)
    if why is not None:
        warn(f"compilation cache {folder} is not usable ({why}); continuing without it")
        return None
    import jax

    try:
        import filelock  # noqa: F401  (JAX's size bound needs it)

        limit = max_bytes()
    except ImportError:  # no lock, no eviction: unbounded but still correct for one process
        limit = -1
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_compilation_cache_max_size", limit)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    _state["dir"] = folder
    _hook_warnings()
    return folder


def turn_off() -> None:
    """No cache in this process (``--no-cache``): neither JAX's nor the program store."""
    _state["off"] = True


def programs_dir() -> Path | None:
    """The folder of phongfit's stored programs (:mod:`phongfit._fit._stored`), or None:
    ``programs/`` beside the executables when this process caches (:func:`enable_cache`),
    else (a library process) ``programs/`` in :func:`cache_root` — unless the cache is
    off (:func:`turn_off`, an empty ``PHONGFIT_CACHE_DIR``) or that folder is unusable
    (one warning)."""
    if _state["off"]:
        return None
    if _state["dir"] is not None:
        return _state["dir"].parent / PROGRAMS
    if "programs" not in _state:
        root = cache_root()
        folder = None if root is None else root / PROGRAMS
        why = None if folder is None else _usable(folder)
        if why is not None:
            warn(f"program store {folder} is not usable ({why}); continuing without it")
            folder = None
        _state["programs"] = folder
    return _state["programs"]


def disable(reason: str) -> None:
    """Stop using the cache for the rest of the process, after one warning; a cache whose
    entries cannot be read is emptied (it is only a cache: the next process rebuilds it)."""
    folder = _state["dir"]
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    removed = _clear(folder) if folder is not None else 0
    warn(f"compilation cache {folder} is unusable ({reason}); continuing without it"
         + (f" (removed its {removed} entries)" if removed else ""))


def _clear(folder: Path) -> int:
    n = 0
    for p in folder.glob("*-cache"):
        try:
            p.unlink()
            n += 1
        except OSError:
            pass
        try:
            (folder / (p.name.removesuffix("-cache") + "-atime")).unlink()
        except OSError:
            pass
    return n


def _hook_warnings() -> None:
    """Turn JAX's per-entry cache warnings into :func:`disable` (one line in all).

    JAX reports an unreadable or unwritable entry with ``warnings.warn`` and carries on
    compiling; this wraps :func:`warnings.showwarning` so that the first such report
    switches the cache off and later ones are silent.  Other warnings pass through."""
    if _state["hooked"]:
        return
    _state["hooked"] = True
    original = warnings.showwarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        if "persistent compilation cache" in text:
            first_line = text.splitlines()[0] if text else text
            if not _state["warned"]:
                disable(first_line.split(": ", 1)[-1][:200])
            return
        return original(message, category, filename, lineno, file, line)

    warnings.showwarning = showwarning

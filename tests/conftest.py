"""Test configuration.

* the repository root goes on ``sys.path`` (the package need not be installed), so
  ``import phongfit`` and ``import experiments...`` work;
* one persistent compilation cache for the whole run, subprocesses included:
  ``PHONGFIT_CACHE_DIR`` (set by ``.ci/run``; else a folder for this session, removed at
  the end) is exported before any test starts a ``phongfit`` process, and this process
  uses it too;
* ``XDG_RUNTIME_DIR`` points at a folder of this session, so that no test talks to a
  ``phongfit server`` the user (or another checkout) is running;
* the tests call phongfit's internals with ``dtype="float64"`` directly, so JAX's 64-bit
  mode is on in this process, as phongfit's public calls scope it
  (:mod:`phongfit._x64`); that importing phongfit leaves it off is tested in a fresh
  interpreter (``tests/test_instant_start.py``).
"""

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

if "PHONGFIT_CACHE_DIR" not in os.environ:  # (set but empty: the cache stays off)
    _cache_dir = tempfile.mkdtemp(prefix="phongfit-test-cache-")
    atexit.register(shutil.rmtree, _cache_dir, ignore_errors=True)
    os.environ["PHONGFIT_CACHE_DIR"] = _cache_dir
_runtime_dir = tempfile.mkdtemp(prefix="phongfit-test-run-")
atexit.register(shutil.rmtree, _runtime_dir, ignore_errors=True)
os.environ["XDG_RUNTIME_DIR"] = _runtime_dir

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from phongfit._cache import enable_cache  # noqa: E402

enable_cache()

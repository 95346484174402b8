"""Ahead-of-time compilation with the compile time measured (``FitResult.compile_s``).

``jax.jit`` compiles on the first call and hides how long that took; :func:`compiled`
lowers and compiles explicitly, keeps the executable per abstract signature (pytree
structure, shapes and dtypes of the arguments) and adds the seconds spent to
:data:`COMPILE_SECONDS`, so a fit can report its time after compilation.  While the
persistent cache is on, programs compiled by an earlier process are loaded instead
(:mod:`._stored`).  :func:`compile_ahead` starts a compilation in a background thread
(XLA's compiler holds no Python lock), so that a cold fit traces its next program
meanwhile; :func:`compiled` waits for it.

Compiler options (:func:`._stored.compiler_options`): on XLA:CPU the programs are compiled with
XLA's classic loop emitters (``xla_cpu_use_fusion_emitters=False``) instead of the
MLIR fusion emitters, and with LLVM's optimisation level 2: together the solve compiles in
about half the CPU time, and the compiled fit runs as fast (``docs/benchmarks.md``,
"Compile time of a W1 fit").  Other backends keep their defaults (the options are XLA:CPU's).
"""

from __future__ import annotations

import atexit
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, NamedTuple

import jax
import numpy as np

from . import _stored

_CACHE: OrderedDict = OrderedDict()
_MAX_ENTRIES = 128
COMPILE_SECONDS = [0.0]  # running total (a list so that importers see updates)


def _signature(key: Any, args: tuple) -> tuple:
    leaves, tree = jax.tree.flatten(args)
    # the sharding is part of the signature: an executable is compiled for its layout
    # (one on the default device is the layout of a host array or a jax.ShapeDtypeStruct)
    default = {jax.devices()[0]}
    return (key, tree, tuple((np.shape(x), _dtype(x), _sharding(x, default)) for x in leaves))


def _sharding(x, default: set):
    s = getattr(x, "sharding", None)
    if isinstance(s, jax.sharding.SingleDeviceSharding) and s.device_set == default:
        return None
    return s


def _dtype(x) -> str:
    dt = getattr(x, "dtype", None)
    return np.dtype(dt).str if dt is not None else np.result_type(x).str


def compiled(key: Any, jitted: Callable, *args) -> Callable:
    """The compiled executable of ``jitted`` for ``args`` (compiling it if new; waiting
    for it when :func:`compile_ahead` started it)."""
    sig = _signature(key, args)
    hit = _CACHE.get(sig)
    if isinstance(hit, _Ahead):
        t = time.perf_counter()
        try:
            exe = hit.future.result()
        finally:
            COMPILE_SECONDS[0] += time.perf_counter() - t
            _CACHE.pop(sig, None)
        _remember(sig, exe)
        return exe
    if hit is not None:
        _CACHE.move_to_end(sig)
        return hit
    t = time.perf_counter()
    # (loaded, when an earlier process stored it); beside a background compilation, XLA's
    # code generation gets one thread (the other core is compiling)
    exe = _stored.compiled(sig, jitted, args, serial=_compiling())
    COMPILE_SECONDS[0] += time.perf_counter() - t
    _remember(sig, exe)
    return exe


def _compiling() -> bool:
    """Whether a background compilation (:func:`compile_ahead`) is running."""
    return any(isinstance(e, _Ahead) and not e.future.done() for e in _CACHE.values())


def _remember(sig: tuple, exe) -> None:
    _CACHE[sig] = exe
    if len(_CACHE) > _MAX_ENTRIES:
        _CACHE.popitem(last=False)


class _Ahead(NamedTuple):
    """A program being compiled in the background (:func:`compile_ahead`)."""

    future: Future


_POOL: list[ThreadPoolExecutor] = []


def compile_ahead(key: Any, jitted: Callable, *args, serial: bool = False) -> Any | None:
    """Start compiling ``jitted`` for ``args`` in a background thread, so that the
    caller's next steps overlap XLA's compilation; a later :func:`compiled` (or
    :func:`call`) of the same signature waits for it.  The tracing and lowering are done
    here (they need Python's lock); the compilation and the cache writes, which release
    it, run in the background — on two cores a cold fit's solve compiles while the
    identification's program is traced, compiled and run.  Nothing is done for a
    signature already compiled or started.  A compilation that fails re-raises at the
    :func:`compiled` that waits for it.  Returns the program's result shapes (a pytree of
    :class:`jax.ShapeDtypeStruct`) when this call started it, else None.  ``serial``: one
    thread of XLA's code generation (:func:`~._stored.compiler_options`), for a program
    that compiles while the caller traces the next one."""
    sig = _signature(key, args)
    if sig in _CACHE:
        return None
    t = time.perf_counter()
    finish, out_info = _stored.lowered(sig, jitted, args, serial)
    COMPILE_SECONDS[0] += time.perf_counter() - t
    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="phongfit-compile"))
        atexit.register(wait_ahead)  # (run by phongfit.cli.run's exit too)
    x64 = bool(jax.config.jax_enable_x64)  # thread-local: the worker runs in the caller's

    def run():
        with jax.enable_x64(x64):
            return finish()

    _CACHE[sig] = _Ahead(_POOL[0].submit(run))
    return out_info


def wait_ahead() -> None:
    """Wait for every background compilation (:func:`compile_ahead`) to end, so that a
    process leaving at once (:func:`phongfit.cli.run`) never cuts a cache write short;
    their errors are left to the calls that would use them."""
    for entry in list(_CACHE.values()):
        if isinstance(entry, _Ahead):
            exception = entry.future.exception  # (waits; never raises the compile's error)
            exception()


def inlined(fn: Callable) -> Callable:
    """``fn`` with jax.numpy's own jitted functions inlined while it is traced (under
    :func:`jax.disable_jit`): each call would otherwise trace a nested program of its own,
    a third of the variable-projection solve's trace time.  For functions that are only
    ever traced (the body of a ``jax.jit``); ``lax`` loops inside still become loops (under
    tracers they fall back to their primitives)."""
    def traced(*args, **kw):
        with jax.disable_jit():
            return fn(*args, **kw)

    # the program's name (``jit_<name>`` in compile logs) stays the function's
    traced.__name__ = traced.__qualname__ = getattr(fn, "__name__", None) or fn.func.__name__
    return traced


def call(key: Any, jitted: Callable, *args):
    """``jitted(*args)`` through :func:`compiled`."""
    return compiled(key, jitted, *args)(*args)

"""Compiled fit programs kept between processes, loaded without tracing.

The persistent compilation cache (:mod:`phongfit._cache`) spares a new process the XLA
compilation, but not the tracing and lowering of phongfit's Python code that JAX needs
to compute its cache key: 1.3–2 s for W1's solve on this (loaded) machine class, where
loading the compiled program takes 0.25 s.  :func:`compiled` keeps each program of
:mod:`._aot` as a serialised executable (:mod:`jax.experimental.serialize_executable`;
the program takes its arguments flattened, and its argument and result structures are
pickled beside it) in ``<cache>/programs/``, so a later process loads it directly: no
trace, no lowering, no compilation.

Keyed by everything the program depends on: the call's signature (program key, argument
structure, shapes and dtypes), JAX's version, the 64-bit mode, the backend and its
version, the host CPU (machine and instruction-set flags: XLA:CPU code is built for
them), ``XLA_FLAGS`` and the JAX options that change a trace, and a hash of phongfit's
own source files (an edited checkout never reuses a stale program).  Only while the
cache is on (:func:`phongfit._cache.programs_dir`), only for self-contained programs
(no host callbacks, no custom calls: the generic solvers' LAPACK calls resolve only in a
process that traced them; those programs trace as before), and only for single-device
arguments (sharded batch programs compile as usual).

**On by default, in library processes too (it sets nothing process-wide); off with the
cache or with ``PHONGFIT_STORED_PROGRAMS=0``.**  A
loaded program's first dispatch is guarded (:class:`_Loaded`): a deserialised XLA:CPU
executable that fails there (seen on XLA:CPU: "Function add_rsqrt_fusion not found",
e.g. every time for the solve of an all-black target) is removed with one warning and
compiled afresh, so a stored program never fails a call a traced one would run, and the
key is marked ``<key>.unloadable`` so that later processes do not store it again (they
trace it and take it from JAX's own cache, which loads it as XLA compiled it: measured,
where the stored copy failed in every other process); programs with custom calls
(a stored LAPACK-calling program segfaulted on load) are never stored.  Entries are
written atomically (temp file + rename), so concurrent processes are safe; an unreadable entry
is removed (one warning) and the program compiled afresh.
Loading an entry runs code from it: the cache folder must be trusted (it is the user's
own, mode 0700), exactly as for JAX's own cache.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import platform
import re
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

ENV_ON = "PHONGFIT_STORED_PROGRAMS"  # "0": off (see the module docstring)


@functools.cache
def fingerprint() -> str:
    """SHA-256 of what a stored program depends on beyond its signature."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[1]
    for p in sorted(root.rglob("*.py")):  # phongfit's sources
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    dev = jax.devices()[0]
    h.update(repr((jax.__version__, jax.default_backend(), dev.device_kind,
                   getattr(dev.client, "platform_version", ""), platform.machine())).encode())
    try:  # the host's instruction-set extensions (Linux)
        with open("/proc/cpuinfo") as fh:
            h.update(next((ln for ln in fh if ln.startswith("flags")), "").encode())
    except OSError:
        pass
    return h.hexdigest()


def _folder() -> Path | None:
    if os.environ.get(ENV_ON, "1") == "0":
        return None
    from .. import _cache

    return _cache.programs_dir()


#: XLA:CPU's options for phongfit's programs (docs/benchmarks.md, "Compile time of a W1
#: fit"): the classic loop emitters instead of the MLIR fusion emitters (the solve compiles
#: in about 0.6× the CPU time and runs as fast), and LLVM's optimisation level 2 instead of
#: XLA's default 3 (the solve's compile takes 0.75× the CPU time; the fit runs as fast and
#: its W1 result is bit-identical; level 1 compiles no faster and runs the solve ~4 %
#: slower, level 0 compiles in half the time but runs the solve 2.5× slower)
CPU_OPTIONS: dict[str, Any] = {"xla_cpu_use_fusion_emitters": False,
                               "xla_backend_optimization_level": 2}


#: XLA:CPU's option for a program compiled beside another compilation or the caller's
#: tracing (:func:`compiler_options` with ``serial``): one thread of code generation, as
#: the other core is busy — a cold W1 fit, whose shading terms compile while the solve is
#: traced and whose information program while the solve compiles, took 0.07 s less (6
#: interleaved rounds, every round lower; the same fitted material)
SERIAL_OPTIONS: dict[str, Any] = {"xla_cpu_parallel_codegen_split_count": 1}


@functools.cache
def compiler_options(serial: bool = False) -> dict[str, Any] | None:
    """The XLA options phongfit compiles its programs with on this process's backend
    (:data:`CPU_OPTIONS` on XLA:CPU, with :data:`SERIAL_OPTIONS` when ``serial``; other
    backends keep their defaults)."""
    if jax.default_backend() != "cpu":
        return None
    return {**CPU_OPTIONS, **SERIAL_OPTIONS} if serial else dict(CPU_OPTIONS)


def _single_device(leaves) -> bool:
    single = (type(None), jax.sharding.SingleDeviceSharding)
    return all(isinstance(getattr(x, "sharding", None), single) for x in leaves)


#: custom calls that XLA:CPU implements itself (no registration by a trace): the top-k of
#: the variable-projection grid's highlight cores
XLA_OWN_CUSTOM_CALLS = frozenset({"TopK"})

#: JAX options that change what a trace produces (beside the 64-bit mode)
_TRACE_OPTIONS = ("jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_dtype_promotion",
                  "jax_numpy_rank_promotion", "jax_debug_nans", "jax_debug_infs",
                  "jax_enable_checks", "jax_disable_jit")


def _key(sig: tuple) -> str:
    key, tree, avals = sig
    options = [str(getattr(jax.config, name, None)) for name in _TRACE_OPTIONS]
    text = repr((repr(key), str(tree), [(shape, dt) for shape, dt, _ in avals], options,
                 os.environ.get("XLA_FLAGS", ""), fingerprint()))
    return hashlib.sha256(text.encode()).hexdigest()[:40]


class _Flat:
    """A program compiled for flattened arguments, called with the original ones."""

    def __init__(self, exe):
        self._exe = exe

    @property
    def out_info(self):
        return self._exe.out_info

    def __call__(self, *args):
        return self._exe(*jax.tree.leaves(args))


class _Loaded(_Flat):
    """A program loaded from the store: its first dispatch is guarded.  A deserialised
    XLA:CPU executable can fail there (a kernel symbol missing from the loaded object,
    "Function … not found"); then the entry is removed (one warning) and the program
    compiled afresh, so a stored program never fails a call a traced one would run."""

    def __init__(self, exe, path: Path, recompile):
        super().__init__(exe)
        self._path, self._recompile, self._checked = path, recompile, False

    def __call__(self, *args):
        if self._checked:
            return super().__call__(*args)
        try:
            out = jax.block_until_ready(super().__call__(*args))
        except Exception as e:  # noqa: BLE001 — any failure of a loaded program: recompile
            _discard(self._path, f"failed at its first call ({type(e).__name__})",
                     "; not stored again")
            _write(unloadable(self._path), b"")
            self._exe = self._recompile()
            out = super().__call__(*args)
        self._checked = True
        return out


def unloadable(path: Path) -> Path:
    """The marker of a key whose stored program failed after loading: not stored again."""
    return path.with_suffix(".unloadable")


def _discard(path: Path, why: str, then: str = "") -> None:
    from .. import _cache

    _cache.warn(f"compiled program {path} {why}; removed, compiling afresh{then}")
    try:
        path.unlink()
    except OSError:
        pass


def compiled(sig: tuple, jitted, args: tuple, serial: bool = False) -> Any:
    """The compiled program of ``jitted`` for ``args``: loaded from the store when an
    earlier process stored it, else compiled (and stored); ``serial``: see
    :func:`compiler_options`."""
    return lowered(sig, jitted, args, serial)[0]()


def lowered(sig: tuple, jitted, args: tuple, serial: bool = False
            ) -> tuple[Callable[[], Any], Any]:
    """:func:`compiled` in two steps: what needs Python (tracing, lowering, loading a
    stored program) is done here, in the calling thread; the returned ``finish()`` does
    the rest — XLA's compilation and the store's write, which hold no Python lock — so
    that another thread can run it while this one traces the next program
    (:func:`~phongfit._fit._aot.compile_ahead`).  Returned with it: the program's result
    shapes (a pytree of :class:`jax.ShapeDtypeStruct`).  The program is written before it
    is returned: with the write deferred to run beside the program's first call, an entry
    went missing in 2 of about 10 runs under load (the cause not pinned down), never so
    with the write first.

    A program phongfit stores is not also written into JAX's persistent cache (one copy;
    JAX's cache is still read): its compilation runs with JAX's minimum compile time for
    a cache write set to infinity, an option of the calling thread only."""
    leaves, in_tree = jax.tree.flatten(args)
    folder = _folder()
    path = (folder / f"{_key(sig)}.program"
            if folder is not None and _single_device(leaves) else None)
    # not stored: no store, a sharded batch, or a key whose stored copy failed once
    # (traced, and compiled or taken from JAX's own cache)
    if path is None or unloadable(path).exists():
        low = jitted.lower(*args)
        return (lambda: low.compile(compiler_options=compiler_options(serial))), low.out_info
    from jax.experimental import serialize_executable as se

    def flat(*xs):
        return jitted(*jax.tree.unflatten(in_tree, list(xs)))

    def compile_flat():
        return jax.jit(flat).lower(*leaves).compile(compiler_options=compiler_options())

    if path.exists():
        try:
            flat_tree, out_tree, blob = pickle.loads(path.read_bytes())
            loaded = _Loaded(se.deserialize_and_load(blob, flat_tree, out_tree), path,
                             compile_flat)
            return (lambda: loaded), loaded.out_info
        except Exception as e:  # noqa: BLE001 — corrupt or foreign: compile afresh
            _discard(path, f"is unreadable ({type(e).__name__})")

    low = jax.jit(flat).lower(*leaves)

    def finish():
        from jax._src import config

        with config.persistent_cache_min_compile_time_secs(float("inf")):
            exe = low.compile(compiler_options=compiler_options(serial))
        if _self_contained(exe):
            try:
                blob, flat_tree, out_tree = se.serialize(exe)
                _write(path, pickle.dumps((flat_tree, out_tree, blob)))
            except Exception:  # noqa: BLE001 — not serialisable (e.g. constants): not stored
                pass
        return _Flat(exe)

    return finish, low.out_info


def _self_contained(exe) -> bool:
    """Whether ``exe`` may run in another process that never traced it: no host callbacks
    (function pointers of this process; JAX's own cache refuses them too), no effects,
    nothing kept alive, and no custom calls (e.g. LAPACK's, which the CPU plugin registers
    only when a trace uses them: a loaded program calling one crashes, measured with the
    ``lm`` solver) other than XLA's own (:data:`XLA_OWN_CUSTOM_CALLS`)."""
    un = getattr(getattr(exe, "_executable", None), "_unloaded_executable", None)
    if un is None:
        return False
    if (getattr(un, "host_callbacks", True) or getattr(un, "keepalive", True)
            or getattr(un, "ordered_effects", True) or getattr(un, "unordered_effects", True)):
        return False
    try:
        text = exe.as_text()
    except Exception:  # noqa: BLE001
        return False
    calls = len(re.findall(r"\bcustom-call\(", text))
    own = sum(text.count(f'custom_call_target="{t}"') for t in XLA_OWN_CUSTOM_CALLS)
    return calls == own


def _write(path: Path, data: bytes) -> None:
    """Atomically (temp file + rename: concurrent writers are harmless); failures ignored."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except OSError:
        pass

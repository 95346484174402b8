r"""``fit_batch()``: many independent fits, vmapped in one compiled call per group, sharded
over every device.

Each item is one target of one scene (a :class:`~phongfit._fit.objective.View`, or a
zero-argument loader returning one, so a folder of captures is read a window at a
time).  The items are fitted by the same engine as :func:`~phongfit._fit.fit` fits one
(:mod:`~phongfit._fit.engine`: the rounds, the local-minimum check, the uncertainty, the
refit with the residual's noise and the float64 refinement), so each result is that of
``fit()`` on the item alone; this module adds how the engine's calls run on a whole
*chunk* of items (:class:`BatchedCalls`):

* **Groups.**  Items whose designs have the same pytree structure and shapes (the same
  light types and plan, pixel count, supersampling, dtype) and the same candidate set can
  share one executable; the design arrays are stacked on a leading batch axis and the
  information matrix and the solver run under :func:`jax.vmap`.  Items of one chunk whose
  identified free sets differ (a static argument of the solvers) are solved in sub-batches.
* **Chunks and buckets.**  A group is cut into chunks of at most ``chunk_size`` items,
  fewer when the stacked designs would exceed ``max_chunk_bytes``.  Every batched call is
  padded (repeating its last item; the copies are discarded) to a *bucket* size
  ``devices × b`` with b = 2^k or 1.5·2^k, so a run compiles one executable per bucket,
  not per batch size, and at most a third of a call is padding.
* **Sharding.**  The batch axis is split over a 1-D :class:`jax.sharding.Mesh` of all
  devices (``devices`` to choose): one CPU, one or several GPUs, or every process's
  devices after :func:`jax.distributed.initialize`.  The same code runs unsharded on a
  single device.  Items are independent, so the sharded program needs no communication
  beyond the solvers' loop conditions.

``on_result(index, result)`` is called as each chunk completes (the CLI appends the
results to a JSONL file there, see :mod:`phongfit._fit.manifest`).  An item that cannot
be loaded or built (unreadable image, bad scene, wrong size), or whose fit fails, yields
a :class:`BatchError` and the batch goes on.

Timing fields: a batched item's ``time_s`` and ``compile_s`` are its chunk's wall time
and compile time divided by the chunk's items (amortised); ``extra["batch"]`` records
the chunk's size, bucket and devices.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .._x64 import scoped
from ..errors import PhongfitError
from ..limits import check_fit_memory
from ..scene import Material
from . import _aot
from .engine import Item, fit_items, prepare
from .jacobian import information_matrix
from .objective import Problem, View
from .result import FitResult
from .settings import FitSettings, check_start, settings_of, start_vector
from .solvers import compiled_solver

DEFAULT_CHUNK_SIZE = 64
DEFAULT_CHUNK_BYTES = 512 * 2**20
WINDOW_CHUNKS = 4  # items are loaded and built this many chunks at a time

__all__ = ["fit_batch", "BatchError", "batch_mesh", "DEFAULT_CHUNK_SIZE"]


@dataclasses.dataclass(frozen=True)
class BatchError:
    """An item that could not be fitted: its index, label and the one-line error."""

    index: int
    label: str
    error: str

    converged = False

    def to_dict(self) -> dict[str, Any]:
        return {"status": "error", "error": self.error}


@dataclasses.dataclass(frozen=True)
class _Pending:
    """An item built and waiting for its chunk: its input index and label."""

    index: int
    label: str
    item: Item


# --------------------------------------------------------------------------- devices


def batch_mesh(devices: Sequence[jax.Device] | None = None) -> jax.sharding.Mesh:
    """A 1-D mesh ``("items",)`` over ``devices`` (default: every device of every
    process, :func:`jax.devices`)."""
    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise PhongfitError("fit_batch: no devices")
    return jax.sharding.Mesh(np.array(devs, dtype=object), ("items",))


def _buckets_per_device(limit: int) -> list[int]:
    """1, 2, 3, 4, 6, 8, 12, 16, 24, …: 2^k and 1.5·2^k (at most 1/3 of a call is
    padding, and a run compiles a handful of sizes)."""
    sizes, k = [], 1
    while k <= limit:
        sizes += [k] + ([k * 3 // 2] if k >= 2 and k * 3 // 2 <= limit else [])
        k *= 2
    return sorted(set(sizes))


def _bucket(count: int, ndev: int) -> int:
    """The padded batch size of ``count`` items: the smallest ``ndev × b ≥ count``."""
    per = max(1, -(-count // ndev))
    return ndev * next(b for b in _buckets_per_device(2 * per) if b >= per)


def _place(tree, axes, mesh: jax.sharding.Mesh):
    """Every batched leaf (axis 0) split over ``mesh``, every shared one (None) replicated."""
    split = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("items"))
    whole = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())

    def put(a, axis):
        spec = whole if axis is None else split
        if jax.process_count() == 1:
            return jax.device_put(a, spec)
        host = np.asarray(a)  # every process holds the whole batch and fills its shards
        return jax.make_array_from_callback(host.shape, spec, lambda idx: host[idx])

    leaves, tree_def = jax.tree.flatten(tree)
    return jax.tree.unflatten(tree_def, [put(a, ax) for a, ax in zip(leaves, axes, strict=True)])


def _gather(tree):
    """A sharded result as host NumPy arrays (all processes' shards)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        tree = multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(np.asarray, tree)


def _same(a, b) -> bool:
    return a is b or (a.shape == b.shape and a.dtype == b.dtype
                      and bool(np.array_equal(np.asarray(a), np.asarray(b))))


def _batch_args(problems: Sequence[Problem], rows: np.ndarray, size: int, dtype):
    """``(problems, rows)`` as one batched argument pair padded to ``size`` items, and the
    vmap axis (0 or None) of each leaf.

    A leaf equal in every item (the shading terms of one scene, unit weights, one
    start) is passed once, unbatched: under :func:`jax.vmap` everything computed from
    shared leaves alone — the specular terms on the shininess grid, the Gram matrices of
    variable projection — is then computed once for the whole batch, and only what
    depends on the targets is batched."""
    per_item = [jax.tree.leaves(p) for p in problems]
    first = per_item[0]
    shared = [all(_same(leaves[k], first[k]) for leaves in per_item[1:])
              for k in range(len(first))]
    pad = [per_item[-1]] * (size - len(problems))
    def stack(arrays):
        host = all(isinstance(a, np.ndarray) for a in arrays)
        return np.stack(arrays) if host else jnp.stack(arrays)

    leaves = [first[k] if shared[k] else stack([it[k] for it in per_item + pad])
              for k in range(len(first))]
    rows_shared = bool(np.all(rows == rows[:1]))
    row_arg = jnp.asarray(rows[0] if rows_shared else _pad_rows(rows, size), dtype)
    axes = [None if s else 0 for s in shared] + [None if rows_shared else 0]
    return leaves + [row_arg], tuple(axes)


def _pad_rows(rows: np.ndarray, size: int) -> np.ndarray:
    return np.concatenate([rows, np.repeat(rows[-1:], size - rows.shape[0], axis=0)])


# --------------------------------------------------------------------------- batched calls


@functools.lru_cache(maxsize=128)
def _vmapped(kind: str, tree_def, axes: tuple, size: int, solver=None) -> Callable:
    """``fn(*leaves, rows)`` = ``vmap(f)(problem, rows)`` for ``f`` the information
    (``kind`` "information"; "differences": with model − target) or a solver (``solver``
    = (name, free_idx, options)), with the leaves' vmap axes ``axes``."""
    f = {"information": information_matrix,
         "differences": functools.partial(information_matrix, differences=True)}.get(kind)
    f = compiled_solver(*solver) if f is None else f

    def one(*args):
        return f(jax.tree.unflatten(tree_def, args[:-1]), args[-1])

    return jax.jit(jax.vmap(one, in_axes=axes, axis_size=size))


class BatchedCalls:
    """The engine's calls (:class:`~phongfit._fit.engine.Calls`) on many items at once:
    items of one design structure stacked (shared leaves once), padded to a bucket size,
    vmapped and sharded over ``mesh``.  ``buckets``: the solve sizes used (per chunk)."""

    host = True

    def __init__(self, mesh: jax.sharding.Mesh):
        self.mesh = mesh
        self.ndev = mesh.devices.size
        self.buckets: set[int] = set()

    def _run(self, kind: str, problems: Sequence[Problem], rows: np.ndarray, solver=None
             ) -> list:
        out: list = [None] * len(problems)
        groups: dict[tuple, list[int]] = {}
        for i, p in enumerate(problems):
            groups.setdefault(_group_key(p), []).append(i)
        for members in groups.values():
            sub = [problems[i] for i in members]
            size = _bucket(len(sub), self.ndev)
            tree_def = jax.tree.structure(sub[0])
            args, axes = _batch_args(sub, np.asarray(rows)[members], size, sub[0][0].dtype)
            fn = _vmapped(kind, tree_def, axes, size, solver)
            key = (kind, solver, tree_def, axes, size)
            leaves, tree = jax.tree.flatten(_gather(_aot.call(key, fn, *_place(args, axes,
                                                                               self.mesh))))
            if kind == "solve":
                self.buckets.add(size)
            for j, i in enumerate(members):
                out[i] = jax.tree.unflatten(tree, [a[j] for a in leaves])
        return out

    def information(self, problems, xs, differences=False):
        # the differences only where asked (at the solutions): (B, 4, P) per view to move
        return self._run("differences" if differences else "information", problems, xs)

    def solve(self, solver, problems, x0s, free_idx, options, history=False):
        if history:
            raise PhongfitError("fit_batch: no history (record it with fit(history=True))")
        return self._run("solve", problems, x0s, (solver, tuple(free_idx), options)), None


# --------------------------------------------------------------------------- chunks


def _fit_chunk(chunk: list[_Pending], settings: FitSettings, calls: BatchedCalls
               ) -> list[FitResult | BatchError]:
    """Fit the items of one group chunk with the engine (:func:`~phongfit._fit.engine.
    fit_items`, every step batched); times amortised over the chunk.  Should the chunk
    fail as a whole, each item is fitted alone, so a failure is only its own item's."""
    t_begin = time.perf_counter()
    compile_before = _aot.COMPILE_SECONDS[0]
    calls.buckets = set()
    results: list[FitResult | BatchError]
    try:
        results = list(fit_items([p.item for p in chunk], settings, calls))
    except Exception:  # noqa: BLE001 — one item's failure must not be the chunk's
        results = []
        for p in chunk:
            try:
                results.append(fit_items([p.item], settings, calls)[0])
            except Exception as exc:  # noqa: BLE001 — every per-item failure is a record
                results.append(BatchError(p.index, p.label, _one_line(exc)))
    per_item = (time.perf_counter() - t_begin) / len(chunk)
    compile_s = (_aot.COMPILE_SECONDS[0] - compile_before) / len(chunk)
    batch = {"items": len(chunk), "buckets": sorted(calls.buckets), "devices": calls.ndev}
    return [r if isinstance(r, BatchError) else dataclasses.replace(
        r, time_s=max(per_item - compile_s, 0.0), compile_s=compile_s,
        extra={**r.extra, "batch": batch}) for r in results]


def _group_key(problem: Problem) -> tuple:
    """Problems of one key share the executables (pytree structure, shapes, dtypes)."""
    leaves, tree = jax.tree.flatten(problem)
    return (tree, tuple((a.shape, a.dtype.str) for a in leaves))


def _chunk_limit(problem: Problem, chunk_size: int, max_bytes: int, ndev: int) -> int:
    """Items per chunk: ≤ chunk_size, within max_bytes of stacked design, a bucket size."""
    nbytes = sum(a.nbytes for a in jax.tree.leaves(problem))
    limit = max(1, min(chunk_size, max_bytes // max(nbytes, 1)))
    per = max(1, limit // ndev)
    return ndev * _buckets_per_device(per)[-1]  # the largest bucket within the limit


def _one_line(exc: BaseException) -> str:
    """An exception as one line: phongfit's own messages as they are, others with their
    type (a RecursionError, MemoryError, TypeError from a malformed item)."""
    try:
        text = " ".join(str(exc).split())
    except Exception:  # noqa: BLE001
        text = ""
    if isinstance(exc, RecursionError):
        text = "nested too deeply"
    if not isinstance(exc, (PhongfitError, OSError)):
        text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return (text or type(exc).__name__)[:500]


def _label(entry, index: int) -> str:
    return getattr(entry, "label", None) or f"item {index}"


@scoped
def fit_batch(items: Iterable[View | Callable[[], View]], *,
              start: Material | str | None = None, settings: FitSettings | None = None,
              chunk_size: int = DEFAULT_CHUNK_SIZE, max_chunk_bytes: int = DEFAULT_CHUNK_BYTES,
              devices: Sequence[jax.Device] | None = None,
              on_result: Callable[[int, FitResult | BatchError], None] | None = None,
              on_chunk: Callable[[], None] | None = None,
              **options: Any) -> list[FitResult | BatchError]:
    """Fit one material per item, many items per compiled call.

    Args:
        items: Views (one target of one scene each) or zero-argument callables that load
            one (called a window of ``WINDOW_CHUNKS × chunk_size`` items at a time, so the
            whole set is never held in memory).
        start: the starting material of every item, as for :func:`~phongfit._fit.fit`.
        settings, **options: the fit's options, as for :func:`~phongfit._fit.fit`
            (``model``, ``solver``, ``free``, ``dtype``, ``noise_sigma``, ``multistart``,
            ``max_steps``, ``tol``, ``seed``, ``polish``, ``preset``), applied to every
            item (a preset's pixel sample is drawn per item with ``seed``, as ``fit()``
            draws it for a single view).
        chunk_size: the most items per compiled call (rounded down to a bucket size).
        max_chunk_bytes: the most bytes of stacked design per call (large images get
            smaller chunks).
        devices: the devices to shard over (default :func:`jax.devices`).
        on_result: called with ``(index, result)`` as each chunk completes, in chunk order.
        on_chunk: called after each chunk's results (e.g. to make them durable).

    Returns:
        One :class:`FitResult` or :class:`BatchError` per item, in input order.

    Raises:
        InputError: bad options (solver, dtype, free names, start, noise_sigma, a preset
            with an option it sets); errors of single items are returned as
            :class:`BatchError` instead.
    """
    if int(chunk_size) < 1:
        raise PhongfitError(f"chunk_size: must be at least 1, got {chunk_size}")
    settings = settings_of(settings, options)
    check_start(start)  # validated once, up front
    calls = BatchedCalls(batch_mesh(devices))
    results: dict[int, FitResult | BatchError] = {}

    def emit(index: int, result) -> None:
        results[index] = result
        if on_result is not None:
            on_result(index, result)

    window: list[tuple[int, Any]] = []
    for index, entry in enumerate(items):
        window.append((index, entry))
        if len(window) >= WINDOW_CHUNKS * chunk_size:
            _fit_window(window, settings, start, calls, chunk_size, max_chunk_bytes, emit,
                        on_chunk)
            window = []
    if window:
        _fit_window(window, settings, start, calls, chunk_size, max_chunk_bytes, emit, on_chunk)
    return [results[i] for i in sorted(results)]


def _build(index: int, entry, settings: FitSettings, start) -> _Pending | BatchError:
    try:
        view = entry() if callable(entry) and not isinstance(entry, View) else entry
        if not isinstance(view, View):
            raise PhongfitError(f"expected a View, got {type(view).__name__}")
        views = settings.views([view])
        check_fit_memory(views, settings.dtype, settings.count)
        item = prepare(views, settings, start_vector(start, views), host=True)
        return _Pending(index, _label(entry, index), item)
    except Exception as exc:  # noqa: BLE001 — every per-item failure is that item's record
        return BatchError(index, _label(entry, index), _one_line(exc))


def _fit_window(window, settings: FitSettings, start, calls: BatchedCalls, chunk_size: int,
                max_bytes: int, emit, on_chunk) -> None:
    groups: dict[tuple, list[_Pending]] = {}
    for index, entry in window:
        built = _build(index, entry, settings, start)
        if isinstance(built, BatchError):
            emit(index, built)
        else:
            groups.setdefault(_group_key(built.item.problem), []).append(built)
    for members in groups.values():
        limit = _chunk_limit(members[0].item.problem, chunk_size, max_bytes, calls.ndev)
        for k in range(0, len(members), limit):
            chunk = members[k:k + limit]
            for pending, result in zip(chunk, _fit_chunk(chunk, settings, calls), strict=True):
                emit(pending.index, result)
            if on_chunk is not None:
                on_chunk()

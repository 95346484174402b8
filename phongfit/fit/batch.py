r"""``fit_batch()``: many independent fits, vmapped in one compiled call per group, sharded
over every device.

Each item is one target of one scene (a :class:`~phongfit.fit.objective.View`, or a
zero-argument loader returning one, so a folder of captures is read a window at a
time).  The items are fitted exactly as :func:`~phongfit.fit.api.fit` fits each alone —
identification at a probe of the start, the solve, identification again at the solution,
repeated while parameters are lost — but every step runs on a whole *chunk* of items:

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
results to a JSONL file there, see :mod:`phongfit.fit.manifest`).  An item that cannot
be loaded or built (unreadable image, bad scene, wrong size) yields a
:class:`BatchError` and the batch goes on.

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
from ..scene import Material
from . import _aot
from . import params as P
from .api import (
    FitSettings,
    best_start,
    make_result,
    merge_identification,
    probe_point,
    settle_vertex_clamp,
    start_vector,
)
from .identify import Identification, identify_batch
from .jacobian import Information, information_matrix
from .objective import Problem, View, build_problem
from .result import FitResult
from .solvers import SolveOutput, check_solver, compiled_solver
from .uncertainty import gauss_newton_batch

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


@dataclasses.dataclass
class _Item:
    index: int
    view: View
    problem: Problem
    infos: tuple
    x0: np.ndarray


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


# --------------------------------------------------------------------------- batched steps


@functools.lru_cache(maxsize=128)
def _vmapped(kind: str, tree_def, axes: tuple, size: int, solver=None) -> Callable:
    """``fn(*leaves, rows)`` = ``vmap(f)(problem, rows)`` for ``f`` the information
    (``kind`` "information") or a solver (``solver`` = (name, free_idx, options)), with
    the leaves' vmap axes ``axes``."""
    f = information_matrix if kind == "information" else compiled_solver(*solver)

    def one(*args):
        return f(jax.tree.unflatten(tree_def, args[:-1]), args[-1])

    return jax.jit(jax.vmap(one, in_axes=axes, axis_size=size))


class _Runner:
    """The batched information and solve calls of one run, on one mesh."""

    def __init__(self, settings: FitSettings, mesh: jax.sharding.Mesh):
        self.settings, self.mesh = settings, mesh
        self.ndev = mesh.devices.size

    def _run(self, kind: str, problems, rows: np.ndarray, solver=None):
        size = _bucket(len(problems), self.ndev)
        tree_def = jax.tree.structure(problems[0])
        args, axes = _batch_args(problems, rows, size, problems[0][0].dtype)
        fn = _vmapped(kind, tree_def, axes, size, solver)
        key = (kind, solver, tree_def, axes, size)
        out = _gather(_aot.call(key, fn, *_place(args, axes, self.mesh)))
        return jax.tree.map(lambda a: a[: len(problems)], out), size

    def information(self, problems, xs: np.ndarray) -> Information:
        """The information of every item (leaves with a leading batch axis)."""
        return self._run("information", problems, xs)[0]

    def identify(self, problems, xs: np.ndarray, items: list[_Item], candidates
                 ) -> tuple[Information, list[Identification]]:
        info = self.information(problems, xs)
        idents = identify_batch(info.F, xs, [it.infos for it in items], candidates=candidates,
                                max_specular=info.max_specular.max(axis=1))
        return info, idents

    def solve(self, problems, x0s: np.ndarray, free_idx) -> tuple[SolveOutput, int]:
        s = self.settings
        return self._run("solve", problems, x0s, (s.solver, free_idx, s.options))


# --------------------------------------------------------------------------- the engine


def _fit_chunk(items: list[_Item], settings: FitSettings, runner: _Runner) -> list[FitResult]:
    """Fit the items of one group chunk (see the module docstring)."""
    t_begin = time.perf_counter()
    compile_before = _aot.COMPILE_SECONDS[0]
    cand = settings.candidates
    probes = np.stack([probe_point(it.x0, cand) for it in items])
    _, idents = runner.identify([it.problem for it in items], probes, items, cand)
    rounds = [0] * len(items)
    done: dict[int, tuple] = {}
    buckets: set[int] = set()
    pending = list(range(len(items)))
    while pending:
        by_free: dict[tuple[int, ...], list[int]] = {}
        for i in pending:
            by_free.setdefault(idents[i].free_idx, []).append(i)
        pending = []
        for free_idx, members in by_free.items():
            problems = [items[i].problem for i in members]
            x0s = np.stack([settings.starts(items[i].x0, free_idx) for i in members])
            outs, size = runner.solve(problems, x0s, free_idx)
            buckets.add(size)
            best = [best_start(_row(outs, j)) for j in range(len(members))]
            xs = np.asarray(outs.x[np.arange(len(members)), best], float)
            infos, posts = runner.identify(problems, xs, [items[i] for i in members],
                                           idents[members[0]].free)
            for j, i in enumerate(members):
                post = posts[j]
                if (idents[i].free & ~post.free).any() and rounds[i] < P.NUM_PARAMS:
                    rounds[i] += 1
                    idents[i] = merge_identification(idents[i], post)
                    pending.append(i)
                else:
                    done[i] = (_row(outs, j), best[j], xs[j], _row(infos, j), post)
    per_item = (time.perf_counter() - t_begin) / len(items)
    compile_s = (_aot.COMPILE_SECONDS[0] - compile_before) / len(items)
    batch = {"items": len(items), "buckets": sorted(buckets), "devices": runner.ndev}
    finals = [merge_identification(idents[i], done[i][4]) for i in range(len(items))]
    uncs = _uncertainties(items, finals, [done[i][2] for i in range(len(items))],
                          [done[i][3] for i in range(len(items))])
    results = []
    for i, it in enumerate(items):
        out, best, x, info, _ = done[i]
        row = jax.tree.map(lambda a, b=best: a[b], out)
        results.append(make_result(
            settings, [it.view], it.infos, row, out if settings.count > 1 else None, best, x,
            info, finals[i], rounds[i], time_s=max(per_item - compile_s, 0.0),
            compile_s=compile_s, extra={"batch": batch}, unc=uncs[i]))
    return results


def _uncertainties(items: list[_Item], finals: list[Identification], xs, infos) -> list:
    """The Gauss-Newton uncertainty of every item, batched over items with one free set."""
    out: list = [None] * len(items)
    groups: dict[tuple, list[int]] = {}
    for i, (item, final) in enumerate(zip(items, finals, strict=True)):
        known = all(v.sigma_known for v in item.infos)
        groups.setdefault((final.free_idx, known), []).append(i)
    for (_, known), members in groups.items():
        uncs = gauss_newton_batch(
            np.stack([infos[i].F for i in members]), finals[members[0]].free,
            np.stack([xs[i] for i in members]), rss=[infos[i].rss for i in members],
            entries=[infos[i].entries for i in members],
            inv_w2=[infos[i].inv_w2 for i in members], sigma_known=known)
        for i, u in zip(members, uncs, strict=True):
            out[i] = u
    return out


def _row(tree, j: int):
    """Item j of a batched result."""
    return jax.tree.map(lambda a: a[j], tree)


def _group_key(item: _Item) -> tuple:
    leaves, tree = jax.tree.flatten(item.problem)
    return (tree, tuple((a.shape, a.dtype.str) for a in leaves))


def _chunk_limit(item: _Item, chunk_size: int, max_bytes: int, ndev: int) -> int:
    """Items per chunk: ≤ chunk_size, within max_bytes of stacked design, a bucket size."""
    nbytes = sum(a.nbytes for a in jax.tree.leaves(item.problem))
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
def fit_batch(items: Iterable[View | Callable[[], View]], *, model: str | None = None,
              solver: str = "varpro", free: Sequence[str] | str | None = None,
              dtype: str = "float32", start: Material | str | None = None,
              noise_sigma: float | None = None, multistart: int = 0,
              max_steps: int | None = None, tol: float | None = None, seed: int = 0,
              polish: bool = True, chunk_size: int = DEFAULT_CHUNK_SIZE,
              max_chunk_bytes: int = DEFAULT_CHUNK_BYTES,
              devices: Sequence[jax.Device] | None = None,
              on_result: Callable[[int, FitResult | BatchError], None] | None = None,
              on_chunk: Callable[[], None] | None = None,
              ) -> list[FitResult | BatchError]:
    """Fit one material per item, many items per compiled call.

    Args:
        items: Views (one target of one scene each) or zero-argument callables that load
            one (called a window of ``WINDOW_CHUNKS × chunk_size`` items at a time, so the
            whole set is never held in memory).
        model, solver, free, dtype, start, noise_sigma, multistart, max_steps, tol, seed,
            polish: as for :func:`~phongfit.fit.api.fit`, applied to every item.
        chunk_size: the most items per compiled call (rounded down to a bucket size).
        max_chunk_bytes: the most bytes of stacked design per call (large images get
            smaller chunks).
        devices: the devices to shard over (default :func:`jax.devices`).
        on_result: called with ``(index, result)`` as each chunk completes, in chunk order.
        on_chunk: called after each chunk's results (e.g. to make them durable).

    Returns:
        One :class:`FitResult` or :class:`BatchError` per item, in input order.

    Raises:
        InputError: bad options (solver, dtype, free names, start, noise_sigma); errors
            of single items are returned as :class:`BatchError` instead.
    """
    if int(chunk_size) < 1:
        raise PhongfitError(f"chunk_size: must be at least 1, got {chunk_size}")
    settings = FitSettings.make(check_solver(solver), free, dtype, noise_sigma, multistart,
                                max_steps, tol, seed, polish, model)
    if start is not None:  # validated once, up front
        start_vector(start, [])
    mesh = batch_mesh(devices)
    runner = _Runner(settings, mesh)
    results: dict[int, FitResult | BatchError] = {}

    def emit(index: int, result) -> None:
        results[index] = result
        if on_result is not None:
            on_result(index, result)

    window: list[tuple[int, Any]] = []
    for index, entry in enumerate(items):
        window.append((index, entry))
        if len(window) >= WINDOW_CHUNKS * chunk_size:
            _fit_window(window, settings, start, runner, chunk_size, max_chunk_bytes, emit,
                        on_chunk)
            window = []
    if window:
        _fit_window(window, settings, start, runner, chunk_size, max_chunk_bytes, emit, on_chunk)
    return [results[i] for i in sorted(results)]


def _build(index: int, entry, settings: FitSettings, start) -> _Item | BatchError:
    try:
        view = entry() if callable(entry) and not isinstance(entry, View) else entry
        if not isinstance(view, View):
            raise PhongfitError(f"expected a View, got {type(view).__name__}")
        view = settings.with_sigma([view])[0]
        from ..limits import check_fit_memory

        check_fit_memory([view], settings.dtype, settings.count)
        problem, infos = build_problem([view], settings.model, settings.dtype, host=True)
        x0 = start_vector(start, [view])
        if infos[0].vertex_clamp is not None:  # clamped Gouraud: censor before batching
            problem, infos = settle_vertex_clamp(settings, problem, infos, x0,
                                                 settings.candidates)
        return _Item(index, view, problem, infos, x0)
    except Exception as exc:  # noqa: BLE001 — every per-item failure is that item's record
        return BatchError(index, _label(entry, index), _one_line(exc))


def _refined(item: _Item, result: FitResult, settings: FitSettings) -> FitResult:
    """A float32 item that did not converge, or lost parameters at its solution, refitted
    alone in float64 from its solution (as :func:`~phongfit.fit.api.fit` does)."""
    lost = result.extra.get("post_fit_rounds", 0) > 0
    if settings.dtype != "float32" or (result.converged and not lost):
        return result
    from .api import fit_once
    from .solvers import default_options

    s64 = dataclasses.replace(settings, dtype="float64", options=default_options(
        jnp.float64, None if settings.options is None else settings.options.max_steps, None,
        settings.solver, settings.options.polish))
    try:
        refined = fit_once(s64, [item.view], np.asarray(result.x, float), settings.model)
    except Exception:  # noqa: BLE001 (the float32 result stands)
        return result
    if not (refined.converged or not result.converged):
        return result
    why = ("did not converge: " + str(result.convergence_reason) if not result.converged
           else "removed parameters at its solution")
    return dataclasses.replace(refined, time_s=result.time_s + refined.time_s,
                               compile_s=result.compile_s, extra={
                                   **result.extra, "refined": f"float64 (the float32 fit {why})"})


def _fit_window(window, settings, start, runner: _Runner, chunk_size: int, max_bytes: int,
                emit, on_chunk) -> None:
    groups: dict[tuple, list[_Item]] = {}
    for index, entry in window:
        item = _build(index, entry, settings, start)
        if isinstance(item, BatchError):
            emit(index, item)
        else:
            groups.setdefault(_group_key(item), []).append(item)
    for members in groups.values():
        limit = _chunk_limit(members[0], chunk_size, max_bytes, runner.ndev)
        for k in range(0, len(members), limit):
            chunk = members[k:k + limit]
            for item, result in zip(chunk, _fit_chunk(chunk, settings, runner), strict=True):
                emit(item.index, _refined(item, result, settings))
            if on_chunk is not None:
                on_chunk()

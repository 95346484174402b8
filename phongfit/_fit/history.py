r"""Iteration history: every iterate a solver actually takes (``fit(..., history=True)``).

The default solve (:func:`~phongfit._fit.solvers.solve`) runs each solver's loop as one
``lax.while_loop`` and keeps only the end.  Here the *same* loop — the same ``cond`` and
``body`` functions of :mod:`~phongfit._fit.solvers`, the same optimistix ``step``\ s —
runs inside a recording ``while_loop`` (:class:`Recorder`) that also writes the state
after every body call into a fixed-size buffer of ``max_steps + 1`` rows.  It is a
separate compiled program, built only when history is asked for; the default programs
are unchanged.

Rows and their ``kind``:

* varpro: ``grid`` (the best point of the coarse grid in log n, the colours solved
  exactly there), then one ``newton`` or ``bisection`` row per refinement step (a
  bisection step is the one whose new t is the midpoint of its bracket);
* optimistix (lm, gauss-newton, dogleg, bfgs): ``start``, then one row per ``step``
  call: ``evaluate`` for the first (optimistix's first step evaluates the start and
  keeps it), then ``accepted`` when the parameters changed and ``rejected`` when the
  step kept them;
* adam: ``start``, then ``step`` rows;
* generic solvers with ``polish``: a last ``polish`` row, the exact bounded linear
  solve of the colours at the solver's shininess (the fit's answer).

Each row's ``loss`` is the fitter's objective ½‖W(model − target)‖² over the fitted
entries (:func:`~phongfit._fit.objective.cost`) at that row's parameters.
jaxopt's solvers run their loop inside jaxopt and cannot be recorded.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from . import _aot
from . import params as P
from .generic import generic_solve_one
from .objective import Problem, cost
from .solver_api import Options, SolveOutput
from .solvers import check_solver
from .varpro import assemble_vectors, polish_colours, varpro_solve, weighted_alpha

KINDS = ("start", "grid", "newton", "bisection", "evaluate", "accepted", "rejected", "step",
         "polish")
UNRECORDABLE = frozenset({"jaxopt-lm", "jaxopt-lbfgs"})


class Recorder:
    """A drop-in ``while_loop(cond, body, init)`` that also records ``record(state)``
    before the loop and after each body call (at most ``max_steps`` calls), into
    :attr:`buffer` = (rows pytree with a leading axis of ``max_steps + 1``, count)."""

    def __init__(self, record, max_steps: int):
        self.record = record
        self.max_steps = int(max_steps)
        self.buffer = None

    def while_loop(self, cond, body, init):
        first = self.record(init)
        rows = jax.tree.map(
            lambda a: jnp.zeros((self.max_steps + 1,) + jnp.shape(a), jnp.result_type(a))
            .at[0].set(a), first)

        def cond2(carry):
            state, _, k = carry
            return cond(state) & (k < self.max_steps)

        def body2(carry):
            state, rows, k = carry
            state = body(state)
            rows = jax.tree.map(lambda r, a: r.at[k + 1].set(a), rows, self.record(state))
            return state, rows, k + 1

        state, rows, k = jax.lax.while_loop(cond2, body2, (init, rows, jnp.asarray(0)))
        self.buffer = (rows, k + 1)
        return state


@functools.cache
def _recording_adjoint_cls():
    """An optimistix adjoint that runs the solver's own loop in a :class:`Recorder` and
    returns the recorded iterates in place of the (unused, ``None``) auxiliary output."""
    import optimistix as optx

    class RecordingAdjoint(optx.RecursiveCheckpointAdjoint):
        max_steps: int = 0

        def apply(self, primal_fn, rewrite_fn, inputs, tags):
            def loop(cond, body, init, max_steps=None):
                rec = Recorder(lambda carry: carry[0], self.max_steps)
                y, steps, state, _, terminate, result = rec.while_loop(cond, body, init)
                return y, steps, state, rec.buffer, terminate, result

            return primal_fn(inputs + (loop,))

        def receive(self, rows) -> None:  # called by generic._optimistix, in the same trace
            _LAST_OPTX[0] = rows

    return RecordingAdjoint


class HistoryArrays(NamedTuple):
    """x (R, 16), loss (R,), kind (R,) indices into :data:`KINDS`, count: rows filled."""

    x: jax.Array
    loss: jax.Array
    kind: jax.Array
    count: jax.Array


def _losses(problem: Problem, xs, count):
    def one(i, out):
        return out.at[i].set(cost(problem, xs[i]))

    return jax.lax.fori_loop(0, count, one, jnp.full(xs.shape[:1], jnp.nan, xs.dtype))


def _kind_id(name: str) -> int:
    return KINDS.index(name)


def _varpro_history(problem, x0, free_idx, opts):
    rec = Recorder(lambda s: (s[0], s[1], s[2], s[5]), opts.max_steps)  # t, lo, hi, β
    out = varpro_solve(problem, x0, free_idx, opts, 1, while_loop=rec.while_loop)
    if rec.buffer is None:  # no free shininess: one exact linear solve, no loop
        return out, out.x, jnp.asarray([_kind_id("polish")], jnp.int32), jnp.asarray(1)
    (t, lo, hi, beta), count = rec.buffer
    free_mask = np.zeros(P.NUM_PARAMS, bool)
    free_mask[list(free_idx)] = True
    n = jnp.where(out.x[0, P.SHININESS] == 0, 0.0, jnp.exp(t[:, 0]))  # n = 0 stays 0
    beta = jnp.transpose(beta[:, :, 0, :], (1, 0, 2))  # (3, R, 4)
    xs = assemble_vectors(x0.astype(beta.dtype), beta, n, weighted_alpha(problem), free_mask)
    # row 0 is the grid point, whose β the loop has not solved yet: solve it exactly
    xs = xs.at[0].set(polish_colours(problem, xs[0], x0, free_idx, opts)[0])
    bisect = t[:, 0] == 0.5 * (lo[:, 0] + hi[:, 0])
    kind = jnp.where(bisect, _kind_id("bisection"), _kind_id("newton")).astype(jnp.int32)
    return out, xs, kind.at[0].set(_kind_id("grid")), count


def _generic_history(name, problem, x0, free_idx, opts):
    if name == "adam":
        rec = Recorder(lambda s: s[0], opts.max_steps)
        loop = {"while_loop": rec.while_loop}
    else:
        rec = None
        loop = {"adjoint": _recording_adjoint_cls()(max_steps=opts.max_steps)}
    x0 = x0.astype(problem[0].dtype)
    x, ok, steps, c, evals = generic_solve_one(name, problem, x0, free_idx, opts, **loop)
    out = SolveOutput(x[None], ok[None], steps[None], c[None], evals[None])
    theta, count = rec.buffer if rec is not None else _LAST_OPTX[0]
    _LAST_OPTX[0] = None
    xs = jax.vmap(lambda th: P.x_from_theta(th, x0, free_idx))(theta)
    moved = jnp.any(theta[1:] != theta[:-1], axis=1)
    step = _kind_id("step") if name == "adam" else _kind_id("accepted")
    kind = jnp.concatenate([jnp.asarray([_kind_id("start")]),
                            jnp.where(moved, step, _kind_id("rejected"))]).astype(jnp.int32)
    if name != "adam":  # optimistix's first step evaluates the start
        kind = kind.at[1].set(jnp.where(moved[0], step, _kind_id("evaluate")))
    if opts.polish:  # the fit's answer: one more row
        xs = jnp.concatenate([xs, xs[-1:]]).at[count].set(x)
        kind = jnp.concatenate([kind, kind[-1:]]).at[count].set(_kind_id("polish"))
        count = count + 1
    return out, xs, kind, count


_LAST_OPTX: list = [None]  # the optimistix adjoint's recorded rows (set while tracing)


@functools.lru_cache(maxsize=32)
def compiled_history_solver(name: str, free_idx: tuple[int, ...], opts: Options):
    """A jitted ``(problem, x0s (1, 16)) → (SolveOutput, HistoryArrays)``."""
    def run(problem, x0s):
        if name == "varpro":
            out, xs, kind, count = _varpro_history(problem, x0s[0], free_idx, opts)
        else:
            out, xs, kind, count = _generic_history(name, problem, x0s[0], free_idx, opts)
        return out, HistoryArrays(xs, _losses(problem, xs, count), kind, count)

    return jax.jit(run)


def check_history(solver: str, starts: int) -> None:
    """Raise :class:`InputError` when a history cannot be recorded."""
    name = check_solver(solver)
    if name in UNRECORDABLE:
        raise InputError(f"history: not available for solver {name!r} (jaxopt runs its loop "
                         "internally); use varpro, lm, gauss-newton, dogleg, bfgs or adam")
    if starts > 1:
        raise InputError("history: records one start; do not combine with multistart > 1")


def solve_with_history(name: str, problem: Problem, x0s, free_idx,
                       opts: Options) -> tuple[SolveOutput, dict]:
    """:func:`~phongfit._fit.solvers.solve` for one start, with every iterate recorded.

    Returns the solve's output and its history ``{"kind": [...], "loss": [...],
    "x": [[16 floats], ...]}`` (NumPy values, one entry per row)."""
    key = (check_solver(name), tuple(int(i) for i in free_idx), opts)
    fn = compiled_history_solver(*key)
    out, h = _aot.call(("solve-history", *key), fn, problem,
                       jnp.asarray(x0s, problem[0].dtype))
    k = int(h.count)
    return out, {"kind": [KINDS[int(i)] for i in np.asarray(h.kind)[:k]],
                 "loss": [float(v) for v in np.asarray(h.loss)[:k]],
                 "x": np.asarray(h.x, float)[:k]}

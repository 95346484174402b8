r"""Solvers, selectable by name (:data:`SOLVERS`); each whole solve is one jitted call.

Every solver takes a :data:`~phongfit._fit.objective.Problem` (the views' designs), a
batch of starting vectors ``x0`` (B, 16) (B > 1 for multi-start, run under one
``jax.vmap``; jaxopt-lbfgs, whose line search batches badly, under ``lax.map``) and the
static indices of the free parameters, and returns a :class:`SolveOutput`.  Parameters
that are not free keep their ``x0`` values.  Unknown names raise
:class:`~phongfit.errors.InputError`.

* ``"varpro"``, variable projection, the default: :mod:`~phongfit._fit.varpro` (its
  bounded linear least squares: :mod:`~phongfit._fit.nnls`);
* ``"lm"``, ``"gauss-newton"``, ``"dogleg"``, ``"bfgs"`` (optimistix), ``"jaxopt-lm"``,
  ``"jaxopt-lbfgs"`` (jaxopt), ``"adam"`` (optax, the baseline): :mod:`~phongfit._fit.generic`;
* their options and output: :mod:`~phongfit._fit.solver_api`.

Measured on W1 (``benchmarks/README.md``: 256², gold, the published start), this
2-core CPU, JAX 0.10.2, ``python -m phongfit.benchmark.solvers``: wall time of the whole
``fit()`` after compilation (median and minimum of 7), the process CPU time (the
machine is shared with other jobs: CPU time is the steadier figure), compile = the
first call.  float32, with the final projection; the first six at load ≈ 1.3, the last
two at load 3–5 (their wall times are inflated ~2×):

==============  ================  =======  =======  ==============  =====  =====
solver          wall (min)        CPU      compile  max rel. error  steps  evals
==============  ================  =======  =======  ==============  =====  =====
varpro          32 ms (23 ms)     25 ms    8 s      3.4e-7          3      36
gauss-newton    69 ms (43 ms)     45 ms    6 s      4.0e-7          5      6
lm              66 ms (48 ms)     51 ms    6 s      4.0e-7          5      6
jaxopt-lm       64 ms (49 ms)     46 ms    7 s      2.7e-7          4      5
dogleg          120 ms (99 ms)    84 ms    8 s      4.0e-7          5      6
bfgs            177 ms (163 ms)   121 ms   6 s      1.7e-6          151    152
jaxopt-lbfgs    1.1 s (1.0 s)     0.48 s   18 s     2.4e-7          82     176
adam            4.0 s (3.4 s)     1.5 s    10 s     2.8e-7          273    273
==============  ================  =======  =======  ==============  =====  =====

Without the projection (``polish=False``) the errors are: gauss-newton and dogleg
1.7e-7, jaxopt-lm 1.8e-7, lm 2.6e-7, adam 1.8e-6, jaxopt-lbfgs 2.0e-5, bfgs 6.3e-5.
float64 (load 3–4): varpro 8e-16 in 80 ms wall / 45 ms CPU, gauss-newton 5e-16 in
270–400 ms, lm 1e-13 in 440–470 ms.  CPU breakdown of the varpro float32 fit: the
designs (shading terms) 4 ms, the information matrix twice (before and after) 2 × 4 ms,
the solve 13 ms (grid 5, three Newton steps 1.5 each), identification and uncertainty
1 ms.  The default is ``"varpro"``: the fastest, global in n (no start needed, so no
wrong basin), exact zeros, and one compiled program whatever the start.
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from ..errors import InputError
from . import _aot
from .generic import generic_solve_one
from .objective import Problem
from .solver_api import Options, SolveOutput, default_options
from .varpro import varpro_solve

# vmapped, jaxopt's zoom line search runs orders of magnitude slower (its nested loops and
# conditionals batch badly): its starts run one after the other instead
_SEQUENTIAL = frozenset({"jaxopt-lbfgs"})

SOLVERS: tuple[str, ...] = ("varpro", "lm", "gauss-newton", "dogleg", "bfgs", "jaxopt-lm",
                            "jaxopt-lbfgs", "adam")
DEFAULT_SOLVER = "varpro"


def check_solver(name: str) -> str:
    key = str(name).strip().lower()
    if key not in SOLVERS:
        raise InputError(f"unknown solver {name!r} (expected one of {', '.join(SOLVERS)})")
    return key


@functools.lru_cache(maxsize=128)
def compiled_solver(name: str, free_idx: tuple[int, ...], opts: Options):
    """A jitted ``(problem, x0s (B, 16)) → SolveOutput`` for solver ``name``."""
    name = check_solver(name)
    if name == "varpro":
        @_aot.inlined
        def run(problem, x0s):
            return varpro_solve(problem, x0s[0], free_idx, opts, x0s.shape[0])
    else:
        def run(problem, x0s):
            def one(x0):
                return generic_solve_one(name, problem, x0, free_idx, opts)

            if x0s.shape[0] == 1:
                out = jax.tree.map(lambda a: a[None], one(x0s[0]))
            elif name in _SEQUENTIAL:
                out = jax.lax.map(one, x0s)
            else:
                out = jax.vmap(one)(x0s)
            return SolveOutput(*out)
    return jax.jit(run)


def _program(name: str, problem: Problem, x0s, free_idx, opts: Options) -> tuple:
    """The key, jitted program and arguments of :func:`solve`'s call (one program per
    solver, free set and options)."""
    key = (check_solver(name), tuple(int(i) for i in free_idx), opts)
    # (x0s converted on the host: an eager conversion compiles a program of its own)
    return ("solve", *key), compiled_solver(*key), problem, np.asarray(x0s, problem[0].dtype)


def solve(name: str, problem: Problem, x0s, free_idx, opts: Options) -> SolveOutput:
    """Run solver ``name`` on ``problem`` from the starts ``x0s`` (B, 16) (compiled ahead
    of time once per solver, free set, options and problem shapes)."""
    return _aot.call(*_program(name, problem, x0s, free_idx, opts))


def compile_ahead(name: str, problem: Problem, x0s, free_idx, opts: Options) -> None:
    """Start compiling :func:`solve`'s program for these arguments in the background
    (:func:`~phongfit._fit._aot.compile_ahead`); the matching :func:`solve` waits for it."""
    _aot.compile_ahead(*_program(name, problem, x0s, free_idx, opts))


__all__ = ["SOLVERS", "DEFAULT_SOLVER", "Options", "SolveOutput", "default_options",
           "check_solver", "compiled_solver", "compile_ahead", "solve"]

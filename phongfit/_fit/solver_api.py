"""The solvers' shared interface: their static options and their batched output."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

GRID_SIZE = 32  # variable projection's coarse grid in log n (its default)


class Options(NamedTuple):
    """Static solver options (hashable: part of the compilation key)."""

    max_steps: int = 100
    rtol: float = 1e-6
    atol: float = 1e-8
    grid_size: int = GRID_SIZE
    polish: bool = True  # generic solvers: finish with the exact bounded linear solve


def default_options(dtype, max_steps: int | None = None, tol: float | None = None,
                    solver: str = "varpro", polish: bool = True) -> Options:
    """Tolerances that reach the attainable accuracy of ``dtype``.

    ``rtol`` is relative (varpro: on t = log n, its only tolerance; generic solvers: on θ
    and the cost).
    The generic solvers' ``atol`` is an absolute tolerance on θ (colours are θ²): a
    coefficient whose truth is 0 approaches it as θ → 0 only linearly, so their loop
    stops once |Δθ| < atol (x ≲ atol²) and the final bounded linear solve
    (``polish``) puts such colours exactly at their bounded least-squares values.
    """
    f64 = jnp.dtype(dtype) == jnp.float64
    rtol = tol if tol is not None else (1e-10 if f64 else 1e-6)
    if solver == "varpro":
        atol = (1e-12 if f64 else 1e-8) if tol is None else tol * 1e-2
    else:
        atol = (1e-6 if f64 else 1e-4) if tol is None else float(np.sqrt(tol)) * 1e-1
    if max_steps is None:
        max_steps = {"adam": 3000, "jaxopt-lbfgs": 1000, "bfgs": 1000}.get(solver, 200)
    return Options(max_steps=int(max_steps), rtol=float(rtol), atol=float(atol),
                   polish=bool(polish))


class SolveOutput(NamedTuple):
    """Batched results: x (B, 16), converged (B,), iterations (B,), cost (B,) = ½‖r‖²,
    evaluations (B,) residual evaluations (Jacobians counted as one)."""

    x: jax.Array
    converged: jax.Array
    iterations: jax.Array
    cost: jax.Array
    evaluations: jax.Array

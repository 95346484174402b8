r"""One-parameter least squares with a free scale: the objective behind ``phongfit convert``.

For a target image T (the source model's specular image) and a candidate family C(p)
(the other model's, one lobe parameter p), the scale is closed-form,
:math:`k(p) = \langle T, C\rangle/\langle C, C\rangle`, and what is minimised is the
relative RMS residual

.. math::

    r(p) = \lVert T - k(p)\,C(p)\rVert / \lVert T\rVert

over every sample, unweighted (:func:`scaled_residual`), in :math:`\log p`: first on a
geometric grid, then by golden-section search in the grid cell pair around its minimum.
No SciPy: the package depends only on JAX/NumPy.  A minimum on the grid's edge is
reported (``at_bound``) rather than hidden.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

_INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0


class LobeFit(NamedTuple):
    """Result of :func:`fit_parameter`: the best p, its scale k(p), the relative residual
    r(p), whether the minimum sits on the search grid's edge, and the evaluations used."""

    value: float
    scale: float
    residual: float
    at_bound: bool
    evaluations: int


def scaled_residual(candidate, target):
    r"""(relative RMS residual, best scale) of ``scale·candidate`` against ``target`` (JAX
    arrays of one shape): :math:`k = \langle T, C\rangle/\langle C, C\rangle` (0 for a
    black candidate), :math:`r = \lVert T - kC\rVert/\lVert T\rVert`."""
    import jax.numpy as jnp

    cc = jnp.sum(candidate * candidate)
    k = jnp.where(cc > 0, jnp.sum(target * candidate) / jnp.where(cc > 0, cc, 1.0), 0.0)
    r = target - k * candidate
    return jnp.sqrt(jnp.sum(r * r) / jnp.sum(target * target)), k


def fit_parameter(residual: Callable[[float], tuple[float, float]], low: float = 0.0,
                  high: float = 0.0, *, grid: Sequence[float] | None = None,
                  grid_points: int = 25, rtol: float = 1e-7) -> LobeFit:
    """Minimise ``residual(p) -> (r, k)`` over p in [low, high] (0 < low < high), in log p,
    or over the span of an explicit ``grid`` of candidates (> 0).

    Golden section stops when the bracket is below ``rtol`` in log p (a relative
    precision of about ``rtol`` on p)."""
    if grid is not None:
        xs = np.log(np.sort(np.asarray(grid, float)))
        if xs.size < 3 or not np.all(np.isfinite(xs)):
            raise ValueError("fit_parameter: grid needs >= 3 positive, finite values")
    elif not (0.0 < low < high and math.isfinite(high)):
        raise ValueError(f"fit_parameter: need 0 < low < high, got {low!r}, {high!r}")
    else:
        xs = np.linspace(math.log(low), math.log(high), grid_points)
    fs = [residual(math.exp(x))[0] for x in xs]
    evals = len(xs)
    i = int(np.nanargmin(fs))
    if i in (0, len(xs) - 1):
        r, k = residual(math.exp(xs[i]))
        return LobeFit(math.exp(xs[i]), k, r, True, evals + 1)
    a, b = xs[i - 1], xs[i + 1]
    c, d = b - _INV_PHI * (b - a), a + _INV_PHI * (b - a)
    fc, fd = residual(math.exp(c))[0], residual(math.exp(d))[0]
    evals += 2
    while b - a > rtol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - _INV_PHI * (b - a)
            fc = residual(math.exp(c))[0]
        else:
            a, c, fc = c, d, fd
            d = a + _INV_PHI * (b - a)
            fd = residual(math.exp(d))[0]
        evals += 1
    x = 0.5 * (a + b)
    r, k = residual(math.exp(x))
    return LobeFit(math.exp(x), k, r, False, evals + 1)

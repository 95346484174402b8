"""Relative errors: how far an estimate is from the truth, as a fraction of the truth.

One definition for the package, the benchmarks, the demo, the experiments and the tests:

.. math::

    \\operatorname{rel}(x, t; f) = \\frac{|x - t|}{\\max(|t|, f)},

with the floor :math:`f \\ge 0` keeping a parameter whose true value is (near) zero from
dividing by (near) zero. Where the denominator :math:`\\max(|t|, f)` is exactly 0 (a zero
truth with no floor) the value is the absolute error :math:`|x - t|`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def relative_size(amount: ArrayLike, truth: ArrayLike, *, floor: float = 0.0) -> np.ndarray:
    """:math:`|a| / \\max(|t|, f)` elementwise: an amount (an error, a standard error) as a
    fraction of the truth, :math:`|a|` itself where :math:`\\max(|t|, f) = 0`."""
    a, t = np.asarray(amount, float), np.asarray(truth, float)
    scale = np.maximum(np.abs(t), floor)
    return np.abs(a) / np.where(scale > 0, scale, 1.0)


def relative_error(value: ArrayLike, truth: ArrayLike, *, floor: float = 0.0) -> np.ndarray:
    """:math:`|x - t| / \\max(|t|, f)` elementwise (broadcasting), the absolute error
    :math:`|x - t|` where :math:`\\max(|t|, f) = 0`."""
    x, t = np.asarray(value, float), np.asarray(truth, float)
    return relative_size(x - t, t, floor=floor)

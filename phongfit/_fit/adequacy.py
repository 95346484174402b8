r"""Model adequacy: does the fitted model explain the image down to the noise it assumed?

With the residual weighted by the assumed per-entry noise σ (given, or the quantisation
noise of an 8/16-bit target: one code's linear width / √12), a model that explains the
image leaves

.. math:: X = \sum_i \left(\frac{\text{model}_i - y_i}{\sigma_i}\right)^2 \sim \chi^2_{m-p}

(m fitted entries, p fitted parameters).  The fit is called inadequate when X is beyond
the upper 0.1 % point of that distribution (one-sided p < 10⁻³), decided with the
degrees of freedom — the tolerated excess shrinks as :math:`\sqrt{2/(m-p)}`, so a large
image is held to the noise closely and a small one is given the slack its sampling
error needs.  The p-value uses the Wilson–Hilferty cube-root normal approximation
:math:`z = \frac{(X/k)^{1/3} - (1 - 2/(9k))}{\sqrt{2/(9k)}}` (accurate to a few % in p
for k ≥ 10, far better than needed at p = 10⁻³).  ``residual_to_noise`` is
:math:`\sqrt{X/(m-p)}`: 1 for a model that fits to the noise.  Without an assumed noise
(a float image with σ not given, where σ is estimated from the same residual) there is
nothing to test: both are None.
"""

from __future__ import annotations

import math
from typing import NamedTuple

P_VALUE_LIMIT = 1e-3


class Adequacy(NamedTuple):
    adequate: bool | None
    residual_to_noise: float | None
    p_value: float | None
    statistic: float | None
    dof: int


EXACT_DOF = 30
"""Up to this many degrees of freedom :func:`chi2_sf` sums the closed form exactly."""


def chi2_sf(x: float, k: int) -> float:
    r"""P(χ²_k ≥ x): exact for k ≤ :data:`EXACT_DOF` (the closed forms
    :math:`e^{-x/2}\sum_{j<k/2}(x/2)^j/j!` for even k and
    :math:`\mathrm{erfc}\sqrt{x/2} + e^{-x/2}\sum_{j=1}^{(k-1)/2}(x/2)^{j-1/2}/\Gamma(j+\tfrac12)`
    for odd k), Wilson–Hilferty above (see the module docstring)."""
    if k <= 0:
        return float("nan")
    if x <= 0:
        return 1.0
    if k <= EXACT_DOF:
        h = x / 2.0
        if k % 2 == 0:
            terms = [j * math.log(h) - math.lgamma(j + 1) for j in range(k // 2)]
            return min(1.0, sum(math.exp(t - h) for t in terms))
        terms = [(j - 0.5) * math.log(h) - math.lgamma(j + 0.5) for j in range(1, (k + 1) // 2)]
        return min(1.0, math.erfc(math.sqrt(h)) + sum(math.exp(t - h) for t in terms))
    c = 2.0 / (9.0 * k)
    z = ((x / k) ** (1.0 / 3.0) - (1.0 - c)) / math.sqrt(c)
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def assess(rss: float, dof: int, noise_assumed: bool) -> Adequacy:
    """The χ² test of a fit's weighted residual sum of squares ``rss`` with ``dof``
    degrees of freedom (see the module docstring)."""
    if not noise_assumed or dof <= 0 or not math.isfinite(rss):
        return Adequacy(None, None, None, None, int(dof))
    p = chi2_sf(rss, dof)
    return Adequacy(bool(p >= P_VALUE_LIMIT), math.sqrt(max(rss, 0.0) / dof), p, float(rss),
                    int(dof))



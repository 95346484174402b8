r"""Gauss-Newton uncertainty of the fitted parameters, and the Cramér–Rao bound.

With the weighted residual :math:`r = W(\text{model} - y)` and :math:`F = J^TW^2J` over
the free parameters (physical units, :mod:`phongfit.fit.jacobian`):

.. math::

    \operatorname{Cov}(\hat x) \approx s^2 F^{-1}, \qquad
    \text{stderr}_j = s\sqrt{(F^{-1})_{jj}}, \qquad
    \rho_{jk} = \frac{(F^{-1})_{jk}}{\sqrt{(F^{-1})_{jj}(F^{-1})_{kk}}},

where :math:`s^2 = 1` when every entry's noise σ is known (``noise_sigma`` given, a
view's ``sigma``, or the quantisation noise of an 8/16-bit target: the weights are
then 1/σ), and :math:`s^2 = \mathrm{RSS}/(m - p)` otherwise (m fitted entries, p free
parameters; the weights are then relative).  The same formula at the *true* parameters
with the *true* σ is the Cramér–Rao lower bound for any unbiased estimator
(:func:`cramer_rao`): the fit is efficient when its RMS error matches it.

The condition number reported is that of the weighted Jacobian over the free
parameters with the shininess column per unit of log n (so it does not depend on the
scale of n): :math:`\kappa(J) = \sqrt{\lambda_{\max}/\lambda_{\min}}` of the scaled F.

Bounds: a coefficient at 0 (an active bound) gets the unconstrained Gauss-Newton
standard error — the curvature there — which is conservative for the one-sided
estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import params as P


@dataclass(frozen=True)
class Uncertainty:
    """``stderr`` (16,) NaN where not fitted; ``covariance`` and ``correlation`` over
    ``names`` (the free parameters, in NAMES order); ``condition_number`` of the scaled
    Jacobian; ``noise_sigma`` the RMS per-entry noise σ used (linear units); ``dof``
    m − p."""

    names: tuple[str, ...]
    stderr: np.ndarray
    covariance: np.ndarray
    correlation: np.ndarray
    condition_number: float
    noise_sigma: float
    dof: int


def _log_scale(x: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Column scales: 1 for colours, n for the shininess (its column per unit of log n)."""
    scale = np.ones(idx.size)
    scale[idx == P.SHININESS] = max(float(x[P.SHININESS]), 1e-12)
    return scale


def _inverse_and_condition(F: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, float]:
    """F⁻¹ (pseudo-inverse on a numerically null space) and κ of the scaled Jacobian,
    √(λmax/λmin) of diag(scale) F diag(scale)."""
    Fs = F * np.outer(scale, scale)
    d = np.sqrt(np.maximum(np.diag(Fs), 1e-300))
    lam, V = np.linalg.eigh(Fs / np.outer(d, d))
    ok = lam > lam[-1] * 1e-15
    inv = (V[:, ok] / lam[ok]) @ V[:, ok].T
    inv = inv * np.outer(scale / d, scale / d)  # F⁻¹ = S (S F S)⁻¹ S
    ev = np.linalg.eigvalsh(Fs)
    cond = float(np.sqrt(ev[-1] / ev[0])) if ev[0] > 0 else float("inf")
    return inv, cond


def condition_number(F: np.ndarray, free: np.ndarray, x: np.ndarray) -> float:
    """κ(J) over the free parameters, shininess per unit of log n (see the module docs)."""
    idx = np.flatnonzero(free)
    if idx.size == 0:
        return float("nan")
    return _inverse_and_condition(F[np.ix_(idx, idx)], _log_scale(x, idx))[1]


def gauss_newton(F: np.ndarray, free: np.ndarray, x: np.ndarray, *, rss: float,
                 entries: int, inv_w2: float, sigma_known: bool) -> Uncertainty:
    """The Gauss-Newton covariance at the solution x (see the module docstring)."""
    F = np.asarray(F, float)
    free = np.asarray(free, bool)
    idx = np.flatnonzero(free)
    p = idx.size
    dof = int(entries) - p
    if sigma_known:
        s2 = 1.0
        sigma = float(np.sqrt(inv_w2 / max(entries, 1)))
    else:
        s2 = float(rss) / dof if dof > 0 else float("nan")
        sigma = float(np.sqrt(s2 * inv_w2 / max(entries, 1)))
    stderr = np.full(P.NUM_PARAMS, np.nan)
    if p == 0:
        return Uncertainty((), stderr, np.zeros((0, 0)), np.zeros((0, 0)), float("nan"),
                           sigma, dof)
    inv, cond = _inverse_and_condition(F[np.ix_(idx, idx)], _log_scale(x, idx))
    cov = s2 * inv
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    stderr[idx] = se
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    corr = np.clip(np.nan_to_num(corr), -1.0, 1.0)
    np.fill_diagonal(corr, 1.0)
    return Uncertainty(tuple(P.NAMES[i] for i in idx), stderr, cov, corr, cond, sigma, dof)


def cramer_rao(views, material, noise_sigma: float, *, free=None, model: str | None = None,
               dtype="float64") -> dict[str, float]:
    """The Cramér–Rao bound on the standard deviation of each free parameter when the
    views' targets carry i.i.d. Gaussian noise of standard deviation ``noise_sigma``
    (linear units) around the render of ``material`` (the truth).

    ``views``: :class:`~phongfit.fit.objective.View` s (their targets only set the
    pixels used; the bound is evaluated at ``material``); ``free``: parameter names
    (default: every identifiable one).  Returns {name: bound}.
    """
    import jax.numpy as jnp

    from .identify import identify
    from .jacobian import information
    from .objective import build_problem

    problem, infos = build_problem(list(views), model=model, dtype=dtype)
    x = P.to_vector(material)
    info = information(problem, jnp.asarray(x))
    F = np.asarray(info.F) / float(noise_sigma) ** 2
    cand = None if free is None else P.mask_of(free)
    ident = identify(np.asarray(info.F), x, infos, candidates=cand,
                     max_specular=float(np.max(np.asarray(info.max_specular))))
    idx = np.flatnonzero(ident.free)
    cov = _inverse_and_condition(F[np.ix_(idx, idx)], _log_scale(x, idx))[0]
    return {P.NAMES[i]: float(np.sqrt(cov[k, k])) for k, i in enumerate(idx)}

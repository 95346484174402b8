r"""Gauss-Newton uncertainty of the fitted parameters, and the Cramér–Rao bound.

With the weighted residual :math:`r = W(\text{model} - y)` and :math:`F = J^TW^2J` over
the free parameters (physical units, :mod:`phongfit._fit.jacobian`):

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

Bounds.  The colour coefficients are ≥ 0, and an estimate with some of them at exactly 0
(an active bound A; the others I) lies on that face of the feasible set: its other
parameters are the fit with A held at 0, so their covariance is that fit's,
:math:`s^2(F_{II})^{-1}` (:func:`bounded_inverse`), not the unconstrained
:math:`s^2[F^{-1}]_{II}`, which spreads them along directions the bound forbids.  An
active coefficient j gets the standard error of releasing it alone (the others of A
held), :math:`s\sqrt{[(F_{I_jI_j})^{-1}]_{jj}}`, :math:`I_j = I \cup \{j\}`: the scale on
which the image would move it off 0.  With the unconstrained covariance, 200 Gaussian
fits of a red plastic sphere (ka = kd.g = kd.b = 0, ``experiments/error_bar_coverage.py``)
covered those coefficients 99-100 % with RMS z 0.22-0.30 (and 0.71 on kd.r); on the
face, 97-100 %, RMS z 0.44-0.63 (kd.r 1.08).  A truth *at* the bound is covered whenever
its estimate is 0 (most fits: 0.67-0.77 of them there), so its symmetric interval covers
more than 95 % whatever the standard error; ``FitResult`` does not report one-sided
limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._x64 import scoped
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
    """Column scales (…, p): 1 for colours, n for the shininess (its column per unit of
    log n), for x (…, 16)."""
    x = np.asarray(x, float)
    scale = np.ones((*x.shape[:-1], idx.size))
    scale[..., idx == P.SHININESS] = np.maximum(x[..., P.SHININESS], 1e-12)[..., None]
    return scale


def _inverse_and_condition(F: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """F⁻¹ (pseudo-inverse on a numerically null space) and κ of the scaled Jacobian,
    √(λmax/λmin) of diag(scale) F diag(scale); batched over leading axes of F (…, p, p)
    and scale (…, p)."""
    outer = scale[..., :, None] * scale[..., None, :]
    Fs = F * outer
    d = np.sqrt(np.maximum(np.diagonal(Fs, axis1=-2, axis2=-1), 1e-300))
    lam, V = np.linalg.eigh(Fs / (d[..., :, None] * d[..., None, :]))
    ok = lam > lam[..., -1:] * 1e-15
    inv = np.einsum("...ik,...k,...jk->...ij", V, np.where(ok, 1.0 / np.where(ok, lam, 1.0),
                                                            0.0), V)
    sd = scale / d
    with np.errstate(over="ignore", invalid="ignore"):  # a dead column: inf, reported None
        inv = inv * (sd[..., :, None] * sd[..., None, :])  # F⁻¹ = S (S F S)⁻¹ S
    ev = np.linalg.eigvalsh(Fs)
    with np.errstate(invalid="ignore", divide="ignore"):
        cond = np.where(ev[..., 0] > 0, np.sqrt(ev[..., -1] / ev[..., 0]), np.inf)
    return inv, cond


def bounded_inverse(F: np.ndarray, scale: np.ndarray, active: np.ndarray) -> np.ndarray:
    r"""F⁻¹ (p, p) for an estimate with the coefficients ``active`` (p,) at their bound 0
    (module docstring): over the others I, :math:`(F_{II})^{-1}`; for an active j, its
    row of :math:`(F_{I_j I_j})^{-1}` with :math:`I_j = I \cup \{j\}`; 0 between two
    active ones."""
    p = F.shape[0]
    out = np.zeros((p, p))
    inactive = np.flatnonzero(~active)
    if inactive.size:
        out[np.ix_(inactive, inactive)] = _inverse_and_condition(
            F[np.ix_(inactive, inactive)], scale[inactive])[0]
    for j in np.flatnonzero(active):
        use = np.append(inactive, j)
        row = _inverse_and_condition(F[np.ix_(use, use)], scale[use])[0][-1]
        out[j, use] = out[use, j] = row
    return out


def condition_number(F: np.ndarray, free: np.ndarray, x: np.ndarray) -> float:
    """κ(J) over the free parameters, shininess per unit of log n (see the module docs)."""
    idx = np.flatnonzero(free)
    if idx.size == 0:
        return float("nan")
    return float(_inverse_and_condition(F[np.ix_(idx, idx)], _log_scale(x, idx))[1])


def gauss_newton(F: np.ndarray, free: np.ndarray, x: np.ndarray, *, rss: float,
                 entries: int, inv_w2: float, sigma_known: bool,
                 at_least_known: bool = False) -> Uncertainty:
    """The Gauss-Newton covariance at the solution x (see the module docstring)."""
    return gauss_newton_batch(np.asarray(F, float)[None], free, np.asarray(x, float)[None],
                              rss=np.array([rss]), entries=np.array([entries]),
                              inv_w2=np.array([inv_w2]), sigma_known=sigma_known,
                              at_least_known=at_least_known)[0]


def gauss_newton_batch(F: np.ndarray, free: np.ndarray, x: np.ndarray, *, rss, entries,
                       inv_w2, sigma_known: bool, at_least_known: bool = False
                       ) -> list[Uncertainty]:
    r""":func:`gauss_newton` for a batch of fits with one free set: F (B, 16, 16),
    x (B, 16), rss, entries, inv_w2 (B,); the linear algebra batched.

    ``at_least_known`` (weights from a *floor* on the noise, the quantisation width of
    an 8/16-bit target, σ not given): :math:`s^2 = \max(1, \mathrm{RSS}/(m-p))`, the
    larger of the quantisation noise and the noise the residual shows (compression,
    sensor noise, a model that does not fit all pixels), so the errors are not
    understated."""
    free = np.asarray(free, bool)
    idx = np.flatnonzero(free)
    p = idx.size
    rss, entries, inv_w2 = (np.asarray(a, float) for a in (rss, entries, inv_w2))
    dof = entries.astype(int) - p
    estimated = np.where(dof > 0, rss / np.where(dof > 0, dof, 1), np.nan)
    if sigma_known and at_least_known:
        s2 = np.where(np.isfinite(estimated), np.maximum(estimated, 1.0), 1.0)
    elif sigma_known:
        s2 = np.ones_like(rss)
    else:
        s2 = estimated
    sigma = np.sqrt(s2 * inv_w2 / np.maximum(entries, 1))
    B = F.shape[0]
    if p == 0:
        return [Uncertainty((), np.full(P.NUM_PARAMS, np.nan), np.zeros((0, 0)),
                            np.zeros((0, 0)), float("nan"), float(sigma[b]), int(dof[b]))
                for b in range(B)]
    Ff = F[:, idx[:, None], idx[None, :]]
    scale = _log_scale(x, idx)
    inv, cond = _inverse_and_condition(Ff, scale)
    # an active bound (a colour coefficient at exactly 0): the covariance on that face
    active = (np.asarray(x, float)[:, idx] <= 0.0) & (idx != P.SHININESS)[None, :]
    for b in np.flatnonzero(active.any(axis=1)):
        inv[b] = bounded_inverse(Ff[b], scale[b], active[b])
    cov = s2[:, None, None] * inv
    se = np.sqrt(np.maximum(np.diagonal(cov, axis1=1, axis2=2), 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / (se[:, :, None] * se[:, None, :])
    corr = np.clip(np.nan_to_num(corr), -1.0, 1.0)
    corr[:, np.arange(p), np.arange(p)] = 1.0
    names = tuple(P.NAMES[i] for i in idx)
    out = []
    for b in range(B):
        stderr = np.full(P.NUM_PARAMS, np.nan)
        stderr[idx] = se[b]
        out.append(Uncertainty(names, stderr, cov[b], corr[b], float(cond[b]), float(sigma[b]),
                               int(dof[b])))
    return out


@scoped
def cramer_rao(views, material, noise_sigma: float, *, free=None, model: str | None = None,
               dtype="float64") -> dict[str, float]:
    """The Cramér–Rao bound on the standard deviation of each free parameter when the
    views' targets carry i.i.d. Gaussian noise of standard deviation ``noise_sigma``
    (linear units) around the render of ``material`` (the truth).

    ``views``: :class:`~phongfit._fit.objective.View` s (their targets only set the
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


CORRELATION_LAG = 4  # pixels: JPEG's 8×8 blocks and 2×2 chroma subsampling


def correlation_area(residual: np.ndarray, pixels: np.ndarray, width: int, height: int,
                     lag: int = CORRELATION_LAG) -> float:
    r"""The variance inflation of spatially correlated residuals, :math:`A = \sum_{\delta}
    \rho(\delta)` over the lags :math:`|\delta_x|, |\delta_y| \le` ``lag`` (at least 1).

    Standard errors from :math:`s^2 F^{-1}` assume independent entries.  When the residual
    is correlated over a few pixels (JPEG blocks, demosaicing, a model error that varies
    smoothly) and the Jacobian varies slowly on that scale,
    :math:`J^TCJ \approx A\,\sigma^2 J^TJ`, so the covariance is :math:`A\,s^2F^{-1}`.
    ``residual`` (c, P) over the fitted pixels ``pixels`` (flat indices) of a
    ``width`` × ``height`` image; entries with weight 0 are passed as NaN."""
    return float(correlation_areas(np.asarray(residual, float)[None], [pixels], width,
                                   height, lag)[0])


def _fast_length(n: int) -> int:
    """The smallest 2^a·3^b·5^c ≥ n (a fast FFT length)."""
    best = 1 << max(n - 1, 0).bit_length()
    p5 = 1
    while p5 < best:
        p3 = p5
        while p3 < best:
            p2 = p3
            while p2 < n:
                p2 *= 2
            best = min(best, p2)
            p3 *= 3
        p5 *= 5
    return best


def correlation_areas(residuals: np.ndarray, pixels, width: int, height: int,
                      lag: int = CORRELATION_LAG) -> np.ndarray:
    r""":func:`correlation_area` of B residuals of one image size: ``residuals`` (B, c, P),
    ``pixels`` one index array (P,) per item.

    Per channel the residual is centred and scaled to unit variance on its fitted pixels
    (g, 0 elsewhere; m the indicator of the fitted pixels), and
    :math:`\rho(\delta) = \sum_c\sum_p g_c(p)\,g_c(p+\delta)
    / \sum_c\sum_p m_c(p)\,m_c(p+\delta)`
    (the mean product over the pairs of fitted pixels at that lag).  Both sums are
    autocorrelations, computed for every lag at once by FFT (zero-padded by ``lag``, so
    no lag wraps around): O(N log N) per image instead of O(N) per lag."""
    r = np.asarray(residuals, float)
    B, c = r.shape[:2]
    out = np.ones(B)
    lags = np.arange(-lag, lag + 1)
    shape = (_fast_length(height + lag), _fast_length(width + lag))
    for lo in range(0, B, 8):  # a few items at a time: bounded memory for large images
        hi = min(B, lo + 8)
        grid = np.full((hi - lo, c, height, width), np.nan)
        flat = grid.reshape(hi - lo, c, -1)
        for b in range(lo, hi):
            flat[b - lo][:, pixels[b]] = r[b]
        with np.errstate(invalid="ignore", divide="ignore"):
            grid -= np.nanmean(grid, axis=(2, 3), keepdims=True)
            var = np.nanmean(grid ** 2, axis=(2, 3))
        ok = var > 0  # (b, c): the channels that vary
        mask = np.isfinite(grid) & ok[..., None, None]
        g = np.where(mask, grid / np.sqrt(np.where(ok, var, 1.0))[..., None, None], 0.0)

        def autocorrelation(a):
            f = np.fft.rfft2(a, s=shape)
            full = np.fft.irfft2(f.real ** 2 + f.imag ** 2, s=shape).sum(axis=1)
            return full[:, lags[:, None] % shape[0], lags[None, :] % shape[1]]

        num = autocorrelation(g)
        count = np.rint(autocorrelation(mask.astype(float)))
        rho = np.where(count > 0, num / np.maximum(count, 1.0), 0.0)
        out[lo:hi] = np.where(ok.any(axis=1), np.maximum(1.0, rho.sum(axis=(1, 2))), 1.0)
    return out

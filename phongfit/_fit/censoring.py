r"""Clipped entries as censored measurements: the likelihood of an 8-bit code 0 or 255.

A quantised target's code 0 says only that the value before quantisation was below the
code's upper edge c (the noise clipped at 0, then rounded): :math:`y^* < c`, with
:math:`c = \operatorname{dec}(q/2)` (q one code).  Left out of the fit, as the
saturated entries were, they bias it wherever the noise reaches 0: the entries kept near
a black channel are those whose noise happened to be positive.  On a red plastic sphere
(ka = 0, kd.g = kd.b = 0) written as 8-bit PNGs with noise 0.004, ka.g came out
+0.011 (2.5 standard errors) high and n 3 high, and the 95 % intervals covered ka.g
11 % and n 2.5 % of 200 fits; ruby's dark green and blue 80-88 %.  The top code is the
mirror image, :math:`y^* > c'` with :math:`c' = \operatorname{dec}(1 - q/2)`
(:func:`white_edge`): left out, the kept entries near white are those whose noise
happened to be negative (jade, whose green diffuse is 0.89, at noise 0.03: ks.g covered
77 % and kd.g 84 % of 100 8-bit fits, RMS z 1.14; censored 96-97 %, RMS z 1.00).

Their likelihood is the censored (Tobit) one: with :math:`y^* \sim N(\mu_i, \sigma_i^2)`
(:math:`\mu_i` the render, :math:`\sigma_i` the noise before quantisation) and
:math:`a_i = (c - \mu_i)/\sigma_i`,

.. math:: \ell_i = \log\Phi(a_i), \qquad
          \frac{\partial\ell_i}{\partial\mu_i} = -\frac{\lambda_i}{\sigma_i}, \qquad
          -\frac{\partial^2\ell_i}{\partial\mu_i^2} = \frac{\lambda_i(\lambda_i + a_i)}
          {\sigma_i^2}, \qquad \lambda_i = \frac{\varphi(a_i)}{\Phi(a_i)}.

Its maximum is found by Newton steps (:func:`working_views`), each a weighted
least-squares fit in which a censored entry is the *working response*
:math:`z_i = \mu_i - \sigma_i/(\lambda_i + a_i)` with noise
:math:`\sigma_i/\sqrt{\lambda_i(\lambda_i + a_i)}` (the other entries as they are): the
least-squares gradient there, :math:`(z_i - \mu_i)\lambda_i(\lambda_i + a_i)/\sigma_i^2 =
-\lambda_i/\sigma_i`, is the censored score, so the fixed point is the censored
likelihood's maximum, and the last fit's information (Gauss-Newton, with
:math:`\lambda(\lambda + a)/\sigma^2` at the censored entries) is its observed
information: the standard errors are the censored likelihood's.  An entry far below the
edge (:math:`a \gg 0`) carries almost no information (its weight → 0); one far above
(:math:`a \ll 0`, a code 0 where the model is bright) pulls like a measurement at c.
A top-code entry is the same with μ, c replaced by −μ, −c' (its working response
:math:`\mu + \sigma/(\lambda + a)`, :math:`a = (\mu - c')/\sigma`).

It applies to quantised lossless targets whose noise beyond quantisation is known (given,
or estimated from the residual: ``noise_excess_sigma``), and only where the fitted
object has code-0 entries; a JPEG's dark codes are simulated by its bias correction
(:mod:`phongfit._fit.lossy`) instead.  A float target clipped at 0 (exact 0s and nothing
below: :func:`clipped_at_zero`) is censored alike at c = 0, and one clipped at 1
(:func:`clipped_at_one`) at c' = 1, with its σ given or its residual's (above
:data:`FLOAT_NOISE_FLOOR`): fitted as values, the exact 0s and 1s of a noisy red plastic
sphere (σ = 0.01) clipped to [0, 1] put ka.g 2.9 standard errors high and ks.r 5.7 low
(2 % and 0 % of 200 intervals covered them; censored 94-100 %, as unclipped).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .objective import FLOAT_SATURATION_TOL, View, clipped_at_white, with_alpha

MAX_ITERATIONS = 12
"""The most Newton steps (each one weighted least-squares fit)."""

STEP_TOL = 0.01
"""Converged when no free parameter moves by more than this many standard errors (and an
estimated noise level by :data:`NOISE_TOL` of itself)."""

NOISE_TOL = 3e-3

EDGE_SIGMAS = 3.0
"""Entries whose model value is less than this many σ above the code-0 edge are left out
of the residual's statistics (noise level, correlation area) with the censored ones:
their noise is truncated by the edge (only those that landed above it are measurements),
so their residuals have a positive mean (counted, the correlation area of a red plastic
sphere's fit came out 3-5)."""

MAX_WEIGHT_RATIO = 1e6
"""A censored entry's working noise is at most this many times its noise (an entry far
below the code's edge: its information → 0)."""


FLOAT_NOISE_FLOOR = 1e-5
"""A float target's exact 0s are censored only where its residual's noise is above this
(linear units): a noise-free render's exact 0s are true values (its residual is float
rounding, ~1e-8), a clipped noisy image's are bounds."""


def code_edge(view: View) -> float:
    """c: the linear value below which the target's codes round to 0 (half a code); 0 for
    a float target (clipped at 0)."""
    if view.quantization_step is None:
        return 0.0
    half = 0.5 * float(view.quantization_step)
    if view.encoding == "srgb":
        from ..io import srgb_decode  # when needed: phongfit.io loads OpenImageIO

        return float(srgb_decode(half))
    return half


def white_edge(view: View) -> float:
    """c': the linear value above which the target's codes are taken as saturated: half a
    code below the top code, or below the lowest of its ``white_margin`` (a JPEG's clipped
    highlight, :func:`phongfit._fit.lossy.white_margin`); 1 for a float target (clipped at
    1)."""
    if view.quantization_step is None:
        return 1.0
    edge = 1.0 - (int(view.white_margin) + 0.5) * float(view.quantization_step)
    if view.encoding == "srgb":
        from ..io import srgb_decode

        return float(srgb_decode(edge))
    return edge


def _object_entries(view: View, inside: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(H, W, 3) bool: the RGB entries ``at`` of the object's pixels (``inside``, and the
    view's mask when it has one)."""
    use = inside if view.mask is None else inside & np.asarray(view.mask, bool)
    return use[..., None] & at


def censored_entries(view: View, inside: np.ndarray) -> np.ndarray:
    """(H, W, 3) bool: the RGB entries at code 0 (a float's exact 0, when the view is
    clipped there: :func:`clipped_at_zero`) of the object's pixels."""
    target = np.asarray(view.target, float)[..., :3]
    if view.quantization_step is None and not clipped_at_zero(view):
        return np.zeros(target.shape, bool)
    return _object_entries(view, inside, target <= 0.0)


def censored_white_entries(view: View, inside: np.ndarray) -> np.ndarray:
    """(H, W, 3) bool: the RGB entries at the top code (a float's 1, when the view is
    clipped there: :func:`clipped_at_one`) of the object's pixels."""
    target = np.asarray(view.target, float)[..., :3]
    if view.quantization_step is not None:
        return _object_entries(view, inside, target > white_edge(view))
    if not clipped_at_one(view):
        return np.zeros(target.shape, bool)
    return _object_entries(view, inside, target >= 1.0 - FLOAT_SATURATION_TOL)


def tobit_terms(mu: np.ndarray, sigma: np.ndarray, edge: float
                ) -> tuple[np.ndarray, np.ndarray]:
    r"""(working response z, working noise) of censored entries with model values ``mu``,
    noise ``sigma`` and code edge c (module docstring): :math:`z = \mu - \sigma/(\lambda
    + a)` and :math:`\sigma/\sqrt{\lambda(\lambda + a)}`, λ by ``log_ndtr`` (finite for
    every a), the working noise capped at :data:`MAX_WEIGHT_RATIO` σ."""
    from scipy.special import log_ndtr

    a = np.asarray((edge - mu) / sigma, float)
    with np.errstate(over="ignore", invalid="ignore"):  # a ≪ 0 is replaced below
        lam = np.exp(-0.5 * a * a - 0.5 * np.log(2.0 * np.pi) - log_ndtr(a))  # φ(a)/Φ(a)
    gap = lam + a  # > 0 for every a; far above the edge it cancels: from Φ's expansion,
    # λ = |a|/(1 - u), λ + a = |a| u/(1 - u), u = a⁻² - 3a⁻⁴ + 15a⁻⁶ - 105a⁻⁸ (a < -10)
    far = a < -10.0
    if np.any(far):
        s = 1.0 / np.square(a[far])
        u = s * (1.0 - s * (3.0 - s * (15.0 - 105.0 * s)))
        lam[far] = -a[far] / (1.0 - u)
        gap[far] = -a[far] * u / (1.0 - u)
    gap = np.maximum(gap, np.finfo(float).tiny)
    info = np.minimum(lam * gap, 1.0)  # in units of 1/σ²: 1 - the truncated variance
    z = mu - sigma / np.maximum(gap, 1.0 / MAX_WEIGHT_RATIO)
    noise = sigma / np.sqrt(np.maximum(info, MAX_WEIGHT_RATIO ** -2))
    return z, noise


def working_views(views: Sequence[View], x: np.ndarray, tau: float | None,
                  model: str | None) -> tuple[list[View], int]:
    r"""The views of one Newton step (module docstring) at x, and how many entries are
    censored.  ``views`` are the fit's quantised lossless views with their σ (given, or
    the noise refit's :math:`\sqrt{\sigma_q^2 + \tau_0^2}`), their targets as read;
    ``tau`` the colours' noise before quantisation, estimated (their σ become
    :math:`\sqrt{\sigma_q^2 + \tau^2}`), or None when the views' σ are given (and are
    that noise).  A censored entry becomes its working response with its working noise;
    ``View.censored`` marks those and the entries within :data:`EDGE_SIGMAS` σ above the
    edge (left out of the residual's statistics); other views are returned as they
    are."""
    out, count = [], 0
    for v in views:
        if v.lossy is not None or v.sigma is None or (
                v.quantization_step is None and not (clipped_at_zero(v) or clipped_at_one(v))):
            out.append(v)
            continue
        target = np.array(with_alpha(np.asarray(v.target, float)))  # written below
        sigma = full_sigma(v, target.shape)
        if tau is not None:  # as the noise refit makes them (engine._residual_noise_views)
            sq = v.quantisation_sigma()
            sigma[..., :3] = np.sqrt(sq[..., :3] ** 2 + float(tau) ** 2)
            before = np.full(target.shape[:2] + (3,), float(tau))
        else:
            before = sigma[..., :3]
        mu, inside = v.rendered(x, model)
        low, high = censored_entries(v, inside), censored_white_entries(v, inside)
        count += int(low.sum() + high.sum())
        edge, top = code_edge(v), white_edge(v)
        z, s_w = tobit_terms(mu, before, edge)
        # above the top edge: the mirror image (y* > c' is −y* < −c')
        z_hi, s_hi = tobit_terms(-mu, before, -top)
        target[..., :3] = np.where(low, z, np.where(high, -z_hi, target[..., :3]))
        sigma[..., :3] = np.where(low, s_w, np.where(high, s_hi, sigma[..., :3]))
        near = inside[..., None] & ((mu < edge + EDGE_SIGMAS * before)
                                    | (mu > top - EDGE_SIGMAS * before))
        channels = np.asarray(v.target).shape[2]  # (an RGB target stays RGB: no alpha)
        out.append(dataclasses.replace(v, target=target[..., :channels], sigma=sigma,
                                       censored=low | high | near))
    return out, count


def has_clipped_codes(views: Sequence[View]) -> bool:
    """Whether a quantised lossless view with a σ has RGB entries at code 0 or at the top
    code (anywhere: the object's are counted by :func:`working_views`)."""
    def clipped(v):
        rgb = np.asarray(v.target, float)[..., :3]
        return bool(np.any(rgb <= 0.0) or np.any(rgb > white_edge(v)))

    return any(v.quantization_step is not None and v.lossy is None and v.sigma is not None
               and clipped(v) for v in views)


def clipped_at_zero(view: View) -> bool:
    """Whether a float (unquantised, lossless) view was clipped at 0: its colours have
    exact 0s and nothing below 0 (noise on a dark value would go below 0 unclipped)."""
    if view.quantization_step is not None or view.lossy is not None:
        return False
    rgb = np.asarray(view.target, float)[..., :3]
    return bool(rgb.size) and float(np.min(rgb)) == 0.0


def clipped_at_one(view: View) -> bool:
    """Whether a float lossless view was clipped at 1: its colours reach 1 exactly (or its
    scene clamps) and nothing exceeds 1."""
    if view.quantization_step is not None or view.lossy is not None:
        return False
    rgb = np.asarray(view.target, float)[..., :3]
    if not rgb.size or float(np.max(rgb)) > 1.0:
        return False
    return bool(view.scene.clamp) or clipped_at_white(rgb)


def moved(x_new: np.ndarray, x_old: np.ndarray, stderr: np.ndarray, free: np.ndarray) -> float:
    """The largest step of a free parameter, in its standard errors."""
    d = np.abs(np.asarray(x_new, float) - np.asarray(x_old, float))
    se = np.where(np.isfinite(stderr) & (stderr > 0), stderr, np.inf)
    return float(np.max(np.where(free, d / se, 0.0), initial=0.0))


def full_sigma(view: View, shape) -> np.ndarray:
    """The view's given σ as an (H, W, 4) array."""
    s = np.asarray(view.sigma, float)
    if s.ndim == 2:
        s = s[..., None]
    return np.broadcast_to(s, shape).copy()


# --------------------------------------------------------------------------- alpha

ALPHA_STEP_TOL = 1e-9
"""The alpha's censored likelihood is maximised to this (relative, on μ and log τ)."""


def alpha_at_top(alpha: np.ndarray, step: float | None) -> np.ndarray:
    """Which alpha entries (1-D) are at the clip: the top code, or a float's 1 (or above:
    not a clip, which :func:`clipped_alpha` tells apart)."""
    a = np.asarray(alpha, float)
    if step is None:
        return a >= 1.0
    return np.rint(a / float(step)) >= np.rint(1.0 / float(step))


def clipped_alpha(alpha: np.ndarray, step: float | None) -> bool:
    r"""Whether the fitted pixels' alpha ``alpha`` (1-D) is a noisy value clipped at 1:
    some entries at the top (the top code; a float's exact 1 with nothing above) and
    some below.  An alpha that is 1 everywhere is a true 1 (kd.a = 1 exactly), and one
    that never reaches 1 is not clipped."""
    a = np.asarray(alpha, float)
    if a.size < 2:
        return False
    top = alpha_at_top(a, step)
    if step is None:
        below = a[~top]
        return bool(top.any() and not np.any(a > 1.0) and below.size
                    and np.ptp(below) > FLOAT_NOISE_FLOOR)
    return bool(top.any() and not top.all())


def _log_mass(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """log(Φ(hi) − Φ(lo)) for lo < hi, stable in both tails (by symmetry where lo > 0)."""
    from scipy.special import log_ndtr

    upper = lo > 0.0  # both in the upper tail: Φ(−lo) − Φ(−hi)
    a, b = np.where(upper, -hi, lo), np.where(upper, -lo, hi)
    lb, la = log_ndtr(b), log_ndtr(a)
    with np.errstate(divide="ignore"):
        return lb + np.log1p(-np.exp(np.minimum(la - lb, 0.0)))


def alpha_log_likelihood(mu: float, tau: float, alpha: np.ndarray,
                         step: float | None) -> float:
    r"""The log-likelihood of a constant alpha μ with noise τ before the clip at 1 (and,
    for codes, before rounding to ``step``) of the entries ``alpha`` (1-D).

    Codes (the exact grouped likelihood: code k holds the values in
    :math:`[(k - ½)q, (k + ½)q)`, the top code K everything above :math:`(K - ½)q`, code 0
    everything below q/2): :math:`\sum_i \log[\Phi((u_i - \mu)/\tau) - \Phi((l_i -
    \mu)/\tau)]`.  Floats: :math:`\sum_{a_i < 1} \log\varphi((a_i - \mu)/\tau) - \log\tau
    + n_1\log\Phi((\mu - 1)/\tau)` (the entries at exactly 1 censored)."""
    from scipy.special import log_ndtr

    a = np.asarray(alpha, float)
    if step is None:
        top = alpha_at_top(a, None)
        r = (a[~top] - mu) / tau
        return float(np.sum(-0.5 * r * r - np.log(tau) - 0.5 * np.log(2.0 * np.pi))
                     + np.sum(top) * log_ndtr((mu - 1.0) / tau))
    q = float(step)
    codes, counts = np.unique(np.rint(a / q).astype(np.int64), return_counts=True)
    top = int(np.rint(1.0 / q))
    lo = np.where(codes <= 0, -np.inf, (codes - 0.5) * q)
    hi = np.where(codes >= top, np.inf, (codes + 0.5) * q)
    return float(np.sum(counts * _log_mass((lo - mu) / tau, (hi - mu) / tau)))


class AlphaFit(NamedTuple):
    """The censored fit of kd.a (:func:`fit_censored_alpha`)."""

    value: float  # μ̂
    noise_sigma: float  # τ̂ (or the given τ)
    stderr: float  # se(μ̂)
    converged: bool


def fit_censored_alpha(alpha: np.ndarray, step: float | None,
                       tau: float | None = None) -> AlphaFit:
    r"""The maximum of :func:`alpha_log_likelihood` over μ and log τ (τ
    held when given), the standard error from the observed information (the inverse of
    the negative Hessian, by central differences).  The fit's model of alpha is the
    constant kd.a over every fitted pixel, so this is the censored fit of kd.a, apart from
    the colours (no other parameter enters alpha)."""
    from scipy.optimize import minimize

    a = np.asarray(alpha, float)
    floor = 0.0 if step is None else float(step) / np.sqrt(12.0)
    spread = max(float(np.std(a)), floor, FLOAT_NOISE_FLOOR)
    start = np.array([float(np.mean(a)) + 0.5 * spread, np.log(2.0 * spread)])
    if tau is not None:
        start = start[:1]

    def nll(p):
        t = float(np.exp(p[1])) if tau is None else float(tau)
        v = -alpha_log_likelihood(float(p[0]), t, a, step)
        return v if np.isfinite(v) else 1e300

    scale = np.array([spread, 1.0])[:start.size]
    found = minimize(lambda s: nll(start + s * scale), np.zeros(start.size),
                     method="Nelder-Mead",
                     options={"xatol": ALPHA_STEP_TOL, "fatol": 1e-12, "maxiter": 4000})
    best = start + found.x * scale
    h = 1e-3 * scale
    k = best.size
    H = np.empty((k, k))
    for i in range(k):
        for j in range(k):
            ei, ej = np.eye(k)[i] * h[i], np.eye(k)[j] * h[j]
            H[i, j] = (nll(best + ei + ej) - nll(best + ei - ej) - nll(best - ei + ej)
                       + nll(best - ei - ej)) / (4.0 * h[i] * h[j])
    cov = np.linalg.pinv(H)
    t_hat = float(np.exp(best[1])) if tau is None else float(tau)
    return AlphaFit(float(best[0]), t_hat, float(np.sqrt(max(cov[0, 0], 0.0))),
                    bool(found.success))

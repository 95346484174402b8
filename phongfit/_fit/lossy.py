r"""Lossy targets (JPEG): the codec's bias, estimated by re-encoding, and honest error bars.

Why a lossy target needs more than a residual
---------------------------------------------
A JPEG stores the image after a colour transform to YCbCr, chroma subsampling (4:2:0
averages each 2 × 2 block of Cb/Cr, so the black background bleeds into the silhouette),
an 8 × 8 block DCT whose coefficients are divided by a quantisation table and rounded,
and the round trip back to RGB.  The decoded target is therefore

.. math:: y = C(\text{render}(x) + \varepsilon),

where the codec :math:`C` is *deterministic* given its settings (the quantisation tables
and the subsampling, both stored in the file).  Its error is not noise: it has a mean
that depends on the image, so the least-squares estimate :math:`\hat x` is biased, and a
standard error computed from the residual (however inflated for its spatial correlation)
describes its scatter, not its offset.  On a 32 × 32 jade sphere at quality 95 the bias of
kd is 3-6 standard errors (``experiments/error_bar_coverage.py``: 0-1.4 % coverage).

The estimate used here: a parametric bootstrap through the file's own codec
---------------------------------------------------------------------------
Because :math:`C` is known, the fit can be *repeated on simulated images*:

1. render the scene at a material x on its background (the scene's own background when
   the target's agrees with it, else the target's: :func:`background`);
2. add Gaussian noise of standard deviation :math:`\tau` per linear entry (the noise the
   image carried before compression, everywhere, clipped as codes are), encode with the
   **same quantisation tables and chroma subsampling as the file** (read with Pillow, a
   dependency of matplotlib: exact, also for an encoder with custom tables; it gives the
   same codes as OpenImageIO's writer, ``tests/test_lossy.py``), decode, and fit the
   replicate as the target was fitted (same settings, started at x).

With :math:`m(x) = E[\text{fit of a replicate at } x] = x + b(x)` (b the bias), the
corrected estimate solves :math:`m(\tilde x) = \hat x`.  The one-step bootstrap
correction :math:`\tilde x = \hat x - b(\hat x)` is not enough: the bias changes with x
(measured on the jade sphere: the shininess's bias at :math:`\hat x` is a third of that
at the truth), so the solve takes secant steps :math:`u_{k+1} = u_k - (m(u_k) -
\hat u)/s` per coordinate, in the coordinates the solvers search (:math:`u` = x with
:math:`\log n` for n):

1. :math:`u_1 = \hat u - (\bar m(\hat u) - \hat u)` from 8 replicates at
   :math:`\hat u` (slope 1; their spread sets the design's step below);
2. the noise levels :math:`\tau_i` from 16 (or 24) replicates at :math:`u_1` at two
   (or three) trial levels (:func:`_noise_levels`, below);
3. the Jacobian :math:`J = \partial m/\partial u` from N antithetic pairs at
   :math:`u_1 \pm D_i\circ\Delta` (:func:`design_jacobian`; :func:`_design_centre` raises
   a colour whose minus side would be negative; D the orthogonal sign columns
   of a Hadamard matrix, N the smallest power of 2 above the number of fitted
   coordinates, :math:`2\Delta` = :data:`PROBE_SPREADS` replicate spreads).  The
   points must be that far apart: the codec re-rounds its DCT coefficients for a
   slightly different material, so paired replicates (the same noise at both points)
   differ almost as much as unpaired ones, and a secant over the bias step alone
   (a fraction of a spread) leaves the slope unresolved.  Orthogonal columns make every
   other coordinate's effect cancel exactly: moving all coordinates one way at once
   measures :math:`(J d)_j/d_j`, which for the shininess (correlated with the specular
   colour) came out anywhere in 0.3-1.6 from fit to fit;
4. :math:`u_2 = u_1 - (\bar m(u_1) - \hat u)/J_{jj}`, K replicates there, and
   :math:`u_3 = u_2 - (\bar m(u_2) - \hat u)/s` with the *effective* slopes
   :math:`s_j = (J c_j)_j`, :math:`c_j = \Sigma_{\cdot j}/\Sigma_{jj}` (Σ the K
   replicates' covariance: the direction in which the noise moves the fit,
   :func:`effective_slopes`).  To first order :math:`\tilde u - u = J^{-1}(\hat u -
   m(u))`; :math:`\hat J^{-1}` itself would amplify the noise of :math:`\hat J`, the
   scalar :math:`s_j` averages it;
5. :math:`\tilde u = u_3 - (\bar m(u_3) - \hat u)/s`, :math:`\bar m(u_3)` as
   :math:`\bar m(u_2)` plus the mean change of 8 of its replicates refitted at
   :math:`u_3` (the same noise at two close points: the change is far less noisy than a
   fresh mean).  The bias is large (the shininess's and kd.b's about 5 spreads on the
   jade sphere) and not linear in x, so this step removes what the previous one left
   (the shininess's mean z over 46 fits: +0.1 → −0.1).

The standard error is that of :math:`\tilde u = m^{-1}(\hat u)`:

.. math::

    \operatorname{se}(\tilde u_j) = \frac{t_{\nu_j}}{z}\sqrt{\frac{s^{*2}_j}{s_j^2}
    \Bigl(1 + \frac1K\Bigr) + (\tilde u_j - u_{3,j})^2},

:math:`s^*_j` the standard deviation of the K replicate fits at :math:`u_2`
(the scatter of the estimator *through the codec*: noise that the DCT quantisation
removes or spreads is accounted for exactly), 1/K the noise of their mean, and the last
secant step :math:`\tilde u - u_3` (the fixed point is known to about that step).  The
standard error is itself an estimate, and an uncertain one: from K replicates, through a
slope estimated from the design, at an estimated noise level, plus a one-draw last step.
:math:`t_{\nu}/z` (:func:`student_factor`) with the Welch–Satterthwaite degrees of
freedom of all four (:func:`effective_dof`, :func:`slope_variance`,
:func:`noise_exponent`) makes up for that: an interval whose width is random covers
less than one of its mean width (on the jade sphere at quality 85 the standard errors of
the blue and green colours varied by 25-45 % from fit to fit, and ν came out 5-15
there, 15-25 for the well-pinned parameters).  For n,
:math:`\operatorname{se}(n) = \tilde n\,\operatorname{se}(\log n)`.  A coefficient is
kept at its bound (≥ 0).

The noise level τ
-----------------
τ, the noise the image carried before compression, sets both the replicates' scatter and
(to second order) the bias.  It is not the residual's level: the plain residual
y − render(x̂) is dominated by the codec's own, deterministic error, which does not
change with τ (on the 32 × 32 jade sphere at quality 85 its mean over replicates at the
truth was 1.18·10⁻³ for every τ from 0.001 to 0.016, scatter ±5·10⁻⁵).  Estimating τ
from it (as this module did) gave τ̂ anywhere in 0.0012-0.033 for a truth of 0.004
(median 0.002; 40 fits): a fit with a low τ̂ got short error bars (RMS z 1.4-2.3 on the
lower half), one with a high τ̂ a wrong correction (the blue colours' corrected errors
scattered 3-4× their uncorrected ones).  The statistic used instead is the **codec
residual** y − C(render(x̂)) (:func:`codec_residual`): the codec's image of the fit has
the same deterministic error, so what remains is what the noise did through the codec
(5.2, 7.5, 9.7, 13.5, 16.8·10⁻⁴ there for τ = 0.001 … 0.016, about linear in log τ).
It is calibrated against log τ by replicates at :math:`u_1` at two trial levels a factor
4 apart (a third at the estimate when that falls outside them), and the target's value is
interpolated (:func:`log_noise_level`, with its standard error from the replicates'
scatter and the calibration's own noise): τ̂ then had median 0.0039 and a log-scatter of
0.34 (reported 0.31) on those fits.  The replicates get *different* noise levels,
:math:`\log\tau_i` at stratified normal quantiles of that distribution
(:func:`stratified_noise_levels`), so that their spread includes how far the bias moves
with the uncertain τ.

Cost: 1 + 8 + 16 (+ 8 for a third noise level) + 2N + 8 + K refits (K =
:data:`REPLICATES`; N = 16 for 8-15 fitted coordinates: 89 or 97 for the 11 of a jade
sphere) of the target's size, each started at its
point (a few tenths of a second on a 32 × 32 target).  The replicates' noise is seeded
by ``seed`` and the target's pixels (:func:`_seed_of`): the same file gives the same
result, two noise realisations independent replicates.
``FitResult.extra["lossy"]`` records the codec, the method, the uncorrected estimate and
standard errors, the bias, the slopes (the effective ones), the replicates' spread, the
last secant step, the degrees of freedom and noise exponents of the standard errors (the
(16,) parameter vectors, per field in FIT.json), and the noise level (τ̂, its log standard
error, the RMS of the τ_i).

Known limits
------------
Measured (``experiments/error_bar_coverage.py``: noise 0.004 before the codec, σ not
given; fresh seeds 1000-…, not used while developing): jade 32 × 32 at quality 95, 200
fits, 93.0-99.0 % per parameter (the shininess 99.0 % and ks.g 98.5 %, RMS z 0.81 for
both: slightly wide); 80 fits each: jade at quality 85 91.2-96.2 %, gold at quality 85
91.2-98.8 %, copper 40 × 40 at quality 85 93.8-100 % (ka.g: wide), jade at quality 75
91.2-100 % (kd.r and ks.r: wide), copper 32 × 32 at quality 95 88.8-98.8 % (ks.r 71 of
80, the one parameter below 90 %; RMS z 0.98).  On the
seeds developed on (0-39, 40 fits) jade at quality 85 gave 82.5-97.5 % (ka.b 85 %,
ks.b 82.5 %, kd.b 87.5 %): four of the same targets missed in several blue and green
colours at once.  Checked afterwards on two cases chosen after the change (40 fits each,
``--kinds jpeg --jpeg-seeds 40``): pearl 36 × 36 at quality 90, seeds 7000-7039, too wide
(six parameters 100 %, RMS z 0.73; the shininess 90 % with mean z +0.64); silver
32 × 32 at quality 80, seeds 8000-8039, too short (ks.r, ks.g, ks.b 80, 82.5, 80 %,
kd.r 87.5 %, RMS z 1.30; its median correlation area 1.00, against 12.1 on pearl).
JPEG coverage is not yet general.  What remains:

* **the spread is evaluated at the estimate, and it depends on the material.**  On the
  jade sphere at quality 85 (40 replicates each at τ = 0.004) ks.b's replicate spread
  was 0.0109 at the truth, 0.0068 at a point offset as those targets' fits were
  (kd.b +0.026, ks.b −0.025, ka.b −0.044, kd.g −0.016) and 0.0156 at the opposite offset
  (kd.b: 0.0070, 0.0061, 0.0089), so a fit that errs towards a smaller spread gets a
  shorter interval (over 40 fits the spread correlated with |error| at −0.42 for ks.b,
  −0.34 for kd.b).  An interval from inverting the test (the set of x with
  :math:`|m(x) - \hat u| \le 1.96\,\operatorname{sd}(x)`), or the spread's gradient
  from the design's pairs, would address it; neither is done;
* **the widening is conservative where the codec's error is small against the noise**:
  the Satterthwaite factor and the one-draw last step give RMS z 0.8-0.9 at quality 95 on
  copper and for the shininess on jade (up to 100 % on single parameters over 40-80
  fits).  Replacing the last step by the variance of the last paired mean (8 pairs, 7
  degrees of freedom) was tried: RMS z 0.87 on copper at quality 95 (0.83 kept), 1.10 on
  jade at quality 85 (1.05), so not kept;
* **τ̂ depends on where it is calibrated**: the codec residual changes with the material
  as well as with τ (jade at quality 85, τ = 0.004: 9.8·10⁻⁴ at the offset above, 1.01·10⁻³
  at the truth), so it is calibrated at one point, u1 (with one level at the uncorrected
  fit, copper's τ̂ at quality 95 had median 0.0098 for a truth of 0.004; at u1 0.0032,
  jade's 0.0037-0.0041); what is left of that dependence biases τ̂ by up to −20 %.

Which formats
-------------
Every lossy codec fits this scheme (the bias is a function of the encoder settings,
which the file records).  Of the formats phongfit reads (EXR, HDR, TIFF, PNG, JPEG), JPEG
is corrected.  Not yet handled: an EXR written with a lossy compression (DWAA/DWAB, B44,
PXR24 — OpenImageIO reports it in the ``compression`` attribute) or a TIFF with JPEG
compression is read and fitted as if exact; each needs its own codec (its round trip
with the file's settings, e.g. OpenImageIO writing the same ``compression``) plugged into
:func:`phongfit.io.codecs.codec_of`.  OpenImageIO's other lossy formats (WebP, JPEG
2000, HEIF/AVIF, JPEG XL) are refused by extension at :func:`phongfit.io.read_image`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np

from ..io import quantisation_width, srgb_decode, srgb_encode
from . import params as P

REPLICATES = 24
"""K, the replicates at the last point: the standard error's own relative error is
about :math:`1/\\sqrt{2(K-1)}` ≈ 15 %, which :func:`student_factor` makes up for."""


BIAS_REPLICATES = 8
"""Replicates of the one-step correction at û and of the trial noise level (their
means and spreads set the design's centre, its step and τ's calibration)."""


def student_factor(dof: float, z: float = 1.959964) -> float:
    r""":math:`t_{\nu,0.975}/z_{0.975}`: a standard error estimated with ν degrees of
    freedom, scaled by this, gives ±1.96 se intervals of 95 % coverage (the Student-t
    quantile by its Cornish–Fisher series :math:`t \approx z + \frac{g_1}{\nu} +
    \frac{g_2}{\nu^2} + \frac{g_3}{\nu^3} + \frac{g_4}{\nu^4}`, :math:`g_1 = (z^3 +
    z)/4`, :math:`g_2 = (5z^5 + 16z^3 + 3z)/96`, :math:`g_3 = (3z^7 + 19z^5 + 17z^3 -
    15z)/384`, :math:`g_4 = (79z^9 + 776z^7 + 1482z^5 - 1920z^3 - 945z)/92160`: ν = 23
    gives 2.069, ν = 4 2.775 (exact 2.776), ν = 3 3.180 (3.182); ν is taken ≥ 3, where
    the series holds to 0.1 %)."""
    nu = float(max(dof, 3.0))
    g = ((z ** 3 + z) / 4, (5 * z ** 5 + 16 * z ** 3 + 3 * z) / 96,
         (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / 384,
         (79 * z ** 9 + 776 * z ** 7 + 1482 * z ** 5 - 1920 * z ** 3 - 945 * z) / 92160)
    t = z + sum(gi / nu ** (i + 1) for i, gi in enumerate(g))
    return t / z


def effective_dof(count: int, slope_rel_var: np.ndarray, alpha: np.ndarray,
                  log_tau_sd: float, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    r"""ν per coordinate (Welch–Satterthwaite): the degrees of freedom of the squared
    standard error :math:`\operatorname{se}^2 = A + B`, A = ``a`` = :math:`s^{*2}/s^2\,
    (1 + 1/K)` and B = ``b`` = :math:`(\tilde u - u_3)^2` (the last secant step: one
    draw of how well the fixed point is known, 1 degree of freedom):

    .. math:: \nu = \frac{(A + B)^2}{A^2/\nu_A + B^2}, \qquad
              \nu_A = 2\Big/\Bigl(\frac{2}{K-1} + 4\frac{\operatorname{var}\hat s}
              {s^2} + 4\alpha^2 w^2\Bigr),

    :math:`2/\nu_A` the relative variance of A: the replicates' variance from K of them
    (χ², 2/(K − 1)), the slope from the design (``slope_rel_var`` =
    :math:`\operatorname{var}\hat s/s^2`, :func:`slope_variance`), and the noise level:
    the spread grows as :math:`\tau^\alpha` (``alpha``, :func:`noise_exponent`) and
    log τ is known to w = ``log_tau_sd`` (at most :data:`MAX_LOG_NOISE_SD`), so the
    spread at τ̂ is off by :math:`\alpha\,\delta\log\tau`.  A standard error that is
    itself this uncertain covers less than its nominal 95 % (a random interval width
    loses coverage to Jensen's inequality); the Student factor of ν
    (:func:`student_factor`) makes up for it, as for a variance from ν + 1 normal
    draws."""
    w = min(float(log_tau_sd), MAX_LOG_NOISE_SD)
    rel = 2.0 / max(count - 1, 1) + 4.0 * np.asarray(slope_rel_var) \
        + 4.0 * (np.asarray(alpha) * w) ** 2
    a, b = np.asarray(a, float), np.asarray(b, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        nu = np.square(a + b) / (np.square(a) * rel / 2.0 + np.square(b))
    return np.where(np.isfinite(nu), nu, np.inf)


def slope_variance(spread: np.ndarray, delta: np.ndarray, cov: np.ndarray,
                   active: np.ndarray, pairs: int) -> np.ndarray:
    r"""var :math:`\hat s_j` of the effective slopes (:func:`effective_slopes`) from the
    design's noise: :math:`\hat s_j = \sum_k \hat J_{jk} c_{kj}` and the noise terms of
    :math:`\hat J_{jk}` (:func:`design_jacobian`) are uncorrelated across k (orthogonal
    sign columns) with variance :math:`\sigma_{e,j}^2/(4\Delta_k^2 N)`, so with
    :math:`\sigma_{e,j}^2 \le 2 s^{*2}_j` (paired fits at worst independent; ``spread``
    = s*, ``pairs`` = N)

    .. math:: \operatorname{var}\hat s_j = \frac{2 s^{*2}_j}{4N}
              \sum_k \frac{c_{kj}^2}{\Delta_k^2},
              \qquad c_{kj} = \Sigma_{kj}/\Sigma_{jj}

    (c taken as known).  NaN where not active."""
    idx = np.flatnonzero(active)
    out = np.full(cov.shape[0], np.nan)
    sub = cov[np.ix_(idx, idx)]
    with np.errstate(divide="ignore", invalid="ignore"):
        c = sub / np.diag(sub)[None, :]
        out[idx] = (2.0 * np.square(spread[idx]) / (4.0 * pairs)
                    * np.sum(np.square(c) / np.square(delta[idx])[:, None], axis=0))
    return out


def noise_exponent(sd_a: np.ndarray, sd_b: np.ndarray, tau_a: float,
                   tau_b: float) -> np.ndarray:
    r"""α per coordinate: the replicates' spread grows as :math:`\tau^\alpha` between two
    noise levels, :math:`\alpha = \log(s_b/s_a)/\log(\tau_b/\tau_a)`, clipped to
    [0, 1] (without a codec the spread is proportional to τ, α = 1; the codec's rounding
    adds scatter that does not grow with τ, α < 1); 0 where not defined."""
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.log(np.asarray(sd_b) / np.asarray(sd_a)) / np.log(tau_b / tau_a)
    return np.clip(np.nan_to_num(a, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)

# --------------------------------------------------------------------------- simulation


def _encode(linear: np.ndarray, encoding: str) -> np.ndarray:
    v = np.clip(linear, 0.0, 1.0)
    return srgb_encode(v) if encoding == "srgb" else v


def _decode(encoded: np.ndarray, encoding: str) -> np.ndarray:
    return srgb_decode(encoded) if encoding == "srgb" else encoded


def _rendered(view, x: np.ndarray, model: str | None) -> tuple[np.ndarray, np.ndarray]:
    """(RGB (H, W, 3), object mask (H, W)) of the view's scene at material x, float64."""
    from ..render import render

    scene = view.scene if model is None else view.scene.replace(model=model)
    img = np.asarray(render(scene, dtype="float64", material=P.to_material(x)), float)
    return img[..., :3], img[..., 3] > 0


def background(view, rendered: np.ndarray, inside: np.ndarray, spread: float) -> np.ndarray:
    """The background a replicate is simulated on (H, W, 3): the scene's own (the render
    outside the object) when the target's background agrees with it to within ``spread``
    (RMS, twice the object's residual RMS: the file then shows the scene's background,
    compressed), else the target's decoded background (a photograph's backdrop the scene
    does not model; re-encoding it once more is then the best available copy)."""
    target = np.asarray(view.target, float)[..., :3]
    out = ~inside
    if not out.any():
        return rendered
    rms = float(np.sqrt(np.mean((target[out] - rendered[out]) ** 2)))
    return rendered if rms <= spread else np.where(inside[..., None], rendered, target)


def simulate(view, clean: np.ndarray, tau: float, rng: np.random.Generator) -> np.ndarray:
    """A replicate target (H, W, 4) of a lossy ``view``: ``clean`` (H, W, 3: the render at
    the fitted material on its background, :func:`background`) plus N(0, τ²) per linear
    entry (everywhere: the noise was in the image before it was compressed; clipped to
    [0, 1] as the file's codes are), quantised to the file's 8-bit codes in its encoding
    and put through its codec.  The target's alpha is kept (a JPEG has none)."""
    target = np.asarray(view.target, float)
    rgb = clean + rng.normal(0.0, tau, clean.shape) if tau > 0 else clean
    codes = np.rint(_encode(rgb, view.encoding) * 255.0).astype(np.uint8)
    decoded = _decode(view.lossy.round_trip(codes).astype(float) / 255.0, view.encoding)
    out = target.copy() if target.shape[2] == 4 else np.concatenate(
        [target, np.ones(target.shape[:2] + (1,))], axis=2)
    out[..., :3] = decoded
    return out


def residual_variance(views, x: np.ndarray, model: str | None,
                      targets: Sequence[np.ndarray] | None = None) -> float:
    """Mean squared RGB residual (target − render at x) over the object pixels of the
    lossy views (``targets`` replacing their targets when given)."""
    return _mean_square_difference(views, x, model, targets, lambda v, rgb, inside: rgb)


def _mean_square_difference(views, x, model, targets, reference) -> float:
    """Mean of (target − reference(view, render at x, object mask))² over the object RGB
    entries of the lossy views (``targets`` replacing their targets when given)."""
    total, count = 0.0, 0
    k = 0
    for v in views:
        if v.lossy is None:
            continue
        rgb, inside = _rendered(v, x, model)
        t = np.asarray(v.target if targets is None else targets[k], float)[..., :3]
        k += 1
        d = (t - reference(v, rgb, inside))[inside]
        total += float(np.sum(d ** 2))
        count += d.size
    return total / max(count, 1)


def correct_lossy_bias(result, views: list, refit: Callable[[list, np.ndarray], object], *,
                       model: str | None = None, replicates: int = REPLICATES,
                       seed: int = 0):
    """``result`` (a :class:`~phongfit._fit.result.FitResult` of ``views``, some lossy)
    with the codec's bias removed and the standard errors of the module docstring.

    ``refit(views, x0)`` fits replicate views exactly as ``result`` was fitted, started at
    x0, and returns a FitResult (the caller's pipeline, without this step).  Lossless
    views in a mixed fit are re-simulated as their fitted render plus Gaussian noise at
    their own residual level (quantised when they are).  A fit that did not converge,
    or whose replicates cannot be fitted, is returned uncorrected with the reason in
    ``extra["lossy"]["not_corrected"]`` (its standard errors then do not include the
    codec's bias)."""
    from ..errors import InputError

    codec = next(v.lossy for v in views if v.lossy is not None).describe()
    why = None
    if not result.converged:
        why = "the fit did not converge"
    else:
        try:
            return _corrected(result, views, refit, model, replicates,
                              _seed_of(views, seed))
        except (InputError, FloatingPointError, np.linalg.LinAlgError) as exc:
            why = f"a replicate could not be fitted: {exc}"
    return dataclasses.replace(result, extra={**result.extra, "lossy": {
        "codec": codec, "not_corrected": why}})


def _seed_of(views, seed: int) -> int:
    """The replicates' seed: ``seed`` with a digest of the targets, so that the same file
    gives the same result while two images (two noise realisations) get independent
    replicate noise (with one seed for all, every fit would share the error of the same
    K replicate means)."""
    import hashlib

    h = hashlib.blake2b(str(int(seed)).encode(), digest_size=8)
    for v in views:
        h.update(np.ascontiguousarray(np.asarray(v.target, np.float64)).tobytes())
    return int.from_bytes(h.digest(), "little")


def _corrected(result, views, refit, model, replicates: int, seed: int):
    x_hat = np.asarray(result.x, float)
    free = result.free
    lossy = [v for v in views if v.lossy is not None]
    s_obs = residual_variance(views, x_hat, model)

    spread_bg = 2.0 * float(np.sqrt(s_obs))  # background(): the target's threshold

    def replicate(x: np.ndarray, tau: float, rng) -> tuple[np.ndarray, float, float]:
        """(the fit, its residual variance, its codec residual) of one replicate at x."""
        reps, lossy_targets = [], []
        for v in views:
            clean, inside = _rendered(v, x, model)
            if v.lossy is not None:
                t = simulate(v, background(v, clean, inside, spread_bg), tau, rng)
                lossy_targets.append(t)
            else:
                t = _plain_replicate(v, clean, inside, _plain_sigma(v, clean, inside), rng)
            reps.append(dataclasses.replace(v, target=t, lossy=None))
        xr = np.asarray(refit(reps, x).x, float)
        return (xr, residual_variance(views, xr, model, lossy_targets),
                codec_residual(views, xr, model, spread_bg, lossy_targets))

    def fits(u: np.ndarray, taus: np.ndarray) -> tuple[np.ndarray, list[float], list[float]]:
        """Replicate fits at u (search coordinates: one point (16,), or one per replicate
        (k, 16)), replicate i with noise τ_i; common random numbers: replicate i has the
        same noise at every u.  Also their residual variances and codec residuals."""
        points = np.broadcast_to(u, (len(taus), P.NUM_PARAMS))
        out = [replicate(_from_search(p), float(t), np.random.default_rng([seed, 2, i]))
               for i, (p, t) in enumerate(zip(points, taus, strict=True))]
        return (_to_search(np.array([o[0] for o in out])), [o[1] for o in out],
                [o[2] for o in out])

    def step(u: np.ndarray, m: np.ndarray, slope) -> np.ndarray:
        """The secant step towards m(u) = û, colours kept ≥ 0."""
        nxt = u - (m - u_hat) / slope
        nxt = np.where(free, nxt, u_hat)
        colours = np.arange(P.NUM_PARAMS) != P.SHININESS
        return np.where(colours, np.maximum(nxt, 0.0), nxt)

    # m(u) = E[fit of a replicate at u] = u + b(u); solve m(ũ) = û (module docstring), in
    # the coordinates the solvers search (t = log n: the shininess's bias and scatter are
    # far closer to linear there)
    k_bias = max(2, min(BIAS_REPLICATES, int(replicates) // 2))
    floor = _quantisation_floor(lossy)
    u_hat = _to_search(x_hat)
    v0 = replicate(x_hat, 0.0, np.random.default_rng([seed, 4]))[1]
    rough = float(np.sqrt(max(s_obs - v0, 4.0 * floor ** 2)))
    first = fits(u_hat, np.full(k_bias, rough))[0]
    u1 = step(u_hat, first.mean(axis=0), 1.0)  # the bias ~ does not need τ
    level_fits = {}  # the replicate fits at each trial noise level, all at u1 (the codec
    # residual depends on the material too: calibrated at û and u1, copper's τ̂ came out
    # 2.4× the truth at quality 95, its shininess being biased by 3)

    def trial(t: float) -> list[float]:
        level_fits[t], _, d = fits(u1, np.full(k_bias, t))
        return d

    taus, log_tau, log_tau_sd = _noise_levels(
        trial, (rough, trial(rough)), codec_residual(views, x_hat, model, spread_bg),
        floor, int(replicates), seed)
    # the slopes: antithetic pairs u1 ± D_i∘Δ along orthogonal sign columns (module
    # docstring), Δ = half the probe's reach: the codec's rounding makes paired fits differ
    # almost as much as unpaired ones, so the points must be several spreads apart
    signs = np.zeros((_design_size(int(free.sum())), P.NUM_PARAMS))
    signs[:, free] = hadamard_columns(int(free.sum()))
    centre, delta = _design_centre(u1, 0.5 * PROBE_SPREADS * first.std(axis=0, ddof=1),
                                   free)
    paired = taus[np.arange(len(signs)) % len(taus)]
    plus = fits(centre + signs * delta, paired)[0]
    minus = fits(centre - signs * delta, paired)[0]
    jac = design_jacobian(signs, delta, plus, minus)
    slope = _clipped(np.diag(jac), delta > 0)
    u2 = step(centre, 0.5 * (plus + minus).mean(axis=0), slope)
    us, rv, _ = fits(u2, taus)
    slope = _clipped(effective_slopes(jac, np.cov(us, rowvar=False), delta > 0), delta > 0)
    u3 = step(u2, us.mean(axis=0), slope)
    # a last secant step from u3: m̄(u3) = m̄(u2) + the paired change of k_bias replicates
    # (the same noise at two close points: far less noisy than a fresh mean)
    near = fits(u3, taus[:k_bias])[0]
    ut = step(u3, us.mean(axis=0) + (near - us[:k_bias]).mean(axis=0), slope)
    tau = float(np.sqrt(np.mean(np.square(taus))))
    corrected = np.where(free, _from_search(ut), x_hat)
    # the replicates' scatter through the map (× √(1 + 1/K): the mean's own noise), and
    # the last secant step: the fixed point is known only to about that step
    sd_star = us.std(axis=0, ddof=1)
    a_part = (sd_star / slope) ** 2 * (1.0 + 1.0 / len(us))
    (tau_a, fits_a), (tau_b, fits_b) = list(level_fits.items())[:2]
    alpha = noise_exponent(fits_a.std(axis=0, ddof=1), fits_b.std(axis=0, ddof=1),
                           tau_a, tau_b)
    cov = np.cov(us, rowvar=False)
    slope_rel = slope_variance(sd_star, delta, cov, delta > 0, len(signs)) / slope ** 2
    dof = effective_dof(len(us), np.nan_to_num(slope_rel), alpha, log_tau_sd,
                        np.nan_to_num(a_part), (ut - u3) ** 2)
    spread = np.sqrt(a_part + (ut - u3) ** 2) * np.array([student_factor(v) for v in dof])
    spread[P.SHININESS] *= corrected[P.SHININESS]  # se(n) = n·se(log n)
    xs = us
    bias = x_hat - corrected
    q = lossy[0].lossy
    record = {
        "codec": q.describe(),
        "method": (f"lossy target: bias estimated by re-encoding simulated replicates at "
                   f"the fitted material with the file's codec ({q.describe()}) and "
                   "refitting them; the reported material solves mean(refit)(x) = fit, "
                   "the standard errors are the replicates' spread through that map"),
        "replicates": len(xs) + k_bias * (len(level_fits) + 2) + 2 * len(signs) + 1,
        "noise_sigma_before_codec": tau,  # RMS of the τ_i
        "noise_sigma_estimate": float(np.exp(log_tau)),  # τ̂ (codec_residual)
        "noise_sigma_log_stderr": log_tau_sd,  # se(log τ̂) (inf: not told apart)
        "residual_rms_observed": float(np.sqrt(s_obs)),
        "residual_rms_replicates": float(np.sqrt(np.mean(rv))),
        # (16,) vectors, NaN where not fitted (FIT.json: per-field, null)
        "bias": np.where(free, bias, np.nan),
        "slope": np.where(free, slope, np.nan),  # effective ∂m/∂u (u: log n)
        "replicate_spread": np.where(free, us.std(axis=0, ddof=1), np.nan),  # s*_j
        "last_step": np.where(free, ut - u3, np.nan),  # ũ − u3 (search coordinates)
        "dof": np.where(free, dof, np.nan),  # effective_dof of the standard error
        "noise_exponent": np.where(free, alpha, np.nan),  # α: spread ∝ τ^α
        "uncorrected": x_hat,
        "uncorrected_stderr": result.stderr,
    }
    return dataclasses.replace(
        result, x=corrected, material=P.to_material(corrected),
        stderr=np.where(free, spread, np.nan), noise_sigma_source="estimated",
        extra={**result.extra, "lossy": record})


def _to_search(x: np.ndarray) -> np.ndarray:
    """x (…, 16) with the shininess as log n (floored at 1e-3)."""
    u = np.array(x, float)
    u[..., P.SHININESS] = np.log(np.maximum(u[..., P.SHININESS], 1e-3))
    return u


def _from_search(u: np.ndarray) -> np.ndarray:
    x = np.array(u, float)
    x[..., P.SHININESS] = np.exp(x[..., P.SHININESS])
    return x


def _quantisation_floor(views) -> float:
    """The RMS noise of rounding to the file's 8-bit codes (median over the views' RGB, in
    linear units): a replicate is never given less noise than the rounding its image had
    before the codec saw it (τ = 0 would make every replicate the same)."""
    widths = [np.median(quantisation_width(np.asarray(v.target, float), 1.0 / 255.0,
                                           v.encoding)[..., :3]) for v in views]
    return float(np.median(widths)) / np.sqrt(12.0)


def _design_size(count: int) -> int:
    """N, the antithetic pairs of the slopes' design: the smallest power of 2 above the
    number of fitted coordinates (a Sylvester–Hadamard matrix of that order has that many
    orthogonal, balanced sign columns besides its all-ones one)."""
    n = 1
    while n <= count:
        n *= 2
    return n


def hadamard_columns(count: int) -> np.ndarray:
    r"""(N, count) signs ±1: columns 1…count of the Sylvester–Hadamard matrix
    :math:`H_{2n} = \begin{pmatrix}H_n & H_n\\ H_n & -H_n\end{pmatrix}` of order
    N = :func:`_design_size`: :math:`D^\top D = N I` (orthogonal) and every column sums
    to 0 (balanced)."""
    h = np.ones((1, 1))
    while h.shape[0] < _design_size(count):
        h = np.block([[h, h], [h, -h]])
    return h[:, 1:count + 1]


def _design_centre(u: np.ndarray, delta: np.ndarray,
                   free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(centre, Δ) of the slopes' design: u, raised to Δ in a colour that u − Δ would take
    below 0 (a fit cannot go there); Δ = 0 where not fitted or not known."""
    delta = np.where(free, np.nan_to_num(np.abs(delta)), 0.0)
    colours = np.arange(P.NUM_PARAMS) != P.SHININESS
    return np.where(colours, np.maximum(u, delta), u), delta


def design_jacobian(signs: np.ndarray, delta: np.ndarray, plus: np.ndarray,
                    minus: np.ndarray) -> np.ndarray:
    r"""(16, 16) :math:`\hat J_{jk} \approx \partial m_j/\partial u_k`, the mean-fit
    map's Jacobian from N antithetic pairs: replicate i fitted at
    :math:`c + D_i\circ\Delta` (``plus``) and :math:`c - D_i\circ\Delta` (``minus``,
    the same noise), so that for a map linear over the design
    :math:`f^+_i - f^-_i = 2J(D_i\circ\Delta) + e_i` and, the sign columns being
    orthogonal (:math:`\sum_i D_{ik}D_{il} = N\delta_{kl}`),

    .. math:: \hat J_{jk} = \frac1N\sum_i \frac{D_{ik}(f^+_{ij} - f^-_{ij})}{2\Delta_k}
              = J_{jk} + \frac1N\sum_i \frac{D_{ik}e_{ij}}{2\Delta_k}

    exactly (the curvature cancels too: antithetic).  The noise term's standard deviation
    is :math:`\sigma_{e,j}/(2\Delta_k\sqrt N)`; with :math:`\sigma_e \le \sqrt2`
    spreads (paired fits are at worst independent) and :math:`2\Delta` =
    ``PROBE_SPREADS`` = 6 spreads, ≈ 0.06 spreads of j per spread of k for N = 16.  Column k
    is 0 where :math:`\Delta_k = 0` (not fitted, or replicates that do not move)."""
    n = signs.shape[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        jac = (plus - minus).T @ signs / (2.0 * n) / delta[None, :]
    return np.where((delta > 0)[None, :], np.nan_to_num(jac), 0.0)


def effective_slopes(jac: np.ndarray, cov: np.ndarray, active: np.ndarray) -> np.ndarray:
    r"""Per coordinate j, the slope of the mean-fit map along the direction in which the
    noise moves the fit: :math:`s_j = (J c_j)_j` with :math:`c_j = \Sigma_{\cdot j} /
    \Sigma_{jj}` (Σ the replicates' covariance, ``cov``: when noise moves fit j by δ, the
    others move by :math:`c_{kj}\delta` on average).  Where the fitted coordinates are
    correlated (the shininess with the specular colour) this differs much from
    :math:`J_{jj}`, and it is what relates the scatter of :math:`\tilde u_j` to that of
    :math:`\hat u_j` to first order: :math:`\operatorname{se}(\tilde u_j) \approx
    \operatorname{sd}(\hat u_j)/s_j` (exact when J is diagonal or the noise lies along
    :math:`c_j`).  A scalar per coordinate, so the noise of :math:`\hat J` is averaged,
    not amplified as in :math:`\hat J^{-1}`.  NaN where not active or Σ_jj = 0."""
    idx = np.flatnonzero(active)
    out = np.full(jac.shape[0], np.nan)
    sub = cov[np.ix_(idx, idx)]
    var = np.diag(sub)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = sub / var[None, :]  # column j: c_j over the active coordinates
        out[idx] = np.einsum("jk,kj->j", jac[np.ix_(idx, idx)], c)
    return out


def _clipped(slope: np.ndarray, active: np.ndarray) -> np.ndarray:
    """Slopes clipped to ``SLOPE_RANGE``; 1 where not defined."""
    ok = active & np.isfinite(slope)
    return np.where(ok, np.clip(np.nan_to_num(slope), *SLOPE_RANGE), 1.0)


PROBE_SPREADS = 6.0
"""The span 2Δ of the slopes' design, in replicate standard deviations per coordinate:
with N = 16 pairs whose differences scatter about √2 spreads (the codec's rounding), the
slope is then known to about √2 / (6√16) ≈ ±0.06 (:func:`design_jacobian`); the span is
still small against the bias (5 spreads for the shininess on the jade sphere), and the
design's curvature cancels (antithetic pairs).  With 4 spreads the effective slopes
scattered ±0.15 from fit to fit, and a fit whose slope came out high was both
under-corrected and given too short an error bar."""


SLOPE_RANGE = (0.25, 2.0)


def codec_residual(views, x: np.ndarray, model: str | None, spread: float,
                   targets: Sequence[np.ndarray] | None = None) -> float:
    r"""Mean squared RGB difference over the object pixels of the lossy views between the
    target (``targets`` replacing it when given) and the **codec's image of the render at
    x**, :math:`C(\text{render}(x))` (:func:`simulate` with τ = 0 on its
    :func:`background`, ``spread`` its threshold): the statistic that tells the noise level
    τ (:func:`log_noise_level`).

    The plain residual y − render(x̂) is dominated by the codec's own, deterministic error
    (chroma bleeding, DCT rounding of the smooth image), which does not change with τ: on
    the 32 × 32 jade sphere at quality 85 its mean over replicates at the truth was
    1.18·10⁻³ for every τ from 0.001 to 0.016 (scatter ±5·10⁻⁵), so it carries no
    information on τ.  Subtracting the codec's image of the fit removes that part and
    leaves what the noise did through the codec: 5.2, 7.5, 9.7, 13.5, 16.8·10⁻⁴ for
    τ = 0.001, 0.002, 0.004, 0.008, 0.016 (scatter ±1·10⁻⁴), about linear in log τ."""
    def coded(v, rgb, inside):
        return simulate(v, background(v, rgb, inside, spread), 0.0, None)[..., :3]

    return _mean_square_difference(views, x, model, targets, coded)


NOISE_LEVEL_RATIO = 4.0
"""The ratio of the trial noise levels that calibrate :func:`codec_residual` against log τ
(:func:`_noise_levels`)."""

OUTSIDE = float(np.log(1.5))
"""A third trial level is added at the estimate of log τ when it falls more than this
outside the two (the line is only a local model)."""


def log_noise_level(levels: Sequence[float], d: Sequence[Sequence[float]],
                    d_obs: float) -> tuple[float, float]:
    r"""(log τ̂, its standard error) from the codec residuals ``d[a]`` of replicates at the
    trial noise levels ``levels[a]`` (the two nearest the estimate are used) and the
    target's ``d_obs``.

    The codec residual is about linear in :math:`\ell = \log\tau`
    (:func:`codec_residual`): through the level means :math:`\bar d_a, \bar d_b` at
    :math:`\ell_a < \ell_b`, :math:`\beta = (\bar d_b - \bar d_a)/(\ell_b - \ell_a)`
    and :math:`\hat\ell = \ell_a + (d_\text{obs} - \bar d_a)/\beta`.  With
    :math:`\lambda = (\hat\ell - \ell_a)/(\ell_b - \ell_a)` (clipped to [0, 1] for
    the scatter),

    .. math:: \operatorname{var}\hat\ell = \frac{(1-\lambda)s_a^2 + \lambda s_b^2
              + (1-\lambda)^2 s_a^2/k_a + \lambda^2 s_b^2/k_b}{\beta^2}:

    the target's own residual is one draw (the interpolated replicate variance) and the
    two means are estimated from :math:`k_a, k_b` replicates (their derivatives
    :math:`-(1-\lambda)/\beta`, :math:`-\lambda/\beta`).  A slope that is not positive
    (τ not told apart at these levels) gives :math:`\hat\ell` at the level whose mean
    is nearest and an infinite standard error.  The estimate is kept within one bracket
    beyond the levels (the line is only a local model)."""
    ell = np.log(np.asarray(levels, float))
    means = np.array([np.mean(x) for x in d])
    order = np.argsort(ell)
    ell, means = ell[order], means[order]
    var = np.array([np.var(d[i], ddof=1) for i in order])
    counts = np.array([len(d[i]) for i in order])
    # the bracket: the two adjacent levels around d_obs (or the end pair)
    j = int(np.clip(np.searchsorted(means, d_obs), 1, len(ell) - 1))
    a, b = j - 1, j
    width = ell[b] - ell[a]
    beta = (means[b] - means[a]) / width
    if not beta > 0:
        return float(ell[int(np.argmin(np.abs(means - d_obs)))]), float("inf")
    est = float(np.clip(ell[a] + (d_obs - means[a]) / beta, ell[0] - width, ell[-1] + width))
    lam = float(np.clip((est - ell[a]) / width, 0.0, 1.0))
    spread = ((1 - lam) * var[a] + lam * var[b] + (1 - lam) ** 2 * var[a] / counts[a]
              + lam ** 2 * var[b] / counts[b])
    return est, float(np.sqrt(spread)) / beta


MAX_LOG_NOISE_SD = 1.0
"""The widest spread of log τ given to the replicates (a factor e each way at one
standard deviation): where the codec residual cannot tell τ, the replicates span that."""


def stratified_noise_levels(log_tau: float, log_sd: float, count: int, floor: float,
                            seed: int) -> np.ndarray:
    r"""(count,) noise levels :math:`\tau_i = \exp(\hat\ell + w z_i)`, :math:`z_i` the
    normal quantiles at :math:`(i + 1/2)/\text{count}` in a seeded order, w = ``log_sd``
    (at most :data:`MAX_LOG_NOISE_SD`), floored at ``floor``: the replicates' noise
    levels spread as the estimate's uncertainty, so that the spread of their fits
    includes how far the bias moves with the uncertain τ (the variance of the fits is
    :math:`E[\operatorname{var}(\text{fit}\mid\tau)] +
    \operatorname{var}(E[\text{fit}\mid\tau])`)."""
    from statistics import NormalDist

    unit = NormalDist()
    z = np.array([unit.inv_cdf((i + 0.5) / count) for i in range(count)])
    w = min(float(log_sd), MAX_LOG_NOISE_SD)
    order = np.random.default_rng([seed, 3]).permutation(count)
    return np.maximum(np.exp(log_tau + w * z[order]), floor)


def _noise_levels(trial: Callable[[float], list[float]], first: tuple[float, list[float]],
                  d_obs: float, floor: float, count: int,
                  seed: int) -> tuple[np.ndarray, float, float]:
    r"""(τ_i (count,), log τ̂, its standard error): the replicates' noise levels, from the
    target's codec residual ``d_obs`` (:func:`codec_residual`) calibrated by replicates.

    ``first`` = (τ_a, the codec residuals of replicates at τ_a); ``trial(τ)`` returns
    those of a few replicates at τ (all at one point, u1).  The second level is
    τ_a × or ÷ :data:`NOISE_LEVEL_RATIO` (towards ``d_obs``; up when that would go below
    the 8-bit rounding noise ``floor``); a third at the estimate when it falls more than
    a factor e^OUTSIDE = 1.5 outside them.  Then :func:`log_noise_level` and
    :func:`stratified_noise_levels`."""
    tau_a, d_a = first
    up = d_obs > float(np.mean(d_a)) or tau_a / NOISE_LEVEL_RATIO < floor
    tau_b = tau_a * NOISE_LEVEL_RATIO if up else tau_a / NOISE_LEVEL_RATIO
    levels, d = [tau_a, tau_b], [list(d_a), list(trial(tau_b))]
    est, sd = log_noise_level(levels, d, d_obs)
    lo, hi = np.log(min(levels)), np.log(max(levels))
    if not (lo - OUTSIDE <= est <= hi + OUTSIDE) or not np.isfinite(sd):
        tau_c = max(float(np.exp(est)), floor)
        if all(abs(np.log(tau_c / t)) > 0.1 for t in levels):
            levels.append(tau_c)
            d.append(list(trial(tau_c)))
            est, sd = log_noise_level(levels, d, d_obs)
    est = max(est, float(np.log(floor)))
    return stratified_noise_levels(est, sd, count, floor, seed), est, sd


def _plain_sigma(view, clean: np.ndarray, inside: np.ndarray) -> float:
    t = np.asarray(view.target, float)[..., :3]
    d = (t - clean)[inside]
    return float(np.sqrt(np.mean(d ** 2))) if d.size else 0.0


def _plain_replicate(view, clean, inside, sigma: float, rng) -> np.ndarray:
    """A lossless view's replicate: its render inside the object plus N(0, σ²), kept as is
    outside; quantised to its codes when the target is quantised."""
    target = np.asarray(view.target, float)
    rgb = np.where(inside[..., None], clean + rng.normal(0.0, sigma, clean.shape),
                   target[..., :3])
    if view.quantization_step is not None:
        q = float(view.quantization_step)
        rgb = _decode(np.rint(_encode(rgb, view.encoding) / q) * q, view.encoding)
    out = target.copy() if target.shape[2] == 4 else np.concatenate(
        [target, np.ones(target.shape[:2] + (1,))], axis=2)
    out[..., :3] = rgb
    return out

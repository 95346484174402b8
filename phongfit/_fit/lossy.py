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

A highlight clipped at white needs one thing first.  A saturated code (255) is left out
of the fit (its value is only known to be ≥ 1), but the codec decodes a clipped region
to codes from 255 down to some 245 (brass at quality 80: the DCT rounding and the chroma
averaging with its coloured neighbours), and those entries would be fitted as
measurements of values below white: they pulled brass's specular colours 20-25 replicate
spreads low, and since which of them fall below 255 changes with the noise, the corrected
estimate had two branches (ks.r 0.64-2.42 for 0.99, ks.g covered 77.5 %).  So the codes
within :func:`white_margin` of white (how far the codec's own image of the fit spreads
its clipped entries) are left out too (:attr:`View.white_margin`), the target is
refitted without them, and the replicates and the computed Jacobian censor alike.

With :math:`m(x) = E[\text{fit of a replicate at } x] = x + b(x)` (b the bias), the
corrected estimate solves :math:`m(\tilde x) = \hat x`.  The one-step bootstrap
correction :math:`\tilde x = \hat x - b(\hat x)` is not enough: the bias changes with x
(measured on the jade sphere: the shininess's bias at :math:`\hat x` is a third of that
at the truth), so the solve takes damped Newton steps :math:`u_{k+1} = u_k -
J^{+}_\lambda(\bar m(u_k) - \hat u)` (:func:`newton_step`), in the coordinates the solvers
search (:math:`u` = x with :math:`\log n` for n), each at most :data:`TRUST_SPREADS`
replicate spreads in any coordinate (:func:`trusted`: the linear map is a local model):

1. :math:`u_1 = \hat u - (\bar m(\hat u) - \hat u)` from 8 replicates at
   :math:`\hat u` (slope 1);
2. the noise levels :math:`\tau_i` from 24 (or 16) replicates at :math:`u_1` at three
   (or two) trial levels (:func:`_noise_levels`, below), and the replicates' spreads
   :math:`\sigma` at τ̂ from them (:func:`spread_at`);
3. the Jacobian :math:`J = \partial m/\partial u`, **computed** from the file's codec
   settings (:mod:`phongfit._fit.codec_response`: the render's Jacobian through the codec
   linearised with the dithered gains of its quantisers, and the fit's least-squares
   response to that, averaged over τ̂'s uncertainty), and **checked** row by row
   against N antithetic pairs of replicates at :math:`u_1 \pm D_i\circ\Delta`
   (:func:`design_jacobian`; D the orthogonal sign columns of a Hadamard matrix, N the
   smallest power of 2 above the number of fitted coordinates, :math:`2\Delta` =
   :data:`PROBE_SPREADS` spreads): a row that differs from the design's beyond the
   design's noise (:func:`design_noise`, :func:`checked_rows`) is taken from the design
   (the codes' saturation, which the computation leaves out: pearl's kd.r = 1).  The
   design alone knows each entry to about 0.06 spreads, far too little where the codec
   nearly removes a direction (the chroma of a small highlight: singular values 0.03-0.07
   on the silver sphere at quality 80), and a scalar slope per coordinate (the previous
   method) cannot represent such a J: the fit's three specular colours there follow the
   highlight's luminance, so each responds to ks.g more than to itself.  J is taken over
   the scale of the intervals it gives (:func:`interval_jacobian`: through the codec's
   rounding the mean fit is a staircase at small scales and smooth at large ones);
4. :math:`u_2 = u_1 - J^{+}_\lambda(\bar m(u_1) - \hat u)` (:math:`\bar m(u_1)` from the
   8 replicates at the trial level nearest τ̂), K replicates there (their covariance Σ),
   J again for that Σ, and :math:`u_3 = u_2 - J^{+}_\lambda(\bar m(u_2) - \hat u)`.
   :math:`J^{+}_\lambda` is J's Tikhonov inverse in spread units (λ =
   :data:`STEP_DAMPING`): a direction the codec keeps almost nothing of is not stepped
   along (its undamped step would be the mean's own noise divided by a singular value
   near 0);
5. :math:`\tilde u = u_3 - J^{+}_\lambda(\bar m(u_3) - \hat u)`, :math:`\bar m(u_3)` as
   :math:`\bar m(u_2)` plus the mean change of 8 of its replicates refitted at
   :math:`u_3` (the same noise at two close points: the change is far less noisy than a
   fresh mean).

The standard error is that of :math:`\tilde u = m^{-1}(\hat u)`:

.. math::

    \operatorname{se}(\tilde u_j) = k_j\sqrt{[J^{-1}\Sigma J^{-\top}]_{jj}
    \Bigl(1 + \frac1K\Bigr) + \delta_j^2}

(:func:`mapped_variance`; J's singular values in spread units floored at
:data:`SINGULAR_FLOOR`, not damped: a direction the codec removes is *not known*, and
its variance says so): Σ is the scatter of the estimator *through the codec* (noise that
the DCT quantisation removes or spreads is accounted for exactly), 1/K the noise of
their mean, and the last step δ, whole (:math:`J^{+}_\lambda(\bar m(u_3) - \hat u)`
before the trust region and the colours' bound cut it: the fixed point is known to about
that step, and a step cut short says the solve has not arrived).  The standard error
is itself an estimate: from K replicates, with some Jacobian rows from the design, plus
a one-draw last step; :math:`k_j` (:func:`coverage_factor`) makes the ±1.96 se interval
cover 95 % over that uncertainty, by simulation of the estimate's own error (the noise
level's uncertainty is already in Σ: the replicates' noise levels spread over it).  For n,
:math:`\operatorname{se}(n) = \tilde n\,\operatorname{se}(\log n)`.  A coefficient is
kept at its bound (≥ 0); one the replicates do not move at all (every one of them at
the bound: a black channel) keeps the fit's own standard error.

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
4 apart and a third at the first estimate (the residual is convex in log τ: read off the
chord of the two alone, τ̂ ran 3-20 % low), and the target's value is
interpolated (:func:`log_noise_level`, with its standard error from the replicates'
scatter and the calibration's own noise): τ̂ then had median 0.0039 and a log-scatter of
0.34 (reported 0.31) on those fits.  The replicates get *different* noise levels,
:math:`\log\tau_i` at stratified normal quantiles of that distribution
(:func:`stratified_noise_levels`), so that their spread includes how far the bias moves
with the uncertain τ.

Cost: 1 + 8 + 24 (16 where the first estimate is at a trial level) + 2N + 8 + K refits
(K = :data:`REPLICATES`; N = 16 for 8-15 fitted coordinates: 97 for the 11 of a jade
sphere) of the target's size, each started at its point (a few tenths of a second on a
32 × 32 target), and the computed Jacobian (2 renders per fitted coordinate and some
hundred linearised codec passes: about 0.5 s on a 32 × 32 target).  The replicates'
noise is seeded by ``seed`` and the target's pixels (:func:`_seed_of`): the same file
gives the same result, two noise realisations independent replicates.
``FitResult.extra["lossy"]`` records the codec, the method, the uncorrected estimate and
standard errors, the bias, the Jacobian's diagonal ("slope") and which of its rows came
from the design, the replicates' spread, the last step, the coverage factors and noise
exponents of the standard errors (the (16,) parameter vectors, per field in FIT.json),
and the noise level (τ̂, its log standard error, the RMS of the τ_i).

Known limits
------------
Measured (``experiments/error_bar_coverage.py``: noise 0.004 before the codec, σ not
given; the tables in the README).  The 32 × 32 jade sphere at quality 95, 200 fits:
92.5-97.0 % per parameter, RMS z 0.98 (seeds 1000-1199).  Twelve other cases of 40 fits
(eleven materials at qualities 70-95, 32²-40²): mean 95.5 % over their 120 cells, 7
cells below 90 % (about 6 expected by chance at 40 fits), 29 at 100 % (15 expected).
Brass at quality 80, whose clipped highlight failed before :func:`white_margin`
(ks.g 77.5 %, RMS z 1.30), is at 87.5-100 %, RMS z 1.02; brass 32² at quality 90
(200 fresh fits) at 92.5-98.5 %, RMS z 0.93 (96.0-99.0 % with τ̂ 0.0071 for 0.004 while
:func:`codec_residual` counted the codes the margin leaves out).  The default teapot
scene (48 × 36, three lights) at quality 90: 90.0-97.5 %, RMS z 1.04 (40 fits).  What
remains:

* **too wide on some materials**: the cells at 100 % are chrome's, silver's, copper's,
  ruby's, red plastic's coefficients at their bound (and its kd.r, correlated with them);
  polished gold 40² at quality 85 (200 fits) covers kd.r and kd.g 98.5 % (RMS z
  0.77-0.86 on ka and kd), silver 32² at quality 80 97.5-100 % (RMS z 0.73), and a grey
  white plastic 32² at quality 75 100 % in every cell (RMS z 0.36: 40 fits); where the
  codec removes a direction together with its noise (a grey material's chroma) the
  variance along it is set to 1/:data:`SINGULAR_FLOOR`² spreads² ("unknown"), a
  convention that is honest about the file (a slightly coloured truth gives the same
  image) but far too wide at a grey truth;
* **where the intervals' scale has no fixed point** (:func:`interval_jacobian`: the codec
  nearly removes a direction, a grey material's chroma at low quality) the widest round
  is taken: silver 48² at quality 60 covers 100 % with RMS z 0.22 (it was 75 % on ka.b
  with z down to -71 before), so such intervals are far too wide, and honest only in
  that they do not claim what the file cannot tell;
* **jade at quality 85 has a blue bias** the correction leaves (mean z +0.52 on kd.b,
  −0.57 on ks.b over 40 fits; both cover 85 %), with every version of the white margin
  and of the noise level; its green highlight is clipped and the chroma of 4:2:0 mixes
  it into blue; a pearl sphere under a Phong spotlight at quality 85 (80 fits) covers
  its blue colours 91.2-93.8 % (RMS z 1.04-1.12) and the others 97.5-98.8 % (0.78-0.94):
  the colour channels' intervals are not equally honest at quality 85;
* **the white margin is one number per file**: the lowest code of the codec's image of
  the fitted render over its clipped entries, at τ = 0; every code from there to 255 is
  left out, also where nothing is clipped (a near-white diffuse area loses its
  brightest codes), and noise that spreads a clipped region further below is not
  counted;
* **the spread is evaluated near the estimate, not the truth**, and it depends on the
  material (a grey material's chroma is a dead zone of the codec);
* **the computed J is first order**: it leaves out libjpeg's integer arithmetic and the
  fit's nonlinearity beyond first order (against Pillow's own mean round trip at quality
  50 it leaves 0.19 of the codec's change unexplained, the identity 0.67).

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
from .adequacy import chi2_sf
from .codec_response import CodecResponse, normal_cdf

Z95 = 1.959964

REPLICATES = 24
"""K, the replicates at the last point: the standard error's own relative error is
about :math:`1/\\sqrt{2(K-1)}` ≈ 15 %, which :func:`coverage_factor` makes up for."""


BIAS_REPLICATES = 8
"""Replicates of the one-step correction at û and of the trial noise level (their
means and spreads set the design's centre, its step and τ's calibration)."""


def coverage_factor(a: np.ndarray, b: np.ndarray, count: int, a_rel_var: np.ndarray,
                    rng: np.random.Generator, draws: int = 4000,
                    level: float = 0.95) -> np.ndarray:
    r"""k per coordinate: the reported standard error is :math:`k\sqrt{A + B}`, so that
    ±1.96 of it covers the truth ``level`` of the time although :math:`\sqrt{A + B}` is
    itself an estimate (an interval whose width is random covers less than one of its
    mean width).  A = ``a`` = :math:`[J^{-1}\Sigma J^{-\top}]_{jj}(1 + 1/K)`, B = ``b`` =
    the last step squared (one draw of how well the fixed point is known).  Their
    estimates are modelled as :math:`\hat A = A\,\frac{\chi^2_{K-1}}{K-1}\,e^{s_J Z}`
    (Σ from K replicates; the Jacobian's rows from the design, log-normal with
    :math:`s_J^2 = \log(1 +` ``a_rel_var``:math:`)`, :func:`mapped_variance_noise`) and
    :math:`\hat B = B\chi^2_1`, and k solves

    .. math:: E\bigl[2\Phi(1.96\,k\,R) - 1\bigr] = 0.95, \qquad
              R = \sqrt{(\hat A + \hat B)/(A + B)},

    over ``draws`` seeded draws (bisection); for A alone it is Student's
    :math:`t_{K-1}/z`.  The noise level's uncertainty is not in it: the replicates' noise
    levels already spread over τ̂'s (:func:`stratified_noise_levels`), which widens Σ.
    This replaces a Student factor of Welch–Satterthwaite degrees of freedom that also
    counted τ̂'s log-normal uncertainty as a χ² one (a far heavier lower tail: ν = 5.5
    puts 5 % of the standard errors below half their value, a log-normal of the same
    spread 1 %), and with it widened the intervals by 25-60 % where 5-8 % was due (RMS z
    0.5-0.8 on the silver sphere at quality 80, 40 fits)."""
    z = 1.959964
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = max(int(count) - 1, 1)
    chi_a = rng.chisquare(n, draws) / n
    chi_b = rng.chisquare(1, draws)
    normal = rng.standard_normal(draws)
    out = np.ones(a.shape)
    for j in np.flatnonzero(np.isfinite(a) & np.isfinite(b) & (a + b > 0)):
        s_j = np.sqrt(np.log1p(max(float(np.nan_to_num(a_rel_var[j])), 0.0)))
        ratio = np.sqrt((a[j] * chi_a * np.exp(s_j * normal) + b[j] * chi_b)
                        / (a[j] + b[j]))
        lo, hi = 0.5, 10.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if np.mean(2.0 * normal_cdf(z * mid * ratio) - 1.0) < level:
                lo = mid
            else:
                hi = mid
        out[j] = 0.5 * (lo + hi)
    return out


def spread_at(level_fits: dict[float, np.ndarray], tau: float) -> np.ndarray:
    r"""(16,) the replicates' spread per coordinate at noise level ``tau``, interpolated
    from replicate fits at trial levels (``level_fits``: τ → (k, 16) fits): through the
    two levels nearest τ (in log τ), :math:`\log s = \log s_a + \alpha(\log\tau -
    \log\tau_a)` with α = :func:`noise_exponent` (clipped to [0, 1], so the line does
    not run away beyond the levels).  The slopes' design is scaled by it: scaled by the
    spread at the first, rough level instead (the 8-bit rounding floor where the codec's
    error hides the noise), the design on a 32 × 32 silver sphere at quality 80 spanned
    about 1 spread, not 6, and its Jacobian came out with condition numbers of 100-550
    (5-10 on the other cases)."""
    levels = sorted(level_fits, key=lambda t: abs(np.log(t / tau)))[:2]
    sds = [np.asarray(level_fits[t], float).std(axis=0, ddof=1) for t in levels]
    if len(levels) < 2:
        return sds[0]
    (ta, tb), (sa, sb) = levels, sds
    alpha = noise_exponent(sa, sb, ta, tb)
    return sa * np.exp(alpha * np.log(tau / ta))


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
    """A replicate target (H, W, 3 or 4, as the view's) of a lossy ``view``: ``clean``
    (H, W, 3: the render at the fitted material on its background, :func:`background`)
    plus N(0, τ²) per linear entry (everywhere: the noise was in the image before it was
    compressed; clipped to [0, 1] as the file's codes are), quantised to the file's 8-bit
    codes in its encoding and put through its codec.  The target's alpha is kept, if it
    has one (a JPEG has none)."""
    target = np.asarray(view.target, float)
    rgb = clean + rng.normal(0.0, tau, clean.shape) if tau > 0 else clean
    codes = np.rint(_encode(rgb, view.encoding) * 255.0).astype(np.uint8)
    decoded = _decode(view.lossy.round_trip(codes).astype(float) / 255.0, view.encoding)
    out = target.copy()  # (its alpha, if it has one: a JPEG has none)
    out[..., :3] = decoded
    return out


def residual_variance(views, x: np.ndarray, model: str | None,
                      targets: Sequence[np.ndarray] | None = None) -> float:
    """Mean squared RGB residual (target − render at x) over the object pixels of the
    lossy views (``targets`` replacing their targets when given)."""
    return _mean_square_difference(views, x, model, targets, lambda v, rgb, inside: rgb)


def _mean_square_difference(views, x, model, targets, reference) -> float:
    """Mean of (target − reference(view, render at x, object mask))² over the object RGB
    entries of the lossy views (``targets`` replacing their targets when given) that a
    fit keeps: those a view's :attr:`~phongfit._fit.objective.View.white_margin` leaves
    out as saturated (codes from 255 − margin up, in that target) are not counted, as
    the fit does not count them."""
    total, count = 0.0, 0
    k = 0
    for v in views:
        if v.lossy is None:
            continue
        rgb, inside = v.rendered(x, model)
        t = np.asarray(v.target if targets is None else targets[k], float)[..., :3]
        k += 1
        kept = np.broadcast_to(inside[..., None], t.shape)
        if v.white_margin > 0 and v.quantization_step is not None:
            kept = kept & (_codes(v, t) < _codes(v, 1.0) - int(v.white_margin))
        d = (t - reference(v, rgb, inside))[kept]
        total += float(np.sum(d ** 2))
        count += d.size
    return total / max(count, 1)


def _codes(view, linear) -> np.ndarray:
    """The 8-bit (or ``view.quantization_step``) codes of linear values in the view's
    file encoding."""
    return np.rint(_encode(linear, view.encoding) / float(view.quantization_step))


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
            views, result = _without_white_ringing(result, views, refit, model)
            return _corrected(result, views, refit, model, replicates,
                              _seed_of(views, seed))
        except (InputError, FloatingPointError, np.linalg.LinAlgError) as exc:
            why = f"a replicate could not be fitted: {exc}"
    return dataclasses.replace(result, extra={**result.extra, "lossy": {
        "codec": codec, "not_corrected": why}})


MAX_WHITE_MARGIN = 32
"""The most codes below white :func:`white_margin` takes as saturated."""


def white_margin(views, x: np.ndarray, model: str | None, spread: float) -> int:
    r"""How many codes below white the codec spreads a highlight clipped at white over:
    255 minus the lowest code of the codec's image of the render at x,
    :math:`C(\text{render}(x))` (:func:`simulate` with τ = 0 on its :func:`background`,
    ``spread`` its threshold), over the entries that are clipped: those whose render is
    at or above white, and those the file itself has at 255 (taken as white in the
    render), the most over the lossy views (at most :data:`MAX_WHITE_MARGIN`); 0 when
    none is.  The file's own 255s count because the fit may not clip where the file
    does: the ringing it is to remove pulls the fit's highlight down (brass 32² at
    quality 90: in 1 of 10 fits ks.r came out at 0.55 for 0.99, a highlight below white).

    Why: the fit leaves out a saturated entry (code 255: its value is only known to be
    ≥ 1), but a JPEG's DCT rounding and chroma averaging decode a clipped highlight to
    codes from 255 down to some 245 at quality 80 (brass's red and green), and those
    entries were fitted as measurements of unclipped values below white: they pulled
    its specular colours 20-25 replicate spreads low, and which of them fell below 255
    changed with the noise, so that the corrected estimate had two branches (ks.g
    covered 77.5 % over 40 fits)."""
    margin = 0
    for v in views:
        if v.lossy is None or v.quantization_step is None:
            continue
        clean, inside = v.rendered(x, model)
        top = _codes(v, 1.0)
        saturated = _codes(v, np.asarray(v.target, float)[..., :3]) >= top
        clipped = inside[..., None] & ((clean >= 1.0) | saturated)
        if not clipped.any():
            continue
        clean = np.where(clipped, np.maximum(clean, 1.0), clean)
        coded = simulate(v, background(v, clean, inside, spread), 0.0, None)[..., :3]
        margin = max(margin, int(top - _codes(v, coded)[clipped].min()))
    return min(margin, MAX_WHITE_MARGIN)


def _without_white_ringing(result, views, refit, model):
    """(views, result): the lossy views with their :func:`white_margin` at the fit and
    the target refitted with it (started at the fit; once more if the margin at the
    refit is wider), or both unchanged when nothing is clipped at white (or the refit
    does not converge)."""
    margin, out = 0, (views, result)
    for _ in range(2):  # again at the refit, which may clip more
        x_hat = np.asarray(out[1].x, float)
        spread = 2.0 * float(np.sqrt(residual_variance(views, x_hat, model)))
        wider = white_margin(views, x_hat, model, spread)
        if wider <= margin:
            break
        margin = wider
        marked = [dataclasses.replace(v, white_margin=margin) if v.lossy is not None
                  else v for v in views]
        # fitted as the replicates are (lossy=None: refit does not correct)
        again = refit([dataclasses.replace(v, lossy=None) for v in marked], x_hat)
        if not again.converged:
            break
        out = (marked, again)
    return out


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
            clean, inside = v.rendered(x, model)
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

    def advance(u: np.ndarray, delta: np.ndarray, spread=None) -> np.ndarray:
        """u − delta, the step at most :data:`TRUST_SPREADS` spreads in any coordinate
        (:func:`trusted`), colours kept ≥ 0."""
        nxt = np.where(free, u - trusted(delta, spread, free), u_hat)
        colours = np.arange(P.NUM_PARAMS) != P.SHININESS
        return np.where(colours, np.maximum(nxt, 0.0), nxt)

    def step(u: np.ndarray, m: np.ndarray, jac, spread=None) -> np.ndarray:
        """The damped Newton step towards m(u) = û (``jac`` the map's (16, 16) Jacobian,
        or a scalar slope; :func:`newton_step`), taken by :func:`advance`."""
        return advance(u, newton_step(jac, m - u_hat, free, spread), spread)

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
    # the map's Jacobian: the codec's, computed (codec_response), checked row by row
    # against antithetic pairs u1 ± D_i∘Δ along orthogonal sign columns (module docstring):
    # the design's row replaces the computed one where they differ beyond its noise
    tau_hat = float(np.exp(log_tau))
    sd_tau = spread_at(level_fits, tau_hat)
    signs = np.zeros((_design_size(int(free.sum())), P.NUM_PARAMS))
    signs[:, free] = hadamard_columns(int(free.sum()))
    centre, delta = _design_centre(u1, 0.5 * PROBE_SPREADS * sd_tau, free)
    active = delta > 0
    paired = taus[np.arange(len(signs)) % len(taus)]
    plus = fits(centre + signs * delta, paired)[0]
    minus = fits(centre - signs * delta, paired)[0]
    # τ̂ is uncertain (log-sd w): the codec's response averaged over τ̂·e^{±√3 w} and τ̂
    # (3-point Gauss–Hermite), as the replicates' noise levels spread over it
    w_tau = min(float(log_tau_sd), MAX_LOG_NOISE_SD)
    response = CodecResponse(views, centre, tau_hat * np.exp(w_tau * np.sqrt(3.0)
                                                            * np.array([-1.0, 0.0, 1.0])),
                             active, lambda v, u: v.rendered(_from_search(u), model),
                             weights=(1.0, 4.0, 1.0),
                             excess_sigma=float(result.extra.get("noise_excess_sigma", 0.0)))
    measured = design_jacobian(signs, delta, plus, minus)
    noise = design_noise(signs, delta, plus, minus, measured, sd_tau, active)
    _, from_design = checked_rows(response.jacobian(delta, joint=True), measured, noise,
                                  active)
    # m̄(u1) from the replicates at the trial level nearest τ̂ (the design's mean is
    # biased by the map's curvature over ±Δ: by 2-3 spreads on the pearl sphere)
    nearest = min(level_fits, key=lambda t: abs(np.log(t / tau_hat)))
    jac, _ = interval_jacobian(response, measured, from_design, np.diag(sd_tau ** 2),
                               active, sd_tau)
    u2 = step(u1, level_fits[nearest].mean(axis=0), jac, sd_tau)
    us, rv, _ = fits(u2, taus)
    (tau_a, fits_a), (tau_b, fits_b) = list(level_fits.items())[:2]
    alpha = noise_exponent(fits_a.std(axis=0, ddof=1), fits_b.std(axis=0, ddof=1),
                           tau_a, tau_b)
    cov = np.cov(us, rowvar=False)
    jac, _ = interval_jacobian(response, measured, from_design, cov, active, sd_tau)
    u3 = step(u2, us.mean(axis=0), jac, sd_tau)
    # a last step from u3: m̄(u3) = m̄(u2) + the paired change of k_bias replicates
    # (the same noise at two close points: far less noisy than a fresh mean)
    near = fits(u3, taus[:k_bias])[0]
    m3 = us.mean(axis=0) + (near - us[:k_bias]).mean(axis=0)
    # how far the fixed point still is: the whole last step, before the trust region and
    # the colours' bound cut it (a step cut to ks.b = 0 is not a small step)
    last = np.where(free, newton_step(jac, m3 - u_hat, free, sd_tau), 0.0)
    ut = advance(u3, last, sd_tau)
    tau = float(np.sqrt(np.mean(np.square(taus))))
    corrected = np.where(free, _from_search(ut), x_hat)
    # the replicates' scatter through the inverse map (× (1 + 1/K): the mean's own
    # noise), and the last step: the fixed point is known only to about that step
    a_part = mapped_variance(jac, cov, active) * (1.0 + 1.0 / len(us))
    a_rel = mapped_variance_noise(jac, cov, noise * from_design[:, None], active,
                                  np.random.default_rng([seed, 5]))
    factor = coverage_factor(np.nan_to_num(a_part), last ** 2, len(us),
                             np.nan_to_num(a_rel), np.random.default_rng([seed, 6]))
    spread = np.sqrt(a_part + last ** 2) * factor
    spread[P.SHININESS] *= corrected[P.SHININESS]  # se(n) = n·se(log n)
    # a coordinate the replicates do not move (all at its bound: red plastic's ka.g = 0)
    # keeps the fit's own standard error: a spread of 0 would claim it known exactly
    spread = np.where(free & ~active, np.asarray(result.stderr, float), spread)
    slope = np.diag(jac)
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
        # codes below white also taken as saturated (white_margin; 0: none clipped)
        "white_margin": max(int(v.white_margin) for v in lossy),
        "noise_sigma_before_codec": tau,  # RMS of the τ_i
        "noise_sigma_estimate": float(np.exp(log_tau)),  # τ̂ (codec_residual)
        "noise_sigma_log_stderr": log_tau_sd,  # se(log τ̂) (inf: not told apart)
        "residual_rms_observed": float(np.sqrt(s_obs)),
        "residual_rms_replicates": float(np.sqrt(np.mean(rv))),
        # (16,) vectors, NaN where not fitted (FIT.json: per-field, null)
        "bias": np.where(free, bias, np.nan),
        "slope": np.where(free, slope, np.nan),  # ∂m_j/∂u_j (u: log n)
        "jacobian_rows_from_design": [P.NAMES[j] for j in np.flatnonzero(from_design)],
        "replicate_spread": np.where(free, us.std(axis=0, ddof=1), np.nan),  # s*_j
        "last_step": np.where(free, last, np.nan),  # the last step, uncut (search coords)
        "coverage_factor": np.where(free, factor, np.nan),  # k (coverage_factor)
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


def design_noise(signs: np.ndarray, delta: np.ndarray, plus: np.ndarray, minus: np.ndarray,
                 measured: np.ndarray, spread: np.ndarray, active: np.ndarray) -> np.ndarray:
    r"""(16, 16) the standard deviation of each entry of the design's Jacobian
    (:func:`design_jacobian`): :math:`\sigma_{e,j}/(2\Delta_k\sqrt N)`, the pairs'
    scatter about the linear map :math:`\sigma_{e,j} = \rho\,s_j` (``spread`` = s) with
    one ratio ρ pooled over the rows from the residuals
    :math:`e_i = f^+_i - f^-_i - 2\hat J(D_i\circ\Delta)` (N − p degrees of freedom per
    row, p the active coordinates).  0 outside the active block."""
    idx = np.flatnonzero(active)
    out = np.zeros((signs.shape[1], signs.shape[1]))
    n, p = signs.shape[0], idx.size
    if p == 0 or n <= p:
        return out
    resid = (plus - minus) - 2.0 * (signs * delta) @ measured.T
    ratio2 = np.mean(np.sum(np.square(resid[:, idx]), axis=0) / (n - p)
                     / np.square(spread[idx]))
    sigma_e = np.sqrt(ratio2) * spread[idx]
    out[np.ix_(idx, idx)] = sigma_e[:, None] / (2.0 * delta[idx][None, :] * np.sqrt(n))
    return out


ROW_CHECK_P = 0.999
"""A computed Jacobian row is replaced by the design's when their difference's χ² (in the
design's noise) exceeds this quantile."""


def checked_rows(computed: np.ndarray, measured: np.ndarray, noise: np.ndarray,
                 active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r"""(J, from_design): the computed Jacobian (:class:`~phongfit._fit.codec_response.
    CodecResponse`, noise-free but first order, without the codes' saturation) with
    row j replaced by the design's where :math:`T_j = \sum_k ((\hat J_{jk} -
    J^c_{jk})/\epsilon_{jk})^2` (ε = ``noise``, :func:`design_noise`) exceeds the
    :data:`ROW_CHECK_P` quantile of :math:`\chi^2_p` (p the active coordinates;
    :func:`~phongfit._fit.adequacy.chi2_sf`, the model-adequacy test's own χ² tail).  On
    the pearl sphere (kd.r = 1: a saturated red) the red rows differ by 0.4-0.6
    spreads against a noise of 0.06 and are taken from the design; elsewhere the
    computed rows are kept: the design's noise (a spectral norm of about 0.4 for a
    10 × 10 J) would swamp the small singular values the codec makes."""
    idx = np.flatnonzero(active)
    jac = np.array(computed, float)
    from_design = np.zeros(jac.shape[0], bool)
    if idx.size == 0:
        return jac, from_design
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (measured - computed)[np.ix_(idx, idx)] / noise[np.ix_(idx, idx)]
    t = np.sum(np.square(np.nan_to_num(z)), axis=1)
    from_design[idx] = [chi2_sf(float(tj), int(idx.size)) < 1.0 - ROW_CHECK_P for tj in t]
    jac[from_design] = measured[from_design]
    return jac, from_design


def _block(jac: np.ndarray, free: np.ndarray) -> np.ndarray:
    """The indices of the Jacobian's fitted block: free coordinates with a column."""
    return np.flatnonzero(free & np.any(jac != 0, axis=0))


STEP_DAMPING = 0.03
r"""λ of the steps' regularised inverse (:func:`newton_step`), in replicate spreads: a
direction in which the map's singular value σ is below it (the codec keeps almost
nothing of it) is not stepped along in full, since :math:`J^{-1}` would turn the
replicate mean's own noise (about 0.2 spreads for K = 24) into a step of 0.2/σ spreads,
far beyond where the linear map holds (the undamped steps diverged on the silver sphere
at quality 80 with the local J).  It is small: the standard errors are those of the
undamped inverse (:func:`mapped_variance`), and an estimate that has not travelled the
whole way is no longer that inverse's (with λ = 0.1 the intervals were 15-25 % wider
than the estimates' scatter on four cases, and 0.03 covered 92.5-97.5 % on the silver
sphere, against 97.5-100 %)."""


def newton_step(jac, r: np.ndarray, free: np.ndarray, spread: np.ndarray | None = None,
                damping: float = STEP_DAMPING) -> np.ndarray:
    r"""The step :math:`J^{+}_\lambda r` over the fitted block (a scalar ``jac``:
    r / jac): in units of the replicate spreads s (``spread``; :math:`J_s = S^{-1} J S`,
    S = diag s, SVD :math:`J_s = U\,\mathrm{diag}\,\sigma\,V^\top`) the Tikhonov
    inverse :math:`V\,\mathrm{diag}(\sigma/(\sigma^2 + \lambda^2))\,U^\top`, λ =
    ``damping`` (:data:`STEP_DAMPING`): :math:`1/\sigma` for σ ≫ λ, nearly 0 for σ ≪ λ.
    Coordinates outside the block (no column: replicates that do not move) step by r."""
    if np.ndim(jac) == 0:
        return np.asarray(r, float) / float(jac)
    out = np.array(r, float)
    idx = _block(jac, free)
    if idx.size:
        s = np.ones(jac.shape[0]) if spread is None else np.asarray(spread, float)
        inv = _scaled_inverse(jac, idx, s, lambda sv: sv / (sv ** 2 + damping ** 2))
        out[idx] = inv @ out[idx]
    return out


SINGULAR_FLOOR = 0.05
r"""The smallest singular value of the map's Jacobian (in replicate spreads) that the
standard errors use (:func:`mapped_variance`): the computed J is known to about 0.05 per
entry (0.073 RMS against a brute-force estimate whose own noise is 0.056), so a direction
the codec removes entirely (σ = 0: every colour row the same, the luminance) gets a
standard error of 1/0.05 = 20 spreads, not a pseudo-inverse's 0 (which dropped it: a
32 × 32 silver sphere at quality 80 with τ̂ a quarter of the truth got a z of 4.4 on
ks.r)."""


TRUST_SPREADS = 6.0
"""The longest step of the bias solve in any coordinate, in replicate spreads: the linear
map is a local model, and on a brass sphere at quality 80 (ks.r = 0.99: a saturated
highlight) uncut steps sent n from 28 to 3 or 53 and ks.b to its bound 0 with standard
errors of a twentieth of the move.  The cut steps leave the fixed point unreached there,
and the last (uncut) step then widens the standard error."""


def trusted(step: np.ndarray, spread: np.ndarray | None, free: np.ndarray,
            limit: float = TRUST_SPREADS) -> np.ndarray:
    """``step`` scaled down as a whole (its direction kept) so that no fitted coordinate
    moves more than ``limit`` spreads; unchanged without spreads."""
    if spread is None:
        return step
    s = np.asarray(spread, float)
    ok = free & (s > 0)
    if not ok.any():
        return step
    reach = float(np.max(np.abs(step[ok]) / s[ok]))
    return step * min(1.0, limit / reach) if reach > 0 else step


def _scaled_svd(jac: np.ndarray, idx: np.ndarray, spread: np.ndarray):
    r"""(s, U, σ, Vᵀ): the block ``idx`` of J in units of the spreads s (``spread`` over
    the block, 1 where it is 0), :math:`S^{-1}JS = U\,\mathrm{diag}\,\sigma\,V^\top`."""
    s = np.where(spread[idx] > 0, spread[idx], 1.0)
    return (s, *np.linalg.svd(jac[np.ix_(idx, idx)] * s[None, :] / s[:, None]))


def _scaled_inverse(jac: np.ndarray, idx: np.ndarray, spread: np.ndarray,
                    shrink) -> np.ndarray:
    """J⁻¹ on the block ``idx`` through the SVD of J in spread units, each singular value
    σ inverted as ``shrink(σ)``."""
    s, u, sv, vt = _scaled_svd(jac, idx, spread)
    return (s[:, None] * (vt.T * shrink(sv)[None, :]) @ u.T) / s[None, :]


def mapped_variance(jac: np.ndarray, cov: np.ndarray, active: np.ndarray,
                    floor: float = SINGULAR_FLOOR) -> np.ndarray:
    r"""(16,) :math:`\operatorname{diag}(J^{-1}\Sigma J^{-\top})`: the variance of
    :math:`\tilde u = m^{-1}(\hat u)` to first order (Σ = ``cov``, the replicates'
    covariance), with J's singular values in units of the replicates' spreads taken ≥
    ``floor`` (:data:`SINGULAR_FLOOR`); Σ's own diagonal outside the block.

    A direction :math:`v_k` whose singular value is below the floor is one the codec
    nearly removes, and with it the replicates' noise along its image :math:`u_k`
    (:math:`n_k = u_k^\top\Sigma_s u_k` ≪ 1 in spread units: the chroma of a small
    highlight carries neither the colour nor its noise).  There the estimate is not
    known at all (the correction cannot move it), so its variance along :math:`v_k` is
    at least :math:`1/\text{floor}^2` spreads², not :math:`n_k/\text{floor}^2` (which
    gave ks.b on a 32 × 32 silver sphere at quality 80 a standard error of half a
    spread and a z of 14)."""
    out = np.array(np.diag(cov), float)
    idx = _block(jac, active)
    if idx.size:
        s, u, sv, vt = _scaled_svd(jac, idx, np.sqrt(np.maximum(np.diag(cov), 0.0)))
        noise = cov[np.ix_(idx, idx)] / (s[:, None] * s[None, :])  # Σ in spread units
        inverse = (vt.T / np.maximum(sv, floor)[None, :]) @ u.T
        scaled = inverse @ noise @ inverse.T
        low = sv < floor
        if low.any():
            along = np.einsum("ik,ij,jk->k", u[:, low], noise, u[:, low])
            scaled = scaled + (vt[low].T * (np.maximum(1.0 - along, 0.0) / floor ** 2)) \
                @ vt[low]
        out[idx] = np.diag(scaled) * s ** 2
    return out


INTERVAL_ITERATIONS = 6

INTERVAL_SETTLED = 1.5
"""The factor by which the last two rounds of :func:`interval_jacobian` may still differ
in a coordinate's standard error before its widest round is taken instead."""


def interval_jacobian(response: CodecResponse, measured: np.ndarray, from_design: np.ndarray,
                      cov: np.ndarray, active: np.ndarray, spread: np.ndarray,
                      iterations: int = INTERVAL_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    r"""(J, se): the map's Jacobian over the scale of the intervals it gives.  Through
    the JPEG codec's rounding the mean fit is a staircase at small scales and smooth at
    large ones, so J depends on the range it is taken over (on the silver sphere at
    quality 80 its smallest singular value, in replicate spreads, was 0.03 over ±2
    spreads, 0.11 over ±12, 0.30 over ±50).  What an interval ±1.96 se needs is the
    secant across it: J's columns are computed (:meth:`CodecResponse.jacobian`) with
    each coordinate's range ±1.96 se_k, se = sqrt(diag J⁻¹ΣJ⁻ᵀ) (``cov`` = Σ) from that J,
    rows ``from_design`` replaced by the design's (``measured``), iterated from se =
    ``spread``.  The plain iteration alternates between two values, so each round takes
    the geometric mean of the old and the new se.

    Where the codec nearly removes a direction the staircase has no fixed point at these
    scales: J's entries there swing with the range (0.05 to 0.5 on the blue colours of a
    48 × 48 silver sphere at quality 60) and the iteration with them, and the J it
    stopped at gave ka.b a standard error of 0.03 spreads and a z of -71.  When the last
    two rounds' se still differ by more than a factor :data:`INTERVAL_SETTLED` in some
    coordinate, the round whose J gives the largest standard errors (summed in log over
    the active coordinates) is taken: the interval is then the widest the iteration
    visited, not wherever it stopped (J over the geometric mean of the rounds' se still
    gave z up to 13 there; the widest round covers, too widely: RMS z 0.24)."""
    se = np.array(spread, float)
    jac = np.zeros_like(measured)
    rounds = []
    for _ in range(int(iterations)):
        jac = response.jacobian(Z95 * se)
        jac[from_design] = measured[from_design]
        new = np.sqrt(np.maximum(mapped_variance(jac, cov, active), 0.0))
        new = np.where(np.isfinite(new), new, se)
        rounds.append((jac, new))
        se = np.sqrt(se * new)
    if len(rounds) >= 2 and np.any(active):
        with np.errstate(divide="ignore", invalid="ignore"):
            change = np.abs(np.log(rounds[-1][1][active] / rounds[-2][1][active]))
        if np.any(~(change <= np.log(INTERVAL_SETTLED))):
            def width(r):
                return float(np.sum(np.log(np.maximum(r[1][active], np.finfo(float).tiny))))
            jac, se = max(rounds, key=width)
    return jac, se


def mapped_variance_noise(jac: np.ndarray, cov: np.ndarray, noise: np.ndarray,
                          active: np.ndarray, rng: np.random.Generator,
                          draws: int = 200) -> np.ndarray:
    r"""(16,) the relative variance of :func:`mapped_variance` from the Jacobian's own
    noise (``noise``: per entry, 0 for computed rows), by ``draws`` perturbed Jacobians;
    robust (the median absolute deviation, ×1.4826, over the median: a draw that makes
    J nearly singular does not dominate).  0 where J has no noise."""
    out = np.zeros(jac.shape[0])
    if not np.any(noise):
        return out
    samples = np.array([mapped_variance(jac + noise * rng.standard_normal(jac.shape), cov,
                                        active) for _ in range(int(draws))])
    med = np.median(samples, axis=0)
    mad = 1.4826 * np.median(np.abs(samples - med), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.square(mad / med)
    return np.where(np.isfinite(rel), rel, 0.0)


PROBE_SPREADS = 6.0
"""The span 2Δ of the slopes' design, in replicate standard deviations per coordinate:
with N = 16 pairs whose differences scatter about √2 spreads (the codec's rounding), the
slope is then known to about √2 / (6√16) ≈ ±0.06 (:func:`design_jacobian`); the span is
still small against the bias (5 spreads for the shininess on the jade sphere), and the
design's curvature cancels (antithetic pairs).  With 4 spreads the effective slopes
scattered ±0.15 from fit to fit, and a fit whose slope came out high was both
under-corrected and given too short an error bar."""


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
    the 8-bit rounding noise ``floor``); a third at the first estimate (unless within
    10 % of a level), and the estimate is read again from the bracket around ``d_obs``.
    The third level is always taken: the codec residual is convex in log τ, so the chord
    between levels 4× apart reads τ̂ low (from the calibration in :func:`codec_residual`,
    0.0033 for a truth of 0.004; measured, τ̂ median 0.0031-0.0039 on 40-fit cases
    before, and 0.0039 on jade's with it).  Then :func:`log_noise_level` and
    :func:`stratified_noise_levels`."""
    tau_a, d_a = first
    up = d_obs > float(np.mean(d_a)) or tau_a / NOISE_LEVEL_RATIO < floor
    tau_b = tau_a * NOISE_LEVEL_RATIO if up else tau_a / NOISE_LEVEL_RATIO
    levels, d = [tau_a, tau_b], [list(d_a), list(trial(tau_b))]
    est, sd = log_noise_level(levels, d, d_obs)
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
    out = target.copy()
    out[..., :3] = rgb
    return out

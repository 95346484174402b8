r"""How the mean fit of a JPEG target responds to the material: the codec to first order.

A lossy target is :math:`y = C(r(x) + \varepsilon)` (:mod:`phongfit._fit.lossy`), and the
bias correction solves :math:`m(\tilde x) = \hat x` for the mean-fit map
:math:`m(x) = E[\text{fit}(C(r(x) + \varepsilon))]`.  Its Jacobian :math:`J = \partial
m/\partial x` sets the correction's steps and the standard errors
(:math:`\operatorname{cov}\tilde x \approx J^{-1}\Sigma J^{-\top}`).  Measuring J from
refits of replicates is costly and noisy: 16 antithetic pairs know each entry to about
0.06 (in units of the replicates' spreads), so a 10 × 10 J is known only to a spectral
norm of about 0.4, while the codec can make J nearly singular (on a 32 × 32 silver sphere
at quality 80 its smallest singular values are 0.04-0.07: the chroma of a small highlight
does not survive 4:2:0 subsampling and coarse chroma quantisation, so the fit's specular
colours follow the highlight's luminance, not its colour).  This module computes J
instead, from the file's own codec settings.

The codec, linearised
---------------------
A JPEG encoder (libjpeg, as Pillow and OpenImageIO use it) maps the 8-bit sRGB codes to
JFIF YCbCr (:data:`YCC`), averages each 2 × 2 (4:2:0) or 2 × 1 (4:2:2) block of the
chroma planes, takes the orthonormal 8 × 8 DCT of each plane's blocks (edges replicated
to whole blocks) and rounds every coefficient :math:`a` to a multiple of its table entry
Q.  The decoder multiplies back, inverts the DCT, upsamples the chroma with libjpeg's
"fancy" triangle filter (3/4, 1/4 per axis) and converts back to RGB.  Everything except
the rounding is linear.  The rounding is not differentiable, but its *mean* under the
noise is: with Gaussian noise of standard deviation s on the coefficient,

.. math:: \frac{d}{da}E\Bigl[Q\,\mathrm{round}\Bigl(\frac{a + e}{Q}\Bigr)\Bigr]
          = \sum_k \frac{Q}{s}\,\varphi\Bigl(\frac{a - (k + \frac12)Q}{s}\Bigr)
          = g(a; Q, s)

(:func:`dither_gain`): 1 where the noise spans several steps (s ≳ Q/2), close to 0 for a
coefficient whose noise is far smaller than its step and which sits between two
thresholds (its rounding ignores small changes of the image: JPEG's dead zone), and up
to :math:`Q/(s\sqrt{2\pi})` next to a threshold.  That last case makes the local
derivative jump with the material; what the correction needs is the response over the
scale the fits scatter on, so the gain is averaged over the coefficient's own excursion
when coordinate k moves by ±2 replicate spreads :math:`\sigma_k` (uniform: standard
deviation :math:`w = |\partial a/\partial u_k|\,2\sigma_k/\sqrt3`), which for a Gaussian
window is the same gain with :math:`s^2 + w^2` (:meth:`LinearisedJpeg.response`).  The
coefficient noise s comes from the pixels' code noise: the pre-codec noise τ through the
sRGB curve, :math:`255\,\tau\,d\,\mathrm{enc}/d\,\mathrm{lin}`, and the 8-bit rounding,
1/12 code², through the colour transform and the chroma averaging (block means).

The fit, linearised
-------------------
A target's fit is least squares weighted by the noise of its entries
(:mod:`phongfit._fit.objective`): the quantisation width of the codes and, since a JPEG's
residual is far above that width, the excess noise the residual shows
(:func:`phongfit._fit.engine._residual_noise_views`, ``excess_sigma`` here): in code
units the weight of an entry is :math:`\omega = 1/(1/12 + c'^2\tau_e^2)`, c' the codes
per linear unit, so bright entries count far more than dark ones.  Decoded codes at 0 or
255 are censored (weight 0; from 255 minus the view's ``white_margin`` on, where a
highlight is clipped: :func:`phongfit._fit.lossy.white_margin`); which are depends on the
noise, so the fit's mean response
counts each entry with the chance P that it is kept and the mean response G of its
term of the normal equations (:func:`censored_response`, from the decoded codes' mean
and scatter, :meth:`LinearisedJpeg.decoded_moments`).  With :math:`A = \partial\,
\mathrm{codes}(r)/\partial u` (the render's Jacobian in code units, by central
differences in the search coordinates u: log n for n), B the same for the codes' *mean*
(:func:`mean_code_slope`: 0 where a highlight is clipped at white before the codec) and
D the linearised codec,

.. math:: J = (A^\top\Omega P A)^{-1} A^\top \Omega G\, D B

(:class:`CodecResponse`): the fit of the codec's response to each column.  Without a
codec D = I and J = I.  Checked against J measured by brute force:

* 40 replicates with common noise at ±2 spreads in each coordinate (840 refits) on the
  32 × 32 silver sphere at quality 80: the entries agreed to 0.072 RMS in spread units
  (the brute-force estimate's own noise is about 0.056);
* 24 replicates at ±3 spreads (504 refits) on the 32 × 32 jade sphere at quality 95:
  0.050 RMS (0.091 with the codes' weights and no censoring, as this module computed
  before: the fit's ambient colours follow the codec's change 0.9, not 0.65-0.77), and
  :math:`\sqrt{\operatorname{diag}J^{-1}\Sigma J^{-\top}}` on ka and kd 1.15-1.31
  spreads against 1.14-1.29 from the brute-force J (1.30-1.77 before; the corrected
  estimates of 200 fits scattered 1.09-1.49 times the uncorrected ones);
* ``tests/test_codec_response.py`` repeats the check on a 16 × 16 jade sphere at
  quality 70 (4 columns, 24 replicates: 0.068 RMS, both 0.3 from the identity), and
  checks the linearised codec, its decoded moments and the censored response against
  Pillow's own round trips and Monte Carlo.

What it leaves out: the clipping of the decoded values beyond the censoring, libjpeg's
integer arithmetic, and the fit's nonlinearity beyond first order.
:mod:`phongfit._fit.lossy` therefore checks J against the replicates' antithetic design
and keeps the design's value in a row where they differ by more than the design's noise
(:func:`~phongfit._fit.lossy.checked_rows`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

YCC = np.array([[0.299, 0.587, 0.114],
                [-0.168736, -0.331264, 0.5],
                [0.5, -0.418688, -0.081312]])
"""JFIF's RGB → YCbCr (rows Y, Cb, Cr; the 128 offset of Cb and Cr is added apart)."""

_INVERSE = np.linalg.inv(YCC)


def _dct_matrix() -> np.ndarray:
    n = np.arange(8)
    c = np.cos(np.pi * (2 * n[None, :] + 1) * n[:, None] / 16.0) * np.sqrt(2.0 / 8.0)
    c[0] /= np.sqrt(2.0)
    return c


DCT8 = _dct_matrix()
"""The orthonormal 8-point DCT-II (rows: frequencies); JPEG's FDCT is its 2-D form."""


def dither_gain(a: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    r""":math:`g(a; Q, s) = \frac{d}{da} E[Q\,\mathrm{round}((a + e)/Q)]`, e ~ N(0, s²): the
    mean slope of a uniform quantiser of step Q under Gaussian noise (module docstring),
    :math:`\sum_k (Q/s)\,\varphi((a - (k + \frac12)Q)/s)` over the thresholds within 8 s
    of a where s < 0.3 Q, else by Poisson summation, the same sum as
    :math:`1 + 2\sum_{m \ge 1} (-1)^m e^{-2\pi^2 m^2 s^2/Q^2}\cos(2\pi m a/Q)` (4 terms:
    the fifth is below e⁻⁴⁴): 1 on average over a, → 1 for s ≫ Q."""
    full = np.broadcast_arrays(np.asarray(a, float), np.asarray(q, float),
                               np.maximum(np.asarray(s, float), 1e-9))
    shape = full[0].shape
    a, q, s = (x.ravel() for x in full)
    out = np.empty(a.size)
    r = s / q
    wide = r >= 0.3
    aw, qw, rw = a[wide], q[wide], r[wide]
    fourier = np.ones(aw.size)
    for m in range(1, 5):
        fourier += 2.0 * (-1) ** m * np.exp(-2.0 * (np.pi * m * rw) ** 2) \
            * np.cos(2.0 * np.pi * m * aw / qw)
    out[wide] = fourier
    an, qn, sn = a[~wide], q[~wide], s[~wide]
    k0 = np.floor(an / qn)
    narrow = np.zeros(an.size)
    for j in range(-3, 4):  # within 3.5 steps: 8 s < 2.4 Q
        t = ((k0 + j + 0.5) * qn - an) / sn
        narrow += np.exp(-0.5 * t * t)
    out[~wide] = narrow * qn / (sn * np.sqrt(2.0 * np.pi))
    return out.reshape(shape)


def dither_mean(a: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    r""":math:`E[Q\,\mathrm{round}((a + e)/Q)] - Q\,k_0`, e ~ N(0, s²), with
    :math:`k_0 = \lfloor a/Q \rfloor` (the mean itself, less a whole number of steps
    that two nearby a share): the integral of :func:`dither_gain`, for exact secants
    (:meth:`LinearisedJpeg.response` with ``secant``), by the 9 thresholds within 4.5 Q
    of a.  s is capped at Q: there the mean's ripple about a straight line is below
    3·10⁻⁹ of a step (:math:`e^{-2\pi^2}/\pi`) and the thresholds left out add below
    10⁻⁵."""
    a, q, s = np.broadcast_arrays(np.asarray(a, float), np.asarray(q, float),
                                  np.clip(np.asarray(s, float), 1e-9, None))
    s = np.minimum(s, q)
    k0 = np.floor(a / q)
    out = np.zeros(a.shape)
    for j in range(-4, 5):
        t = (k0 + j + 0.5) * q
        out += q * (normal_cdf((a - t) / s) - (j < 0))
    return out


def dither_variance(a: np.ndarray, q: np.ndarray, s: np.ndarray) -> np.ndarray:
    r""":math:`\operatorname{Var}[Q\,\mathrm{round}((a + e)/Q)]`, e ~ N(0, s²): the
    quantised coefficient's scatter, :math:`s^2 + Q^2/12` where the noise spans the
    steps (s ≥ Q: the rounding error is then uniform and independent of e but for a
    ripple of relative size :math:`e^{-2\pi^2 s^2/Q^2}` ≤ 3·10⁻⁹; at s = Q/2 it is still
    2.5 %), else by the 9 levels within 4.5 Q of a (0 for a coefficient whose noise never
    crosses a threshold: JPEG's dead zone)."""
    a, q, s = np.broadcast_arrays(np.asarray(a, float), np.asarray(q, float),
                                  np.clip(np.asarray(s, float), 1e-9, None))
    k0 = np.floor(a / q + 0.5)
    first = np.zeros(a.shape)
    second = np.zeros(a.shape)
    for j in range(-4, 5):
        level = (k0 + j) * q
        chance = normal_cdf((level + 0.5 * q - a) / s) - normal_cdf((level - 0.5 * q - a) / s)
        first += chance * (level - a)
        second += chance * (level - a) ** 2
    narrow = np.maximum(second - first ** 2, 0.0)
    return np.where(s >= q, s ** 2 + q ** 2 / 12.0, narrow)


def normal_pdf(x: np.ndarray) -> np.ndarray:
    """φ(x), the standard normal density."""
    x = np.asarray(x, float)
    return np.exp(-0.5 * x * x) / np.sqrt(2.0 * np.pi)


def normal_cdf(x: np.ndarray) -> np.ndarray:
    """Φ(x), vectorised (Abramowitz & Stegun 7.1.26 for erf: error below 1.5·10⁻⁷)."""
    x = np.asarray(x, float)
    t = np.abs(x) / np.sqrt(2.0)
    k = 1.0 / (1.0 + 0.3275911 * t)
    poly = k * (0.254829592 + k * (-0.284496736 + k * (1.421413741 + k * (
        -1.453152027 + k * 1.061405429))))
    erf = 1.0 - poly * np.exp(-t * t)
    return 0.5 * (1.0 + np.sign(x) * erf)


def _pad(plane: np.ndarray, m: int) -> np.ndarray:
    h, w = plane.shape
    return np.pad(plane, ((0, (-h) % m), (0, (-w) % m)), mode="edge")


def _blocks(plane: np.ndarray) -> np.ndarray:
    """(H, W) with H, W multiples of 8 → (H/8, W/8, 8, 8)."""
    h, w = plane.shape
    return plane.reshape(h // 8, 8, w // 8, 8).transpose(0, 2, 1, 3)


def _unblocks(b: np.ndarray) -> np.ndarray:
    return b.transpose(0, 2, 1, 3).reshape(b.shape[0] * 8, b.shape[1] * 8)


def _triangle_upsample(c: np.ndarray, axis: int) -> np.ndarray:
    """libjpeg's fancy upsampling along one axis: each output sample is 3/4 of its own
    chroma sample and 1/4 of the next one on its side (edges replicated)."""
    a = np.moveaxis(c, axis, 0)
    before = np.concatenate([a[:1], a[:-1]])
    after = np.concatenate([a[1:], a[-1:]])
    out = np.empty((2 * a.shape[0],) + a.shape[1:])
    out[0::2] = 0.75 * a + 0.25 * before
    out[1::2] = 0.75 * a + 0.25 * after
    return np.moveaxis(out, 0, axis)


class LinearisedJpeg:
    """A JPEG codec (:class:`phongfit.io.codecs.JpegCodec`) linearised at clean ``codes``
    (H, W, 3) in 0…255 with per-entry code noise variance ``variance`` (H, W, 3): the
    module docstring's D.  ``response(d, window)`` maps a code perturbation d (H, W, 3)
    to the decoded one, every DCT coefficient scaled by its dithered gain (its noise
    widened by ``window``, one (H/8, W/8, 8, 8) array per plane, or none)."""

    def __init__(self, codes: np.ndarray, variance: np.ndarray, codec) -> None:
        self.shape = codes.shape[:2]
        # Pillow's subsampling codes: 2 = 4:2:0 (2 × 2), 1 = 4:2:2 (2 × 1), else none
        self.factors = {2: (2, 2), 1: (1, 2)}.get(int(codec.subsampling), (1, 1))
        tables = [np.asarray(t, float).reshape(8, 8) for t in codec.qtables]
        self.q = [tables[0], tables[min(1, len(tables) - 1)], tables[min(1, len(tables) - 1)]]
        planes = np.einsum("ij,hwj->ihw", YCC, np.asarray(codes, float))
        planes[1:] += 128.0
        noise = np.einsum("ij,hwj->ihw", YCC ** 2, np.asarray(variance, float))
        self.clean, self.noise, self.pixel_noise = [], [], []
        for c in range(3):
            p = self._down(c, planes[c]) - 128.0
            v = self._down(c, noise[c]) / (1.0 if c == 0 else float(np.prod(self.factors)))
            self.pixel_noise.append(v)
            self.clean.append(self._dct(p))
            self.noise.append(np.sqrt(np.maximum(_blocks(v).mean(axis=(2, 3)),
                                                 1e-12))[..., None, None])

    def _down(self, c: int, plane: np.ndarray) -> np.ndarray:
        fy, fx = self.factors if c else (1, 1)
        p = _pad(plane, 8 * max(self.factors))
        h, w = p.shape
        return p.reshape(h // fy, fy, w // fx, fx).mean(axis=(1, 3))

    def _up(self, c: int, plane: np.ndarray) -> np.ndarray:
        fy, fx = self.factors if c else (1, 1)
        if fy == 2:
            plane = _triangle_upsample(plane, 0)
        if fx == 2:
            plane = _triangle_upsample(plane, 1)
        return plane[:self.shape[0], :self.shape[1]]

    @staticmethod
    def _dct(plane: np.ndarray) -> np.ndarray:
        return np.einsum("ui,abij,vj->abuv", DCT8, _blocks(plane), DCT8)

    @staticmethod
    def _idct(coef: np.ndarray) -> np.ndarray:
        return _unblocks(np.einsum("ui,abuv,vj->abij", DCT8, coef, DCT8))

    def coefficients(self, d: np.ndarray) -> list[np.ndarray]:
        """The DCT coefficients' change per plane for a code perturbation d (H, W, 3)."""
        planes = np.einsum("ij,hwj->ihw", YCC, np.asarray(d, float))
        return [self._dct(self._down(c, planes[c])) for c in range(3)]

    def gains(self, coefficients: Sequence[np.ndarray],
              window: Sequence[np.ndarray] | None = None,
              secant: bool = False) -> list[np.ndarray]:
        """Each plane's dithered gains for a change with these DCT ``coefficients``: its
        noise widened by ``window``; or, with ``secant``, exactly the mean slope from
        −coefficients/2 to +coefficients/2 (:func:`dither_mean`: for checking the
        model)."""
        out = []
        for c, coef in enumerate(coefficients):
            s = self.noise[c] if window is None else np.sqrt(self.noise[c] ** 2
                                                             + window[c] ** 2)
            q = self.q[c][None, None]
            if secant:
                half = 0.5 * coef
                hi, lo = self.clean[c] + half, self.clean[c] - half
                with np.errstate(divide="ignore", invalid="ignore"):
                    gain = (dither_mean(hi, q, s) + q * np.floor(hi / q)
                            - dither_mean(lo, q, s) - q * np.floor(lo / q)) / coef
                gain = np.where(np.abs(coef) > 1e-9, gain, dither_gain(self.clean[c], q, s))
            else:
                gain = dither_gain(self.clean[c], q, s)
            out.append(gain)
        return out

    def decode(self, coefficients: Sequence[np.ndarray]) -> np.ndarray:
        """The decoded codes' change (H, W, 3) for DCT coefficient changes per plane."""
        planes = [self._up(c, self._idct(coef)) for c, coef in enumerate(coefficients)]
        return np.einsum("ij,jhw->hwi", _INVERSE, np.array(planes))

    def decoded_moments(self) -> tuple[np.ndarray, np.ndarray]:
        r"""(mean, variance) of the decoded codes (H, W, 3), before the decoder's clip
        to 0…255 and its rounding: the mean is the decode of every coefficient's mean
        quantised value (:func:`dither_mean`; the chroma averaged and upsampled); the
        variance the pixel's own noise (through the chroma averaging)
        plus what the rounding adds to it, :math:`\operatorname{Var}[Q\,\mathrm{round}((a
        + e)/Q)] - s^2` (:func:`dither_variance`; negative where the dead zone removes the
        noise) averaged over each block's 64 coefficients (an orthonormal DCT: a pixel's
        variance is :math:`\sum_k B_k(p)^2 v_k`, whose mean over the block is the mean of
        the :math:`v_k`), upsampled as the plane is, and through the inverse colour
        transform (planes independent)."""
        mean = self.decode([dither_mean(a, self.q[c][None, None], self.noise[c])
                            + self.q[c][None, None] * np.floor(a / self.q[c][None, None])
                            for c, a in enumerate(self.clean)])
        planes = []
        for c in range(3):
            added = dither_variance(self.clean[c], self.q[c][None, None],
                                    self.noise[c]) - self.noise[c] ** 2
            block = np.broadcast_to(added.mean(axis=(2, 3))[..., None, None], added.shape)
            own = self.pixel_noise[c]
            planes.append(self._up(c, np.maximum(own + _unblocks(block)[:own.shape[0],
                                                                         :own.shape[1]],
                                                 0.0)))
        variance = np.einsum("ij,jhw->hwi", _INVERSE ** 2, np.array(planes))
        # the clean coefficients' decode carries the level shift of the chroma planes
        return mean + np.einsum("ij,j->i", _INVERSE, [128.0, 0.0, 0.0]), variance

    def response(self, d: np.ndarray, window: Sequence[np.ndarray] | None = None,
                 secant: bool = False) -> np.ndarray:
        """D d: the decoded codes' mean change (H, W, 3) for a code perturbation d, every
        coefficient scaled by its gain (:meth:`gains`)."""
        coefficients = self.coefficients(d)
        return self.decode([c * g for c, g in zip(coefficients, self.gains(
            coefficients, window, secant), strict=True)])


def _codes_per_linear(linear: np.ndarray) -> np.ndarray:
    """8-bit sRGB codes per linear unit at each RGB entry: one over the linear width of a
    code (:func:`phongfit.io.quantisation_width`, the width the fit weights by), so that A
    in these units is the fit's own weighted residual."""
    from ..io import quantisation_width

    return 1.0 / quantisation_width(linear, 1.0 / 255.0, "srgb")


def _model_codes(linear: np.ndarray) -> np.ndarray:
    """The render in 8-bit sRGB codes, continued straight above white (the fit's model is
    not clipped: a highlight above 1 is a residual)."""
    from ..io import srgb_encode

    v = np.asarray(linear, float)
    top = 255.0 * float(srgb_slope(1.0))  # codes per linear unit at white
    return np.where(v > 1.0, 255.0 + top * (v - 1.0), 255.0 * srgb_encode(np.clip(v, 0.0, 1.0)))


def code_moments(linear: np.ndarray, tau: float, nodes: int = 121) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    r"""(mean, variance) of the 8-bit sRGB code :math:`255\,\mathrm{enc}(\mathrm{clip}(v +
    e, 0, 1))`, e ~ N(0, τ²), of each linear entry v (before rounding to integers), by
    quadrature on ``nodes`` points over ±6 τ (not Gauss–Hermite: the clip's kink makes
    that converge slowly, 0.13 codes off at v = 0 with 24 nodes).  The clip matters where
    the image is black (on a black background half the noise is cut off: the code's
    standard deviation is :math:`255 \cdot 12.92\,\tau\sqrt{1/2 - 1/(2\pi)}` while τ
    is inside the curve's linear segment, not the slope times τ), the sRGB curve where τ
    is not small against v."""
    from ..io import srgb_encode

    z = np.linspace(-6.0, 6.0, int(nodes))
    w = np.exp(-0.5 * z * z)
    w = w / w.sum()
    v = np.asarray(linear, float)[..., None] + float(tau) * z
    codes = 255.0 * srgb_encode(np.clip(v, 0.0, 1.0))
    mean = codes @ w
    return mean, np.maximum(np.square(codes) @ w - np.square(mean), 0.0)


_LEGENDRE = np.polynomial.legendre.leggauss(24)


def srgb_slope(linear: np.ndarray) -> np.ndarray:
    r"""d enc/d v of the sRGB curve (IEC 61966-2-1: 12.92 on the linear segment below
    0.0031308, :math:`1.055/2.4\,v^{1/2.4 - 1}` above)."""
    v = np.asarray(linear, float)
    return np.where(v <= 0.0031308, 12.92,
                    (1.055 / 2.4) * np.maximum(v, 0.0031308) ** (1.0 / 2.4 - 1.0))


def mean_code_slope(linear: np.ndarray, tau: float) -> np.ndarray:
    r""":math:`\partial E[\mathrm{code}]/\partial v` of each linear entry v, the code
    :math:`255\,\mathrm{enc}(\mathrm{clip}(v + e, 0, 1))` with e ~ N(0, τ²):
    :math:`255\int_{z_0}^{z_1}\mathrm{enc}'(v + \tau z)\varphi(z)\,dz` over the z that
    keep v + τz inside [0, 1] (within ±6), by 24-point Gauss–Legendre on that interval
    split at the curve's knee (the clip is an end, not a kink inside): the slope of the
    curve averaged over the noise, 0 where the noise is clipped (a highlight above 1
    does not move its codes)."""
    v = np.asarray(linear, float)
    if tau <= 0:
        return np.where((v > 0) & (v < 1), 255.0 * srgb_slope(v), 0.0)
    lo = np.clip(-v / tau, -6.0, 6.0)
    hi = np.clip((1.0 - v) / tau, -6.0, 6.0)
    knee = np.clip((0.0031308 - v) / tau, lo, hi)  # where the curve's slope jumps
    x, w = _LEGENDRE
    total = np.zeros(v.shape)
    for a, b in ((lo, knee), (knee, hi)):
        half = 0.5 * np.maximum(b - a, 0.0)
        z = (0.5 * (a + b))[..., None] + half[..., None] * x
        total += half * ((srgb_slope(v[..., None] + tau * z) * normal_pdf(z)) @ w)
    return 255.0 * total


def censored_response(mean: np.ndarray, sd: np.ndarray, model: np.ndarray | None = None,
                      low: float = 0.5, high: float = 254.5) -> tuple[np.ndarray, np.ndarray]:
    r"""(P, G) per entry: the chance that a decoded code y ~ N(μ = ``mean``, s² =
    ``sd``²) is kept by the fit (:math:`P = \Phi(z_h) + \Phi(z_l) - 1`, :math:`z_l = (\mu
    - l)/s`, :math:`z_h = (h - \mu)/s`: codes 0 and 255 are censored, weight 0) and the
    mean response of its term of the normal equations to μ,

    .. math:: G = \partial_\mu E[1\{l < y < h\}(y - r)] = P - z_l\varphi(z_l)
              - z_h\varphi(z_h) + (\mu - r)\,\frac{\varphi(z_l) - \varphi(z_h)}{s},

    r = ``model`` (the render in codes, not clipped; μ when not given).  Far from the
    clips P = G = 1; the fit of entries next to one responds less (G/P = 0.71 at 1 s below
    it), and an entry whose render is above white but whose codes are sometimes kept (the
    chroma of its neighbours pulls them below 255) responds far more: its residual is
    large, and how often it is kept moves with μ."""
    mean, sd = np.asarray(mean, float), np.maximum(np.asarray(sd, float), 1e-9)
    z_lo, z_hi = (mean - low) / sd, (high - mean) / sd
    phi_lo, phi_hi = normal_pdf(z_lo), normal_pdf(z_hi)
    kept = np.maximum(normal_cdf(z_hi) + normal_cdf(z_lo) - 1.0, 0.0)
    gain = kept - z_lo * phi_lo - z_hi * phi_hi
    if model is not None:
        gain = gain + (mean - np.asarray(model, float)) * (phi_lo - phi_hi) / sd
    return kept, gain


class CodecResponse:
    r"""The pieces of :math:`J = (A^\top\Omega P A)^{-1}A^\top\Omega G\,D B` at one search
    point u (module docstring), computed once: the render's Jacobian A in code units
    (central differences, 2 renders per active coordinate) and B of the codes' mean, the
    fit's weights Ω (``excess_sigma``: the noise its weights add to the codes' width),
    the censoring's P and G, the linearised codec of each lossy view (noise τ before the
    codec; several τ with ``weights``: the responses are averaged over them, as the
    replicates' mean is over their noise levels) and each column's DCT coefficients.
    :meth:`jacobian` then gives J for any window of the gains (cheap).  ``render(view,
    u)`` gives (RGB (H, W, 3), object mask); lossless views have D = I."""

    def __init__(self, views, u: np.ndarray, tau: float | Sequence[float], active: np.ndarray,
                 render: Callable[[object, np.ndarray], tuple[np.ndarray, np.ndarray]],
                 step: float = 1e-4, weights: Sequence[float] | None = None,
                 excess_sigma: float = 0.0) -> None:
        self.size = int(np.asarray(u).size)
        self.taus = np.atleast_1d(np.asarray(tau, float))
        w = np.ones(self.taus.size) if weights is None else np.asarray(weights, float)
        self.weights = w / w.sum()
        self.idx = np.flatnonzero(active)
        self.parts = []  # per view: (usable, fit columns, codecs or None, coefficients, gain)
        rows = []  # per view: (entries, the fit's columns, weights, chance kept)
        middle = float(self.taus[self.taus.size // 2])
        for v in views:
            rgb, inside = render(v, u)
            slope = _codes_per_linear(np.minimum(rgb, 0.99))  # above white: as code 254
            derivatives = []
            for k in self.idx:
                e = np.zeros(self.size)
                h = step * max(1.0, abs(float(u[k])))
                e[k] = h
                derivatives.append((render(v, u + e)[0] - render(v, u - e)[0]) / (2 * h))
            columns = [d * slope for d in derivatives]  # the model's, as the fit weighs it
            omega = 1.0 / (1.0 / 12.0 + (slope * float(excess_sigma)) ** 2)
            if v.lossy is None:
                usable = inside[..., None] & (rgb > 0.0) & (rgb < 1.0 - 0.5 / 255.0)
                self.parts.append((usable, columns, None, None, None))
                rows.append((usable, columns, omega, np.ones(rgb.shape)))
                continue
            usable = np.broadcast_to(inside[..., None], rgb.shape)
            codecs = []
            for t in self.taus:
                mean, variance = code_moments(rgb, t)
                codecs.append(LinearisedJpeg(mean, variance + 1.0 / 12.0, v.lossy))
            # which decoded codes the fit censors (at 0, and at 255 or from 255 minus the
            # view's white margin), from their mean (a white highlight on a green object
            # bleeds its chroma into its neighbours) and scatter (the coefficients'
            # rounding adds to the noise)
            decoded, spread = codecs[self.taus.size // 2].decoded_moments()
            kept, gain = censored_response(decoded, np.sqrt(spread + 1.0 / 12.0),
                                           _model_codes(rgb),
                                           high=254.5 - int(v.white_margin))
            # the codes' mean moves by E[code'] (clipped where v ± τ leaves [0, 1])
            coded = mean_code_slope(rgb, middle)
            self.parts.append((usable, columns, codecs,
                               [codecs[0].coefficients(d * coded) for d in derivatives], gain))
            rows.append((usable, columns, omega, kept))
        # the fit's linear response to the decoded change d: (AᵀΩPA)⁻¹AᵀΩ(G d) over the
        # object's entries, P the chance an entry is kept (not at 0 or 255) and G its
        # mean response (censored_response)
        self.projection = None
        if self.idx.size:
            a = np.concatenate([np.array([c[m] for c in cols]).T for m, cols, _, _ in rows])
            om = np.concatenate([o[m] for m, _, o, _ in rows])
            pk = np.concatenate([k[m] for m, _, _, k in rows])
            self.projection = np.linalg.pinv((a * (om * pk)[:, None]).T @ a) @ (a * om[:, None]).T

    def _mean_gains(self, codecs, coefficients, window) -> list[np.ndarray]:
        """Each plane's gains (:meth:`LinearisedJpeg.gains`) averaged over the noise
        levels' codecs with their weights."""
        levels = [codec.gains(coefficients, window) for codec in codecs]
        return [sum(wt * level[p] for wt, level in zip(self.weights, levels, strict=True))
                for p in range(len(coefficients))]

    def jacobian(self, reach: np.ndarray, joint: bool = False) -> np.ndarray:
        r"""(16, 16) J with each gain averaged over its coefficient's excursion when the
        coordinates move over uniform ranges ±``reach`` (16,): column k alone
        (:math:`w = |\partial a/\partial u_k|\,\mathrm{reach}_k/\sqrt3`; an interval's
        secant), or with ``joint`` all at once with independent signs (:math:`w^2 =
        \sum_k (\partial a/\partial u_k\,\mathrm{reach}_k)^2/3`; the corners of an
        antithetic design).  The decoded change is linear in the gains, so the noise
        levels' gains are averaged before one inverse transform."""
        out = np.zeros((self.size, self.size))
        if self.idx.size == 0:
            return out
        r = np.asarray(reach, float)[self.idx] / np.sqrt(3.0)
        rows_d = []
        for usable, columns, codecs, coefficients, gain in self.parts:
            if codecs is None:
                responses = columns
            else:
                if joint:
                    window = [np.sqrt(sum(np.square(cs[p] * r[j])
                                          for j, cs in enumerate(coefficients)))
                              for p in range(3)]
                    windows = [window] * len(columns)
                else:
                    windows = [[np.abs(c) * r[j] for c in cs]
                               for j, cs in enumerate(coefficients)]
                responses = [codecs[0].decode([c * g for c, g in zip(
                    cs, self._mean_gains(codecs, cs, w), strict=True)])
                    for cs, w in zip(coefficients, windows, strict=True)]
                responses = [gain * c for c in responses]
            rows_d.append(np.array([c[usable] for c in responses]).T)
        out[np.ix_(self.idx, self.idx)] = self.projection @ np.concatenate(rows_d)
        return out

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
A target's fit is least squares weighted by the quantisation width of its codes
(:mod:`phongfit._fit.objective`), i.e. least squares in code units over the object's
unsaturated entries.  With :math:`A = \partial\,\mathrm{codes}(r)/\partial u` (the
render's Jacobian in code units, by central differences in the search coordinates u:
log n for n) and :math:`D` the linearised codec,

.. math:: J = (A^\top A)^{-1} A^\top D A

(:class:`CodecResponse`): the fit of the codec's response to each column.  Without a
codec D = I and J = I.  Checked against J measured by brute force (40 replicates with
common noise at ±2 spreads in each coordinate, 840 refits) on the 32 × 32 silver sphere
at quality 80: the entries agreed to 0.073 RMS in spread units (the brute-force
estimate's own noise is about 0.056) and the singular values to within that noise (0.05
and 0.03 smallest, against 0.07 and 0.04); ``tests/test_codec_response.py`` repeats the
check on a 16 × 16 jade sphere at quality 70 (3 columns, 24 replicates: 0.099 RMS, both
0.3 from the identity), and checks the linearised codec against Pillow's own round trips.

What it leaves out: the saturation of the codes (entries at 0 or 255 are censored by the
fit, and which ones are depends on the noise: pearl's kd.r = 1), the clipping of the
decoded values, and the fit's nonlinearity beyond first order.  :mod:`phongfit._fit.lossy`
therefore checks J against the replicates' antithetic design and keeps the design's
value in a row where they differ by more than the design's noise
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
        self.clean, self.noise = [], []
        for c in range(3):
            p = self._down(c, planes[c]) - 128.0
            v = self._down(c, noise[c]) / (1.0 if c == 0 else float(np.prod(self.factors)))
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


class CodecResponse:
    r"""The pieces of :math:`J = (A^\top A)^{-1}A^\top D A` at one search point u (module
    docstring), computed once: the render's Jacobian A in code units (central
    differences, 2 renders per active coordinate), the linearised codec of each lossy
    view (noise τ before the codec; several τ with ``weights``: the responses are
    averaged over them, as the replicates' mean is over their noise levels) and each
    column's DCT coefficients.
    :meth:`jacobian` then gives J for any window of the gains (cheap).  ``render(view,
    u)`` gives (RGB (H, W, 3), object mask); lossless views have D = I."""

    def __init__(self, views, u: np.ndarray, tau: float | Sequence[float], active: np.ndarray,
                 render: Callable[[object, np.ndarray], tuple[np.ndarray, np.ndarray]],
                 step: float = 1e-4, weights: Sequence[float] | None = None) -> None:
        self.size = int(np.asarray(u).size)
        self.taus = np.atleast_1d(np.asarray(tau, float))
        w = np.ones(self.taus.size) if weights is None else np.asarray(weights, float)
        self.weights = w / w.sum()
        self.idx = np.flatnonzero(active)
        self.parts = []  # per view: (usable mask, columns, codec or None, coefficients)
        for v in views:
            rgb, inside = render(v, u)
            slope = _codes_per_linear(rgb)
            columns = []
            for k in self.idx:
                e = np.zeros(self.size)
                h = step * max(1.0, abs(float(u[k])))
                e[k] = h
                columns.append((render(v, u + e)[0] - render(v, u - e)[0]) / (2 * h) * slope)
            usable = inside[..., None] & (rgb > 0.0) & (rgb < 1.0 - 0.5 / 255.0)
            if v.lossy is None:
                self.parts.append((usable, columns, None, None))
                continue
            codecs = []
            for t in self.taus:
                mean, variance = code_moments(rgb, t)
                codecs.append(LinearisedJpeg(mean, variance + 1.0 / 12.0, v.lossy))
            self.parts.append((usable, columns, codecs,
                               [codecs[0].coefficients(c) for c in columns]))
        # the fit's linear response to the decoded change: (AᵀA)⁻¹Aᵀ over usable entries
        self.projection = np.linalg.pinv(np.concatenate(
            [np.array([c[usable] for c in columns]).T for usable, columns, _, _ in self.parts]
        )) if self.idx.size else None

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
        for usable, columns, codecs, coefficients in self.parts:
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
            rows_d.append(np.array([c[usable] for c in responses]).T)
        out[np.ix_(self.idx, self.idx)] = self.projection @ np.concatenate(rows_d)
        return out

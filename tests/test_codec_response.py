"""The JPEG codec to first order (phongfit._fit.codec_response), against independent values:
Monte Carlo means, closed forms, Pillow's own encoder and brute-force refits."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
from scenes import one_light_sphere

from phongfit._fit.codec_response import (
    DCT8,
    CodecResponse,
    LinearisedJpeg,
    censored_response,
    code_moments,
    dither_gain,
    dither_variance,
    mean_code_slope,
)
from phongfit.io.codecs import JpegCodec


def _codec(quality: int, subsampling: int) -> JpegCodec:
    """The tables Pillow writes at an IJG quality (read back from a file)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (16, 16)).save(buf, "JPEG", quality=quality, subsampling=subsampling)
    buf.seek(0)
    with Image.open(buf) as im:
        tables = tuple(tuple(int(v) for v in im.quantization[k]) for k in sorted(im.quantization))
    return JpegCodec(tables, subsampling, quality)


def _round_trip(codec: JpegCodec, codes: np.ndarray) -> np.ndarray:
    return codec.round_trip(np.clip(np.rint(codes), 0, 255).astype(np.uint8)).astype(float)


def test_dct_matrix_is_orthonormal_and_matches_the_jpeg_definition():
    """JPEG's FDCT, F(u) = C(u)/2 Σ f(x) cos((2x+1)uπ/16), C(0) = 1/√2 (T.81 A.3.3), per
    axis; orthonormal (a constant block of c has DC 8c in 2-D)."""
    assert np.allclose(DCT8 @ DCT8.T, np.eye(8), atol=1e-12)
    x = np.arange(8)
    for u in range(8):
        c = 1 / np.sqrt(2) if u == 0 else 1.0
        assert np.allclose(DCT8[u], c / 2 * np.cos((2 * x + 1) * u * np.pi / 16))
    assert (DCT8 @ np.full((8, 8), 3.0) @ DCT8.T)[0, 0] == pytest.approx(24.0)


def test_dither_gain_against_monte_carlo_and_its_limits():
    """d/da E[Q round((a + e)/Q)] by central differences of a Monte Carlo mean with
    common noise (the secant: the gain's mean over ±h); → 1 for noise far above the
    step; ≈ 0 between thresholds for small noise, Q/(s√(2π)) on one; its mean over a
    period is 1."""
    rng = np.random.default_rng(0)
    e = rng.normal(0.0, 1.0, 400_000)
    q, s = 10.0, 2.0
    for a in (0.0, 3.0, 5.0, 12.5):
        h = 0.5
        mean = [np.mean(q * np.round((a + d + s * e) / q)) for d in (h, -h)]
        secant = np.mean(dither_gain(np.linspace(a - h, a + h, 401), q, s))
        assert secant == pytest.approx((mean[0] - mean[1]) / (2 * h), abs=0.03)  # 4 sd
    assert dither_gain(3.0, 1.0, 5.0) == pytest.approx(1.0, abs=1e-6)
    assert dither_gain(0.0, 10.0, 0.5) < 1e-6
    assert dither_gain(5.0, 10.0, 0.5) == pytest.approx(10 / (0.5 * np.sqrt(2 * np.pi)),
                                                         rel=1e-6)
    a = np.linspace(0.0, 10.0, 2001)[:-1]
    assert np.mean(dither_gain(a, 10.0, 0.7)) == pytest.approx(1.0, abs=1e-3)


def test_dither_variance_against_monte_carlo_and_its_limits():
    rng = np.random.default_rng(4)
    e = rng.standard_normal(400_000)
    for a, q, s in ((3.0, 10.0, 0.8), (4.6, 10.0, 2.0), (-7.0, 6.0, 4.0), (0.4, 2.0, 1.5)):
        draws = q * np.round((a + s * e) / q)
        want = draws.var()
        # the variance of a sample variance: (μ4 − σ⁴)/n, 5 of its sd
        tol = 5 * np.sqrt(np.mean((draws - draws.mean()) ** 4) - want ** 2) / np.sqrt(e.size)
        assert dither_variance(a, q, s) == pytest.approx(want, abs=tol + 1e-9)
    assert dither_variance(1.0, 10.0, 12.0) == pytest.approx(144.0 + 100.0 / 12.0)
    assert dither_variance(0.0, 10.0, 0.5) < 1e-9  # the dead zone removes the noise
    # the two branches meet at s = Q (the uniform rounding error is exact there to e^{-2π²};
    # the 9 levels of the narrow sum leave out 4·10⁻⁴ of it)
    a = np.linspace(-5.0, 5.0, 11)
    assert np.allclose(dither_variance(a, 10.0, 9.9999), 10.0 ** 2 + 100.0 / 12.0,
                       rtol=1e-3)


def test_censored_response_against_monte_carlo():
    """P is the chance a code is kept (not 0 or 255), G the derivative of the mean term
    E[1{kept}(y − r)] in μ (central differences with common random numbers)."""
    e = np.random.default_rng(6).standard_normal(2_000_000)

    def term(mu, s, r):
        y = mu + s * e
        return np.mean(((y > 0.5) & (y < 254.5)) * (y - r))

    for mu, s, r in ((253.8, 1.0, 253.8), (254.6, 1.2, 258.0), (1.0, 0.8, 1.0),
                     (120.0, 3.0, 120.0), (255.5, 1.0, 262.0)):
        kept, gain = censored_response(np.array(mu), np.array(s), np.array(r))
        y = mu + s * e
        assert kept == pytest.approx(np.mean((y > 0.5) & (y < 254.5)), abs=2e-3)
        h = 0.05
        fd = (term(mu + h, s, r) - term(mu - h, s, r)) / (2 * h)
        assert gain == pytest.approx(fd, abs=0.01 + 0.01 * abs(fd))
    kept, gain = censored_response(np.array(100.0), np.array(2.0))
    assert kept == pytest.approx(1.0) and gain == pytest.approx(1.0)


def test_mean_code_slope_is_the_derivative_of_the_mean_code():
    """Against the derivative of E[code] by a fine trapezoid over the noise (the clip's
    kink resolved by 400 001 points), at black, on the curve and at white."""
    from phongfit.io import srgb_encode

    tau = 0.004
    z = np.linspace(-8.0, 8.0, 400_001)
    phi = np.exp(-0.5 * z * z) / np.sqrt(2 * np.pi)

    def mean_code(v):
        return np.trapezoid(255.0 * srgb_encode(np.clip(v + tau * z, 0.0, 1.0)) * phi, z)

    v = np.array([0.0, 0.002, 0.03, 0.4, 0.97, 0.995, 1.0, 1.01])
    h = 2e-5
    want = np.array([(mean_code(x + h) - mean_code(x - h)) / (2 * h) for x in v])
    assert np.allclose(mean_code_slope(v, tau), want, rtol=2e-3)
    assert mean_code_slope(np.array([1.1]), tau)[0] == 0.0  # a highlight above white


def test_decoded_moments_against_pillows_round_trips():
    """The decoded codes' mean and scatter (before the decoder's clip) over noisy round
    trips at quality 90, 4:2:0: the mean is the chroma-averaged image, the scatter the
    pixels' own noise plus what the coefficients' rounding adds (and removes)."""
    codec = _codec(90, 2)
    h = w = 32
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([120 + 60 * np.sin(xx / 5.0), 110 + 50 * np.cos(yy / 6.0),
                     100 + 40 * np.sin((xx + yy) / 7.0)], axis=-1)
    base[8:14, 20:26] = [40.0, 200.0, 60.0]  # a coloured patch: chroma to bleed
    sigma = np.where(xx < 16, 0.6, 2.5)[..., None] * np.ones(3)  # heteroscedastic
    rng = np.random.default_rng(8)
    draws = np.array([_round_trip(codec, base + sigma * rng.standard_normal(base.shape))
                      for _ in range(300)])
    lin = LinearisedJpeg(base, sigma ** 2 + 1.0 / 12.0, codec)
    mean, variance = lin.decoded_moments()
    measured_sd = draws.std(axis=0, ddof=1)
    model_sd = np.sqrt(variance + 1.0 / 12.0)  # and the decoder's rounding to integers
    assert np.median(np.abs(mean - draws.mean(axis=0))) < 0.5
    ratio = model_sd / measured_sd
    assert 0.85 < np.median(ratio) < 1.15
    # the scatter follows the pixels' own noise, not the block's mean
    for side in (xx < 12, xx >= 20):
        assert 0.8 < np.median(ratio[side]) < 1.25


def test_code_moments_against_monte_carlo_and_the_black_closed_form():
    """Mean and variance of 255·enc(clip(v + e)) by quadrature against draws; on black
    (v = 0) the clip cuts half the noise: sd = 255·12.92·τ·√(1/2 − 1/(2π)) while τ is
    inside the curve's linear segment."""
    from phongfit.io import srgb_encode

    tau = 0.004
    v = np.array([0.0, 0.002, 0.05, 0.5, 0.999])
    mean, var = code_moments(v, tau)
    draws = 255 * srgb_encode(np.clip(v[:, None] + tau * np.random.default_rng(1).normal(
        size=(1, 400_000)), 0, 1))
    assert np.allclose(mean, draws.mean(axis=1), atol=0.05)  # 4 sd of the draws' mean
    assert np.allclose(np.sqrt(var), draws.std(axis=1), rtol=0.01)
    small = 0.0004  # within sRGB's linear segment (below 0.0031308) to 7.8 sd
    black = 255 * 12.92 * small * np.sqrt(0.5 - 1 / (2 * np.pi))
    assert np.sqrt(code_moments(np.zeros(1), small)[1][0]) == pytest.approx(black, rel=1e-3)


@pytest.mark.parametrize("subsampling", [0, 1, 2])
def test_linear_codec_matches_pillows_encoder_at_quality_100(subsampling):
    """At quality 100 (every table entry 1) the codec is linear up to rounding: Pillow's
    round trip of codes + d, minus that of the codes, is D d (the gains are 1 with the
    8-bit rounding's noise), for a smooth d of 20 codes: colour transform, 4:4:4 / 4:2:2
    / 4:2:0 averaging and libjpeg's triangle upsampling as the library does them."""
    codec = _codec(100, subsampling)
    assert all(v == 1 for t in codec.qtables for v in t)
    h, w = 24, 40  # not a whole number of 16 × 16 blocks: the edges are replicated
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([100 + 40 * np.sin(xx / 7.0), 120 + 30 * np.cos(yy / 5.0),
                     90 + 20 * np.sin((xx + yy) / 9.0)], axis=-1)
    d = np.stack([20 * np.cos(xx / 4.0 + yy / 6.0), 20 * np.sin(yy * 1.1),
                  -20 * np.cos(xx * 1.3)], axis=-1)
    lin = LinearisedJpeg(base, np.full(base.shape, 1.0 + 1.0 / 12.0), codec)
    predicted = lin.response(d, secant=True)
    rng = np.random.default_rng(2)  # noise of 1 code, the same at both ends: the mean
    # difference has the rounding averaged out
    measured = np.mean([_round_trip(codec, base + n + d / 2) - _round_trip(codec, base + n - d / 2)
                        for n in rng.normal(0.0, 1.0, (16,) + base.shape)], axis=0)
    scale = np.sqrt(np.mean(d ** 2))
    assert np.sqrt(np.mean((measured - predicted) ** 2)) < 0.04 * scale
    if subsampling:  # the chroma averaging changes a d with fine colour detail
        assert np.sqrt(np.mean((measured - d) ** 2)) > 0.15 * scale


def test_linear_codec_gain_against_pillows_mean_round_trip():
    """At quality 50 the mean decoded change over noisy replicates (the same noise with
    and without d) agrees with D d computed with the gains of that noise: a coarse
    quantiser's dead zone removes most of a small smooth change."""
    codec = _codec(50, 2)
    h = w = 32
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([110 + 30 * np.sin(xx / 6.0), 100 + 25 * np.cos(yy / 7.0),
                     95 + 15 * np.sin((xx - yy) / 8.0)], axis=-1)
    d = np.stack([6 * np.cos(xx / 5.0), 6 * np.sin(yy / 4.0), 6 * np.cos((xx + yy) / 6.0)],
                 axis=-1)
    sigma = 1.5
    rng = np.random.default_rng(3)
    diffs = []
    for _ in range(60):  # from base − d/2 to base + d/2: the secant about base
        noise = rng.normal(0.0, sigma, base.shape)
        diffs.append(_round_trip(codec, base + noise + d / 2)
                     - _round_trip(codec, base + noise - d / 2))
    measured = np.mean(diffs, axis=0)
    lin = LinearisedJpeg(base, np.full(base.shape, sigma ** 2 + 1.0 / 12.0), codec)
    scale = np.sqrt(np.mean(d ** 2))
    noise = np.sqrt(np.mean(np.var(diffs, axis=0, ddof=1) / len(diffs)))  # of the mean
    error = np.sqrt(np.mean((measured - lin.response(d, secant=True)) ** 2))
    # the independent-Gaussian-coefficient model explains most of the codec's change
    # (measured: 0.19 of its size left, against 0.67 for the identity; the rest is what
    # it leaves out: libjpeg's integer DCT and intermediate rounding)
    assert error < 0.25 * scale and noise < 0.08 * scale
    assert np.sqrt(np.mean((measured - d) ** 2)) > 0.4 * scale  # far from the identity
    # the Gaussian window (what the fit's Jacobian uses: the mean over positions) is
    # close to that exact secant, far closer than the identity
    window = [np.abs(c) / (2 * np.sqrt(3.0)) for c in lin.coefficients(d)]
    smooth = np.sqrt(np.mean((lin.response(d, window) - lin.response(d, secant=True)) ** 2))
    assert smooth < 0.5 * np.sqrt(np.mean((measured - d) ** 2))


def test_jacobian_against_brute_force_refits(tmp_path, monkeypatch):
    """The computed J of a 16 × 16 jade sphere written at quality 70 against J measured
    by refitting 24 replicates with common noise at ±2 spreads of four coordinates
    (ka.b, kd.g, ks.g, n; 216 refits through the fit engine itself): within the
    brute-force estimate's noise, while both are far from the identity (the codec
    matters here)."""
    from phongfit._fit import fit, lossy
    from phongfit._fit import params as P
    from phongfit._fit.api import NEUTRAL_START
    from phongfit._fit.objective import View
    from phongfit.io import read_image
    from phongfit.render import render
    from phongfit.scene import scene_from_dict

    scene = scene_from_dict(one_light_sphere("jade", 16))
    clean = np.asarray(render(scene, dtype="float64"), float)
    tau = 0.004
    noisy = np.clip(clean + np.random.default_rng(0).normal(0, tau, clean.shape), 0, 1)
    from PIL import Image

    from phongfit.io import srgb_encode

    Image.fromarray(np.rint(srgb_encode(noisy[..., :3]) * 255).astype(np.uint8), "RGB").save(
        tmp_path / "t.jpg", "JPEG", quality=70, subsampling=2)
    view = View.from_image(read_image(tmp_path / "t.jpg"), scene)
    captured = {}

    def capture(result, views, refit, model, replicates, seed):
        captured.update(views=views, refit=refit, free=result.free,
                        excess=result.extra.get("noise_excess_sigma", 0.0))
        return result

    monkeypatch.setattr(lossy, "_corrected", capture)
    fit(view, start=NEUTRAL_START)
    views, refit, free = captured["views"], captured["refit"], captured["free"]
    # the fits weigh by the noise their residual shows (far above the codes' width)
    assert captured["excess"] > 3 * tau
    u0 = lossy._to_search(np.asarray(P.to_vector(scene.material), float))

    def fits(u):
        out = []
        for i in range(24):
            rng = np.random.default_rng([5, i])
            reps = []
            for v in views:
                rgb, inside = v.rendered(lossy._from_search(u))
                t = lossy.simulate(v, rgb, tau, rng)
                reps.append(dataclasses.replace(v, target=t, lossy=None))
            out.append(lossy._to_search(np.asarray(refit(reps, lossy._from_search(u)).x)))
        return np.array(out)

    base = fits(u0)
    spread = base.std(axis=0, ddof=1)
    cols = [P.index_of(n) for n in ("ka.b", "kd.g", "ks.g", "shininess")]
    brute = np.zeros((16, len(cols)))
    for j, k in enumerate(cols):
        d = np.zeros(16)
        d[k] = 2 * spread[k]
        brute[:, j] = (fits(u0 + d) - fits(u0 - d)).mean(axis=0) / (2 * d[k])
    active = free & (spread > 0)
    def computed(excess):
        jac = CodecResponse(views, u0, tau, active, lambda v, u: v.rendered(
            lossy._from_search(u)), excess_sigma=excess).jacobian(2 * spread)
        return jac[np.ix_(rows, cols)] / scale

    rows = np.flatnonzero(active)
    scale = spread[rows][:, None] / spread[cols][None, :]  # J in spread units
    want = brute[rows] / scale
    identity = np.eye(16)[np.ix_(rows, cols)] / scale
    error = np.sqrt(np.mean((computed(captured["excess"]) - want) ** 2))
    # brute-force noise per entry: about sqrt(2)/(2·2·sqrt(24)) = 0.07 spreads (measured:
    # 0.068; projected with the codes' weights instead of the fit's, 0.089)
    assert error < 0.1
    assert np.sqrt(np.mean((want - identity) ** 2)) > 0.2


class _Lossless:
    lossy = None


def test_codec_response_is_the_identity_without_a_codec():
    """A lossless view: J = (AᵀA)⁻¹AᵀA = I on the active block, 0 elsewhere."""
    rng = np.random.default_rng(0)
    basis = rng.random((16, 8, 8, 3)) * 0.1

    def render(view, u):
        return 0.3 + np.tensordot(u, basis, axes=1), np.ones((8, 8), bool)

    active = np.zeros(16, bool)
    active[[0, 3, 9]] = True
    jac = CodecResponse([_Lossless()], np.full(16, 0.1), 0.004, active,
                        render).jacobian(np.ones(16))
    expected = np.zeros((16, 16))
    expected[[0, 3, 9], [0, 3, 9]] = 1.0
    assert np.allclose(jac, expected, atol=1e-6)

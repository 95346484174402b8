"""Code-0 entries of an 8-bit target as censored measurements (phongfit._fit.censoring).

The working responses are checked against the censored (Tobit) likelihood written out
from its definition with math.erfc and finite differences, and a fit of a red plastic
sphere (a black green and blue: ka = kd.g = kd.b = 0) against that likelihood's own
gradient: its solution is the censored likelihood's maximum.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from phongfit._fit import View, fit
from phongfit._fit import censoring as C
from phongfit._fit import params as P
from phongfit.io import read_image, srgb_decode, srgb_encode
from phongfit.render import render
from phongfit.scene import scene_from_dict


def log_cdf(a: float) -> float:
    """log Φ(a) from the definition (erfc: accurate in the lower tail)."""
    return math.log(0.5 * math.erfc(-a / math.sqrt(2.0)))


@pytest.mark.parametrize("a", [-3.0, -1.0, 0.0, 0.5, 2.0, 4.0])
def test_working_response_is_the_censored_likelihoods_newton_step(a):
    """With ℓ(μ) = log Φ((c − μ)/σ): the least-squares residual (z − μ)/noise² is ℓ′(μ)
    and 1/noise² is −ℓ″(μ) (central differences), and at a = 0 by hand: λ = 2φ(0),
    information λ² = 2/π per σ²."""
    c, sigma = 1.5e-4, 0.004
    mu = c - a * sigma
    z, noise = C.tobit_terms(np.array([mu]), np.array([sigma]), c)
    h = 1e-3 * sigma

    def ell(m):
        return log_cdf((c - m) / sigma)

    score = (ell(mu + h) - ell(mu - h)) / (2 * h)
    curvature = (ell(mu + h) - 2 * ell(mu) + ell(mu - h)) / h ** 2
    assert (z[0] - mu) / noise[0] ** 2 == pytest.approx(score, rel=1e-5)
    assert 1.0 / noise[0] ** 2 == pytest.approx(-curvature, rel=1e-4)
    if a == 0.0:
        lam = 2.0 / math.sqrt(2.0 * math.pi)
        assert z[0] == pytest.approx(mu - sigma / lam, rel=1e-12)
        assert noise[0] == pytest.approx(sigma / math.sqrt(2.0 / math.pi), rel=1e-12)


def test_working_terms_stay_finite_at_the_extremes():
    """Far below the edge (a → +∞: no information) the working noise is capped at
    MAX_WEIGHT_RATIO σ; far above it (a → −∞: a code 0 where the model is bright) the
    working response tends to the edge with noise σ; σ from 1e-12 to 1."""
    c = 1.5e-4
    for sigma in (1e-12, 1e-6, 0.004, 1.0):
        a = np.array([-1e6, -1e3, -40.0, -8.0, 0.0, 8.0, 40.0, 1e3, 1e6])
        mu = c - a * sigma
        z, noise = C.tobit_terms(mu, np.full(a.shape, sigma), c)
        assert np.all(np.isfinite(z)) and np.all(np.isfinite(noise))
        assert np.all(noise >= sigma * (1 - 1e-9))
        assert np.all(noise <= C.MAX_WEIGHT_RATIO * sigma * (1 + 1e-9))
        assert z[0] == pytest.approx(c, abs=1e-3 * sigma + 1e-18)  # pulled to the edge
        assert noise[0] == pytest.approx(sigma, rel=1e-3)
        assert noise[-1] == pytest.approx(C.MAX_WEIGHT_RATIO * sigma, rel=1e-9)


RED_PLASTIC = {
    "image": {"width": 24, "height": 24},
    "camera": {"eye": [0, 0, 3], "fov_y_deg": 45},
    "geometry": {"type": "sphere", "radius": 1},
    "global_ambient": [0.2, 0.2, 0.2],
    "lights": [{"type": "directional", "direction": [-1, -1, -1]}],
    "material": {"name": "red_plastic"},
}


@pytest.fixture(scope="module")
def dark_png(tmp_path_factory):
    """(the view, the scene) of a noisy 8-bit sRGB PNG of a red plastic sphere: about
    half its object's green and blue entries are code 0."""
    scene = scene_from_dict(RED_PLASTIC)
    clean = np.asarray(render(scene, dtype="float64"), float)[..., :3]
    noisy = np.clip(clean + np.random.default_rng(3).normal(0.0, 0.004, clean.shape), 0, 1)
    path = tmp_path_factory.mktemp("dark") / "red.png"
    Image.fromarray(np.rint(srgb_encode(noisy) * 255).astype(np.uint8), "RGB").save(path)
    return View.from_image(read_image(path), scene), scene


def censored_log_likelihood(view, scene, x, tau):
    """The fit's log-likelihood written out: entries with a code above 0 and below 255
    are N(render, σq² + τ²) (σq the code's width/√12), code-0 entries log Φ((c − μ)/τ)
    with c the linear value of half a code, 255s log Φ((μ − c')/τ) with c' that of
    254.5."""
    from phongfit.io import quantisation_width

    mu, inside = view.rendered(x)
    y = np.asarray(view.target, float)[..., :3]
    codes = np.rint(srgb_encode(y) * 255)
    use = inside[..., None]
    zero = use & (codes == 0)
    top = use & (codes == 255)
    meas = use & (codes > 0) & (codes < 255)
    sq = quantisation_width(y, 1 / 255, "srgb") / math.sqrt(12)
    var = sq ** 2 + tau ** 2
    c, c_top = float(srgb_decode(0.5 / 255)), float(srgb_decode(254.5 / 255))
    a = np.concatenate([(c - mu[zero]) / tau, (mu[top] - c_top) / tau])
    log_phi = np.array([log_cdf(v) for v in a])
    return float(-0.5 * np.sum((y[meas] - mu[meas]) ** 2 / var[meas]) + np.sum(log_phi))


def gradient_times_stderr(view, scene, x, j: int, se: float, tau: float) -> float:
    """∂ log L/∂x_j × se_j by central differences over ±0.05 se_j: how much a move of one
    standard error changes the censored log-likelihood, to first order."""
    h = 0.05 * se
    up, down = x.copy(), x.copy()
    up[j] += h
    down[j] -= h
    return se * (censored_log_likelihood(view, scene, up, tau)
                 - censored_log_likelihood(view, scene, down, tau)) / (2 * h)


def test_fit_of_dark_codes_is_the_censored_likelihoods_maximum(dark_png):
    """The fit's solution is a stationary point of the censored likelihood (at its own τ)
    in every free parameter away from its bound: each central-difference gradient times
    the reported standard error is below 0.1 (one standard error's move changes the
    log-likelihood by that much at most); the fit records the censored entries and says
    so in FIT.json; the black channels come out at 0 within their standard errors."""
    view, scene = dark_png
    r = fit(view)
    assert r.converged, r.convergence_reason
    rec = r.extra["censored"]
    assert rec["converged"] and rec["entries"] > 100
    assert r.to_dict()["censored"]["entries"] == rec["entries"]
    tau = r.extra["noise_excess_sigma"]
    assert 0.003 < tau < 0.005  # the noise was 0.004
    x = np.asarray(r.x, float)
    checked = 0
    for j in np.flatnonzero(r.free):
        se = float(r.stderr[j])
        if x[j] < 3 * se or j in (P.KA_ALPHA, P.KD_ALPHA, P.KS_ALPHA):
            continue  # at (or near) its bound: the maximum is there, not a zero gradient
        g = gradient_times_stderr(view, scene, x, j, se, tau)
        assert abs(g) < 0.1, (P.NAMES[j], g)
        checked += 1
    assert checked >= 5  # ka.r, kd.r, ks.r, ks.g, ks.b, n
    for name in ("ka.g", "ka.b", "kd.g", "kd.b"):
        assert r.value(name) <= 2.0 * r.stderr_of(name)


def test_leaving_dark_codes_out_is_not_the_maximum(dark_png, monkeypatch):
    """The same likelihood's gradient is far from 0 at the fit that leaves the code-0
    entries out (held as saturated: the fit before this step), which is what makes the
    check above discriminating: there some |gradient × se| exceeds 1 (ka.g and ka.b
    came out well above 0)."""
    from phongfit._fit import engine

    view, scene = dark_png
    r = fit(view)
    tau = r.extra["noise_excess_sigma"]
    # the clipped entries left out: the fit without the censored step
    monkeypatch.setattr(engine, "_censored_dark_codes", lambda *a, **k: None)
    left_out = fit(view)
    assert "censored" not in left_out.extra
    x = np.asarray(left_out.x, float)
    worst = 0.0
    for j in np.flatnonzero(left_out.free & r.free):
        se = float(r.stderr[j])
        if x[j] < 3 * se or j in (P.KA_ALPHA, P.KD_ALPHA, P.KS_ALPHA):
            continue
        worst = max(worst, abs(gradient_times_stderr(view, scene, x, j, se, tau)))
    assert worst > 1.0


def test_negative_floats_of_a_clamped_scene_are_fitted_as_measurements():
    """A clamped render is never below 0 (every shading term is >= 0), so a float target's
    negative values are noise on a dark value: fitted, not left out as clamped (left out,
    red plastic's black green and blue kept only their positive noise: ka.g several
    standard errors high).  Only exact 0s and the white clip are left out."""
    scene = scene_from_dict({**RED_PLASTIC, "clamp": True, "lights": [
        {"type": "directional", "direction": [-1, -1, -1], "diffuse": [0.5] * 3,
         "specular": [0.5] * 3}]})
    clean = np.asarray(render(scene, dtype="float64"), float)
    assert clean[..., :3].max() < 0.9  # nothing at the white clip
    noisy = clean.copy()
    noisy[..., :3] += np.random.default_rng(4).normal(0.0, 0.01, clean[..., :3].shape)
    r = fit(View(noisy, scene))
    assert r.converged, r.convergence_reason
    assert r.saturated == 0  # before: the ~half of the black entries below 0
    for name in ("ka.g", "ka.b"):
        assert r.value(name) <= 2.0 * r.stderr_of(name), (name, r.value(name))


# --------------------------------------------------------------------------- clipped floats

BRIGHT_RED_PLASTIC = {**RED_PLASTIC, "lights": [
    {"type": "directional", "direction": [-1, -1, -1], "diffuse": [1.6] * 3,
     "specular": [1.5] * 3}]}


@pytest.fixture(scope="module")
def clipped_float():
    """(the view, the scene) of a float red plastic sphere plus N(0, 0.02²) clipped to
    [0, 1], as an image file of floats is: its black green and blue have exact 0s, its
    red highlight exact 1s."""
    scene = scene_from_dict(BRIGHT_RED_PLASTIC)
    clean = np.asarray(render(scene, dtype="float64"), float)
    noisy = clean.copy()
    noisy[..., :3] = np.clip(clean[..., :3] + np.random.default_rng(5).normal(
        0.0, 0.02, clean[..., :3].shape), 0.0, 1.0)
    return View(noisy, scene), scene


def float_log_likelihood(view, x, tau):
    """A clipped float's log-likelihood written out: entries in (0, 1) N(render, τ²),
    exact 0s log Φ((0 − μ)/τ), exact 1s log Φ((μ − 1)/τ), over the object's pixels."""
    mu, inside = view.rendered(x)
    y = np.asarray(view.target, float)[..., :3]
    use = inside[..., None] & np.ones(y.shape, bool)
    zero, one = use & (y == 0.0), use & (y == 1.0)
    meas = use & (y > 0.0) & (y < 1.0)
    a = np.concatenate([(0.0 - mu[zero]) / tau, (mu[one] - 1.0) / tau])
    return float(-0.5 * np.sum((y[meas] - mu[meas]) ** 2) / tau ** 2
                 + sum(log_cdf(v) for v in a))


def _worst_float_gradient(view, x, stderr, free, tau) -> tuple[float, int]:
    worst, checked = 0.0, 0
    for j in np.flatnonzero(free):
        se = float(stderr[j])
        if x[j] < 3 * se or j in (P.KA_ALPHA, P.KD_ALPHA, P.KS_ALPHA):
            continue  # at (or near) its bound
        h = 0.05 * se
        up, down = x.copy(), x.copy()
        up[j] += h
        down[j] -= h
        g = se * (float_log_likelihood(view, up, tau)
                  - float_log_likelihood(view, down, tau)) / (2 * h)
        worst, checked = max(worst, abs(g)), checked + 1
    return worst, checked


def test_clipped_float_is_the_two_sided_censored_maximum(clipped_float):
    """A float target clipped to [0, 1] (exact 0s and 1s, nothing beyond): the fit is a
    stationary point of the two-sided censored likelihood at its own τ (|gradient × se|
    < 0.1 for every free parameter away from its bound), records the censored entries,
    and estimates τ near the 0.02 of the noise; the black channels come out at 0."""
    view, scene = clipped_float
    y = np.asarray(view.target)[..., :3]
    inside = np.asarray(render(scene))[..., 3] > 0
    assert np.sum((y == 0) & inside[..., None]) > 100 and np.sum(
        (y == 1) & inside[..., None]) > 5  # both edges are there
    r = fit(view)
    assert r.converged, r.convergence_reason
    rec = r.extra["censored"]
    assert rec["at"] == "clipped-float" and rec["converged"] and rec["entries"] > 100
    tau = r.extra["noise_excess_sigma"]
    assert 0.017 < tau < 0.023
    worst, checked = _worst_float_gradient(view, np.asarray(r.x, float), r.stderr, r.free,
                                           tau)
    assert checked >= 4 and worst < 0.1, worst
    for name in ("ka.g", "ka.b", "kd.g", "kd.b"):
        assert r.value(name) <= 2.0 * r.stderr_of(name)


def test_clipped_float_fitted_as_values_is_not_the_maximum(clipped_float, monkeypatch):
    """Without the censored step (the exact 0s fitted as values, the 1s left out) the
    same likelihood's gradient is far from 0: the check above discriminates."""
    from phongfit._fit import engine

    view, _ = clipped_float
    r = fit(view)
    monkeypatch.setattr(engine, "_censored_dark_codes", lambda *a, **k: None)
    plain = fit(view)
    assert "censored" not in plain.extra
    worst, _ = _worst_float_gradient(view, np.asarray(plain.x, float), r.stderr,
                                     plain.free & r.free, r.extra["noise_excess_sigma"])
    assert worst > 1.0


def test_noise_free_float_zeros_are_values():
    """A noise-free render's exact 0s (red plastic's black green and blue) are true
    values, not a clip: its residual is float rounding, below FLOAT_NOISE_FLOOR, so
    nothing is censored and the fit recovers the material."""
    scene = scene_from_dict(RED_PLASTIC)
    clean = np.asarray(render(scene, dtype="float64"), float)
    inside = clean[..., 3] > 0
    assert np.sum((clean[..., :3] == 0) & inside[..., None]) > 100
    r = fit(View(clean, scene), dtype="float64")
    assert r.converged and "censored" not in r.extra
    truth = P.to_vector(scene.material)
    assert np.max(np.abs(np.asarray(r.x) - truth)[r.free]) < 1e-6


def test_cli_says_a_clipped_float_exr_was_censored(tmp_path, clipped_float, capsys):
    """``phongfit fit`` on a float EXR clipped to [0, 1]: fit.json records the censored
    entries (``at``: clipped-float) and the CLI's note says the image was clipped."""
    import json

    from phongfit.cli import main
    from phongfit.io import write_image

    view, _ = clipped_float
    target, scene_file, out = tmp_path / "t.exr", tmp_path / "s.json", tmp_path / "f.json"
    write_image(target, np.asarray(view.target))
    scene_file.write_text(json.dumps(BRIGHT_RED_PLASTIC))
    assert main(["fit", str(target), "--scene", str(scene_file), "-o", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["censored"]["at"] == "clipped-float" and d["censored"]["entries"] > 100
    err = capsys.readouterr().err
    assert "at exactly 0 or 1 (the image was clipped) fitted as censored" in err, err

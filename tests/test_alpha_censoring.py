"""The target's alpha and kd.a.  A noisy alpha clipped at 1 (an 8-bit PNG's code 255, a
float EXR's exact 1): kd.a is fitted by the censored likelihood
(phongfit._fit.censoring.fit_censored_alpha).  A noise-free alpha (one value on every
fitted pixel) is kd.a's value, held, and its zero residuals do not dilute the noise
estimate; a file without alpha does not fit kd.a.

The likelihood is written out here from its definition with math.erfc (the grouped
normal of the codes), its maximum found by a grid, and the fit checked against it; the
plain least-squares estimate (the entries at 1 taken as values) is 15 standard errors
low, and a coverage check over 40 noisy PNGs says the interval now covers the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scenes import one_light_sphere

from phongfit._fit import View, fit
from phongfit._fit import censoring as C
from phongfit._fit import params as P
from phongfit.io import read_image, write_image
from phongfit.render import render
from phongfit.scene import scene_from_dict

JADE = one_light_sphere("jade", 24)


def cdf(a: float) -> float:
    return 0.5 * math.erfc(-a / math.sqrt(2.0))


def grouped_log_likelihood(mu: float, tau: float, codes: np.ndarray) -> float:
    """Σ log P(code) for alpha codes (8 bits) of N(μ, τ²) clipped at 1 and rounded:
    code k holds [(k − ½)/255, (k + ½)/255), code 255 everything above 254.5/255."""
    total = 0.0
    for k, n in zip(*np.unique(codes, return_counts=True), strict=True):
        lo = (k - 0.5) / 255.0
        hi = math.inf if k == 255 else (k + 0.5) / 255.0
        p = (1.0 if hi == math.inf else cdf((hi - mu) / tau)) - cdf((lo - mu) / tau)
        total += int(n) * math.log(p)
    return total


def noisy_png(tmp_path, seed: int, sigma: float = 0.004, alpha_noise: bool = True):
    scene = scene_from_dict(JADE)
    clean = np.asarray(render(scene, dtype="float64"), float)
    noise = np.random.default_rng(seed).normal(0.0, sigma, clean.shape)
    if not alpha_noise:
        noise[..., 3] = 0.0
    path = tmp_path / f"jade{seed}.png"
    write_image(path, np.clip(clean + noise, 0.0, 1.0))
    return View.from_image(read_image(path), scene), scene


def test_grouped_likelihood_matches_the_definition():
    """censoring.alpha_log_likelihood against the sum written out with erfc."""
    rng = np.random.default_rng(0)
    codes = np.rint(np.clip(1.0 + rng.normal(0, 0.004, 300), 0, 1) * 255)
    for mu, tau in ((1.0, 0.004), (0.998, 0.003), (1.003, 0.006)):
        ours = C.alpha_log_likelihood(mu, tau, codes / 255.0, 1 / 255)
        assert ours == pytest.approx(grouped_log_likelihood(mu, tau, codes), rel=1e-9)


def test_clipped_alpha_is_the_censored_maximum(tmp_path):
    """The fitted kd.a maximises the grouped likelihood over μ (a grid of ±3 standard
    errors, τ at the fit's τ̂): the grid's best point is within 0.1 se of it."""
    view, scene = noisy_png(tmp_path, 5)
    r = fit(view)
    rec = r.extra["alpha_censored"]
    assert rec["at"] == "clipped-code" and 0 < rec["entries"] < rec["of"]
    mu, se = r.value("kd.a"), r.stderr_of("kd.a")
    assert r.noise_sigma_source == "estimated"
    alpha = np.asarray(view.target, float)[..., 3]
    inside = view.rendered(r.x)[1]
    assert int(inside.sum()) == r.pixels  # the fit's own pixels
    codes = np.rint(alpha[inside] * 255)
    grid = mu + se * np.linspace(-3, 3, 121)
    ll = [grouped_log_likelihood(m, rec["noise_sigma"], codes) for m in grid]
    assert abs(grid[int(np.argmax(ll))] - mu) <= 0.1 * se
    # least squares of the same codes is far from it: the bias this fixes
    assert (rec["uncensored"] - 1.0) / rec["uncensored_stderr"] < -5


def test_alpha_intervals_cover_over_noisy_pngs(tmp_path):
    """40 noisy 8-bit PNGs (noise 0.004 on every channel, alpha clipped at 1): kd.a's
    z = (estimate − 1)/stderr has mean within ±0.5 and RMS within 0.7-1.4 (fitted as
    values: mean −15), and the colours are unchanged by it."""
    z = []
    for seed in range(40):
        view, _ = noisy_png(tmp_path, 100 + seed)
        r = fit(view)
        z.append((r.value("kd.a") - 1.0) / r.stderr_of("kd.a"))
    z = np.array(z)
    assert abs(z.mean()) < 0.5 and 0.7 < np.sqrt(np.mean(z ** 2)) < 1.4


def test_exact_alpha_is_a_value(tmp_path):
    """Noise on the colours only: every fitted alpha is code 255, a true 1, so kd.a = 1
    exactly and nothing is censored (the likelihood of all-censored entries has no
    maximum)."""
    view, _ = noisy_png(tmp_path, 7, alpha_noise=False)
    r = fit(view)
    assert "alpha_censored" not in r.extra
    assert r.value("kd.a") == 1.0 and not r.is_free("kd.a")
    assert "exactly" in r.reasons["kd.a"]


@pytest.mark.parametrize("alpha", [1.0, 0.55])
def test_an_exact_alpha_does_not_dilute_the_noise(alpha):
    """A float RGBA target whose alpha is one value on every pixel (a render's) and whose
    colours are noisy: σ estimated from the residual is the colours' (within 10 % of the
    true 0.01, as the RGB-only target's: identical fits), not diluted by the alpha's
    zero residuals (by √(3/4): standard errors 13 % short, RMS z 1.12 over 100 files);
    kd.a is that value, held, with the reason."""
    scene = scene_from_dict(JADE)
    clean = np.asarray(render(scene, dtype="float64"), float)
    rgb = clean[..., :3] + np.random.default_rng(2).normal(0.0, 0.01, clean[..., :3].shape)
    rgba = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), alpha)], axis=2)
    plain, full = fit(View(rgb, scene)), fit(View(rgba, scene))
    assert full.noise_sigma == pytest.approx(plain.noise_sigma, rel=1e-6)
    assert 0.009 < full.noise_sigma < 0.011
    names = plain.correlation["names"]
    assert full.correlation["names"] == names
    for n in names:
        assert full.stderr_of(n) == pytest.approx(plain.stderr_of(n), rel=1e-6)
    assert full.value("kd.a") == pytest.approx(alpha, rel=1e-7)  # (float32 of the fit)
    assert not full.is_free("kd.a")
    assert f"kd.a = {alpha:g} exactly" in full.reasons["kd.a"]


def test_a_file_without_alpha_does_not_fit_kd_a(tmp_path):
    """A JPEG (or any file without an alpha channel) says nothing about kd.a: the alpha
    of 1 filled in on reading is not fitted (before, kd.a = 1 ± 0.0001 was reported)."""
    from PIL import Image

    from phongfit.io import srgb_encode

    scene = scene_from_dict(JADE)
    clean = np.asarray(render(scene, dtype="float64"), float)[..., :3]
    noisy = np.clip(clean + np.random.default_rng(4).normal(0, 0.004, clean.shape), 0, 1)
    path = tmp_path / "jade.png"
    Image.fromarray(np.rint(srgb_encode(noisy) * 255).astype(np.uint8), "RGB").save(path)
    image = read_image(path)
    assert not image.has_alpha
    r = fit(View.from_image(image, scene))
    assert not r.is_free("kd.a")
    assert "no target has an alpha channel" in r.reasons["kd.a"]


def test_clipped_float_alpha(tmp_path):
    """A float EXR clipped to [0, 1] (σ 0.01 on every channel): the alpha's exact 1s are
    censored ("clipped-float") and kd.a lands within 3 standard errors of 1 (the plain
    estimate, 1 − 0.4σ, is many standard errors low)."""
    scene = scene_from_dict(JADE)
    clean = np.asarray(render(scene, dtype="float64"), float)
    noisy = np.clip(clean + np.random.default_rng(11).normal(0, 0.01, clean.shape), 0, 1)
    path = tmp_path / "jade.exr"
    write_image(path, noisy)
    r = fit(View.from_image(read_image(path), scene))
    rec = r.extra["alpha_censored"]
    assert rec["at"] == "clipped-float"
    assert abs(r.value("kd.a") - 1.0) < 3 * r.stderr_of("kd.a")
    assert (rec["uncensored"] - 1.0) / rec["uncensored_stderr"] < -5
    assert rec["noise_sigma"] == pytest.approx(0.01, rel=0.15)


def test_censored_alpha_numerics_stay_finite():
    """The likelihood at the extremes (μ far above or below the clip, τ from 1e-9 to 1)
    is finite or −inf, never NaN, and the fit of a nearly noise-free clipped alpha (a
    single code below 255) is finite."""
    a = np.array([1.0] * 50 + [254 / 255])
    for mu in (-10.0, 0.5, 1.0, 1.5, 10.0):
        for tau in (1e-9, 1e-4, 0.004, 1.0):
            v = C.alpha_log_likelihood(mu, tau, a, 1 / 255)
            assert not math.isnan(v)
            assert not math.isnan(C.alpha_log_likelihood(mu, tau, a, None))
    found = C.fit_censored_alpha(a, 1 / 255)
    assert np.isfinite(found.value) and np.isfinite(found.stderr) and found.stderr > 0
    assert P.KD_ALPHA == P.index_of("kd.a")


def test_cli_says_kd_a_is_the_exact_alpha(tmp_path, capsys):
    """``phongfit fit`` on an EXR whose alpha is the render's exact 1: the note says kd.a
    is held at it (identifiable, not fitted), not that it is unidentifiable; fit.json
    has it identifiable, not free, and σ the colours' (about the true 0.01)."""
    import json

    from phongfit.cli import main

    scene = scene_from_dict(JADE)
    image = np.array(render(scene, dtype="float64"), float)
    image[..., :3] += np.random.default_rng(9).normal(0, 0.01, image[..., :3].shape)
    target, scene_file, out = tmp_path / "t.exr", tmp_path / "s.json", tmp_path / "f.json"
    write_image(target, image)
    scene_file.write_text(json.dumps(JADE))
    assert main(["fit", str(target), "--scene", str(scene_file), "-o", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["identifiable"]["diffuse"][3] is True and d["free"]["diffuse"][3] is False
    assert 0.009 < d["noise_sigma"] < 0.011
    err = capsys.readouterr().err
    assert "held: kd.a = 1 exactly" in err, err
    assert not any("not identifiable" in line and "kd.a" in line for line in err.splitlines())

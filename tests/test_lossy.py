"""Lossy targets (phongfit._fit.lossy): the JPEG codec read from the file, and its bias."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import one_light_sphere

from phongfit._fit import View
from phongfit.io import read_image, srgb_encode, write_image
from phongfit.io.codecs import _IJG_LUMA, JpegCodec, codec_of, ijg_quality


def test_ijg_quality_inverts_the_libjpeg_scaling_by_hand():
    base = np.array(_IJG_LUMA)
    assert ijg_quality(base) == 50  # scale 100: the Annex K table itself
    q75 = (base * 50 + 50) // 100  # 200 - 2·75 = 50
    assert ijg_quality(q75) == 75
    assert ijg_quality(np.ones(64, int)) == 100  # scale 0 → every entry clipped to 1
    custom = base.copy()
    custom[0] += 1
    assert ijg_quality(custom) is None


def test_codec_of_a_file_written_at_quality_95(tmp_path):
    path = tmp_path / "t.jpg"
    write_image(path, np.random.default_rng(0).random((16, 16, 4)))
    codec = codec_of(path, "jpeg")
    assert isinstance(codec, JpegCodec)
    assert codec.quality == 95  # io.write_image writes JPEG at quality 95
    assert codec.subsampling == 2 and "4:2:0" in codec.describe()
    assert codec_of(path, "png") is None


def test_round_trip_reproduces_the_files_encoder(tmp_path):
    """Pillow with the file's tables and subsampling gives the same codes that OpenImageIO's
    writer produced for the same input (an independent encoder)."""
    rng = np.random.default_rng(1)
    rgba = np.clip(np.linspace(0, 1, 24 * 24 * 4).reshape(24, 24, 4)
                   + rng.normal(0, 0.05, (24, 24, 4)), 0, 1)
    path = tmp_path / "t.jpg"
    write_image(path, rgba)
    codes = np.rint(srgb_encode(rgba[..., :3]) * 255).astype(np.uint8)
    from_file = np.rint(read_image(path, encoding="linear").pixels[..., :3] * 255)
    assert np.array_equal(codec_of(path, "jpeg").round_trip(codes), from_file)
    assert not np.array_equal(codes, from_file)  # the codec changed something


def test_view_from_image_carries_the_codec(tmp_path):
    import phongfit as pf

    scene = pf.scene_from_dict({"image": {"width": 8, "height": 8},
                                "camera": {"eye": [0, 0, 3]},
                                "geometry": {"type": "sphere", "radius": 1},
                                "lights": [{"type": "directional", "direction": [0, 0, -1]}]})
    write_image(tmp_path / "a.jpg", np.full((8, 8, 4), 0.5))
    write_image(tmp_path / "a.png", np.full((8, 8, 4), 0.5))
    assert isinstance(View.from_image(read_image(tmp_path / "a.jpg"), scene).lossy, JpegCodec)
    assert View.from_image(read_image(tmp_path / "a.png"), scene).lossy is None


@pytest.mark.slow
def test_cli_fit_of_a_jpeg_removes_most_of_the_codec_bias(tmp_path):
    """``phongfit fit SPHERE.jpg``: the corrected diffuse is closer to the truth (the table's
    jade) than the fit of the decoded pixels, and fit.json records what was done."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from experiments.error_bar_coverage import SCENE
    from phongfit.cli import main
    from phongfit.render import render
    from phongfit.scene import scene_from_dict

    scene = scene_from_dict(SCENE)
    (tmp_path / "s.json").write_text(json.dumps(SCENE))
    write_image(tmp_path / "t.jpg", np.asarray(render(scene, dtype="float64"), float))
    out = tmp_path / "fit.json"
    assert main(["fit", str(tmp_path / "t.jpg"), "--scene", str(tmp_path / "s.json"),
                 "-o", str(out), "--quiet"]) == 0
    result = json.loads(out.read_text())
    rec = result["lossy"]
    assert "quality 95" in rec["method"] and rec["replicates"] >= 24
    truth = np.asarray(scene.material.diffuse[:3])
    before = np.abs(np.asarray(rec["uncorrected"]["diffuse"][:3]) - truth)
    after = np.abs(np.asarray(result["material"]["diffuse"][:3]) - truth)
    assert after.max() < 0.5 * before.max()


def test_cli_says_what_it_did_about_a_lossy_target(capsys):
    """One stderr line: the correction (replicates, the shininess it moved), or a warning
    when the bias could not be removed; nothing for a lossless target."""
    from phongfit.cli import _lossy_note

    d = {"material": {"shininess": 12.9},
         "lossy": {"codec": "JPEG quality 95, 4:2:0", "replicates": 58,
                   "uncorrected": {"shininess": 13.2}}}
    _lossy_note(d, quiet=False)
    line = capsys.readouterr().err.strip()
    assert "JPEG quality 95" in line and "58 re-encoded replicates" in line
    assert "13.2 -> 12.9" in line and "\n" not in line and "clipped" not in line
    _lossy_note({**d, "lossy": {**d["lossy"], "white_margin": 7}}, quiet=False)
    line = capsys.readouterr().err.strip()
    assert "codes 248-255 left out" in line and "clipped at white" in line
    _lossy_note({**d, "lossy": {"codec": "JPEG", "not_corrected": "the fit did not converge"}},
                quiet=False)
    line = capsys.readouterr().err.strip()
    assert line.startswith("phongfit: warning") or "warning" in line
    assert "not removed" in line and "did not converge" in line
    _lossy_note({"material": {"shininess": 1.0}}, quiet=False)
    _lossy_note(d, quiet=True)
    assert capsys.readouterr().err == ""


def test_hadamard_columns_by_hand():
    from phongfit._fit.lossy import hadamard_columns

    # H4 = [[1,1,1,1],[1,-1,1,-1],[1,1,-1,-1],[1,-1,-1,1]] without its all-ones column
    assert np.array_equal(hadamard_columns(3),
                          [[1, 1, 1], [-1, 1, -1], [1, -1, -1], [-1, -1, 1]])
    d = hadamard_columns(11)  # 11 fitted coordinates (the jade sphere): 16 pairs
    assert d.shape == (16, 11)
    assert np.array_equal(d.T @ d, 16 * np.eye(11)) and not d.sum(axis=0).any()


def test_design_jacobian_of_a_mean_fit_map_with_cross_terms():
    r"""The Jacobian of a mean-fit map m(u) = c + J u with strong cross terms (the
    shininess and the specular move together): exact without noise (every entry), where
    a secant along one direction d gives (J d)_j / d_j instead of J_jj; and its diagonal
    within the stated noise when the replicates' noise is fresh at every point (the
    codec's rounding: paired fits at two materials differ about as much as unpaired
    ones), Δ = 2 spreads."""
    from phongfit._fit import params as P
    from phongfit._fit.lossy import _design_size, design_jacobian, hadamard_columns

    idx = [P.index_of("kd.r"), P.index_of("ks.r"), P.SHININESS]
    free = np.zeros(P.NUM_PARAMS, bool)
    free[idx] = True
    jac = np.eye(P.NUM_PARAMS)
    jac[np.ix_(idx, idx)] = [[0.8, 0.1, 0.0], [0.0, 0.7, 0.3], [0.0, -0.5, 0.6]]
    centre = np.zeros(P.NUM_PARAMS)
    centre[idx] = [0.5, 0.3, np.log(12.8)]
    sigma = np.zeros(P.NUM_PARAMS)
    sigma[idx] = [0.004, 0.005, 0.012]
    delta = 2.0 * sigma
    n = _design_size(3)
    signs = np.zeros((n, P.NUM_PARAMS))
    signs[:, free] = hadamard_columns(3)

    def fits(points, rng):
        noise = rng.normal(0.0, 1.0, points.shape) * sigma if rng is not None else 0.0
        return points @ jac.T + 0.01 + noise

    exact = design_jacobian(signs, delta, fits(centre + signs * delta, None),
                            fits(centre - signs * delta, None))
    assert np.allclose(exact[np.ix_(idx, idx)], jac[np.ix_(idx, idx)], atol=1e-12)
    assert not np.delete(exact, idx, axis=1).any()  # columns not fitted: 0
    d = np.where(free, -delta, 0.0)  # one direction for all: the cross terms stay
    along = (fits(centre + d, None) - fits(centre, None))[idx] / d[idx]
    assert np.abs(along - np.diag(jac)[idx]).max() > 0.2
    errors = []
    for trial in range(20):
        rng = np.random.default_rng([11, trial])
        noisy = design_jacobian(signs, delta, fits(centre + signs * delta, rng),
                                fits(centre - signs * delta, rng))
        errors.append(np.diag(noisy)[idx] - np.diag(jac)[idx])
    # 4 pairs here: se = sqrt(2) / (2 * 2 * sqrt(4)) ~ 0.18 per slope
    errors = np.array(errors)
    assert np.sqrt(np.mean(errors ** 2)) < 0.25 and np.abs(np.mean(errors)) < 0.1


def test_replicate_seed_depends_on_the_target():
    """Two noise realisations get independent replicates (else every fit of an experiment
    shares the error of the same K replicate means); the same file, the same result."""
    from phongfit._fit.lossy import _seed_of

    class V:  # the one attribute _seed_of reads
        def __init__(self, target):
            self.target = target

    t = np.random.default_rng(0).random((4, 4, 4))
    t2 = t.copy()
    t2[0, 0, 0] += 1.0 / 255.0
    assert _seed_of([V(t)], 0) == _seed_of([V(t.copy())], 0)
    assert _seed_of([V(t)], 0) != _seed_of([V(t2)], 0)
    assert _seed_of([V(t)], 0) != _seed_of([V(t)], 1)


def test_log_noise_level_by_hand():
    """Two levels τ = 0.001, 0.004 (ℓ 4·apart in τ: width log 4) with codec residuals of
    means 2 and 7 (variances 2 and 4, from 2 and 3 replicates); the target's 4.5 lies
    half way: β = 5/log 4, ℓ̂ = log 0.002, λ = ½ and
    var ℓ̂ = (½·2 + ½·4 + ¼·2/2 + ¼·4/3)/β² = 3.58333/β²."""
    from phongfit._fit.lossy import log_noise_level

    est, sd = log_noise_level([0.001, 0.004], [[1.0, 3.0], [5.0, 7.0, 9.0]], 4.5)
    beta = 5.0 / np.log(4.0)
    assert est == pytest.approx(np.log(0.002), abs=1e-12)
    assert sd == pytest.approx(np.sqrt(3.583333333333333) / beta, rel=1e-12)
    assert sd == pytest.approx(0.524846, rel=1e-5)
    # the levels in either order; a third level: the bracket is the adjacent pair
    assert log_noise_level([0.004, 0.001], [[5.0, 7.0, 9.0], [1.0, 3.0]], 4.5)[0] == \
        pytest.approx(est, abs=1e-12)
    e3, _ = log_noise_level([0.001, 0.004, 0.016], [[1.0, 3.0], [5.0, 7.0, 9.0],
                                                    [11.0, 13.0]], 9.5)
    assert e3 == pytest.approx(np.log(0.004) + 2.5 / (5.0 / np.log(4.0)), abs=1e-12)
    # far outside: kept one bracket beyond the levels
    assert log_noise_level([0.001, 0.004], [[1.0, 3.0], [5.0, 7.0]], 100.0)[0] == \
        pytest.approx(np.log(0.016), abs=1e-12)
    # no slope: τ not told apart, the nearest level and an infinite standard error
    est, sd = log_noise_level([0.001, 0.004], [[5.0, 7.0], [1.0, 3.0]], 5.5)
    assert est == pytest.approx(np.log(0.001)) and sd == np.inf


def test_noise_levels_read_the_convex_residual_off_a_third_level():
    """The codec residual is convex in log τ: a quadratic through the calibration in
    ``codec_residual``'s docstring (7.5, 9.7, 13.5 at τ = 0.002, 0.004, 0.008, i.e.
    9.7 + 3x + 0.8x², x = log₂(τ/0.004)).  For a target at the truth 0.004 (9.7), the
    chord of the trial levels 0.002 and 0.008 reads x̂ = −1 + 2.2/3 (τ̂ 0.00331, 17 %
    low); with the third level at that estimate the bracket [x_c, 1] reads
    x̂ = x_c + (9.7 − f(x_c))/((13.5 − f(x_c))/(1 − x_c)) = −0.0595 (τ̂ 0.00384)."""
    from phongfit._fit.lossy import _noise_levels, log_noise_level

    def f(t):
        x = np.log2(t / 0.004)
        return 9.7 + 3.0 * x + 0.8 * x ** 2

    calls = []

    def trial(t):
        calls.append(t)
        return [f(t) - 0.1, f(t), f(t) + 0.1]

    chord, _ = log_noise_level([0.002, 0.008], [trial(0.002), trial(0.008)], 9.7)
    assert np.exp(chord) == pytest.approx(0.004 * 2 ** (-1 + 2.2 / 3), rel=1e-9)
    calls.clear()
    taus, est, sd = _noise_levels(trial, (0.002, trial(0.002)), 9.7, 1e-5, 8, seed=0)
    assert calls[1] == pytest.approx(0.008) and calls[2] == pytest.approx(np.exp(chord))
    xc = -1 + 2.2 / 3
    fc = 9.7 + 3 * xc + 0.8 * xc ** 2
    x_hat = xc + (9.7 - fc) / ((13.5 - fc) / (1 - xc))
    assert x_hat == pytest.approx(-0.0595, abs=1e-4)
    assert est == pytest.approx(np.log(0.004) + x_hat * np.log(2.0), abs=1e-9)
    assert np.isfinite(sd) and len(taus) == 8


def test_stratified_noise_levels_by_hand():
    """τ_i = τ̂·exp(w z_i), z_i the normal quantiles at 1/8, 3/8, 5/8, 7/8 (±1.150349,
    ±0.318639), in a seeded order; w capped at MAX_LOG_NOISE_SD; floored."""
    from phongfit._fit.lossy import MAX_LOG_NOISE_SD, stratified_noise_levels

    z = np.array([-1.1503494, -0.3186394, 0.3186394, 1.1503494])
    taus = stratified_noise_levels(np.log(0.004), 0.5, 4, 1e-4, seed=3)
    assert np.allclose(np.sort(taus), 0.004 * np.exp(0.5 * z), rtol=1e-6)
    assert np.exp(np.mean(np.log(taus))) == pytest.approx(0.004)  # centred on τ̂
    wide = stratified_noise_levels(np.log(0.004), np.inf, 4, 1e-4, seed=3)
    assert np.allclose(np.sort(wide), 0.004 * np.exp(MAX_LOG_NOISE_SD * z), rtol=1e-6)
    assert stratified_noise_levels(np.log(0.004), 0.5, 4, 0.003, 3).min() == 0.003
    assert np.array_equal(taus, stratified_noise_levels(np.log(0.004), 0.5, 4, 1e-4, 3))


def _jade_q75_view(path, near_white=None):
    """(view, clean render) of a 16² jade sphere under one directional light written as a
    quality-75 JPEG at ``path``; ``near_white`` codes replace the red channel of the first
    object pixels (row-major) before encoding."""
    from PIL import Image

    import phongfit as pf
    from phongfit.render import render

    scene = pf.scene_from_dict({"image": {"width": 16, "height": 16},
                                "camera": {"eye": [0, 0, 3]},
                                "geometry": {"type": "sphere", "radius": 1},
                                "material": {"name": "jade"},
                                "lights": [{"type": "directional",
                                            "direction": [-1, -1, -1]}]})
    clean = np.asarray(render(scene, dtype="float64"), float)
    codes = np.rint(srgb_encode(np.clip(clean[..., :3], 0, 1)) * 255).astype(np.uint8)
    if near_white is not None:
        rows, cols = np.nonzero(clean[..., 3] > 0)
        codes[rows[:len(near_white)], cols[:len(near_white)], 0] = near_white
    Image.fromarray(codes, "RGB").save(path, "JPEG", quality=75, subsampling=2)
    return View.from_image(read_image(path), scene), clean


def test_codec_residual_subtracts_the_codecs_own_error(tmp_path):
    """The codec's image of the render at x has codec residual 0 at x (exactly: the codec
    is deterministic), though its plain residual (the codec's error) is not 0; noise added
    before the codec raises the codec residual."""
    from phongfit._fit import lossy as L
    from phongfit._fit import params as P

    view, _ = _jade_q75_view(tmp_path / "t.jpg")
    x = P.to_vector(view.scene.material)
    rgb, inside = view.rendered(x)
    coded = L.simulate(view, rgb, 0.0, None)
    assert np.array_equal(coded[..., :3], np.asarray(view.target, float)[..., :3])
    assert L.codec_residual([view], x, None, 1.0) == 0.0
    assert L.residual_variance([view], x, None) > 1e-5  # the codec's own error
    noisy = L.simulate(view, rgb, 0.01, np.random.default_rng(0))
    assert L.codec_residual([view], x, None, 1.0, [noisy]) > 1e-5


def test_codec_residual_counts_only_the_entries_the_fit_keeps(tmp_path):
    """With a white margin m the fit leaves out codes 255 - m … 255 (View.white_margin):
    the codec residual and the residual variance are then the means over the other object
    RGB entries, by hand, in the target and in a replicate alike; m = 0 counts them all."""
    import dataclasses

    from phongfit._fit import lossy as L
    from phongfit._fit import params as P

    view, clean = _jade_q75_view(tmp_path / "t.jpg", [255, 250, 246, 245, 244, 200])
    inside = clean[..., 3] > 0
    x = P.to_vector(view.scene.material)
    rgb, _ = view.rendered(x)
    coded = L.simulate(view, rgb, 0.0, None)[..., :3]
    noisy = L.simulate(view, rgb, 0.01, np.random.default_rng(0))
    m = 10
    marked = dataclasses.replace(view, white_margin=m)
    for target in (np.asarray(view.target, float), noisy):
        y = target[..., :3]
        y_codes = np.rint(srgb_encode(y) * 255)
        kept = inside[..., None] & (y_codes < 255 - m)
        assert 0 < (inside[..., None] & ~kept).sum() < kept.sum() / 10  # some left out
        by_hand = np.mean((y - coded)[kept] ** 2)
        every = np.mean((y - coded)[np.broadcast_to(inside[..., None], y.shape)] ** 2)
        assert by_hand != pytest.approx(every, rel=1e-3)  # the margin's entries matter
        assert L.codec_residual([marked], x, None, 1.0, [target]) == pytest.approx(by_hand)
        assert L.codec_residual([view], x, None, 1.0, [target]) == pytest.approx(every)
        assert L.residual_variance([marked], x, None, [target]) == pytest.approx(
            np.mean((y - rgb)[kept] ** 2))


def test_noise_exponent_by_hand():
    """Spreads 1 → 2 over τ × 4: α = log 2/log 4 = ½; growing faster than τ: 1; shrinking:
    0; a spread of 0: 0 (not defined)."""
    from phongfit._fit.lossy import noise_exponent

    a = noise_exponent(np.array([1.0, 1.0, 2.0, 0.0]), np.array([2.0, 8.0, 1.0, 0.0]),
                       0.001, 0.004)
    assert np.allclose(a, [0.5, 1.0, 0.0, 0.0])


@pytest.mark.slow
def test_noise_level_of_a_quality_85_jpeg_is_found(tmp_path):
    """A 32 × 32 jade sphere with noise τ = 0.004 before a quality-85 JPEG: the codec
    residual gives τ̂ within a factor 2 of the truth (the plain residual cannot: its
    level does not change with τ there, module docstring), and the fit records it."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from experiments.error_bar_coverage import _target, scene_dict
    from phongfit._fit import fit
    from phongfit._fit.api import NEUTRAL_START
    from phongfit.render import render
    from phongfit.scene import scene_from_dict

    scene = scene_from_dict(scene_dict("jade", 32))
    clean = np.asarray(render(scene, dtype="float64"), float)
    for seed in (0, 1):
        view = _target("jpeg", clean, scene, np.random.default_rng(seed), tmp_path, 85)
        rec = fit(view, start=NEUTRAL_START).extra["lossy"]
        assert "quality 85" in rec["codec"]
        assert 0.002 < rec["noise_sigma_estimate"] < 0.008
        assert 0.0 < rec["noise_sigma_log_stderr"] < 1.0
        dof = rec["dof"][np.isfinite(rec["slope"])]  # inf where the spread is 0
        assert np.all(dof > 0) and not np.any(np.isnan(dof))


def test_coverage_factor_is_the_student_factor_for_a_chi2_variance():
    """With the variance from K replicates alone, k = t_{K−1,0.975}/z (Fisher & Yates:
    K − 1 = 3: 3.182, 23: 2.069); a log-normal uncertainty of the Jacobian's part (s_J =
    0.6) widens it far less than a χ² of the same relative variance would
    (Satterthwaite ν = 2/(2/23 + 0.43) = 3.9: t/z = 1.42); a last step as large as the
    variance, with one degree of freedom, widens more; nothing estimated: 1; and the
    factor does what it says: intervals from such estimates cover 95 %."""
    from phongfit._fit.lossy import coverage_factor

    one, zero = np.ones(1), np.zeros(1)
    rng = np.random.default_rng(0)
    z = 1.959964
    assert coverage_factor(one, zero, 4, zero, rng, 20000)[0] * z == \
        pytest.approx(3.182, abs=0.02)
    k23 = coverage_factor(one, zero, 24, zero, rng, 20000)[0]
    assert k23 * z == pytest.approx(2.069, abs=0.01)
    rel = np.array([np.expm1(0.36)])  # s_J² = log(1 + rel) = 0.36
    k_j = coverage_factor(one, zero, 24, rel, rng, 20000)[0]
    assert k23 < k_j < 1.25
    assert coverage_factor(one, one, 24, zero, rng, 20000)[0] > k_j
    assert coverage_factor(zero, zero, 24, zero, rng)[0] == 1.0
    draws = rng.standard_normal(40000)
    est = np.sqrt(rng.chisquare(23, 40000) / 23 * np.exp(0.6 * rng.standard_normal(40000)))
    assert np.mean(np.abs(draws) <= z * k_j * est) == pytest.approx(0.95, abs=0.005)

def test_newton_step_by_hand():
    """The damped step J⁺_λ r in spread units: for J = diag(0.5, 0.01) (spreads 1) and
    λ = 0.1, σ/(σ² + λ²) = 0.5/0.26 = 1.923 and 0.01/0.0101 = 0.990; undamped (λ → 0)
    it is J⁻¹ r; spreads rescale J but not a diagonal step; a coordinate without a
    column steps by r; a scalar J divides."""
    from phongfit._fit.lossy import newton_step

    free = np.zeros(16, bool)
    free[[0, 1, 2]] = True
    jac = np.zeros((16, 16))
    jac[0, 0], jac[1, 1] = 0.5, 0.01
    r = np.zeros(16)
    r[[0, 1, 2]] = 1.0
    step = newton_step(jac, r, free, damping=0.1)
    assert step[:3] == pytest.approx([0.5 / 0.26, 0.01 / 0.0101, 1.0])
    assert newton_step(jac, r, free, damping=1e-9)[:2] == pytest.approx([2.0, 100.0])
    spread = np.ones(16)
    spread[1] = 7.0
    assert newton_step(jac, r, free, spread, 0.1)[:3] == pytest.approx(step[:3])
    mixed = jac.copy()
    mixed[0, 1] = 0.3
    exact = np.linalg.solve(mixed[:2, :2], [1.0, 1.0])
    assert newton_step(mixed, r, free, damping=1e-9)[:2] == pytest.approx(exact)
    assert newton_step(2.0, r, free)[0] == 0.5


def test_mapped_variance_by_hand_and_its_floor():
    """diag(J⁻¹ΣJ⁻ᵀ): J = [[0.5, 0], [0.25, 1]], Σ = diag(4, 1): J⁻¹ = [[2, 0], [−0.5, 1]],
    variances 16 and 0.25·4 + 1 = 2; a singular J (σ = 0 in spread units) is floored at
    SINGULAR_FLOOR: variance Σ_jj/floor² along it, not 0 (a pseudo-inverse's)."""
    from phongfit._fit.lossy import SINGULAR_FLOOR, mapped_variance

    active = np.zeros(16, bool)
    active[:2] = True
    jac = np.zeros((16, 16))
    jac[:2, :2] = [[0.5, 0.0], [0.25, 1.0]]
    cov = np.zeros((16, 16))
    cov[0, 0], cov[1, 1] = 4.0, 1.0
    assert mapped_variance(jac, cov, active)[:2] == pytest.approx([16.0, 2.0])
    flat = np.zeros((16, 16))
    flat[:2, :2] = [[1.0, 0.0], [0.0, 0.0]]
    flat[1, 0] = 1e-12  # a column for coordinate 1 (else it is outside the block)
    flat[1, 1] = 1e-14
    v = mapped_variance(flat, cov, active)
    assert v[1] == pytest.approx(1.0 / SINGULAR_FLOOR ** 2, rel=1e-6)


def test_mapped_variance_of_a_removed_direction_whose_noise_is_removed_too():
    """Both coordinates follow their sum (J = ½[[1, 1], [1, 1]] in spread units: the
    difference is removed) and so does the noise (correlation 0.99: the difference's
    noise variance is n = 0.01 spread²).  Along the difference the estimate is unknown:
    its variance is 1/floor² spreads² (each coordinate half of it), not n/floor²
    (the silver sphere's ks.b: a standard error of half a spread, z = 14)."""
    from phongfit._fit.lossy import SINGULAR_FLOOR, mapped_variance

    active = np.zeros(16, bool)
    active[:2] = True
    spread = np.array([2.0, 0.5])
    jac = np.zeros((16, 16))
    jac[:2, :2] = 0.5 * np.outer(spread, 1.0 / spread)  # ½ in spread units
    cov = np.zeros((16, 16))
    cov[:2, :2] = np.outer(spread, spread) * np.array([[1.0, 0.99], [0.99, 1.0]])
    v = mapped_variance(jac, cov, active)[:2] / spread ** 2
    # the sum: singular value 1, noise (1 + 0.99) along it: 1.99 / 2 per coordinate
    assert v == pytest.approx(0.5 * (1.99 + 1.0 / SINGULAR_FLOOR ** 2), rel=1e-9)
    # with the difference's noise at 1 spread² (uncorrelated) nothing is added
    cov[:2, :2] = np.diag(spread ** 2)
    v = mapped_variance(jac, cov, active)[:2] / spread ** 2
    assert v == pytest.approx(0.5 * (1.0 + 1.0 / SINGULAR_FLOOR ** 2), rel=1e-9)


def test_design_noise_and_checked_rows_on_a_linear_map():
    """A linear mean-fit map with known noise: the design's entry noise comes out as
    σ_e/(2Δ√N); a computed Jacobian equal to the truth keeps every row; one whose
    row 1 is off by 1 in norm (0.32 per entry, 5.6 times the noise) gets that row from
    the design."""
    from phongfit._fit.lossy import (
        checked_rows,
        design_jacobian,
        design_noise,
        hadamard_columns,
    )

    p, n = 10, 16  # the jade sphere's size: 16 pairs for 10 coordinates
    signs = np.zeros((n, 16))
    signs[:, :p] = hadamard_columns(p)
    active = np.zeros(16, bool)
    active[:p] = True
    jac = np.eye(16) * 0.8
    jac[0, 1] = 0.3
    spread = np.where(active, 1.0, 0.0)
    delta = 3.0 * spread
    rng = np.random.default_rng(4)
    ratios, rejected = [], []
    for _ in range(200):
        plus = (signs * delta) @ jac.T + rng.normal(0, 1.0, (n, 16)) * spread
        minus = -(signs * delta) @ jac.T + rng.normal(0, 1.0, (n, 16)) * spread
        measured = design_jacobian(signs, delta, plus, minus)
        noise = design_noise(signs, delta, plus, minus, measured, spread, active)
        ratios.append(noise[0, 0] / (np.sqrt(2.0) / (2 * 3.0 * np.sqrt(n))))
        rejected.append(checked_rows(jac, measured, noise, active)[1][:p])
        off = jac.copy()
        off[1, :p] += 1.0 / np.sqrt(p)
        got, rows = checked_rows(off, measured, noise, active)
        assert rows[1] and np.allclose(got[1], measured[1])
    assert np.median(ratios) == pytest.approx(1.0, abs=0.1)
    assert np.mean(rejected) < 0.01  # the 0.999 quantile: few false rejections


def test_row_check_threshold_against_the_table():
    """The rows' test rejects at χ²_{ν, 0.999}: 16.27 (ν = 3), 29.59 (10), 45.31 (20)
    (tables), the quantiles at which the model-adequacy test's chi2_sf gives 10⁻³
    (within 2 % in the quantile)."""
    from phongfit._fit.adequacy import chi2_sf
    from phongfit._fit.lossy import ROW_CHECK_P

    for nu, q in ((3, 16.27), (10, 29.59), (20, 45.31)):
        assert chi2_sf(q * 0.98, nu) > 1 - ROW_CHECK_P > chi2_sf(q * 1.02, nu)


def test_spread_at_interpolates_in_log_noise():
    """Spreads 1 and 2 at τ = 0.001, 0.004 (α = ½): at τ = 0.002 √2; beyond, the same
    line; one level alone: its spread."""
    from phongfit._fit.lossy import spread_at

    rng = np.random.default_rng(0)
    a = rng.standard_normal((400, 16))
    a = (a - a.mean(axis=0)) / a.std(axis=0, ddof=1)
    fits = {0.001: a, 0.004: 2.0 * a}
    assert spread_at(fits, 0.002) == pytest.approx(np.full(16, np.sqrt(2.0)))
    assert spread_at(fits, 0.016) == pytest.approx(np.full(16, 4.0))
    assert spread_at({0.001: a}, 0.5) == pytest.approx(np.ones(16))


def test_interval_jacobian_finds_the_self_consistent_scale():
    """A codec whose response grows with the range it is taken over, σ(reach) =
    reach/(1 + reach) on one coordinate (spread 1): the se it gives, 1/σ, must satisfy
    reach = 1.96 se, i.e. se = 1 + 1/(1.96 se) → se = (1 + √(1 + 4/1.96))/2 = 1.3719;
    the design's rows, where flagged, are kept as measured."""
    from phongfit._fit.lossy import interval_jacobian

    class Response:
        def jacobian(self, reach, joint=False):
            j = np.zeros((16, 16))
            j[0, 0] = reach[0] / (1.0 + reach[0])
            j[1, 1] = 0.5
            return j

    active = np.zeros(16, bool)
    active[:2] = True
    cov = np.diag(np.where(active, 1.0, 0.0))
    measured = np.zeros((16, 16))
    measured[1, 1] = 0.8
    flags = np.zeros(16, bool)
    flags[1] = True
    jac, se = interval_jacobian(Response(), measured, flags, cov, active,
                                np.where(active, 1.0, 0.0), iterations=40)
    assert se[0] == pytest.approx((1.0 + np.sqrt(1.0 + 4.0 / 1.959964)) / 2.0, rel=1e-3)
    assert jac[1, 1] == 0.8 and se[1] == pytest.approx(1.25, rel=1e-3)


def test_interval_jacobian_without_a_fixed_point_takes_its_widest_round():
    """A staircase response with no fixed point (spread 1): slope 0.5 over a range
    beyond 10 spreads, 0.05 below it (the codec's rounding hides a small change).  A
    slope of 0.05 gives se 20, whose range ±39 sees the slope 0.5; that gives se 2, whose
    range ±3.9 sees 0.05: the damped iteration never settles.  The interval must be the
    widest round's (se 20, J's slope 0.05: the direction is nearly unknown), whichever
    round the iteration stops at (stopped at a short one, a silver sphere at quality 60
    got a z of -71).  A response that settles keeps the plain iteration's J."""
    from phongfit._fit.lossy import interval_jacobian

    class Staircase:
        def jacobian(self, reach, joint=False):
            j = np.zeros((16, 16))
            j[0, 0] = 0.5 if reach[0] > 10.0 else 0.05
            return j

    active = np.zeros(16, bool)
    active[0] = True
    cov = np.diag(np.where(active, 1.0, 0.0))
    none = np.zeros(16, bool)
    for rounds in (5, 6, 7):  # whichever round it stops at
        jac, se = interval_jacobian(Staircase(), np.zeros((16, 16)), none, cov, active,
                                    np.where(active, 1.0, 0.0), iterations=rounds)
        assert jac[0, 0] == 0.05 and se[0] == pytest.approx(20.0)

    class Flat:
        def jacobian(self, reach, joint=False):
            j = np.zeros((16, 16))
            j[0, 0] = 0.5
            return j

    jac, se = interval_jacobian(Flat(), np.zeros((16, 16)), none, cov, active,
                                np.where(active, 1.0, 0.0))
    assert jac[0, 0] == 0.5 and se[0] == pytest.approx(2.0, rel=0.05)


def test_trusted_step_keeps_its_direction_within_the_trust_region():
    """A step of (12, 3) spreads (spreads 0.01, 0.1 → step (0.12, 0.3)) is halved as a
    whole to reach 6 spreads at most; a short one, a coordinate not fitted and no spreads
    leave it as it is."""
    from phongfit._fit.lossy import TRUST_SPREADS, trusted

    free = np.zeros(16, bool)
    free[:2] = True
    spread = np.zeros(16)
    spread[:2] = [0.01, 0.1]
    step = np.zeros(16)
    step[:2] = [0.12, 0.3]
    step[5] = 9.0  # not fitted: not counted, scaled with the rest
    cut = trusted(step, spread, free)
    assert TRUST_SPREADS == 6.0
    assert cut[:2] == pytest.approx([0.06, 0.15]) and cut[5] == pytest.approx(4.5)
    short = np.zeros(16)
    short[:2] = [0.02, 0.1]
    assert np.array_equal(trusted(short, spread, free), short)
    assert np.array_equal(trusted(step, None, free), step)


def test_a_coefficient_at_its_bound_keeps_a_standard_error(tmp_path):
    """Red plastic has ka = 0 and kd.g = kd.b = 0: a JPEG of it fits those at the bound 0,
    every replicate stays there, and the corrected fit must still report a positive,
    finite standard error for them (a spread of 0 would claim them known exactly; the
    coverage experiment counted 0 of 40 such intervals as covering before)."""
    from PIL import Image

    from phongfit._fit import fit
    from phongfit._fit.api import NEUTRAL_START
    from phongfit.render import render
    from phongfit.scene import scene_from_dict

    scene = scene_from_dict(one_light_sphere("red_plastic", 16))
    clean = np.asarray(render(scene, dtype="float64"), float)
    noisy = np.clip(clean + np.random.default_rng(1).normal(0, 0.004, clean.shape), 0, 1)
    codes = np.rint(srgb_encode(noisy[..., :3]) * 255).astype(np.uint8)
    Image.fromarray(codes, "RGB").save(tmp_path / "t.jpg", "JPEG", quality=85, subsampling=2)
    r = fit(View.from_image(read_image(tmp_path / "t.jpg"), scene), start=NEUTRAL_START)
    assert "bias" in r.extra["lossy"]  # corrected
    for name in ("ka.g", "kd.g"):
        assert r.value(name) == 0.0
        assert 0.0 < r.stderr_of(name) < 1.0


def _jpeg_view(tmp_path, material: str, size: int, quality: int):
    """A View of the noise-free one-light sphere written as a JPEG (Pillow, 4:2:0) and
    read back, with its scene."""
    from PIL import Image

    from phongfit.render import render
    from phongfit.scene import scene_from_dict

    scene = scene_from_dict(one_light_sphere(material, size))
    rgb = np.clip(np.asarray(render(scene, dtype="float64"))[..., :3], 0.0, 1.0)
    path = tmp_path / f"{material}.jpg"
    Image.fromarray(np.rint(srgb_encode(rgb) * 255).astype(np.uint8)).save(
        path, quality=quality, subsampling=2)
    return View.from_image(read_image(path), scene), scene


def test_white_margin_of_a_clipped_highlight_removes_its_ringing(tmp_path, monkeypatch):
    """Brass (ks.r = 0.99: its red and green highlight above white) at JPEG quality 80:
    the codec decodes the clipped entries to codes below 255, which a plain fit takes as
    measurements of values below white, pulling ks.g from 0.94 to 0.73.  white_margin
    (from the codec's image of the render) covers every clipped entry of the file itself,
    and the fit without those codes is within 0.03 of the truth; a fit whose highlight
    the ringing pulled below white gets a margin from the file's own 255s.  A sphere
    that clips nothing (jade) has none."""
    import dataclasses

    from phongfit._fit import engine, fit
    from phongfit._fit import params as P
    from phongfit._fit.api import NEUTRAL_START
    from phongfit._fit.lossy import white_margin
    from phongfit.render import render

    # the codes left out as a JPEG's fits leave them (its target and replicates are not
    # censored: the bias correction simulates the clip), here with the codec removed
    monkeypatch.setattr(engine, "_censored_dark_codes", lambda *a, **k: None)
    view, scene = _jpeg_view(tmp_path, "brass", 32, 80)
    truth = P.to_vector(scene.material)
    margin = white_margin([view], truth, None, 0.05)
    raw = np.asarray(render(scene.replace(clamp=False), dtype="float64"))
    clipped = (raw[..., :3] >= 1.0) & (raw[..., 3:] > 0)
    codes = np.rint(srgb_encode(np.asarray(view.target)[..., :3]) * 255)
    assert clipped.sum() > 30 and np.any(codes[clipped] < 255)  # the ringing is there
    assert 0 < margin <= 32 and np.all(codes[clipped] >= 255 - margin)
    ks = slice(P.index_of("ks.r"), P.index_of("ks.r") + 3)
    plain = fit(dataclasses.replace(view, lossy=None), start=NEUTRAL_START)
    marked = fit(dataclasses.replace(view, lossy=None, white_margin=margin),
                 start=NEUTRAL_START)
    assert marked.saturated > plain.saturated
    assert abs(plain.x[ks][1] - truth[ks][1]) > 0.15  # ks.g 0.73 for 0.94
    assert np.max(np.abs(marked.x[ks] - truth[ks])) < 0.06
    assert abs(marked.x[ks][1] - truth[ks][1]) < 0.03
    # a fit pulled below white by the ringing still gets the margin: the file's own 255s
    low = truth.copy()
    low[ks] = 0.2  # no highlight above white
    raw_low = np.asarray(render(scene.replace(clamp=False), dtype="float64",
                                material=P.to_material(low)))
    assert not np.any((raw_low[..., :3] >= 1.0) & (raw_low[..., 3:] > 0))
    assert white_margin([view], low, None, 0.05) > 0
    jade, jade_scene = _jpeg_view(tmp_path, "jade", 32, 80)
    assert white_margin([jade], P.to_vector(jade_scene.material), None, 0.05) == 0

"""Lossy targets (phongfit._fit.lossy): the JPEG codec read from the file, and its bias."""

from __future__ import annotations

import numpy as np
import pytest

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
    assert "13.2 -> 12.9" in line and "\n" not in line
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


def test_effective_slopes_by_hand():
    r"""(J c_j)_j, c_j = Σ_{·j}/Σ_jj, for a 2 × 2 case worked by hand: J = [[0.8, 0.2],
    [-0.5, 0.9]], Σ = [[4, 3], [3, 9]]: c_0 = (1, 0.75), s_0 = 0.8 + 0.2·0.75 = 0.95;
    c_1 = (1/3, 1), s_1 = -0.5/3 + 0.9 = 0.7333…; a coordinate not active is NaN.  For
    the slope that maps the fit's scatter: the noise e = (e_0, e_1) moves the mean fit by
    J e, whose regression on e_1 has the slope (J Σ_{·1})_1 / Σ_11 = s_1 (checked on
    draws)."""
    from phongfit._fit.lossy import effective_slopes

    jac = np.zeros((3, 3))
    jac[:2, :2] = [[0.8, 0.2], [-0.5, 0.9]]
    cov = np.zeros((3, 3))
    cov[:2, :2] = [[4.0, 3.0], [3.0, 9.0]]
    s = effective_slopes(jac, cov, np.array([True, True, False]))
    assert np.allclose(s[:2], [0.95, 0.9 - 0.5 / 3.0]) and np.isnan(s[2])
    e = np.random.default_rng(0).multivariate_normal([0, 0], cov[:2, :2], 200_000)
    moved = e @ jac[:2, :2].T
    assert abs(np.polyfit(e[:, 1], moved[:, 1], 1)[0] - s[1]) < 0.01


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


def test_codec_residual_subtracts_the_codecs_own_error(tmp_path):
    """The codec's image of the render at x has codec residual 0 at x (exactly: the codec
    is deterministic), though its plain residual (the codec's error) is not 0; noise added
    before the codec raises the codec residual."""
    import phongfit as pf
    from phongfit._fit import lossy as L
    from phongfit._fit import params as P

    scene = pf.scene_from_dict({"image": {"width": 16, "height": 16},
                                "camera": {"eye": [0, 0, 3]},
                                "geometry": {"type": "sphere", "radius": 1},
                                "material": {"name": "jade"},
                                "lights": [{"type": "directional",
                                            "direction": [-1, -1, -1]}]})
    from phongfit.render import render

    clean = np.asarray(render(scene, dtype="float64"), float)
    path = tmp_path / "t.jpg"
    from PIL import Image

    codes = np.rint(srgb_encode(np.clip(clean[..., :3], 0, 1)) * 255).astype(np.uint8)
    Image.fromarray(codes, "RGB").save(path, "JPEG", quality=75, subsampling=2)
    view = View.from_image(read_image(path), scene)
    x = P.to_vector(scene.material)
    rgb, inside = L._rendered(view, x, None)
    coded = L.simulate(view, rgb, 0.0, None)
    assert np.array_equal(coded[..., :3], np.asarray(view.target, float)[..., :3])
    assert L.codec_residual([view], x, None, 1.0) == 0.0
    assert L.residual_variance([view], x, None) > 1e-5  # the codec's own error
    noisy = L.simulate(view, rgb, 0.01, np.random.default_rng(0))
    assert L.codec_residual([view], x, None, 1.0, [noisy]) > 1e-5


def test_student_factor_against_the_t_table():
    """t_{ν,0.975} from a table (Fisher & Yates): ν = 3: 3.182, 4: 2.776, 10: 2.228,
    23: 2.069; ν → ∞: z; ν below 3 is taken as 3."""
    from phongfit._fit.lossy import student_factor

    z = 1.959964
    for nu, t in ((3, 3.182), (4, 2.776), (10, 2.228), (23, 2.069)):
        assert student_factor(nu) * z == pytest.approx(t, abs=0.004)
    assert student_factor(np.inf) == 1.0
    assert student_factor(1) == student_factor(3)


def test_effective_dof_by_hand():
    """K = 24 replicates alone: ν = 23; with var ŝ/s² = 0.01, α = 0.5 and w = 0.2:
    2/ν_A = 2/23 + 0.04 + 4·0.01 = 0.166957, ν_A = 11.979; with an equal last step
    (A = B = 1, one degree of freedom): ν = 4/(1/ν_A + 1) = 3.6918; w above
    MAX_LOG_NOISE_SD is capped; no last step and no variance: ν infinite."""
    from phongfit._fit.lossy import MAX_LOG_NOISE_SD, effective_dof

    one, zero = np.ones(1), np.zeros(1)
    assert effective_dof(24, zero, zero, 0.3, one, zero)[0] == pytest.approx(23.0)
    rel = 2 / 23 + 4 * 0.01 + 4 * (0.5 * 0.2) ** 2
    assert 2 / rel == pytest.approx(11.979, abs=1e-3)
    nu = effective_dof(24, np.array([0.01, 0.01]), np.array([0.5, 0.5]), 0.2,
                       np.array([1.0, 1.0]), np.array([0.0, 1.0]))
    assert nu == pytest.approx([2 / rel, 4 / (rel / 2 + 1)])
    assert nu[1] == pytest.approx(3.6918, abs=1e-4)
    capped = effective_dof(24, zero, one, np.inf, one, zero)[0]
    assert capped == pytest.approx(2 / (2 / 23 + 4 * MAX_LOG_NOISE_SD ** 2))
    assert effective_dof(24, zero, zero, 0.3, zero, zero)[0] == np.inf


def test_slope_variance_by_hand_and_against_the_design():
    """Two coordinates with covariance [[1, 0.5], [0.5, 4]] (c_·0 = (1, 0.5), c_·1 =
    (0.125, 1)), spreads (1, 2), Δ = (3, 6), N = 16 pairs:
    var ŝ_0 = 2·1/64·(1/9 + 0.25/36) = 0.003689, var ŝ_1 = 2·4/64·(0.015625/9 + 1/36)
    = 0.0036892; and the design's own scatter agrees (paired fits independent, σ_e² =
    2 s*²)."""
    from phongfit._fit.lossy import (
        design_jacobian,
        effective_slopes,
        hadamard_columns,
        slope_variance,
    )

    cov = np.array([[1.0, 0.5], [0.5, 4.0]])
    spread, delta, active = np.sqrt(np.diag(cov)), np.array([3.0, 6.0]), np.ones(2, bool)
    v = slope_variance(spread, delta, cov, active, 16)
    assert v[0] == pytest.approx(2 / 64 * (1 / 9 + 0.25 / 36))
    assert v[1] == pytest.approx(2 * 4 / 64 * (0.125 ** 2 / 9 + 1 / 36))
    signs = hadamard_columns(15)[:, :2]  # 16 pairs, orthogonal balanced columns
    jac = np.array([[0.7, 0.1], [0.2, 0.6]])
    rng = np.random.default_rng(0)
    chol = np.linalg.cholesky(cov)
    draws = []
    for _ in range(2000):  # plus and minus: independent noise of covariance cov
        plus = (signs * delta) @ jac.T + rng.normal(size=(16, 2)) @ chol.T
        minus = -(signs * delta) @ jac.T + rng.normal(size=(16, 2)) @ chol.T
        draws.append(effective_slopes(design_jacobian(signs, delta, plus, minus), cov,
                                      active))
    assert np.var(draws, axis=0) == pytest.approx(v, rel=0.1)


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

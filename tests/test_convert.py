"""phongfit.convert: Phong <-> Blinn-Phong exponent mapping (limits, monotonicity, inverse,
materials) and a check against a direct least-squares fit on a small render."""

import math

import numpy as np
import pytest

from phongfit.convert import (
    METHODS,
    blinn_to_phong_exponent,
    convert_material,
    half_angle_deg,
    half_maximum_blinn_exponent,
    phong_to_blinn_exponent,
)
from phongfit.scene import Material

ALPHAS = np.concatenate([[0.0], np.geomspace(1e-3, 1e4, 60)])
THETAS = (0.0, 10.0, 22.5, 39.5, 60.0, 80.0)


def _alphas(method):
    """Half-maximum matching saturates at β = 2 as α → 0: test it from α = 0.05."""
    return ALPHAS[ALPHAS >= 0.05] if method == "half-maximum" else ALPHAS


def _betas(method, theta):
    low = 2.5 * math.cos(math.radians(theta)) if method == "half-maximum" else 1e-2
    return np.geomspace(low, 1e4, 50)


def test_large_alpha_limit_is_four_alpha_at_theta_zero():
    for alpha in (1e3, 1e5, 1e7):
        assert phong_to_blinn_exponent(alpha) / alpha == pytest.approx(4.0, rel=3e-3)
        assert phong_to_blinn_exponent(alpha, 0.0) == phong_to_blinn_exponent(alpha, None)
    assert phong_to_blinn_exponent(1e7) / 1e7 == pytest.approx(4.0, rel=1e-6)


def test_large_alpha_limit_is_four_alpha_cos_theta():
    for theta in THETAS:
        c = math.cos(math.radians(theta))
        assert phong_to_blinn_exponent(1e7, theta) / 1e7 == pytest.approx(4.0 * c, rel=1e-6)


def test_small_alpha_offset_and_origin():
    assert phong_to_blinn_exponent(10.0) == pytest.approx(42.0)  # 4α + 2 at θd = 0
    assert phong_to_blinn_exponent(10.0, 60.0) == pytest.approx(20.5)  # 4α·½ + 2·¼
    assert phong_to_blinn_exponent(0.0, 30.0) == 0.0
    assert phong_to_blinn_exponent(0.5) == pytest.approx(3.0)  # linear below α = 1


def test_classic_and_half_maximum_methods():
    assert phong_to_blinn_exponent(7.0, 45.0, method="classic") == pytest.approx(28.0)
    assert half_maximum_blinn_exponent(1.0) == pytest.approx(4.819, abs=1e-3)  # README: ≈ 4.8
    big = 1e4
    assert half_maximum_blinn_exponent(big) - 4 * big == pytest.approx(math.log(2), abs=1e-3)


@pytest.mark.parametrize("method", METHODS)
def test_monotone_in_alpha(method):
    for theta in THETAS:
        beta = np.asarray(phong_to_blinn_exponent(_alphas(method), theta, method=method))
        assert np.all(np.isfinite(beta))
        assert np.all(np.diff(beta) > 0)


def test_decreasing_in_theta():
    betas = [phong_to_blinn_exponent(50.0, t) for t in np.linspace(0, 85, 30)]
    assert np.all(np.diff(betas) < 0)


@pytest.mark.parametrize("method", METHODS)
def test_inverse_round_trip(method):
    for theta in THETAS:
        alphas = _alphas(method)
        beta = np.asarray(phong_to_blinn_exponent(alphas, theta, method=method))
        back = np.asarray(blinn_to_phong_exponent(beta, theta, method=method))
        np.testing.assert_allclose(back, alphas, rtol=1e-8, atol=1e-12)
        betas = _betas(method, theta)
        again = phong_to_blinn_exponent(blinn_to_phong_exponent(betas, theta, method=method),
                                        theta, method=method)
        np.testing.assert_allclose(again, betas, rtol=1e-8)


def test_scalars_stay_scalars_and_bad_input_is_refused():
    assert isinstance(phong_to_blinn_exponent(3), float)
    assert isinstance(blinn_to_phong_exponent(np.float64(3.0), 10), float)
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            phong_to_blinn_exponent(bad)
    for theta in (-1.0, 90.0, 120.0):
        with pytest.raises(ValueError):
            phong_to_blinn_exponent(10.0, theta)
    with pytest.raises(ValueError):
        phong_to_blinn_exponent(10.0, method="nope")


def test_half_angle_of_teapots_c_light():
    assert half_angle_deg([0, 3, 3], [0, 0, 1]) == pytest.approx(22.5)
    assert half_angle_deg([1, 0, 0], [0, 0, 2]) == pytest.approx(45.0)


def test_convert_material():
    mat = Material(specular=np.array([0.5, 0.4, 0.3, 1.0]), shininess=np.array(25.0))
    blinn = convert_material(mat, "phong", "blinn-phong", 22.5)
    assert float(blinn.shininess) == pytest.approx(phong_to_blinn_exponent(25.0, 22.5))
    # ks is multiplied by the least-squares scale 2√cosθd/(1 + cosθd); alpha and the rest kept
    c = math.cos(math.radians(22.5))
    np.testing.assert_allclose(blinn.specular[:3], mat.specular[:3] * 2 * math.sqrt(c) / (1 + c))
    assert blinn.specular[3] == 1.0
    np.testing.assert_array_equal(blinn.diffuse, mat.diffuse)
    back = convert_material(blinn, "blinn-phong", "phong", 22.5)
    assert float(back.shininess) == pytest.approx(25.0)
    s2 = (2 * math.sqrt(c) / (1 + c)) ** 2  # least squares scales ks by s both ways
    np.testing.assert_allclose(back.specular[:3], mat.specular[:3] * s2)
    assert convert_material(mat, "phong", "phong") is mat
    classic = convert_material(mat, "phong", "blinn-phong", method="classic")
    assert float(classic.shininess) == pytest.approx(100.0)
    with pytest.raises(ValueError):
        convert_material(mat, "phong", "cook-torrance")


# --------------------------------------------------------------------------- a direct fit


@pytest.fixture(scope="module")
def small_sphere():
    from experiments.phong_vs_blinn import ViewSpec, load_view

    return load_view(ViewSpec("sphere", "orthographic", 128, 128, 1))


def _direct_fit(view, direction, exponent, theta):
    from experiments.phong_vs_blinn import run_fit, view_terms

    terms = {m: view_terms(view, theta, m) for m in ("phong", "blinn-phong")}
    fit, _, _, _ = run_fit(view, terms, direction, exponent, theta)
    assert not fit.at_bound
    return fit


@pytest.mark.parametrize("alpha,theta", [(20.0, 0.0), (20.0, 30.0), (5.0, 45.0)])
def test_mapping_matches_direct_fit_on_small_render(small_sphere, alpha, theta):
    fit = _direct_fit(small_sphere, "phong->blinn", alpha, theta)
    assert fit.exponent == pytest.approx(phong_to_blinn_exponent(alpha, theta), rel=0.015)
    assert fit.ks == pytest.approx(1.0, abs=0.03)
    if theta >= 30.0:  # the classic rule is off by more than 5% there
        assert abs(4.0 * alpha / fit.exponent - 1.0) > 0.05


def test_inverse_matches_reverse_fit_on_small_render(small_sphere):
    beta = 80.0
    fit = _direct_fit(small_sphere, "blinn->phong", beta, 30.0)
    assert fit.exponent == pytest.approx(blinn_to_phong_exponent(beta, 30.0), rel=0.015)


def test_cli_convert_models_are_the_library_s():
    from phongfit.cli import CONVERT_MODELS as cli_models
    from phongfit.lobes import CONVERT_MODELS

    assert cli_models == CONVERT_MODELS

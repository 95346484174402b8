"""Standard errors of an estimate with coefficients at their bound 0
(phongfit._fit.uncertainty.bounded_inverse).

An estimate on a face of the feasible set (some colour coefficients at exactly 0) is the
fit with those held at 0: checked by fitting again with them held (an independent
path: a different free set, the bound never touched) and comparing the standard errors,
and an active coefficient's standard error against the fit that releases it alone.
"""

from __future__ import annotations

import numpy as np
import pytest
from scenes import one_light_sphere

from phongfit._fit import View, fit
from phongfit._fit import params as P
from phongfit.render import render
from phongfit.scene import scene_from_dict

RED_PLASTIC = one_light_sphere("red_plastic", 32)


@pytest.fixture(scope="module")
def on_a_face():
    """(the view, its fit): a Gaussian red plastic target whose fit has some of ka and
    kd.g, kd.b (all 0 in truth) at exactly 0 and some above."""
    scene = scene_from_dict(RED_PLASTIC)
    clean = np.asarray(render(scene, dtype="float64"), float)
    for seed in range(50):
        view = View(clean + np.random.default_rng(seed).normal(0, 0.01, clean.shape), scene)
        r = fit(view)
        zero = [n for n in ("ka.r", "ka.g", "ka.b", "kd.g", "kd.b") if r.value(n) == 0.0]
        if 1 <= len(zero) <= 4:
            return view, r, zero
    raise AssertionError("no fit on a face in 50 seeds")


def held(view, r, names):
    """The fit with ``names`` held at 0 (the rest as r's free set), started at r."""
    x = np.array(r.x, float)
    x[[P.index_of(n) for n in names]] = 0.0
    free = [n for n in r.correlation["names"] if n not in names]
    return fit(view, start=P.to_material(x), free=free)


def test_on_a_face_the_others_errors_are_the_held_fits(on_a_face):
    view, r, zero = on_a_face
    h = held(view, r, zero)
    for n in h.correlation["names"]:
        assert h.value(n) == pytest.approx(r.value(n), rel=1e-4, abs=1e-6)
        # (the degrees of freedom differ by the held count: s² by ~1e-3)
        assert h.stderr_of(n) == pytest.approx(r.stderr_of(n), rel=5e-3)


def test_an_active_coefficients_error_is_releasing_it_alone(on_a_face):
    view, r, zero = on_a_face
    for n in zero:
        alone = held(view, r, [m for m in zero if m != n])
        assert alone.value(n) == pytest.approx(0.0, abs=1e-6)  # it stays at its bound
        assert alone.stderr_of(n) == pytest.approx(r.stderr_of(n), rel=5e-3)


def test_bounded_inverse_by_hand():
    """A 3 × 3 information: with coefficient 0 active the others' block is the inverse
    of theirs, and coefficient 0's variance is that of the full inverse (releasing it
    alone frees everything); with 0 and 1 active, their cross term is 0."""
    from phongfit._fit.uncertainty import bounded_inverse

    F = np.array([[4.0, 1.5, 0.5], [1.5, 3.0, -0.4], [0.5, -0.4, 2.0]])
    one = bounded_inverse(F, np.ones(3), np.array([True, False, False]))
    np.testing.assert_allclose(one[1:, 1:], np.linalg.inv(F[1:, 1:]), rtol=1e-12)
    np.testing.assert_allclose(one[0], np.linalg.inv(F)[0], rtol=1e-12)
    two = bounded_inverse(F, np.ones(3), np.array([True, True, False]))
    assert two[0, 1] == two[1, 0] == 0.0
    assert two[2, 2] == pytest.approx(1.0 / F[2, 2], rel=1e-12)
    assert two[0, 0] == pytest.approx(np.linalg.inv(F[np.ix_([2, 0], [2, 0])])[1, 1])


def test_face_errors_cover_in_the_linear_model():
    """Linear Gaussian estimates z ~ N(θ, F⁻¹) with θ = (0, 0, 0.5, 0.7) and the first
    two ≥ 0, projected onto the bounds in F's metric (the constrained least squares),
    2000 draws: the face's standard errors cover the positive coefficients 93.5-96.5 %,
    RMS z within 0.05 of 1; the unconstrained F⁻¹ over-covers the one correlated with
    them (RMS z 0.75)."""
    from scipy.optimize import lsq_linear

    from phongfit._fit.uncertainty import bounded_inverse

    corr = np.array([[1, -0.8, 0.6, 0.1], [-0.8, 1, -0.7, 0.2], [0.6, -0.7, 1, -0.5],
                     [0.1, 0.2, -0.5, 1]])
    cov = corr * 0.01 ** 2
    F = np.linalg.inv(cov)
    L = np.linalg.cholesky(F)
    theta = np.array([0.0, 0.0, 0.5, 0.7])
    lower = np.array([0.0, 0.0, -np.inf, -np.inf])
    rng = np.random.default_rng(2)
    face, plain = [], []
    for _ in range(2000):
        z = rng.multivariate_normal(theta, cov)
        est = lsq_linear(L.T, L.T @ z, bounds=(lower, np.inf), tol=1e-12).x
        active = (est <= 1e-12) & (lower == 0)
        est[active] = 0.0
        s = np.sqrt(np.diag(bounded_inverse(F, np.ones(4), active)))
        face.append((est - theta) / s)
        plain.append((est - theta) / np.sqrt(np.diag(cov)))
    face, plain = np.array(face)[:, 2:], np.array(plain)[:, 2:]
    cover = np.mean(np.abs(face) < 1.959964, axis=0)
    assert np.all((cover > 0.935) & (cover < 0.965)), cover
    assert np.all(np.abs(np.sqrt(np.mean(face ** 2, axis=0)) - 1) < 0.05)
    assert np.sqrt(np.mean(plain[:, 0] ** 2)) < 0.85  # the one correlated with the bounds

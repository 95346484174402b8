"""Issue 12's remaining case: the three-light 8-bit OpenGL screenshot with the emission
free.  The point light's attenuated ambient term varies only slightly over the sphere, so
the ka and ke columns are nearly collinear (|ρ| > 0.999) but not exactly: both are
identifiable, weakly.  The model is linear in ka and ke, so the Gauss-Newton covariance
s²F⁻¹ is exact for them given the noise, and its correlation inflates their standard
errors to what the images can tell: the intervals must contain the truth (the table's
gold, ke = 0), not a 10 % error bar around a 100 % error.

By default the fit holds ke at 0 when a nested test says the image does not need it
(OpenGL's default emission), which gives ka back its precision: issue 12's 2 %."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import phongfit as pf
from phongfit._fit import View, fit
from phongfit.io import read_image

DATA = Path(__file__).parent / "data" / "gl_reference"


def _view():
    scene = pf.load_scene(DATA / "scene.json")
    image = read_image(DATA / "screenshot_vertex_8bit.png", encoding="linear")
    return scene, View.from_image(image, scene.replace(shading="vertex"))


def test_ka_and_emission_error_bars_cover_the_truth():
    scene, view = _view()
    r = fit(view, free=["ambient", "diffuse", "specular", "shininess", "emission"])
    assert r.converged and r.model_adequate
    assert r.field("emission", of="identifiable").all()
    assert r.field("ambient", of="identifiable")[:3].all()
    names, corr = r.correlation["names"], np.array(r.correlation["matrix"])
    for c in "rgb":
        assert abs(corr[names.index(f"ka.{c}"), names.index(f"ke.{c}")]) > 0.99
    truth = scene.material
    for key, true in (("ambient", truth.ambient[:3]), ("emission", truth.emission)):
        value = np.asarray(getattr(r.material, key))[:3]
        se = r.field(key, of="stderr")[:3]
        assert np.all(np.abs(value - np.asarray(true)) <= 1.96 * se), (key, value, se)
        assert np.all(se < 0.1)  # weakly, but identified: not an unbounded error bar


def test_unneeded_emission_is_held_and_ka_recovered_to_2_percent():
    scene, view = _view()
    r = fit(view)
    assert r.converged and r.model_adequate
    assert not r.field("emission", of="free").any()
    assert r.field("emission", of="identifiable").all()
    assert "does not need emission" in r.reasons["ke.r"]
    test = r.extra["emission_test"]
    assert test["q"] == 3 and test["p_value"] >= 0.05
    assert abs(test["with_emission"]["emission"][0]) > 0  # the alternative it rejected
    truth = scene.material
    for key in ("ambient", "diffuse", "specular"):
        value = np.asarray(getattr(r.material, key))[:3]
        true = np.asarray(getattr(truth, key))[:3]
        assert np.all(np.abs(value - true) <= np.maximum(0.02 * true, 2e-3)), (key, value)
        se = r.field(key, of="stderr")[:3]
        assert np.all(np.abs(value - true) <= 3 * se), (key, value, se)
    assert abs(float(r.material.shininess) - truth.shininess) <= 0.02 * truth.shininess
    assert np.all(np.asarray(r.material.emission) == 0)


def test_needed_emission_is_kept():
    """A material that glows (ke = 0.05) in the same scene: the test keeps the emission."""
    import dataclasses

    from phongfit.render import render

    scene, _ = _view()
    glowing = dataclasses.replace(scene.material, emission=np.array([0.05, 0.03, 0.0]))
    s = scene.replace(shading="vertex", material=glowing)
    image = np.asarray(render(s, dtype="float64"))
    rng = np.random.default_rng(3)
    noisy = image + rng.normal(0.0, 0.002, image.shape)
    r = fit(View(noisy, s.replace(material=None)))
    assert r.field("emission", of="free")[:2].all()
    assert r.extra["emission_test"]["p_value"] < 0.05
    np.testing.assert_allclose(np.asarray(r.material.emission)[:2], [0.05, 0.03], atol=0.02)


def test_the_fit_without_emission_keeps_the_residual_noise_record(tmp_path):
    """An 8-bit target noisier than its quantisation: the fit is refitted with the noise
    its residual shows, and the emission-free alternative (fitted to those views) must
    keep that record: σ estimated, the excess noise, the first fit's adequacy verdict."""
    from phongfit.io import write_image
    from phongfit.render import render

    scene = pf.load_scene(DATA / "scene.json").replace(shading="vertex")
    image = np.asarray(render(scene, dtype="float64"))
    noisy = np.clip(image + np.random.default_rng(0).normal(0.0, 0.006, image.shape), 0, 1)
    noisy[..., 3] = image[..., 3]
    write_image(tmp_path / "t.png", noisy, encoding="linear")
    r = fit(View.from_image(read_image(tmp_path / "t.png", encoding="linear"), scene))
    assert not r.field("emission", of="free").any()  # held: the test found it not needed
    assert r.noise_sigma_source == "estimated" and r.extra["noise_excess_sigma"] > 0.003
    assert r.model_adequate is False  # against the quantisation noise it assumed

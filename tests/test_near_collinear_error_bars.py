"""Issue 12's remaining case: the three-light 8-bit OpenGL screenshot with the emission
free.  The point light's attenuated ambient term varies only slightly over the sphere, so
the ka and ke columns are nearly collinear (|ρ| > 0.999) but not exactly: both are
identifiable, weakly.  The model is linear in ka and ke, so the Gauss-Newton covariance
s²F⁻¹ is exact for them given the noise, and its correlation inflates their standard
errors to what the images can tell: the intervals must contain the truth (the table's
gold, ke = 0), not a 10 % error bar around a 100 % error."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import phongfit as pf
from phongfit._fit import View, fit
from phongfit.io import read_image

DATA = Path(__file__).parent / "data" / "gl_reference"


def test_ka_and_emission_error_bars_cover_the_truth():
    scene = pf.load_scene(DATA / "scene.json")
    image = read_image(DATA / "screenshot_vertex_8bit.png", encoding="linear")
    r = fit(View.from_image(image, scene.replace(shading="vertex")))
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

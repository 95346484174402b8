"""Parity with real fixed-function OpenGL, against committed references.

``tests/data/gl_reference/`` was written by ``python experiments/gl_reference.py
--write-test-data``: Mesa llvmpipe (OSMesa, float framebuffer) drew ``sphere.obj`` (a
``phongfit mesh sphere`` UV sphere, 8 stacks x 16 slices) with ``glDrawElements`` in the
file's order, ``glShadeModel(GL_SMOOTH)`` / ``GL_FLAT``, a point light with attenuation, a
directional light and a spotlight, local viewer, clamped colours (``scene.json``); the
references are 16-bit linear PNGs, and ``screenshot_vertex_8bit.png`` is the same smooth
frame read back as 8-bit (``glReadPixels(GL_UNSIGNED_BYTE)``).  Nothing here needs Mesa.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import phongfit as pf
from phongfit._fit import View, fit
from phongfit.io import read_image

DATA = Path(__file__).parent / "data" / "gl_reference"
ROOT = Path(__file__).resolve().parents[1]


def _parity():
    spec = importlib.util.spec_from_file_location("gl_reference",
                                                  ROOT / "experiments" / "gl_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.parity


@pytest.fixture(scope="module")
def scene():
    return pf.load_scene(DATA / "scene.json")


@pytest.mark.parametrize("shading, tol, share", [("vertex", 1e-3, 0.995), ("flat", 2e-3, 0.99)])
def test_render_matches_opengl(scene, shading, tol, share):
    gl = read_image(DATA / f"gl_{shading}.png", encoding="linear").pixels
    ours = np.asarray(pf.render(scene.replace(shading=shading), dtype="float64"))
    result = _parity()(gl, ours)
    assert result["interior_pixels"] > 1000
    assert result[f"within_{tol:.0e}".replace("e-0", "e-")] >= share, result
    assert result["coverage_rel_diff"] <= 0.01, result


def test_pixel_shading_does_not_match_opengl(scene):
    """The references can tell the shading frequencies apart (the test above can fail)."""
    gl = read_image(DATA / "gl_vertex.png", encoding="linear").pixels
    ours = np.asarray(pf.render(scene, dtype="float64"))  # "pixel"
    assert _parity()(gl, ours)["within_1e-3"] < 0.9


def _check_material(fitted: dict, truth) -> None:
    """ka, kd, ks within 2 % or 2e-3 absolute, shininess within 2 %."""
    for key in ("ambient", "diffuse", "specular"):
        a = np.asarray(fitted[key])[:3]
        b = np.asarray(getattr(truth, key))[:3]
        ok = (np.abs(a - b) <= 0.02 * b) | (np.abs(a - b) <= 2e-3)
        assert ok.all(), (key, a, b)
    assert fitted["shininess"] == pytest.approx(float(truth.shininess), rel=0.02)


def test_cli_fit_of_an_8bit_opengl_screenshot(tmp_path):
    """``phongfit fit SHOT.png --scene S.json --encoding linear --shading vertex`` on a raw
    8-bit glReadPixels capture (one white point light) recovers the table material."""
    from phongfit.cli import main

    out = tmp_path / "fit.json"
    code = main(["fit", str(DATA / "one_light_screenshot_vertex_8bit.png"), "--scene",
                 str(DATA / "one_light_scene.json"), "--encoding", "linear", "--shading",
                 "vertex", "-o", str(out), "--quiet"])
    assert code == 0
    import json

    result = json.loads(out.read_text())
    assert result["converged"]
    _check_material(result["material"], pf.load_scene(DATA / "one_light_scene.json").material)


def test_fit_of_an_8bit_opengl_screenshot_three_lights(scene):
    """The three-light capture, emission held at 0: a light's attenuated ambient term makes
    ka and the emission nearly collinear (see experiments/gl_reference.py)."""
    image = read_image(DATA / "screenshot_vertex_8bit.png", encoding="linear")
    view = View.from_image(image, scene.replace(shading="vertex"))
    result = fit(view, free=["ambient", "diffuse", "specular", "shininess"])
    assert result.converged
    _check_material(result.material.to_dict(), scene.material)


@pytest.mark.parametrize("shading,adequate", [("vertex", True), ("pixel", False)])
def test_model_adequacy_of_an_8bit_opengl_screenshot(tmp_path, shading, adequate):
    """The Gouraud screenshot explains itself only with the right shading frequency: fitted
    per pixel, the residual is far above the 8-bit quantisation noise and the fit says so
    (``model_adequate: false``, with the residual-to-noise ratio), although it converges."""
    import json

    from phongfit.cli import main

    out = tmp_path / "fit.json"
    code = main(["fit", str(DATA / "one_light_screenshot_vertex_8bit.png"), "--scene",
                 str(DATA / "one_light_scene.json"), "--encoding", "linear", "--shading",
                 shading, "-o", str(out), "--quiet"])
    assert code in (0, 3)
    result = json.loads(out.read_text())
    assert result["model_adequate"] is adequate
    ratio = result["residual_to_noise"]
    assert (ratio < 2.0) if adequate else (ratio > 3.0)

"""``fit(..., history=True)``: every iterate the solver takes (phongfit._fit.history)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from phongfit._fit import fit, to_vector
from phongfit._fit.params import SHININESS
from phongfit.errors import InputError
from phongfit.material import get_material
from phongfit.render import render
from phongfit.scene import scene_from_dict

SCENE = {
    "image": {"width": 24, "height": 24},
    "camera": {"eye": [0, 0, 3], "fov_y_deg": 45},
    "geometry": {"type": "sphere", "radius": 1},
    "global_ambient": [0.2, 0.2, 0.2],
    "lights": [{"type": "directional", "direction": [-1, -1, -1],
                "diffuse": [0.8, 0.8, 0.8], "specular": [0.8, 0.8, 0.8]}],
    "material": {"name": "jade"},
}


@pytest.fixture(scope="module")
def data():
    scene = scene_from_dict(SCENE)
    return np.asarray(render(scene, dtype="float64")), scene


def _rows(result):
    return result.history["iterations"]


def test_varpro_history_ends_at_the_result(data):
    target, scene = data
    r = fit(target, scene, history=True)
    rows = _rows(r)
    assert [x["kind"] for x in rows][0] == "grid"
    assert {x["kind"] for x in rows[1:]} <= {"newton", "bisection"}
    assert len(rows) == r.iterations + 1
    np.testing.assert_array_equal(rows[-1]["x"], r.x)
    # the default (unrecorded) program gives the same answer
    np.testing.assert_allclose(fit(target, scene).x, r.x, rtol=1e-6, atol=1e-9)
    assert rows[-1]["loss"] <= rows[0]["loss"]
    assert r.history["parameters"][SHININESS] == "shininess"
    assert "history" in r.to_dict() and "history" not in fit(target, scene).to_dict()


def test_gauss_newton_rows_are_the_solver_iterates(data):
    """Row k is the iterate after k steps: the same as a separate fit stopped at k steps
    (no polish), and each row's loss is ½‖r‖² computed here from a render of its x."""
    target, scene = data
    start = get_material("pewter")
    # float64: a float32 fit that stops unconverged (the k-step one below) is refined in
    # float64 from where it stopped, and would no longer be the k-th iterate
    r = fit(target, scene, solver="gauss-newton", start=start, history=True, noise_sigma=1.0,
            dtype="float64")
    rows = _rows(r)
    assert rows[0]["kind"] == "start" and rows[-1]["kind"] == "polish"
    np.testing.assert_allclose(rows[0]["x"], to_vector(start), rtol=1e-6)
    np.testing.assert_array_equal(rows[-1]["x"], r.x)
    assert len(rows) == r.iterations + 2  # start, one row per step, polish
    k = 3
    stopped = fit(target, scene, solver="gauss-newton", start=start, max_steps=k, polish=False,
                  noise_sigma=1.0, dtype="float64")
    np.testing.assert_allclose(rows[k]["x"], stopped.x, rtol=1e-5, atol=1e-7)
    # loss of row k from an independent render: σ = 1, every entry of the covered pixels
    from phongfit._fit import to_material

    img = np.asarray(render(scene.replace(material=to_material(np.array(rows[k]["x"]))),
                            dtype="float64"))
    covered = img[..., 3] > 0
    expected = 0.5 * np.sum((img[covered] - target[covered]) ** 2)
    assert rows[k]["loss"] == pytest.approx(expected, rel=1e-3)
    assert rows[-1]["loss"] < 1e-6 * rows[0]["loss"]


def test_history_refuses_what_it_cannot_record(data):
    target, scene = data
    with pytest.raises(InputError, match="jaxopt"):
        fit(target, scene, solver="jaxopt-lm", history=True)
    with pytest.raises(InputError, match="multistart"):
        fit(target, scene, multistart=3, history=True)


def test_cli_history_in_fit_json(data, tmp_path):
    from phongfit.cli import main
    from phongfit.io import write_image

    target, _ = data
    t = tmp_path / "t.exr"
    write_image(t, target, metadata={"scene": SCENE})
    out = tmp_path / "fit.json"
    assert main(["fit", str(t), "-o", str(out), "--history", "--quiet"]) == 0
    d = json.loads(out.read_text())
    rows = d["history"]["iterations"]
    assert rows[0]["kind"] == "grid" and len(rows[-1]["x"]) == 16
    assert rows[-1]["x"][SHININESS] == pytest.approx(d["material"]["shininess"])


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["lm", "dogleg", "bfgs", "adam"])
def test_every_recordable_solver_ends_at_its_result(data, solver):
    target, scene = data
    start = get_material("pewter")
    r = fit(target, scene, solver=solver, start=start, history=True)
    rows = _rows(r)
    assert rows[0]["kind"] == "start" and rows[-1]["kind"] == "polish"
    np.testing.assert_allclose(rows[0]["x"], to_vector(start), rtol=1e-6)
    np.testing.assert_array_equal(rows[-1]["x"], r.x)
    np.testing.assert_allclose(fit(target, scene, solver=solver, start=start).x, r.x,
                               rtol=1e-6, atol=1e-9)

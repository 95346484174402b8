"""The benchmark suite (``phongfit bench``): well-formed output on tiny sizes, the NumPy
baseline's independence check, the scaling-exponent fit and option errors.

No timing is asserted anywhere (the machine is shared and noisy).  The quick-suite test
compiles one fit (W1's; W3's sequential fits reuse it), so it dominates this file.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

import phongfit  # noqa: F401  (enables float64)
from phongfit.benchmark import add_arguments, run_from_args
from phongfit.benchmark import numpy_reference as NR
from phongfit.benchmark.baseline import NumpyW1, model_rgb, scipy_available, scipy_lm_fit
from phongfit.benchmark.cli import config_from_args
from phongfit.benchmark.config import parse_workloads, quick_config
from phongfit.benchmark.report import TABLE_HEADER, public, write_results
from phongfit.benchmark.scaling import fitted_exponent, tail_exponent
from phongfit.benchmark.suite import run_suite
from phongfit.benchmark.workloads import (
    W1_SCENE,
    W1_START_VECTOR,
    find_shared_file,
    w1_scene_dict,
)
from phongfit.errors import InputError
from phongfit.render import as_dtype, make_shader, render
from phongfit.scene import scene_from_dict


def _tiny_config(**overrides):
    base = dict(w1_size=24, w2_size=24, w3_size=24, w3_limit=2, repeats=2, fit_repeats=1,
                baseline_repeats=1, visibility_repeats=0, scaling_pixels=(16, 24),
                scaling_lights=(1, 2), scaling_batch=(1, 2), scaling_repeats=1, torch=False,
                w2_fit=False, w3_batched=False)
    base.update(overrides)
    return quick_config(**base)


@pytest.mark.slow  # (suite time: a heavy run; `pytest -m slow` runs it)
def test_quick_suite_on_tiny_sizes_is_well_formed(tmp_path):
    result = run_suite(_tiny_config())
    written = write_results(result, tmp_path, result["_png"])
    assert {p.name for p in written} == {"results.json", "table.md", "scaling.png"}
    assert (tmp_path / "scaling.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files

    data = json.loads((tmp_path / "results.json").read_text())
    assert data == json.loads(json.dumps(public(result)))
    machine = data["machine"]
    for key in ("platform", "cpu_model", "cpu_count", "jax_backend", "jax_devices", "versions"):
        assert machine[key], key
    assert "load_average_start" in data and "load_average_end" in data
    assert data["config"]["quick"] is True

    rows = data["rows"]
    assert {r["workload"] for r in rows} == {"W1", "W2", "W3"}
    ours = next(r for r in rows if r["workload"] == "W1" and r["measured"]
                and r["implementation"].startswith("phongfit"))
    for key in ("forward_s", "value_and_grad_s", "jacobian_s", "fit_s", "visibility_s"):
        assert ours[key]["median"] > 0, key
    assert set(ours["compile_s"]) == {"forward", "value_and_grad", "jacobian", "fit"}
    assert ours["evaluations"] > 0 and ours["max_rel_error"] < 1e-3
    assert ours["memory"]["method"]
    quoted = [r for r in rows if not r["measured"] and "quoted" in r["implementation"]]
    assert any("Dr.Jit" in r["implementation"] for r in quoted)
    w3 = [r for r in rows if r["workload"] == "W3"]
    assert w3[0]["fits"] == 2 and w3[0]["max_rel_error"] < 1e-3
    assert "skipped" in w3[1]["note"]  # batched half switched off for this test
    for agree in (data["extras"]["W1"], data["extras"]["W2"]):
        assert agree["numpy_agreement_f64"]["max_abs_diff"] < 1e-10

    goals = {g["goal"]: g for g in data["goals"]}
    assert goals["W1 forward no slower than Dr.Jit LLVM"]["basis"].startswith("vs quoted")
    assert "W2 visibility (G-buffer) under 1 s" in goals
    assert "W3 batched throughput ≥ 5× sequential" in goals
    for curve in data["scaling"].values():
        assert len(curve["points"]) == 2 and curve["exponent"] is not None

    table = (tmp_path / "table.md").read_text()
    assert "| " + " | ".join(TABLE_HEADER) + " |" in table
    assert "| W1 | phongfit (varpro) | float32 |" in table
    assert "## Goals" in table and "quoted" in table


def test_numpy_baseline_agrees_with_phongfit_on_w1_float64():
    """Two independent pipelines (the NumPy reference's own camera, ray casting and
    shading against phongfit's) give W1's image to 1e-10."""
    d, _ = w1_scene_dict()
    ref = NR.reference_render(d)
    ours = np.asarray(render(scene_from_dict(d), "float64"))
    np.testing.assert_array_equal(ref[..., 3] > 0, ours[..., 3] > 0)
    assert np.abs(ref - ours).max() <= 1e-10
    # and the baseline's forward on phongfit's G-buffer (what the suite times)
    scene = scene_from_dict(d)
    shader = make_shader(scene, "float64")
    gb = shader.gbuffer
    values = np.asarray(shader(as_dtype(scene.material, "float64"))).T
    problem = NumpyW1(gb.position, gb.normal, gb.view, d)
    assert np.abs(problem.forward() - values).max() <= 1e-10
    np.testing.assert_allclose(model_rgb(problem.terms, problem.truth), problem.target,
                               rtol=0, atol=1e-12)


def test_numpy_jacobian_and_scipy_fit():
    """The analytic Jacobian matches central differences; SciPy LM recovers gold."""
    d, _ = w1_scene_dict(24)
    gb = NR.reference_gbuffer(d)
    problem = NumpyW1(gb["P"], gb["N"], gb["V"], d)
    theta = W1_START_VECTOR
    J = problem.jacobian(theta)
    np.testing.assert_allclose(J, problem.jacobian_pre(theta), rtol=0, atol=1e-14)
    eye = np.eye(10) * 1e-6
    fd = np.stack([(problem.residual(theta + e) - problem.residual(theta - e)) / 2e-6
                   for e in eye], axis=1)
    assert np.abs(J - fd).max() <= 1e-7 * max(1.0, np.abs(J).max())
    if not scipy_available():
        pytest.skip("scipy not installed")
    for precomputed in (False, True):
        out = scipy_lm_fit(problem, precomputed=precomputed)
        assert out["converged"] and out["max_rel_error"] < 1e-8


def test_torch_baseline_matches_numpy():
    pytest.importorskip("torch")
    import torch

    from phongfit.benchmark.baseline import TorchW1

    d, _ = w1_scene_dict(16)
    gb = NR.reference_gbuffer(d)
    problem = NumpyW1(gb["P"], gb["N"], gb["V"], d)
    tw = TorchW1(gb["P"], gb["N"], gb["V"], d, problem.target, "float64")
    theta = problem.truth.copy()
    theta[9] = np.log(theta[9])
    rgb = tw.forward(torch.tensor(theta, dtype=torch.float64)).numpy()
    assert np.abs(rgb - problem.target).max() <= 1e-10


def test_fitted_exponent_on_synthetic_data():
    n = np.array([64, 128, 256, 512, 1024], float) ** 2
    assert fitted_exponent(n, 3e-9 * n) == pytest.approx(1.0, abs=1e-12)
    assert fitted_exponent(n, 2.0 * n ** 0.5) == pytest.approx(0.5, abs=1e-12)
    assert fitted_exponent([1, 2, 4, 8, 16], [5.0] * 5) == pytest.approx(0.0, abs=1e-12)
    # overhead + linear: the all-point slope is below 1, the tail's approaches 1
    t = 1e-5 + 1e-8 * n
    assert fitted_exponent(n, t) < tail_exponent(n, t) <= 1.0
    assert tail_exponent(n, t) > 0.9
    assert np.isnan(fitted_exponent([10], [1.0]))


def test_bad_workloads_raise_a_clear_error():
    assert parse_workloads("w3, W1") == ("W1", "W3")
    with pytest.raises(InputError, match=r"--workloads: unknown workload 'W9'.*W1,W2,W3"):
        parse_workloads("W1,W9")
    with pytest.raises(InputError, match="--workloads"):
        parse_workloads(" , ")
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    with pytest.raises(InputError, match="W4"):
        run_from_args(parser.parse_args(["--workloads", "W4", "--no-scaling"]))
    with pytest.raises(InputError, match="--repeats"):
        config_from_args(parser.parse_args(["--repeats", "0"]))


def test_cli_arguments_and_presets():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    full = config_from_args(parser.parse_args([]))
    quick = config_from_args(parser.parse_args(["--quick", "--workloads", "W2",
                                                "--dtype", "float64", "--no-scaling"]))
    assert full.workloads == ("W1", "W2", "W3") and not full.quick and full.scaling
    assert quick.quick and quick.workloads == ("W2",) and quick.dtype == "float64"
    assert not quick.scaling and quick.repeats < full.repeats
    assert len(quick.scaling_pixels) < len(full.scaling_pixels)


def test_w1_inline_matches_the_shared_file():
    path = find_shared_file("benchmarks/standard_sphere.json")
    if path is not None:
        assert json.loads(path.read_text()) == W1_SCENE

"""Issue 13, defects 6-10, and issue 12 items 3-4: fits never silently wrong.

Precision-aware stopping, a reason for every non-convergence, no false convergence from
extreme starts (tests/test_stability.py), honest standard errors when the residual is
above the quantisation noise, non-finite results as failures, and the chi-squared model
adequacy test (checked against SciPy's χ² distribution, an independent implementation).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from phongfit._fit import View, fit
from phongfit._fit.adequacy import assess, chi2_sf
from phongfit.cli import main
from phongfit.errors import InputError
from phongfit.io import read_image, write_image
from phongfit.render import render
from phongfit.scene import scene_from_dict

ROOT = Path(__file__).resolve().parents[1]
SCENE = {
    "image": {"width": 48, "height": 48},
    "camera": {"eye": [0, 0, 3], "fov_y_deg": 45},
    "geometry": {"type": "sphere", "radius": 1},
    "global_ambient": [0.2, 0.2, 0.2],
    "lights": [{"type": "directional", "direction": [-1, -1, -1]}],
    "material": {"name": "jade"},
}


@pytest.fixture(scope="module")
def scene():
    return scene_from_dict(SCENE)


@pytest.fixture(scope="module")
def image(scene) -> np.ndarray:
    return np.asarray(render(scene, dtype="float64"))


# --------------------------------------------------------------------------- 6. precision


@pytest.mark.slow
def test_readme_batch_of_data_synthetic_converges(tmp_path):
    """The reported case (defect 6): in the full batch, float32
    exr/sphere-phong-stenseth_copper.exr reached n = 12.79999 and ran 200 Newton steps
    without its step falling below the tolerance (exit 3); with the precision-aware stop
    every item converges (measured: exit 3 before, 0 after; about 90 s on 2 cores)."""
    out = tmp_path / "r.jsonl"
    assert main(["fit-batch", str(ROOT / "data_synthetic" / "manifest.json"), "-o", str(out),
                 "--quiet"]) == 0


def test_float32_fit_at_its_rounding_floor_reports_converged():
    """A tolerance float32 cannot resolve (1e-12 in log n, below its ε = 1.2e-7): the fit
    stops when no Newton step can lower the objective at working precision, converged,
    instead of running out of steps (a guard of the stop rule; the batch that failed is
    the slow test above)."""
    path = ROOT / "data_synthetic" / "exr" / "sphere-phong-stenseth_copper.exr"
    from phongfit._fit.manifest import load_view

    r = fit(load_view(path, None), dtype="float32", tol=1e-12)
    assert r.converged and r.convergence_reason is None
    assert r.iterations < 50
    assert r.value("shininess") == pytest.approx(12.8, rel=1e-5)


def test_every_non_convergence_has_a_reason(scene, image):
    r = fit(View(image, scene), max_steps=1, dtype="float64")
    assert not r.converged
    assert "step budget" in r.convergence_reason and "max_steps = 1" in r.convergence_reason
    d = r.to_dict()
    assert d["convergence_reason"] == r.convergence_reason


# --------------------------------------------------------------------------- 8. options


@pytest.mark.parametrize("args, needle", [
    (["fit", "T.exr", "--max-steps", "0"], "--max-steps"),
    (["fit", "T.exr", "--max-steps", "-5"], "--max-steps"),
    (["fit", "T.exr", "--tol", "0"], "--tol"),
    (["fit", "T.exr", "--tol", "-1"], "--tol"),
    (["fit", "T.exr", "--tol", "nan"], "--tol"),
    (["fit", "T.exr", "--free", ","], "--free"),
    (["fit", "T.exr", "--solver", ""], "unknown solver"),
    (["fit", "T.exr", "--noise-sigma", "1e-320"], "--noise-sigma"),
    (["fit", "T.exr", "--noise-sigma", "inf"], "--noise-sigma"),
    (["fit", "T.exr", "--multistart", "100000000"], "--multistart"),
    (["render", "-o", "r.exr", "--width", "0"], "--width"),
    (["render", "-o", "r.exr", "--height", "-3"], "--height"),
    (["plate", "-o", "p.png", "--width", "0"], "--width"),
    (["convert", "--material", "gold", "--theta-d", "nan", "-o", "c.mtl"], "--theta-d"),
    (["convert", "--material", "gold", "--theta-d", "90"], "--theta-d"),
    (["mesh", "teapot", "-o", "t.obj", "--tessellation", "100000"], "tessellation"),
    (["fit-batch", "m.json", "-o", "r.jsonl", "--max-steps", "0"], "--max-steps"),
])
def test_absurd_options_exit_2_and_write_nothing(tmp_path, capsys, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_api_rejects_absurd_options(scene, image):
    for kw in ({"max_steps": 0}, {"tol": float("nan")}, {"tol": 0.0}, {"free": []},
               {"noise_sigma": 1e-320}, {"multistart": -1}, {"solver": ""}, {"dtype": "f16"}):
        with pytest.raises(InputError):
            fit(View(image, scene), **kw)


# --------------------------------------------------------------------------- 9. honest errors


def test_jpeg_errors_cover_the_truth_and_the_model_is_flagged(tmp_path, scene, image, capsys):
    """JPEG residuals are far above the quantisation noise: σ is taken from the residual
    (the larger of the two), so the standard errors grow to cover the truth, and the
    fit says the model does not explain the image (chi-squared test)."""
    path = tmp_path / "t.jpg"
    write_image(path, np.clip(image, 0, 1))
    im = read_image(path)
    r = fit(View.from_image(im, scene))
    assert r.model_adequate is False and r.residual_to_noise > 3
    assert r.noise_sigma_source == "estimated"
    q = np.sqrt(np.mean(np.square(im.quantization_step_linear()[..., :3]))) / np.sqrt(12)
    assert r.noise_sigma > 2 * q
    truth = scene.material
    for name, true in (("shininess", float(truth.shininess)), ("kd.g", float(truth.diffuse[1]))):
        se = r.stderr_of(name)
        assert abs(r.value(name) - true) <= 4 * se, (name, r.value(name), true, se)
    # the CLI names likely causes in one warning line
    (tmp_path / "s.json").write_text(json.dumps(SCENE))
    assert main(["fit", str(path), "--scene", str(tmp_path / "s.json"),
                 "-o", str(tmp_path / "f.json")]) == 0
    err = capsys.readouterr().err
    warnings = [ln for ln in err.splitlines() if "does not explain the image" in ln]
    assert len(warnings) == 1 and "compression" in warnings[0] and "encoding" in warnings[0]
    d = json.loads((tmp_path / "f.json").read_text())
    assert d["model_adequate"] is False and d["residual_to_noise"] > 3


def test_noisy_8bit_warning_names_the_estimated_noise(tmp_path, scene, image, capsys):
    """An 8-bit PNG with noise beyond its codes: the CLI's one warning says the noise was
    estimated (with its σ, as in fit.json) and used for the standard errors, rather than
    only that the model does not explain the image."""
    noisy = np.clip(image + np.random.default_rng(5).normal(0.0, 0.004, image.shape), 0, 1)
    noisy[..., 3] = image[..., 3]
    path = tmp_path / "n.png"
    write_image(path, noisy, metadata={"scene": SCENE})
    assert main(["fit", str(path), "-o", str(tmp_path / "f.json")]) == 0
    d = json.loads((tmp_path / "f.json").read_text())
    assert d["noise_sigma_source"] == "estimated" and d["model_adequate"] is False
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("warning:")]
    assert len(lines) == 1, lines
    assert "noise beyond them" in lines[0] and f"{d['noise_sigma']:.3g}" in lines[0]
    assert "does not explain the image" not in lines[0]


# --------------------------------------------------------------------------- 10. non-finite


@pytest.mark.parametrize("sigma", [1e10, 1e-12])
def test_float32_fit_with_a_far_off_noise_sigma_is_still_right(tmp_path, sigma):
    """The noise σ scales the objective by 1/σ² and does not move its minimum; the
    precision-aware stop once compared φ'² and φ·Σ(Wy)² themselves, which underflow
    (σ = 1e10: φ'² < 1e-38) or overflow (σ = 1e-12) in float32, so it stopped after one
    step: ``fit --noise-sigma 1e10`` reported kd.r 0.796 (truth 0.751), n 18 (truth 51),
    ``converged: true``, exit 0 (on this 16² gold sphere)."""
    small = {**SCENE, "image": {"width": 16, "height": 16}, "material": {"name": "gold"}}
    truth = scene_from_dict(small).material
    target = tmp_path / "t.exr"
    write_image(target, np.asarray(render(scene_from_dict(small), dtype="float64")))
    scene_file = tmp_path / "s.json"
    scene_file.write_text(json.dumps(small))
    out = tmp_path / "f.json"
    assert main(["fit", str(target), "--scene", str(scene_file), "-o", str(out), "--quiet",
                 "--noise-sigma", str(sigma), "--dtype", "float32"]) == 0
    d = json.loads(out.read_text())
    assert d["material"]["shininess"] == pytest.approx(float(truth.shininess), rel=1e-4)
    assert d["material"]["diffuse"][:3] == pytest.approx(list(truth.diffuse[:3]), rel=1e-4)


def test_float32_overflowing_target_is_refused_not_infinite(scene, image):
    big = image.copy()
    big[..., 3] = 1e37  # alpha sums overflow float32: kd.a = inf before
    with pytest.raises(InputError, match="overflow"):
        fit(View(big, scene), dtype="float32")
    r = fit(View(big, scene), dtype="float64")  # representable in float64
    json.dumps(r.to_dict(), allow_nan=False)


def test_fit_json_never_holds_nan_or_infinity(scene, image):
    import dataclasses

    r = fit(View(image, scene), dtype="float64")
    bad = dataclasses.replace(r, x=np.full(16, np.inf), residual_rms=float("nan"),
                              condition_number=float("inf"),
                              stderr=np.where(np.arange(16) == 12, np.nan, r.stderr))
    text = json.dumps(bad.to_dict(), allow_nan=False)  # raises on NaN/Infinity tokens
    assert "Infinity" not in text and "NaN" not in text


# --------------------------------------------------------------------------- adequacy


def test_chi2_tail_matches_scipy():
    from scipy.stats import chi2

    # Wilson-Hilferty: within 7 % of the tail probability at the 10⁻³ decision point for
    # k ≥ 10 (the degrees of freedom of any image fit are far more)
    for k in (10, 100, 1000, 100000):
        for q in (0.5, 0.9, 0.999):
            x = chi2.ppf(q, k)
            assert chi2_sf(x, k) == pytest.approx(1 - q, rel=0.07)
    assert assess(1.0, 0, True).adequate is None
    assert assess(1.0, 10, False).adequate is None


def test_adequacy_uses_the_degrees_of_freedom():
    # the same 2 % excess of χ²/dof passes on 100 entries and fails on 10⁶
    assert assess(1.02 * 100, 100, True).adequate is True
    assert assess(1.02 * 1e6, 1_000_000, True).adequate is False


def test_adequate_with_the_right_noise_inadequate_with_a_wrong_one(scene, image):
    rng = np.random.default_rng(1)
    noisy = image + rng.normal(0, 0.01, image.shape)
    ok = fit(View(noisy, scene, sigma=0.01))
    assert ok.model_adequate is True and ok.residual_to_noise == pytest.approx(1.0, abs=0.1)
    bad = fit(View(noisy, scene, sigma=0.002))
    assert bad.model_adequate is False and bad.residual_to_noise == pytest.approx(5, rel=0.1)
    unknown = fit(View(noisy, scene))  # σ estimated from the same residual: no test
    assert unknown.model_adequate is None and unknown.residual_to_noise is None


def test_8bit_render_is_adequate_and_wrong_encoding_is_not(tmp_path, scene, image):
    path = tmp_path / "t.png"
    write_image(path, np.clip(image, 0, 1))  # sRGB-encoded 8-bit
    r = fit(View.from_image(read_image(path), scene))
    assert r.model_adequate is True and r.residual_to_noise < 1.5
    wrong = fit(View.from_image(read_image(path, encoding="linear"), scene))
    assert wrong.model_adequate is False


def test_cli_says_which_encoding_it_assumed(tmp_path, scene, image, capsys):
    path = tmp_path / "capture.png"
    write_image(path, np.clip(image, 0, 1))  # no phongfit metadata
    (tmp_path / "s.json").write_text(json.dumps(SCENE))
    main(["fit", str(path), "--scene", str(tmp_path / "s.json"), "-o", str(tmp_path / "f.json")])
    err = capsys.readouterr().err
    assert "no phongfit metadata" in err and "decoded as srgb" in err
    assert "--encoding linear" in err and "glReadPixels" in err
    main(["fit", str(path), "--scene", str(tmp_path / "s.json"), "-o", str(tmp_path / "f.json"),
          "--encoding", "srgb"])
    assert "no phongfit metadata" not in capsys.readouterr().err


def test_residual_to_noise_is_the_rms_weighted_residual(scene, image):
    rng = np.random.default_rng(2)
    noisy = image + rng.normal(0, 0.01, image.shape)
    r = fit(View(noisy, scene, sigma=0.01), dtype="float64")
    dof = r.adequacy["dof"]
    assert r.residual_to_noise == pytest.approx(math.sqrt(r.adequacy["statistic"] / dof))
    assert dof == r.pixels * 4 - int(r.free.sum())


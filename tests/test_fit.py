"""Tests of phongfit.fit: recovery (W1, table materials, both models), identifiability,
noise statistics against the Cramér–Rao bound, saturation, 8-bit targets, bad input.

Fast by default; ``-m slow`` runs the long ones (every solver on W1 at 256², the
50-seed noise study at 128²).  ``-s`` shows the printed W1 timings.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
import pytest

import phongfit  # noqa: F401
from phongfit._fit import NEUTRAL_START, SOLVERS, View, build_design, cramer_rao, fit
from phongfit._fit import params as P
from phongfit.benchmark.workloads import (
    W1_PARAMS,
    max_relative_error,
    w1_scene,
    w1_start,
    w1_target,
)
from phongfit.errors import InputError
from phongfit.material import get_material
from phongfit.metrics import relative_error
from phongfit.render import compute_gbuffer, render
from phongfit.scene import Material, scene_from_dict

W1_LIGHTS = [
    {"type": "directional", "direction": [-1, -1, -1], "diffuse": [0.8] * 3,
     "specular": [0.8] * 3},
    {"type": "point", "position": [-2, 1, 2], "attenuation": [1, 0, 0.1],
     "diffuse": [0.6] * 3, "specular": [0.6] * 3},
]


def sphere_scene(material="gold", size=64, model="blinn-phong", lights=None, **top):
    d = {"image": {"width": size, "height": size},
         "camera": {"eye": [0, 0, 3], "target": [0, 0, 0], "fov_y_deg": 45},
         "geometry": {"type": "sphere"}, "model": model,
         "lights": W1_LIGHTS if lights is None else lights,
         "material": {"name": material} if isinstance(material, str) else material}
    d.update(top)
    return scene_from_dict(json.loads(json.dumps(d)))


def target_of(scene, material=None):
    return np.asarray(render(scene, "float64", material=material))


def errors(result, truth: Material):
    """Per parameter |fitted − truth| relative (absolute where the truth is 0)."""
    return relative_error(result.x, P.to_vector(truth))


def fitted(result) -> list[int]:
    return [i for i, n in enumerate(P.NAMES) if n not in result.reasons]


@pytest.fixture(scope="module")
def w1():
    scene = w1_scene()
    return scene, w1_target(scene), w1_start()


# --------------------------------------------------------------------------- W1


def test_w1_timing_printed(w1, capsys):
    """W1, varpro, float32: the whole fit after compilation (target ≤ 31 ms on the 2-core
    CPU, 10× the PyTorch figure) and the compile time (first in the process: this test
    comes first in the file).  Printed, not asserted."""
    scene, target, start = w1
    t = time.perf_counter()
    first = fit(target, scene, start=start)
    first_wall = time.perf_counter() - t
    times = [fit(target, scene, start=start).time_s for _ in range(5)]
    err = max_relative_error(first, scene.material)
    with capsys.disabled():
        print(f"\nW1 varpro float32: fit {1e3 * np.median(times):.1f} ms after compilation "
              f"(min {1e3 * min(times):.1f} ms), compile {first.compile_s:.1f} s "
              f"(first call {first_wall:.1f} s), max rel. error {err:.1e}, "
              f"{first.iterations} Newton steps, {first.evaluations} evaluations")
    assert err <= 1e-5


@pytest.mark.parametrize("solver,dtype,tol", [
    ("varpro", "float64", 1e-6), ("varpro", "float32", 1e-5),
    ("lm", "float64", 1e-6), ("lm", "float32", 1e-4),
])
def test_w1_recovery(w1, solver, dtype, tol):
    scene, target, start = w1
    r = fit(target, scene, solver=solver, dtype=dtype, start=start)
    assert r.converged
    assert max_relative_error(r, scene.material) <= tol
    assert set(W1_PARAMS) <= {P.NAMES[i] for i in fitted(r)}


@pytest.mark.slow
@pytest.mark.parametrize("solver", [s for s in SOLVERS if s not in ("varpro", "lm")])
def test_w1_every_solver(w1, solver):
    scene, target, start = w1
    r = fit(target, scene, solver=solver, start=start)
    assert r.converged
    assert max_relative_error(r, scene.material) <= 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("solver", SOLVERS)
def test_w1_every_solver_unpolished(solver):
    """The generic solvers on their own (no final bounded linear solve), on W1 at 64²."""
    scene = w1_scene(64)
    r = fit(w1_target(scene), scene, solver=solver, start=w1_start(), polish=False)
    tol = {"adam": 1e-2, "bfgs": 1e-3, "jaxopt-lbfgs": 1e-3}.get(solver, 1e-4)
    assert max_relative_error(r, scene.material) <= tol


@pytest.mark.parametrize("solver", SOLVERS)
def test_every_solver_on_a_tiny_problem(solver):
    """Every solver in the default suite (the W1 runs above are slow): a 12² gold sphere
    under W1's lights, float64, from the truth scaled by 1.3 (shininess 0.7), against the
    material that rendered it.  The generic solvers end with the exact bounded linear
    solve of the colours (``polish``), so their error is that of their shininess."""
    scene = sphere_scene("gold", size=12)
    truth = scene.material
    start = Material(ambient=np.asarray(truth.ambient) * 1.3,
                     diffuse=np.asarray(truth.diffuse) * 1.3,
                     specular=np.asarray(truth.specular) * 1.3,
                     shininess=float(truth.shininess) * 0.7,
                     emission=np.asarray(truth.emission))
    r = fit(target_of(scene), scene, solver=solver, dtype="float64", start=start,
            free=list(W1_PARAMS))
    assert r.converged, r.convergence_reason
    tol = {"adam": 1e-2}.get(solver, 1e-5)
    assert max_relative_error(r, truth) <= tol, (solver, r.x)


# --------------------------------------------------------------------------- table materials


@pytest.mark.parametrize("name", ["jade", "black_plastic", "stenseth/pearl"])
@pytest.mark.parametrize("model", ["blinn-phong", "phong"])
@pytest.mark.parametrize("solver", ["varpro", "lm"])
def test_table_materials(name, model, solver):
    scene = sphere_scene(name, model=model)
    truth = scene.material
    r = fit(target_of(scene), scene, solver=solver, dtype="float64", start=NEUTRAL_START)
    assert r.converged
    t = P.to_vector(truth)
    idx = fitted(r)
    err = np.abs(r.x - t)[idx]
    scale = np.abs(t[idx])
    assert np.all(np.where(scale > 0, err <= 1e-6 * scale, err <= 1e-8)), \
        dict(zip([P.NAMES[i] for i in idx], err, strict=True))
    # alphas of ka, ks never reach the image; emission is confounded with the constant ambient
    assert not r.is_identifiable("ka.a") and not r.is_identifiable("ks.a")
    assert np.isnan(r.stderr_of("ka.a")) and np.isnan(r.stderr_of("ks.a"))
    assert not r.field("emission", of="identifiable").any()
    assert "confounded with ka" in r.reasons["ke.r"]
    assert r.field("diffuse", of="identifiable").all() and r.is_identifiable("shininess")
    assert r.model == model


def test_exact_zero_and_alpha():
    """black_plastic: ka = 0 exactly (a bound); stenseth/pearl: kd.a = 0.922 from alpha."""
    scene = sphere_scene("black_plastic")
    r = fit(target_of(scene), scene, dtype="float64", start=NEUTRAL_START)
    assert np.all(r.x[list(P.KA)] == 0.0)
    scene = sphere_scene("stenseth/pearl")
    r = fit(target_of(scene), scene, start=NEUTRAL_START)
    assert r.x[P.KD_ALPHA] == pytest.approx(0.922, abs=1e-6)
    assert r.x[P.KA_ALPHA] == 1.0 and r.x[P.KS_ALPHA] == 1.0  # held at the start


def test_shininess_zero_exact():
    mat = Material(ambient=np.array([0.1, 0.1, 0.1, 1.0]), diffuse=np.array([0.5, 0.4, 0.3, 1]),
                   specular=np.array([0.3, 0.3, 0.3, 1.0]), shininess=np.array(0.0))
    scene = sphere_scene(mat.to_dict())
    r = fit(target_of(scene), scene, dtype="float64", start=NEUTRAL_START)
    assert r.x[P.SHININESS] == 0.0
    assert np.max(errors(r, mat)[fitted(r)]) < 1e-8


# --------------------------------------------------------------------------- identifiability


def test_no_ambient_light():
    scene = sphere_scene("jade", global_ambient=[0, 0, 0])
    r = fit(target_of(scene), scene, dtype="float64", start=NEUTRAL_START)
    assert not r.field("ambient", of="identifiable").any()
    assert "no ambient light" in r.reasons["ka.r"]
    assert np.isnan(r.field("ambient", of="stderr")).all()
    assert r.x[P.KA[0]] == NEUTRAL_START.ambient[0]  # held at the start
    # without ambient light the emission is a constant column of its own: fitted, = 0
    assert r.field("emission", of="identifiable").all()
    assert np.all(np.abs(r.x[list(P.KE)]) <= 1e-8)


def test_no_highlight_visible():
    """The only specular light is behind the sphere: no visible pixel is lit by it, so ks
    and n are held (and kd still comes from a diffuse-only light in front)."""
    lights = [
        {"type": "directional", "direction": [0, 0, 1], "diffuse": [0.8] * 3,
         "specular": [1.0] * 3},
        {"type": "directional", "direction": [-1, -1, -1], "diffuse": [0.8] * 3,
         "specular": [0, 0, 0]},
    ]
    scene = sphere_scene("jade", lights=lights)
    r = fit(target_of(scene), scene, dtype="float64", start=NEUTRAL_START)
    assert not r.field("specular", of="identifiable").any()
    assert not r.is_identifiable("shininess")
    assert "no highlight is visible" in r.reasons["shininess"]
    assert np.isnan(r.stderr_of("shininess"))
    assert r.x[P.SHININESS] == float(NEUTRAL_START.shininess)
    assert np.max(errors(r, scene.material)[list(P.KD) + list(P.KA)]) < 1e-8


def test_ks_zero_makes_shininess_unidentifiable():
    mat = get_material("jade")
    mat = Material(ambient=mat.ambient, diffuse=mat.diffuse, specular=np.array([0, 0, 0, 1.0]),
                   shininess=np.array(12.8))
    scene = sphere_scene(mat.to_dict())
    r = fit(target_of(scene), scene, dtype="float64", start=NEUTRAL_START)
    assert np.all(r.x[list(P.KS)] <= 1e-12)
    assert not r.is_identifiable("shininess")
    assert "ks = 0" in r.reasons["shininess"]
    assert r.extra["post_fit_rounds"] >= 1


def test_position_dependent_ambient_separates_emission():
    lights = [*W1_LIGHTS[:1], {**W1_LIGHTS[1], "ambient": [0.4, 0.3, 0.2]}]
    mat = {"ambient": [0.2, 0.15, 0.1], "diffuse": [0.5, 0.4, 0.3], "specular": [0.4] * 3,
           "shininess": 20, "emission": [0.05, 0.1, 0.0]}
    scene = sphere_scene(mat, lights=lights)
    r = fit(target_of(scene), scene, dtype="float64", start=NEUTRAL_START)
    assert r.field("emission", of="identifiable").all()
    assert r.field("ambient", of="identifiable")[:3].all()
    err = errors(r, scene.material)
    assert np.max(err[fitted(r)]) < 1e-6


def test_user_free_set():
    scene = sphere_scene("jade")
    r = fit(target_of(scene), scene, dtype="float64", start=get_material("jade"),
            free=["kd", "ks.r,ks.g,ks.b", "n"])
    assert not r.field("ambient", of="free").any()
    assert r.field("ambient", of="identifiable")[:3].all()  # identifiable, but held
    assert "not among the free parameters" in r.reasons["ka.r"]
    assert np.isnan(r.stderr_of("ka.r")) and np.isfinite(r.stderr_of("kd.r"))


def test_identifiable_layout_and_to_dict(w1):
    scene, target, start = w1
    r = fit(target, scene, start=start)
    d = r.to_dict()
    for key in ("material", "stderr", "identifiable", "correlation", "model", "solver",
                "converged", "iterations", "residual_rms", "noise_sigma", "time_s",
                "phongfit_version"):
        assert key in d
    assert set(d["material"]) >= {"ambient", "diffuse", "specular", "shininess"}
    assert len(d["material"]["ambient"]) == 4 and isinstance(d["material"]["shininess"], float)
    assert d["identifiable"]["ambient"] == [True, True, True, False]
    assert d["identifiable"]["diffuse"] == [True, True, True, True]
    names = d["correlation"]["names"]
    # kd.a is identified but not fitted: the render's alpha is exactly 1 (noise-free)
    assert len(d["correlation"]["matrix"]) == len(names) == 10
    assert "shininess" in names and "ka.a" not in names and "kd.a" not in names
    assert d["free"]["diffuse"] == [True, True, True, False]
    assert "kd.a = 1 exactly" in d["reasons"]["kd.a"]
    json.dumps(d)  # serialisable
    assert d["solver"] == "varpro" and d["phongfit_version"] == phongfit.__version__
    assert np.isfinite(r.condition_number) and r.condition_number > 1


def test_fit_result_arrays_accessors_and_fit_json_layout():
    """FitResult stores (16,) arrays over NAMES; the accessors read them by name, and
    to_dict() writes FIT.json's per-field objects (ambient/diffuse/specular RGBA,
    shininess one value, emission RGB; null where held or not finite), checked against
    the layout written out by hand."""
    from phongfit._fit import FitResult

    x = np.arange(16, dtype=float) / 10  # x[i] = i / 10
    free = np.ones(16, bool)
    free[[3, 11, 13, 14, 15]] = False  # ka.a, ks.a, ke held
    stderr = np.arange(16, dtype=float) / 100
    stderr[12] = np.inf  # a free shininess whose error is not finite
    r = FitResult(material=P.to_material(x), x=x, stderr=stderr, identifiable=free.copy(),
                  free=free, reasons={"ka.a": "never in the image"}, correlation={},
                  condition_number=1.0, model="blinn-phong", solver="varpro", converged=True,
                  iterations=1, evaluations=1, residual_rms=0.0, noise_sigma=0.0,
                  noise_sigma_source="given", time_s=0.0, compile_s=0.0, pixels=1,
                  saturated=0)
    assert r.value("ks.g") == 0.9 and r.value("specular.g") == 0.9 and r.value("n") == 1.2
    assert r.stderr_of("kd.b") == 0.06 and np.isnan(r.stderr_of("ka.a"))  # NaN where held
    assert np.isnan(r.stderr[13:]).all()  # held: NaN, whatever the input said
    assert r.is_free("kd.a") and not r.is_free("ke.g") and not r.is_identifiable("ks.a")
    spec = r.field("specular")
    assert spec.tolist() == [0.8, 0.9, 1.0, 1.1] and np.shares_memory(spec, r.x)
    assert r.field("emission", of="free").tolist() == [False] * 3
    assert r.field("shininess,kd.r").tolist() == [1.2, 0.4]
    with pytest.raises(ValueError):
        r.x[0] = 1.0  # immutable
    with pytest.raises(ValueError):
        spec[0] = 1.0
    with pytest.raises(InputError, match="4 parameters"):
        r.value("kd")  # a group is not one parameter
    d = r.to_dict()
    assert d["material"] == {"ambient": [0.0, 0.1, 0.2, 0.3], "diffuse": [0.4, 0.5, 0.6, 0.7],
                             "specular": [0.8, 0.9, 1.0, 1.1], "shininess": 1.2,
                             "emission": [1.3, 1.4, 1.5]}
    assert d["stderr"] == {"ambient": [0.0, 0.01, 0.02, None],
                           "diffuse": [0.04, 0.05, 0.06, 0.07],
                           "specular": [0.08, 0.09, 0.1, None], "shininess": None,
                           "emission": [None, None, None]}
    flags = {"ambient": [True, True, True, False], "diffuse": [True] * 4,
             "specular": [True, True, True, False], "shininess": True,
             "emission": [False] * 3}
    assert d["free"] == flags and d["identifiable"] == flags
    json.dumps(d, allow_nan=False)


# --------------------------------------------------------------------------- model consistency


@pytest.mark.parametrize("shininess", [17.0, 0.5, 0.01, 0.0])
@pytest.mark.parametrize("model", ["blinn-phong", "phong"])
def test_design_matches_render(model, shininess):
    """The fitter's precomputed linear model reproduces render() on every fitted pixel
    (spot, tube and positional lights, emission, light ambient), also at shininess → 0
    where OpenGL's 0^n (0 for n > 0, 1 at n = 0) decides the zero-base pixels (R·V ≤ 0
    on most of a Phong sphere)."""
    lights = [
        {"type": "directional", "direction": [-1, -1, -1], "diffuse": [0.8, 0.7, 0.6],
         "specular": [0.8] * 3, "ambient": [0.05, 0.05, 0.05]},
        {"type": "spot", "position": [2, 2, 3], "direction": [-2, -2, -3], "cutoff_deg": 30,
         "exponent": 5, "diffuse": [0.5] * 3, "specular": [0.5] * 3, "ambient": [0.1] * 3},
        {"type": "tube", "start": [-1, 2, 2], "end": [1, 2, 2], "samples": 4,
         "diffuse": [0.4] * 3, "specular": [0.3, 0.4, 0.5]},
    ]
    mat = {"ambient": [0.2, 0.1, 0.1, 1], "diffuse": [0.5, 0.6, 0.7, 0.8],
           "specular": [0.5, 0.4, 0.3, 1], "shininess": shininess,
           "emission": [0.01, 0.02, 0.03]}
    scene = sphere_scene(mat, size=40, model=model, lights=lights)
    design, info = build_design(View(target_of(scene), scene), dtype="float64")
    model_rgba = np.asarray(design.rgba(P.to_vector(scene.material)))
    assert np.max(np.abs(model_rgba - np.asarray(design.y))) < 1e-12


def test_supersampled_gbuffer():
    scene = sphere_scene("jade", size=24)
    scene = scene.replace(image=replace(scene.image, samples_per_pixel=4))
    design, _ = build_design(View(target_of(scene), scene), dtype="float64")
    assert np.max(np.abs(np.asarray(design.rgba(P.to_vector(scene.material)))
                         - np.asarray(design.y))) < 1e-12
    r = fit(target_of(scene), scene, dtype="float64", start=NEUTRAL_START)
    assert np.max(errors(r, scene.material)[fitted(r)]) < 1e-6


def test_multiple_views():
    a = sphere_scene("jade", size=32)
    b = a.replace(camera=replace(a.camera, eye=(3.0, 0.5, 0.5)))
    views = [View(target_of(a), a), View(target_of(b), b, name="side")]
    r = fit(views, dtype="float64", start=NEUTRAL_START)
    assert np.max(errors(r, a.material)[fitted(r)]) < 1e-6
    assert r.pixels > compute_gbuffer(a).mask.sum()


def test_multistart():
    scene = sphere_scene("jade")
    target = target_of(scene)
    r = fit(target, scene, solver="lm", dtype="float64", start=NEUTRAL_START, multistart=3)
    assert r.multistart["starts"] == 3 and r.multistart["agree"]
    r = fit(target, scene, solver="varpro", dtype="float64", start=NEUTRAL_START, multistart=2)
    assert r.multistart["starts"] == 2 and r.converged
    assert np.max(errors(r, scene.material)[fitted(r)]) < 1e-6


# --------------------------------------------------------------------------- noise


def _noise_study(seeds: int, size: int, sigma: float = 0.01):
    scene = sphere_scene("jade", size=size)
    truth = scene.material
    clean = target_of(scene)
    mask = compute_gbuffer(scene).mask
    bound = cramer_rao([View(clean, scene)], truth, sigma)
    names = list(bound)
    idx = [P.INDEX[n] for n in names]
    crb = np.array([bound[n] for n in names])
    errs, stderrs, sigmas = [], [], []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        noisy = clean + np.where(mask[..., None], rng.normal(0.0, sigma, clean.shape), 0.0)
        r = fit(noisy, scene, dtype="float64", start=NEUTRAL_START)
        assert r.converged
        assert [n for n in names if n in r.reasons] == []
        errs.append(r.x[idx] - P.to_vector(truth)[idx])
        stderrs.append([r.stderr_of(n) for n in names])
        sigmas.append(r.noise_sigma)
    errs, stderrs = np.array(errs), np.array(stderrs)
    rmse = np.sqrt(np.mean(errs ** 2, axis=0))
    return names, crb, rmse, stderrs, np.array(sigmas), errs


def _check_noise(seeds, size, pooled_tol, per_param_range):
    names, crb, rmse, stderrs, sigmas, errs = _noise_study(seeds, size)
    ratio = rmse / crb
    pooled = float(np.sqrt(np.mean((errs / crb) ** 2)))
    se_ratio = np.sqrt(np.mean(stderrs ** 2, axis=0)) / rmse
    se_pooled = float(np.exp(np.mean(np.log(se_ratio))))
    print(f"\nnoise {seeds} seeds {size}²: RMSE/CRB pooled {pooled:.3f}, per parameter "
          + ", ".join(f"{n} {q:.2f}" for n, q in zip(names, ratio, strict=True))
          + f"; stderr/empirical pooled {se_pooled:.3f}; σ̂ {np.mean(sigmas):.5f}")
    assert 1 / pooled_tol <= pooled <= pooled_tol
    assert 1 / pooled_tol <= se_pooled <= pooled_tol
    lo, hi = per_param_range
    assert np.all((ratio >= lo) & (ratio <= hi)), dict(zip(names, ratio, strict=True))
    assert np.all((se_ratio >= lo) & (se_ratio <= hi)), dict(zip(names, se_ratio, strict=True))
    assert np.mean(sigmas) == pytest.approx(0.01, rel=0.05)


def test_noise_vs_cramer_rao():
    """σ = 0.01 on a 64² sphere, 20 seeds: the RMS error matches the Cramér–Rao bound and
    the reported standard errors match the spread (pooled within 25%)."""
    _check_noise(20, 64, 1.25, (0.5, 1.6))


@pytest.mark.slow
def test_noise_vs_cramer_rao_long():
    _check_noise(50, 128, 1.15, (0.7, 1.35))


# --------------------------------------------------------------------------- saturation, 8-bit


def _bright_clamped_scene():
    lights = [{**W1_LIGHTS[0], "diffuse": [1.4] * 3, "specular": [1.2] * 3}, W1_LIGHTS[1]]
    return sphere_scene("gold", lights=lights, clamp=True)


def test_clamped_target_excludes_saturated():
    scene = _bright_clamped_scene()
    target = target_of(scene)
    assert np.sum(target[..., :3] >= 1.0) > 50  # the test means something
    design, info = build_design(View(target, scene), dtype="float64")
    y, w = np.asarray(design.y), np.asarray(design.w)
    saturated = y[:3] >= 1.0 - 1e-6
    assert info.saturated == int(saturated.sum()) > 0
    assert np.all(w[:3][saturated] == 0.0) and np.all(w[:3][~saturated] == 1.0)
    r = fit(target, scene, dtype="float64", start=NEUTRAL_START)
    assert r.saturated == info.saturated
    assert np.max(errors(r, scene.material)[fitted(r)]) < 1e-6
    # a float image at exactly 1 and never above was clipped, whatever its scene says:
    # an unclamped scene's fit leaves them out too
    unclamped = fit(target, scene.replace(clamp=False), dtype="float64", start=NEUTRAL_START)
    assert unclamped.saturated == info.saturated
    assert np.max(errors(unclamped, scene.material)[fitted(unclamped)]) < 1e-6
    # the same pixels taken as true values (clipped just below 1: not a clip at 1) bias it
    below = np.where(target >= 1.0, 0.9999, target)
    biased = fit(below, scene.replace(clamp=False), dtype="float64", start=NEUTRAL_START)
    assert biased.saturated == 0
    assert np.max(errors(biased, scene.material)[fitted(biased)]) > 1e-3


def test_8bit_srgb_target():
    from phongfit.io import srgb_decode, srgb_encode

    scene = _bright_clamped_scene()
    target = target_of(scene)
    rgb = np.clip(target[..., :3], 0, 1)
    codes = np.round(srgb_encode(rgb) * 255)
    decoded = np.concatenate([srgb_decode(codes / 255), target[..., 3:]], axis=2)
    view = View(decoded, scene, quantization_step=1 / 255, encoding="srgb")
    design, info = build_design(view, dtype="float64")
    y, w = np.asarray(design.y), np.asarray(design.w)
    assert info.saturated > 0 and np.all(w[:3][y[:3] >= 1.0] == 0)
    # one entry's weight: √12 / (linear width of one code)
    p = int(np.flatnonzero(w[0] > 0)[0])
    e = srgb_encode(y[0, p])
    width = srgb_decode(min(e + 0.5 / 255, 1)) - srgb_decode(max(e - 0.5 / 255, 0))
    assert w[0, p] == pytest.approx(np.sqrt(12) / width, rel=1e-9)
    r = fit(view, dtype="float64", start=NEUTRAL_START)
    assert r.converged and r.noise_sigma_source == "quantisation"
    # the rounding errors of a smooth image are not independent, so the recovery is
    # checked in absolute terms (a code is 1/255 ≈ 0.4%), and the reported σ is the
    # RMS quantisation noise
    idx = fitted(r)
    abs_err = np.abs(r.x - P.to_vector(scene.material))[idx]
    rel_err = errors(r, scene.material)[idx]
    print(f"\n8-bit sRGB: max abs. error {abs_err.max():.1e}, max rel. error "
          f"{rel_err.max():.1e}, noise σ {r.noise_sigma:.2e}")
    assert abs_err[[P.NAMES[i] != "shininess" for i in idx]].max() < 2e-3
    assert rel_err.max() < 2e-2
    assert 1e-4 < r.noise_sigma < 2e-3


def test_white_margin_leaves_out_the_codes_just_below_white():
    """View.white_margin = 6: codes 249-255 are saturated (a lossy codec's ringing of a
    clipped highlight), codes up to 248 still fitted; counted by hand from the codes."""
    from phongfit.io import srgb_decode, srgb_encode

    scene = _bright_clamped_scene()
    target = target_of(scene)
    codes = np.round(srgb_encode(np.clip(target[..., :3], 0, 1)) * 255)
    decoded = np.concatenate([srgb_decode(codes / 255), target[..., 3:]], axis=2)
    plain = View(decoded, scene, quantization_step=1 / 255, encoding="srgb")
    marked = replace(plain, white_margin=6)
    visible = target[..., 3] > 0
    top = codes[visible]
    assert np.sum((top >= 249) & (top < 255)) > 20  # the test means something
    _, info0 = build_design(plain, dtype="float64")
    design, info = build_design(marked, dtype="float64")
    dark = int(np.sum(top <= 0))
    assert info0.saturated == int(np.sum(top >= 255)) + dark
    assert info.saturated == int(np.sum(top >= 249)) + dark
    y, w = np.asarray(design.y), np.asarray(design.w)
    kept = np.round(srgb_encode(y[:3]) * 255)
    assert np.all(w[:3][kept >= 249] == 0) and np.all(w[:3][(kept == 248)] > 0)


def test_view_from_png(tmp_path):
    """An 8-bit PNG written and read by phongfit.io: View.from_image takes its
    quantisation (1/255) and sRGB encoding."""
    from phongfit.io import read_image, write_image

    scene = sphere_scene("jade", size=48)
    path = tmp_path / "jade.png"
    write_image(path, np.clip(target_of(scene), 0, 1), bits=8)
    image = read_image(path)
    view = View.from_image(image, scene)
    assert view.quantization_step == pytest.approx(1 / 255) and view.encoding == "srgb"
    r = fit(view, dtype="float64", start=NEUTRAL_START)
    assert r.converged and r.noise_sigma_source == "quantisation"
    assert np.max(np.abs(r.x - P.to_vector(scene.material))[list(P.KD)]) < 3e-3


# --------------------------------------------------------------------------- bad input


def _one_line(excinfo):
    assert "\n" not in str(excinfo.value)


def test_bad_inputs():
    scene = sphere_scene("jade", size=32)
    target = target_of(scene)
    cases = {
        "is 16x16": lambda: fit(target[:16, :16], scene),
        "NaN": lambda: fit(np.where(np.arange(32)[:, None, None] == 16, np.nan, target), scene),
        "no visible pixel": lambda: fit(target, scene.replace(
            camera=replace(scene.camera, target=(0.0, 0.0, 10.0)))),
        "unknown solver": lambda: fit(target, scene, solver="newton-raphson"),
        "unknown parameter": lambda: fit(target, scene, free=["kd", "kx.r"]),
        "no lights": lambda: fit(target, scene.replace(lights=())),
        "dtype": lambda: fit(target, scene, dtype="float16"),
        "noise_sigma": lambda: fit(target, scene, noise_sigma=-1.0),
        r"expected an \(H, W, 3\)": lambda: fit(target[..., 0], scene),
    }
    for message, call in cases.items():
        with pytest.raises(InputError, match=message) as excinfo:
            call()
        _one_line(excinfo)
    inf = target.copy()
    inf[16, 16, 1] = np.inf
    with pytest.raises(InputError, match="NaN or infinite"):
        fit(inf, scene)


def test_params_names_and_transforms():
    assert P.expand_names("kd") == ("kd.r", "kd.g", "kd.b", "kd.a")
    assert P.expand_names(["diffuse.r", "n"]) == ("kd.r", "shininess")
    x = P.to_vector(get_material("gold"))
    assert np.allclose(P.to_vector(P.to_material(x)), x)
    free = (P.KA[0], P.KD[1], P.SHININESS)
    theta = P.theta_from_x(x, free)
    assert np.allclose(np.asarray(P.x_from_theta(theta, x, free)), x)
    z = x.copy()
    z[P.KA[0]] = 0.0
    assert float(P.x_from_theta(P.theta_from_x(z, free), z, free)[P.KA[0]]) == \
        pytest.approx(P.START_FLOOR)

"""Numerical stability at the extremes (a fast subset of ``experiments/stability.py``).

Values and gradients finite over shininess 0 … 1e6, ks = 0 and kd = 0, both models, on the
grid's degenerate scenes (N·L = 0, grazing views, L = −V, a light at the surface with
kc = 0, spot cutoffs 0/90/180°, the teapot's cusps); float32 close to float64 and float64
equal to the independent NumPy reference; exact values where DESIGN.md's equation gives
them by hand; fits from degenerate starts.  Scenes sharing a structure share one
compilation, so the file stays well under a minute.
"""

from __future__ import annotations

import numpy as np
import pytest

import phongfit  # noqa: F401  (enables float64)
from experiments.stability import (
    KC0_ATTENUATIONS,
    MATERIALS,
    SHININESS,
    SPOT_CUTOFFS,
    SPOT_EXPONENTS,
    case_by_name,
    case_gbuffer,
    case_scene,
    cases,
    classify_fit,
    evaluate,
    full_config,
    grid_points,
    material_of,
    probe_gbuffer,
    reference_values,
    value_errors,
)
from phongfit.render import as_dtype, make_shader
from phongfit.scene import material_from_dict, scene_from_dict

MODELS = ("blinn-phong", "phong")


def _material(ka=(0.0, 0.0, 0.0), kd=(0.0, 0.0, 0.0), ks=(0.0, 0.0, 0.0), n=0.0):
    return material_from_dict({"ambient": [*ka, 1.0], "diffuse": [*kd, 0.7],
                               "specular": [*ks, 1.0], "shininess": float(n)})[0]


def _shade(case, model: str, dtype: str, material, key: bool = False, lights=None):
    """RGBA (4, n) as float64 NumPy of ``case`` (without the key light by default)."""
    c = case_by_name(case, key=key)
    scene = case_scene(c, model)
    if lights is not None:
        scene = scene_from_dict(dict(c.scene, model=model, lights=lights))
    gb = case_gbuffer(c, scene)
    shader = make_shader(scene, dtype, gbuffer=gb, prune=False)
    return np.asarray(shader(as_dtype(material, dtype)), float), gb


# --------------------------------------------------------------------------- the grid


def test_grid_covers_the_extremes():
    cfg = full_config()
    points = grid_points(cfg)
    assert SHININESS == (0.0, 1e-3, 0.5, 1.0, 128.0, 1e3, 1e4, 1e5, 1e6)
    assert set(MATERIALS) == {"base", "ks0", "kd0"}
    all_cases = cases()
    assert len(points) == len(all_cases) * 2 * 3 * 9 * 2
    assert {p.model for p in points} == set(MODELS)
    assert {p.dtype for p in points} == {"float32", "float64"}
    assert {c.factor for c in all_cases} >= {"n_dot_l", "grazing_view", "behind",
                                             "point_at_surface", "spot", "teapot_cusp"}
    spots = {(x["cutoff_deg"], x["exponent"]) for c in all_cases for x in c.scene["lights"]
             if x["type"] == "spot"}
    assert spots == {(c, e) for c in SPOT_CUTOFFS for e in SPOT_EXPONENTS}
    atts = {tuple(x["attenuation"]) for c in all_cases if c.factor == "point_at_surface"
            for x in c.scene["lights"] if x["type"] == "point"}
    assert atts >= set(KC0_ATTENUATIONS) and all(a[0] == 0.0 for a in atts)
    assert material_of("ks0", 5.0).specular[:3].tolist() == [0.0, 0.0, 0.0]
    assert material_of("kd0", 5.0).diffuse[:3].tolist() == [0.0, 0.0, 0.0]


def test_cases_hit_their_degeneracies_exactly():
    """The scenes put the degenerate configurations on actual samples."""
    def gbuffer(name):
        c = case_by_name(name)
        return case_gbuffer(c, case_scene(c))

    gb = gbuffer("ndotl_zero")
    assert np.any(gb.normal[:, 0] == 0.0)  # N·L = 0 with L = +x
    gb = gbuffer("grazing_rim")
    assert np.min(np.sum(gb.normal * gb.view, axis=1)) < 1e-5
    gb = probe_gbuffer("degenerate")
    ndotv = np.sum(gb.normal * gb.view, axis=1)
    assert np.sum(ndotv == 0.0) >= 3
    assert np.any(np.all(gb.view == [-1.0, 0.0, 0.0], axis=1))  # V = −L for L = +x
    gb = gbuffer("behind_point_local")
    centre = np.nonzero(gb.pixel_index == 8 * 17 + 8)[0][0]
    np.testing.assert_array_equal(gb.position[centre], [0, 0, 1])
    np.testing.assert_array_equal(gb.view[centre], [0, 0, 1])  # light at (0,0,−3): L = −V
    for name in ("point_surface_kc0_kl0_kq1", "spot_c0_e0"):
        gb = gbuffer(name)
        centre = np.nonzero(gb.pixel_index == 8 * 17 + 8)[0][0]
        np.testing.assert_array_equal(gb.position[centre], [0, 0, 1])
    for side, y in (("lid", 0.825), ("bottom", -0.75)):
        gb = gbuffer(f"teapot_{side}")
        centre = np.nonzero(gb.pixel_index == 8 * 25 + 12)[0][0]
        np.testing.assert_allclose(gb.position[centre], [0.0, y, 0.0], atol=1e-12)
        np.testing.assert_allclose(gb.normal[centre], [0.0, np.sign(y), 0.0], atol=1e-12)


# --------------------------------------------------------------------------- finite, f32, reference

SLOW = pytest.mark.slow
GROUPS = [  # cases of one structure share a compilation
    (("ndotl_zero", "ndotl_tiny", "behind_directional"), "blinn-phong"),
    (("point_surface_kc0_kl1_kq0", "point_surface_kc0_kl0_kq1", "point_surface_kc0_kl1_kq1",
      "point_near_surface_kq"), "phong"),
    (("spot_c90_e0", "spot_c90_e128", "spot_c90_e10000"), "blinn-phong"),
    (("grazing_probe",), "phong"),
    pytest.param(("grazing_probe",), "blinn-phong", marks=SLOW),
    pytest.param(("grazing_rim", "baseline"), "phong", marks=SLOW),
    pytest.param(("spot_c0_e0", "spot_c0_e128", "spot_c0_e10000"), "phong", marks=SLOW),
    pytest.param(("spot_c180_e0", "spot_c180_e128", "spot_c180_e10000"), "blinn-phong",
                 marks=SLOW),
    pytest.param(("behind_point_local",), "blinn-phong", marks=SLOW),
    pytest.param(("teapot_lid",), "blinn-phong", marks=SLOW),
    pytest.param(("teapot_bottom",), "phong", marks=SLOW),
]


def _group_id(x) -> str:
    return x[0] if isinstance(x, tuple) else str(x)


def _off_samples(values, ref, tol: float) -> int:
    """How many samples differ from ``ref`` by more than ``tol`` × max |ref| (any channel)."""
    scale = max(float(np.max(np.abs(ref))), 1e-300)
    return int(np.sum(np.max(np.abs(values - ref), axis=0) > tol * scale))


@pytest.mark.parametrize(("names", "model"), GROUPS, ids=_group_id)
def test_values_and_gradients_finite_and_accurate(names, model, request):
    """Every material × shininess: values and gradients (material, lights, ambient) finite
    in float32 (and, in the slow run, float64); float32 values within 2e-5 of float64
    (relative to the peak) for n ≤ 128 and within n·2e-7 above; float64 equal to the NumPy
    reference to 1e-12·max(1, n).  At most two samples may miss: a sample sitting exactly
    on a threshold of the equation (N·L = 0, b = 0 with n ≪ 1) in exact arithmetic
    legitimately flips with rounding, which also differs between XLA's optimisation
    levels (FMA contraction): ``grazing_rim`` has two, the key light's Phong R·V = 0 at
    P = (∓½, ±½, 1/√2)."""
    slow = request.node.get_closest_marker("slow") is not None
    mats = [(m, n) for m in MATERIALS for n in SHININESS]
    materials = [material_of(m, n) for m, n in mats]
    for name in names:
        case = case_by_name(name)
        scene = case_scene(case, model)
        gb = case_gbuffer(case, scene)
        lo = evaluate(scene, gb, materials, "float32")
        hi = evaluate(scene, gb, materials, "float64") if slow else [None] * len(mats)
        shader = make_shader(scene, "float64", gbuffer=gb, prune=False)
        for (m, n), mat, a, b in zip(mats, materials, lo, hi, strict=True):
            where = (name, model, m, n)
            assert a.values_finite and a.grads_finite, where
            v64 = np.asarray(shader(as_dtype(mat, "float64")), float)
            assert np.all(np.isfinite(v64)), where
            assert _off_samples(a.values, v64, max(2e-5, 2e-7 * n)) <= 2, (
                where, value_errors(a.values, v64))
            if b is not None:  # (gradient errors near thresholds: the experiment reports)
                assert b.values_finite and b.grads_finite, where
            if not case.reference_note:  # (a known deviation of the reference)
                ref = reference_values(case, model, m, n, gb)
                assert _off_samples(v64, ref, 1e-12 * max(1.0, n)) <= 2, (
                    where, value_errors(v64, ref))


def test_float32_loses_accuracy_at_the_highlight_peak_like_n_times_eps():
    """At samples within 3e-2 rad of H the float32 error grows like n·ε (b rounds to
    float32): ≤ 1e-6 at n = 1, ≤ 2e-5 at n = 128, ≤ 0.1 at n = 1e6; never non-finite."""
    case = case_by_name("highlight_probe")
    scene = case_scene(case, "blinn-phong")
    gb = case_gbuffer(case, scene)
    errs = []
    for n in (1.0, 128.0, 1e6):
        mat = material_of("base", n)
        lo, hi = (np.asarray(make_shader(scene, dt, gbuffer=gb)(as_dtype(mat, dt)), float)
                  for dt in ("float32", "float64"))
        assert np.all(np.isfinite(lo))
        errs.append(value_errors(lo, hi)[1])
    assert errs[0] <= 1e-6 and errs[1] <= 2e-5 and errs[2] <= 0.1, errs
    assert errs[2] > 10 * errs[1]  # the loss is real: this test documents it


# --------------------------------------------------------------------------- exact expectations


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("model", MODELS)
def test_shininess_zero_specular_is_ks_ls_where_lit(model, dtype):
    """n = 0: s = max(b, 0)^0 = 1 (0^0 = 1), so the specular term is ks·Ls·[N·L > 0]
    exactly, also where b = 0; L = +x makes N·L = N_x exact in both dtypes."""
    ks = np.array([0.5, 0.25, 0.125])
    values, gb = _shade("ndotl_zero", model, dtype, _material(ks=tuple(ks), n=0.0))
    lit = gb.normal[:, 0] > 0.0
    expected = np.where(lit[None, :], ks[:, None], 0.0)  # Ls = 1
    np.testing.assert_array_equal(values[:3], expected)
    assert np.any(gb.normal[:, 0] == 0.0) and np.any(lit) and np.any(~lit)
    np.testing.assert_array_equal(values[3], np.float32(0.7) if dtype == "float32" else 0.7)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_grazing_view_probe_exact_values(dtype):
    """N = +x, V = +z (N·V = 0), L = +x: Blinn-Phong H = (1, 0, 1)/√2, s = 2^(−n/2);
    Phong R = 2(N·L)N − L = +x, R·V = 0, s = 0^n (1 at n = 0, else 0).  Sample 4 has
    L = −V exactly: only the ambient term (N·L = 0)."""
    ka = (0.1, 0.2, 0.3)
    tol = 1e-6 if dtype == "float32" else 1e-14
    for n in (0.0, 1e-3, 1.0, 128.0):
        mat = _material(ka=ka, ks=(0.5, 0.5, 0.5), n=n)
        blinn, _ = _shade("grazing_probe", "blinn-phong", dtype, mat)
        phong, _ = _shade("grazing_probe", "phong", dtype, mat)
        ga_la = 0.2 + 0.05  # global ambient + the probe light's ambient
        amb = np.array(ka) * ga_la
        np.testing.assert_allclose(blinn[:3, 1], amb + 0.5 * 2.0 ** (-n / 2), rtol=tol,
                                   atol=tol)
        np.testing.assert_allclose(phong[:3, 1], amb + (0.5 if n == 0 else 0.0), rtol=tol,
                                   atol=tol)
        for v in (blinn, phong):
            np.testing.assert_allclose(v[:3, 3], amb, rtol=tol)  # L = −V, N·L = 0


def _spot_lights(cutoff: float, exponent: float, axis, kind: str = "spot") -> list[dict]:
    light = {"type": kind, "position": [0.0, 0.0, 3.0], "ambient": [0.1, 0.1, 0.1],
             "diffuse": [0.7, 0.7, 0.7], "specular": [0.7, 0.7, 0.7]}
    if kind == "spot":
        light.update(direction=list(axis), cutoff_deg=cutoff, exponent=exponent)
    return [light]


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_spot_cutoff_180_and_90_with_exponent_0_equal_a_point_light(dtype):
    """Cutoff 180: spot factor 1 whatever the exponent; cutoff 90 with e = 0: c ≥ 0 always
    holds and c^0 = 1 (also c = 0 behind the spot): both equal the point light exactly."""
    mat = material_of("base", 128.0)
    point, _ = _shade("spot_c90_e0", "blinn-phong", dtype, mat,
                      lights=_spot_lights(0, 0, None, "point"))
    for cutoff, e, axis in ((180.0, 1e4, (0, 0, -1)), (180.0, 0.0, (1, 0, 0)),
                            (90.0, 0.0, (1, 0, 0))):
        spot, _ = _shade("spot_c90_e0", "blinn-phong", dtype, mat,
                         lights=_spot_lights(cutoff, e, axis))
        np.testing.assert_array_equal(spot, point, err_msg=f"cutoff {cutoff}, e {e}")


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_spot_cutoff_90_behind_and_cutoff_0_on_axis(dtype):
    """Cutoff 90, axis +x, e = 1 and 128: samples with x ≤ 0 have c = 0 and get 0^e = 0 of
    the spot (none of its light); cutoff 0 lights only the sample on the axis, with
    c = 1: ka·La + kd·Ld + ks·Ls (N·L = 1, b = 1, att = 1)."""
    mat = material_of("base", 128.0)
    none = [{"type": "directional", "direction": [0, 0, -1], "ambient": [0, 0, 0],
             "diffuse": [0, 0, 0], "specular": [0, 0, 0]}]
    dark, gb = _shade("spot_c90_e0", "blinn-phong", dtype, mat, lights=none)
    behind = gb.position[:, 0] <= 0.0
    assert np.any(gb.position[:, 0] == 0.0)
    for e in (1.0, 128.0):
        spot, _ = _shade("spot_c90_e0", "blinn-phong", dtype, mat,
                         lights=_spot_lights(90.0, e, (1, 0, 0)))
        np.testing.assert_array_equal(spot[:, behind], dark[:, behind])
        if e == 1.0:  # c > 0 in front: lit (at e = 128, c^e underflows)
            assert np.all(spot[:3, ~behind] > dark[:3, ~behind])
    for model in MODELS:
        dark, gb = _shade("spot_c0_e0", model, dtype, mat, lights=none)
        spot, _ = _shade("spot_c0_e0", model, dtype, mat,
                         lights=_spot_lights(0.0, 1e4, (0, 0, -1)))
        centre = gb.pixel_index == 8 * 17 + 8
        np.testing.assert_array_equal(spot[:, ~centre], dark[:, ~centre])
        expected = dark[:3, centre][:, 0] + 0.7 * (np.asarray(mat.diffuse[:3])
                                                   + np.asarray(mat.specular[:3])) \
            + 0.1 * np.asarray(mat.ambient[:3])
        np.testing.assert_allclose(spot[:3, centre][:, 0], expected, rtol=1e-6)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_point_light_on_the_surface_with_kc_zero(dtype):
    """d = 0 (and d = 1e-7) is clamped to 1e-6 in the attenuation: att = 1/(kl·1e-6 +
    kq·1e-12), finite in float32 (up to 1e12); with only ka, the centre sample is
    ka·(A_g + La·att).  L is a unit vector inside the clamp (DESIGN.md)."""
    mat = _material(ka=(0.2, 0.15, 0.1), n=5.0)
    for name, att in [(f"point_surface_kc0_kl{a[1]:g}_kq{a[2]:g}", a)
                      for a in KC0_ATTENUATIONS] + [("point_near_surface_kq", (0, 0, 1))]:
        values, gb = _shade(name, "phong", dtype, mat)
        assert np.all(np.isfinite(values)), name
        centre = gb.pixel_index == 8 * 17 + 8
        factor = 1.0 / (att[1] * 1e-6 + att[2] * 1e-12)
        expected = np.array([0.2, 0.15, 0.1]) * (0.2 + 0.1 * factor)
        np.testing.assert_allclose(values[:3, centre][:, 0], expected,
                                   rtol=2e-6 if dtype == "float32" else 1e-12, err_msg=name)
    # L stays the unit vector inside the clamp (d = 1e-7: N·L = 1), and is 0 at d = 0
    mat = _material(kd=(0.6, 0.45, 0.3), n=5.0)
    kd = np.array([0.6, 0.45, 0.3])
    for name, expected in (("point_near_surface_kq", kd * 1e12),
                           ("point_surface_kc0_kl0_kq1", np.zeros(3))):
        values, gb = _shade(name, "blinn-phong", dtype, mat)
        centre = gb.pixel_index == 8 * 17 + 8
        np.testing.assert_allclose(values[:3, centre][:, 0], expected,
                                   rtol=2e-6 if dtype == "float32" else 1e-12, err_msg=name)


@pytest.mark.parametrize("model", MODELS)
def test_light_behind_facing_the_viewer_gives_ambient_only(model):
    """L = −V at every sample (directional light travelling +z, non-local viewer): N·L < 0
    on every visible sample, so no diffuse or highlight, whatever n (H = N fallback)."""
    for n in (0.0, 1.0, 1e6):
        mat = material_of("base", n)
        values, _ = _shade("behind_directional", model, "float32", mat)
        expected = np.asarray(mat.ambient[:3], float) * (0.2 + 0.1)
        np.testing.assert_allclose(values[:3], np.broadcast_to(expected[:, None],
                                                               values[:3].shape), rtol=1e-6)


@pytest.mark.parametrize("side", ["lid", "bottom"])
def test_teapot_cusp_with_the_light_along_the_normal(side):
    """At the lid's apex / the bottom centre the limit normal is ±y and L = V = N: b = 1,
    so the pixel is ka·(A_g + La) + kd·Ld + ks·Ls for every n, in both models."""
    for model in MODELS:
        for n in (0.0, 1e3, 1e6):
            mat = material_of("base", n)
            values, gb = _shade(f"teapot_{side}", model, "float32", mat)
            centre = gb.pixel_index == 8 * 25 + 12
            ka, kd, ks = (np.asarray(x[:3], float) for x in (mat.ambient, mat.diffuse,
                                                              mat.specular))
            expected = ka * (0.2 + 0.05) + 0.5 * kd + 0.5 * ks
            np.testing.assert_allclose(values[:3, centre][:, 0], expected, rtol=1e-6,
                                       err_msg=f"{model} n={n}")


# --------------------------------------------------------------------------- fits


def test_classify_fit():
    assert classify_fit(True, True, 1e-7, 1e-6) == "recovered"
    assert classify_fit(True, True, 1e-7, 0.5) == "reproduced"
    assert classify_fit(False, True, 0.2, 0.5) == "stopped"
    assert classify_fit(True, True, 0.2, 0.5) == "false convergence"
    assert classify_fit(True, False, 0.0, 0.0) == "non-finite"


def test_varpro_fits_from_degenerate_starts():
    """The default solver recovers the generic target from n = 0, 1e-3 and 1e6 and from
    ks = 0 / kd = 0 starts (one compilation for all)."""
    from experiments.stability import fit_point

    case = case_by_name("baseline")
    for material, n in (("base", 0.0), ("base", 1e6), ("ks0", 1e-3), ("kd0", 1e5)):
        row = fit_point(case, "blinn-phong", "float32", "varpro", material, n, "generic")
        assert row["outcome"] == "recovered", row
        assert abs(row["fitted_shininess"] - 20.0) < 1e-3 * 20.0


def test_lm_from_degenerate_start_never_claims_false_convergence():
    """Issue 13, defect 7: lm driven to ks = 0 (or a hidden highlight) from an extreme
    start is a local minimum; its solution is checked against variable projection's
    global search, so it is reported not converged with that reason, not "converged"
    with n held by the circular reason "ks = 0 in every channel"."""
    from experiments.stability import fit_point

    case = case_by_name("baseline")
    for material, n in (("base", 0.0), ("base", 1e6), ("ks0", 0.5)):
        row = fit_point(case, "blinn-phong", "float32", "lm", material, n, "generic")
        assert row["outcome"] != "false convergence", row
        if not row["converged"]:
            assert row["outcome"] == "stopped"


@pytest.mark.slow
def test_quick_experiment_writes_results(tmp_path):
    import csv

    from experiments.stability import main

    assert main(["--quick", "--quiet", "--out", str(tmp_path)]) == 0
    for name in ("summary.csv", "summary.md", "points.csv", "fits.csv", "timing.txt"):
        assert (tmp_path / name).stat().st_size > 0, name
    with open(tmp_path / "points.csv") as f:
        points = list(csv.DictReader(f))
    assert points and all(r["values_finite_f32"] == "true" and r["grads_finite_f64"] == "true"
                          for r in points)
    with open(tmp_path / "summary.csv") as f:
        summary = {(r["axis"], r["level"]): r for r in csv.DictReader(f)}
    assert summary[("all", "all")]["nonfinite_points"] == "0"
    assert int(summary[("all", "all")]["points"]) == len(points)
    assert "Non-finite values or gradients: 0 points" in (tmp_path / "summary.md").read_text()

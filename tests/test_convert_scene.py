"""phongfit convert on scenes and between every model: θd per light at its highlight (local
half angle under perspective), the image-level least-squares reference, the lobes of
normalised Blinn-Phong / Beckmann / GGX, round trips, and the CLI (source model, Ke, bad
input)."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phongfit.cli import main
from phongfit.convert import (
    blinn_exponent_from_roughness,
    convert_parameter,
    least_squares_ks_scale,
    phong_to_blinn_exponent,
    roughness_from_blinn_exponent,
)
from phongfit.io import read_mtl, read_mtl_model
from phongfit.lobe_fit import fit_parameter
from phongfit.lobes import CONVERT_MODELS, beckmann_ndf, ggx_ndf, normalised_blinn_phong_factor
from phongfit.scene import scene_from_dict
from phongfit.scene_convert import convert_in_scene, image_fit, light_highlights

BLACK = [0.0, 0.0, 0.0]
EYE = np.array([0.0, 0.0, 3.0])


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _scene_dict(lights, size=128, model="phong", shininess=100.0, camera=None):
    return {"image": {"width": size, "height": size},
            "camera": camera or {"eye": EYE.tolist(), "fov_y_deg": 45},
            "geometry": {"type": "sphere"}, "model": model, "global_ambient": BLACK,
            "lights": lights,
            "material": {"ambient": [0.1] * 3, "diffuse": [0.5] * 3,
                         "specular": [0.8, 0.7, 0.6], "shininess": shininess,
                         "emission": [0.05, 0.0, 0.0]}}


def _directional(deg):
    t = math.radians(deg)
    return {"type": "directional", "direction": [-math.sin(t), 0.0, -math.cos(t)],
            "ambient": BLACK, "diffuse": [0.8] * 3, "specular": [1, 1, 1]}


POINT = {"type": "point", "position": [2.0, 1.0, 2.0], "attenuation": [1, 0, 0.1],
         "ambient": BLACK, "diffuse": [0.8] * 3, "specular": [1, 1, 1]}


@pytest.fixture(scope="module")
def w1_like():
    """The issue's W1-like case: eye at distance 3 (local viewer), light 79° off the axis."""
    return scene_from_dict(_scene_dict([_directional(79.0)]))


def test_w1_like_perspective_matches_image_fit_within_1pct(w1_like):
    report = convert_in_scene(w1_like, "phong", 100.0, "blinn-phong")
    fit = image_fit(w1_like, "phong", 100.0, "blinn-phong", 300.0)
    assert not fit.at_bound
    assert report["value"] == pytest.approx(fit.value, rel=0.01)
    # the camera-axis θd (39.5°) the old convert used is 12 % high: the test can fail
    assert phong_to_blinn_exponent(100.0, 39.5) / fit.value - 1.0 > 0.10
    theta = report["theta_d_deg"]
    assert 44.0 < theta < 49.0 and report["warnings"] == []
    assert report["lights"][0]["centre_visible"]
    # the image fit is a minimum of the relative residual (checked on the scene's terms)
    from phongfit.scene_convert import _residual, specular_terms

    src = specular_terms(w1_like, "phong")[0]
    dst = specular_terms(w1_like, "blinn-phong")[0]
    colour = jnp.asarray(np.asarray(w1_like.material.specular)[:3])
    from phongfit.scene_convert import _lobe_image

    target = _lobe_image(src, colour, 100.0, "phong")
    r0 = float(_residual(dst, colour, target, fit.value, "blinn-phong")[0])
    for f in (0.99, 1.01):
        assert float(_residual(dst, colour, target, fit.value * f, "blinn-phong")[0]) > r0
    # the free scale is the derived large-α one, 2√cosθd/(1+cosθd), to 0.2 %
    assert fit.scale == pytest.approx(least_squares_ks_scale(theta), abs=2e-3)


def test_highlight_is_where_n_equals_h_and_theta_is_local(w1_like):
    """At the reported highlight point P of the unit sphere N = P and H = N (to the pixel
    size), and θd is half the angle between L and the local V = (E − P)/|E − P|."""
    (h,) = light_highlights(w1_like, "phong", 100.0)
    p = np.array(h.point)
    light = _unit([math.sin(math.radians(79)), 0, math.cos(math.radians(79))])
    view = _unit(EYE - p)
    half = _unit(light + view)
    # one pixel (45°/128 seen from the eye, ~2 units away, foreshortened by cos 46°) spans
    # ~1° of normal on the unit sphere: the argmax sample is within one pixel of N = H
    pixel_normal_deg = math.degrees(math.radians(45) / 128 * 2) / math.cos(math.radians(46))
    assert math.degrees(math.acos(min(1.0, float(_unit(p) @ half)))) < pixel_normal_deg
    assert h.theta_d_deg == pytest.approx(0.5 * math.degrees(math.acos(light @ view)), abs=1e-9)


def test_point_light_only_scene():
    scene = scene_from_dict(_scene_dict([POINT]))
    (h,) = light_highlights(scene, "phong", 100.0)
    p = np.array(h.point)
    hand = 0.5 * math.degrees(math.acos(float(_unit(np.array(POINT["position"]) - p)
                                              @ _unit(EYE - p))))
    assert h.theta_d_deg == pytest.approx(hand, abs=1e-9)
    assert h.theta_d_deg > 20.0  # no fallback to θd = 0
    report = convert_in_scene(scene, "phong", 100.0, "blinn-phong")
    assert "light 0 (point)" in report["theta_d_source"]
    assert report["value"] == pytest.approx(report["image_fit"]["value"], rel=0.01)
    assert abs(phong_to_blinn_exponent(100.0, 0.0) / report["image_fit"]["value"] - 1) > 0.15


def test_several_lights_use_the_image_fit_and_warn():
    scene = scene_from_dict(_scene_dict([_directional(79.0), POINT]))
    report = convert_in_scene(scene, "phong", 100.0, "blinn-phong")
    assert report["theta_d_source"].startswith("image-level least squares over 2 lights")
    assert report["value"] == report["image_fit"]["value"]
    per_light = [d["value"] for d in report["lights"]]
    assert min(per_light) < report["value"] < max(per_light)
    assert any("lights disagree" in w for w in report["warnings"])
    chosen = convert_in_scene(scene, "phong", 100.0, "blinn-phong", light=1)
    assert chosen["value"] == pytest.approx(per_light[1])
    assert chosen["theta_d_source"].startswith("light 1 (point)")


def test_tube_light_uses_the_image_fit():
    """A tube is an extended source: its dominant node's θd is reported, the answer is the
    image fit (experiments/convert_accuracy.py: the node's mapping is 5% off)."""
    tube = {"type": "tube", "start": [0.5, 1.0, 2.0], "end": [2.0, 1.0, 1.0], "samples": 8,
            "attenuation": [1, 0, 0], "ambient": BLACK, "diffuse": BLACK, "specular": [1, 1, 1]}
    scene = scene_from_dict(_scene_dict([tube], size=96))
    report = convert_in_scene(scene, "phong", 100.0, "blinn-phong")
    assert "tube" in report["theta_d_source"]
    assert report["value"] == report["image_fit"]["value"]
    assert report["lights"][0]["type"] == "tube" and report["lights"][0]["theta_d_deg"] > 30


def test_outside_the_domain_the_image_fit_is_used_and_said():
    """L 140° from the axis: θd ≈ 80° at the highlight, α·cos³θd ≈ 0.6 < 1.5, where the
    mapping (β ≈ 72) is far from the scene's own least-squares β (≈ 27)."""
    scene = scene_from_dict(_scene_dict([_directional(140.0)], size=96))
    report = convert_in_scene(scene, "phong", 100.0, "blinn-phong")
    assert report["theta_d_deg"] is None and "outside" in report["theta_d_source"]
    assert report["value"] == report["image_fit"]["value"]
    assert report["lights"][0]["value"] > 2 * report["value"]
    assert any("α·cos³θd" in w for w in report["warnings"])
    forced = convert_in_scene(scene, "phong", 100.0, "blinn-phong", light=0)
    assert forced["value"] == pytest.approx(report["lights"][0]["value"])  # as asked, warned
    assert any("α·cos³θd" in w for w in forced["warnings"])


# --------------------------------------------------------------------------- lobes and mappings


@pytest.mark.parametrize("ndf", [beckmann_ndf, ggx_ndf])
@pytest.mark.parametrize("alpha", [0.1, 0.4, 0.9])
def test_ndfs_are_normalised_and_peak_at_one_over_pi_alpha2(ndf, alpha):
    """∫ D(θ) cos θ dω = 2π ∫₀^{π/2} D cos θ sin θ dθ = 1 (midpoint rule, 200k nodes)."""
    k = 200_000
    theta = (np.arange(k) + 0.5) * (math.pi / 2) / k
    d = np.asarray(ndf(jnp.asarray(np.cos(theta)), alpha))
    integral = 2 * math.pi * float(np.sum(d * np.cos(theta) * np.sin(theta))) * (math.pi / 2) / k
    assert integral == pytest.approx(1.0, rel=2e-4)
    assert float(ndf(1.0, alpha)) == pytest.approx(1.0 / (math.pi * alpha ** 2), rel=1e-12)


@pytest.mark.parametrize("ndf", [beckmann_ndf, ggx_ndf])
def test_ndf_values_and_gradients_finite(ndf):
    c, a = np.meshgrid([0.0, 1e-5, 1e-4, 1.01e-4, 0.3, 1.0], [1e-3, 0.2, 1.0, 3.0])
    # jitted, as inside a fit (op by op this compiled some 60 small programs)
    value = jax.jit(ndf)
    grad = jax.jit(jax.vmap(jax.grad(lambda c, a: ndf(c, a), argnums=(0, 1))))
    for dtype in (jnp.float32, jnp.float64):
        cs, als = jnp.asarray(c.ravel(), dtype), jnp.asarray(a.ravel(), dtype)
        assert np.all(np.isfinite(np.asarray(value(cs, als))))
        assert all(np.all(np.isfinite(np.asarray(g))) for g in grad(cs, als))


def test_roughness_mapping_and_normalisation_closed_forms():
    assert roughness_from_blinn_exponent(0.0) == pytest.approx(1.0)
    assert roughness_from_blinn_exponent(98.0) == pytest.approx(math.sqrt(0.02))
    assert blinn_exponent_from_roughness(math.sqrt(0.02)) == pytest.approx(98.0)
    # Beckmann's second-order expansion: D ∝ exp(−θ²/α²), (cos θ)^n ≈ exp(−nθ²/2) for large n
    n = 1e6
    assert 1 / roughness_from_blinn_exponent(n) ** 2 == pytest.approx(n / 2, rel=1e-5)
    assert normalised_blinn_phong_factor(0.0) == pytest.approx(1 / math.pi)
    v, s = convert_parameter(40.0, "blinn-phong", "normalised-blinn-phong")
    assert v == 40.0 and s == pytest.approx(8 * math.pi / 48)
    for bad in (0.0, -0.1, 1.5, float("nan")):
        with pytest.raises(ValueError):
            blinn_exponent_from_roughness(bad)


@pytest.mark.parametrize("a", CONVERT_MODELS)
@pytest.mark.parametrize("b", CONVERT_MODELS)
def test_round_trips_between_every_pair(a, b):
    value = 0.3 if a in ("beckmann", "ggx") else 37.0
    there, s1 = convert_parameter(value, a, b, 30.0)
    back, s2 = convert_parameter(there, b, a, 30.0)
    assert back == pytest.approx(value, rel=1e-12)
    # least squares is no involution: Phong <-> Blinn scales ks by s(θd) both ways
    s = least_squares_ks_scale(30.0) if "phong" in (a, b) and a != b else 1.0
    assert s1 * s2 == pytest.approx(s * s, rel=1e-12)


def test_phong_blinn_beckmann_chain_is_composition():
    beta, s1 = convert_parameter(25.0, "phong", "blinn-phong", 22.5)
    r, s2 = convert_parameter(beta, "blinn-phong", "beckmann", 22.5)
    r_direct, s_direct = convert_parameter(25.0, "phong", "beckmann", 22.5)
    assert r_direct == pytest.approx(r) and s_direct == pytest.approx(s1 * s2)
    assert r == pytest.approx(math.sqrt(2 / (beta + 2)))


@pytest.fixture(scope="module")
def ortho_sphere():
    t = math.radians(0.0)
    return scene_from_dict(_scene_dict(
        [_directional(math.degrees(t))], size=160, model="blinn-phong",
        camera={"eye": [0, 0, 10], "projection": "orthographic", "ortho_height": 2.08}))


def test_beckmann_mapping_matches_least_squares_at_n_100(ortho_sphere):
    """experiments/convert_accuracy.py: α = √(2/(n+2)) is within 0.1 % of the fitted
    Beckmann roughness at n = 100 (θd = 0); the scale is then ≈ πα²."""
    alpha = roughness_from_blinn_exponent(100.0)
    fit = image_fit(ortho_sphere, "blinn-phong", 100.0, "beckmann", alpha)
    assert not fit.at_bound
    assert fit.value == pytest.approx(alpha, rel=0.01)
    assert fit.scale == pytest.approx(math.pi * alpha ** 2, rel=0.03)
    # normalised Blinn-Phong is the same lobe: exact n and scale 8π/(n+8)
    nb = image_fit(ortho_sphere, "blinn-phong", 100.0, "normalised-blinn-phong", 80.0)
    assert nb.value == pytest.approx(100.0, rel=1e-5)
    assert nb.scale == pytest.approx(8 * math.pi / 108, rel=1e-5)
    assert nb.residual < 1e-6


def test_fit_parameter_finds_a_known_minimum_and_reports_the_bound():
    f = fit_parameter(lambda p: ((math.log(p) - math.log(7.0)) ** 2, 2.0), 1.0, 100.0)
    assert f.value == pytest.approx(7.0, rel=1e-6) and f.scale == 2.0 and not f.at_bound
    edge = fit_parameter(lambda p: (p, 1.0), 1.0, 100.0)
    assert edge.at_bound and edge.value == pytest.approx(1.0)


# --------------------------------------------------------------------------- CLI


def _write(tmp_path, d, name="scene.json"):
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


def _bad(args, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("phongfit: error: convert")
    return err


def test_cli_source_model_from_scene_and_mtl(tmp_path, capsys):
    """A Blinn-Phong scene of shininess 51.2 is converted *to* Phong (12.3 at θd = 0 …),
    not treated as Phong and turned into 183.5; the MTL written says its model and keeps Ke."""
    d = _scene_dict([_directional(0.0)], size=96, model="blinn-phong", shininess=51.2)
    scene = _write(tmp_path, d)
    out = tmp_path / "out.mtl"
    assert main(["convert", "--scene", str(scene), "-o", str(out), "--quiet"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["from"] == "blinn-phong" and r["to"] == "phong"
    assert r["theta_d_deg"] < 5.0  # headlight-like: the light along the camera axis
    assert r["shininess_out"] == pytest.approx(
        convert_parameter(51.2, "blinn-phong", "phong", r["theta_d_deg"])[0])
    assert r["shininess_out"] < 20.0
    m = read_mtl(out)
    assert m["emission"] == pytest.approx([0.05, 0.0, 0.0])
    assert m["shininess"] == pytest.approx(r["shininess_out"])
    np.testing.assert_allclose(m["specular"][:3], np.array([0.8, 0.7, 0.6]) * r["ks_scale"])
    assert read_mtl_model(out) == "phong"
    # the MTL's model line is the source model now: Phong -> Blinn-Phong by default
    assert main(["convert", "--material", str(out), "--theta-d", str(r["theta_d_deg"])]) == 0
    back = json.loads(capsys.readouterr().out)
    assert back["from"] == "phong" and back["to"] == "blinn-phong"
    assert back["shininess_out"] == pytest.approx(51.2)
    # a table material is OpenGL's Blinn-Phong: gold 51.2 -> α = (51.2 − 2)/4 at θd = 0
    assert main(["convert", "--material", "gold"]) == 0
    gold = json.loads(capsys.readouterr().out)
    assert gold["from"] == "blinn-phong" and gold["shininess_out"] == pytest.approx(12.3)
    assert "headlight" in gold["theta_d_source"]
    assert any("θd = 0 assumed" in w for w in gold["warnings"])  # not silent
    err = _bad(["convert", "--scene", str(scene), "--from", "phong"], capsys)
    assert "says blinn-phong" in err


def test_cli_roughness_both_ways_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["convert", "--material", "gold", "--to", "ggx", "-o", str(out)]) == 0
    r = json.loads(capsys.readouterr().out)
    written = json.loads(out.read_text())
    assert written["model"] == "ggx"
    assert written["material"]["roughness"] == pytest.approx(math.sqrt(2 / 53.2))
    assert r["roughness_out"] == pytest.approx(math.sqrt(2 / 53.2))
    assert main(["convert", "--from", "ggx", "--roughness", str(r["roughness_out"]),
                 "--to", "blinn-phong"]) == 0
    assert json.loads(capsys.readouterr().out)["shininess_out"] == pytest.approx(51.2)
    mtl = tmp_path / "r.mtl"
    assert main(["convert", "--material", "gold", "--to", "beckmann", "-o", str(mtl)]) == 0
    capsys.readouterr()
    assert "Pr " in mtl.read_text() and read_mtl_model(mtl) == "beckmann"


def test_cli_bad_input_exit_2_nothing_written(tmp_path, capsys):
    out = tmp_path / "x.mtl"
    _bad(["convert", "--material", "gold", "--to", "cook-torrance", "-o", str(out)], capsys)
    _bad(["convert", "--material", "gold", "--from", "phong", "--theta-d", "nan",
          "-o", str(out)], capsys)
    _bad(["convert", "--material", "gold", "--theta-d", "90"], capsys)
    _bad(["convert", "--from", "beckmann", "--roughness", "1.5"], capsys)
    _bad(["convert", "--from", "beckmann", "--shininess", "10"], capsys)
    _bad(["convert", "--material", "gold", "--to", "blinn-phong"], capsys)
    _bad(["convert", "--from", "beckmann", "--roughness", "0.3", "-o", str(out)], capsys)
    assert list(tmp_path.iterdir()) == []


def test_cli_extreme_values_and_specular_free_scenes_exit_2(tmp_path, capsys):
    """Each exited 1 before: 1e308 overflowed to inf ("Out of range float values are not
    JSON compliant"), roughness 1e-300 divided by zero (2/α² with α² = 0), and a scene
    with no light, or no light with a specular colour, was TypeError ('NoneType' object
    is not iterable) in light_highlights."""
    _bad(["convert", "--from", "phong", "--shininess", "1e308"], capsys)
    _bad(["convert", "--from", "blinn-phong", "--to", "ggx", "--shininess", "1e13"], capsys)
    _bad(["convert", "--from", "ggx", "--roughness", "1e-300"], capsys)
    base = {"image": {"width": 16, "height": 16}, "camera": {"eye": [0, 0, 3]},
            "geometry": {"type": "sphere"}, "material": {"name": "gold"}}
    for lights in ([], [{"type": "directional", "direction": [-1, -1, -1],
                         "specular": [0, 0, 0]}]):
        scene = tmp_path / "s.json"
        scene.write_text(json.dumps({**base, "lights": lights}))
        err = _bad(["convert", "--scene", str(scene)], capsys)
        assert "no light has a specular colour" in err
        scene.unlink()
    # a scene whose shininess is 0 (a constant lobe): said so, not "fit_parameter: need
    # 0 < low < high"
    scene = tmp_path / "s.json"
    scene.write_text(json.dumps({**base, "material": {"name": "gold", "shininess": 0},
                                 "lights": [{"type": "directional",
                                             "direction": [-1, -1, -1]}]}))
    err = _bad(["convert", "--scene", str(scene)], capsys)
    assert "exponent 0" in err and "constant" in err and "fit_parameter" not in err
    scene.unlink()
    assert list(tmp_path.iterdir()) == []
    # the largest accepted values still convert
    assert main(["convert", "--from", "phong", "--shininess", "1e12", "--theta-d", "89"]) == 0
    assert main(["convert", "--from", "ggx", "--roughness", "1.5e-6"]) == 0


@pytest.mark.slow
def test_image_fit_agrees_with_phongfits_own_fitter(w1_like):
    """phongfit.fit (float64, ks RGB and shininess free, Blinn-Phong) on the W1-like scene's
    specular-only Phong render recovers the image fit's β (another solver; ~15 s)."""
    from experiments.convert_accuracy import fitter_beta

    fit = image_fit(w1_like, "phong", 100.0, "blinn-phong", 280.0)
    assert fitter_beta(w1_like, 100.0, 280.0) == pytest.approx(fit.value, rel=1e-5)

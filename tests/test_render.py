"""Rendering tests: parity with an independent NumPy reference, hand-computed pixels,
limits of the lighting equation, finite-difference gradients and degenerate cases.

The reference is ``phongfit/benchmark/numpy_reference.py`` (written from DESIGN.md, not from
``phongfit/shading.py``).  Images are small and compiled shaders are shared between
tests where possible: the file takes about 50 s of CPU, most of it XLA compiling.
"""

from __future__ import annotations

import copy
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import phongfit  # noqa: F401  (enables float64)
from phongfit.benchmark.numpy_reference import (
    reference_gbuffer,
    reference_render,
    reference_shade,
)
from phongfit.metrics import relative_error
from phongfit.render import as_dtype, make_shader, render
from phongfit.scene import scene_from_dict

# ----------------------------------------------------------------------------- helpers


def pf_image(d: dict, dtype: str = "float64") -> np.ndarray:
    """phongfit's image of a scene-file object as NumPy."""
    return np.asarray(render(scene_from_dict(d), dtype))


def _compile(fn, *args):
    """jit-compile ``fn`` for ``args`` at XLA's lowest backend optimisation level: these
    tests need correct values, not speed, and gradient programs otherwise take several
    seconds each to compile."""
    return jax.jit(fn).lower(*args).compile({"xla_backend_optimization_level": 0})


def covered(image: np.ndarray, background_alpha: float = 0.0) -> np.ndarray:
    """Coverage from the alpha channel (scenes here give covered pixels alpha != bg alpha)."""
    return image[..., 3] != background_alpha


def ortho_unit_sphere(lights: list, material: dict, size: int = 9, **extra) -> dict:
    """An odd-sized orthographic view of the unit sphere from (0, 0, 5): the centre pixel's
    ray is the z axis, so there P = N = V = (0, 0, 1)."""
    d = {
        "image": {"width": size, "height": size},
        "camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "up": [0, 1, 0],
                   "projection": "orthographic", "ortho_height": 2.5},
        "geometry": {"type": "sphere", "center": [0, 0, 0], "radius": 1},
        "global_ambient": [0, 0, 0],
        "lights": lights,
        "material": material,
    }
    d.update(extra)
    return d


def _random_colour(rng: np.random.Generator, low: float = 0.1, high: float = 1.0) -> list:
    return [float(x) for x in rng.uniform(low, high, 3)]


def _random_lights(rng: np.random.Generator, kinds: tuple[str, ...], center: np.ndarray,
                   eye: np.ndarray) -> list[dict]:
    """Lights of the given kinds placed on the camera's side of the sphere."""
    towards_eye = (eye - center) / np.linalg.norm(eye - center)
    lights = []
    for kind in kinds:
        offset = towards_eye * rng.uniform(1.5, 3.0) + rng.uniform(-2.0, 2.0, 3)
        position = center + offset
        light = {"type": kind, "ambient": _random_colour(rng, 0.0, 0.2),
                 "diffuse": _random_colour(rng), "specular": _random_colour(rng)}
        if kind == "directional":
            light["direction"] = [float(x) for x in -offset]
        elif kind == "point":
            light["position"] = [float(x) for x in position]
            light["attenuation"] = [float(rng.uniform(0.5, 1.0)), float(rng.uniform(0, 0.2)),
                                    float(rng.uniform(0, 0.1))]
        elif kind == "spot":
            light["position"] = [float(x) for x in position]
            aim = center + rng.uniform(-0.4, 0.4, 3) - position
            light["direction"] = [float(x) for x in aim]
            light["cutoff_deg"] = float(rng.uniform(12, 35))
            light["exponent"] = float(rng.uniform(0, 20))
            light["attenuation"] = [1.0, float(rng.uniform(0, 0.2)), float(rng.uniform(0, 0.05))]
        elif kind == "tube":
            half = rng.uniform(-1.5, 1.5, 3)
            light["start"] = [float(x) for x in position - half]
            light["end"] = [float(x) for x in position + half]
            light["samples"] = int(rng.integers(1, 12))
            light["attenuation"] = [1.0, float(rng.uniform(0, 0.2)), float(rng.uniform(0, 0.05))]
        lights.append(light)
    return lights


def random_scene(seed: int, kinds: tuple[str, ...], *, projection: str, model: str,
                 local_viewer: bool, clamp: bool) -> dict:
    """A random-ish sphere scene (positions, colours, material not from the table)."""
    rng = np.random.default_rng(seed)
    center = rng.uniform(-0.3, 0.3, 3)
    radius = float(rng.uniform(0.7, 1.2))
    eye = center + np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(3.5, 5)])
    camera = {"eye": [float(x) for x in eye],
              "target": [float(x) for x in center + rng.uniform(-0.2, 0.2, 3)],
              "up": [float(rng.uniform(-0.3, 0.3)), 1.0, 0.0], "projection": projection,
              "fov_y_deg": float(rng.uniform(25, 45)), "ortho_height": float(rng.uniform(2.2, 3))}
    material = {"ambient": _random_colour(rng, 0.0, 0.4) + [float(rng.uniform(0.5, 1))],
                "diffuse": _random_colour(rng, 0.1, 0.9) + [float(rng.uniform(0.3, 1))],
                "specular": _random_colour(rng, 0.1, 0.9) + [float(rng.uniform(0.5, 1))],
                "shininess": float(rng.uniform(2, 80)),
                "emission": _random_colour(rng, 0.0, 0.1)}
    return {
        "image": {"width": 37, "height": 29, "background": [0.05, 0.1, 0.15, 0.0]},
        "camera": camera,
        "geometry": {"type": "sphere", "center": [float(x) for x in center], "radius": radius},
        "model": model, "local_viewer": local_viewer, "clamp": clamp,
        "global_ambient": _random_colour(rng, 0.0, 0.3),
        "lights": _random_lights(rng, kinds, center, eye),
        "material": material,
    }


ALL = ("directional", "point", "spot", "tube")
PARITY_CASES = [
    # (seed, light kinds, projection, model, local_viewer, clamp)
    (1, (), "perspective", "blinn-phong", True, False),
    (2, ("directional",), "perspective", "blinn-phong", True, False),
    (3, ("point",), "orthographic", "phong", True, False),
    (4, ("spot",), "perspective", "phong", False, False),
    (5, ("tube",), "orthographic", "blinn-phong", False, True),
    (6, ALL, "perspective", "blinn-phong", True, False),
    (7, ALL, "orthographic", "phong", False, True),
    (8, ALL, "perspective", "phong", True, True),
    (9, ALL, "orthographic", "blinn-phong", True, False),
]


FLOAT32_SEEDS = (6, 7)


# ----------------------------------------------------------------------------- parity


@pytest.mark.parametrize("case", PARITY_CASES, ids=lambda c: f"seed{c[0]}-{'+'.join(c[1]) or 'ga'}"
                         f"-{c[2][:5]}-{c[3]}-{'local' if c[4] else 'far'}"
                         f"{'-clamp' if c[5] else ''}")
def test_pixel_parity_with_numpy_reference(case):
    """phongfit (float64; float32 in two cases) agrees with the NumPy reference on every pixel.

    Max |error| seen on covered pixels: float64 1.3e-13 (tolerance 1e-9), float32 1.4e-6
    relative to max(1, |value|) (tolerance 1e-3); the masks agree exactly on these scenes.
    """
    seed, kinds, projection, model, local_viewer, clamp = case
    d = random_scene(seed, kinds, projection=projection, model=model,
                     local_viewer=local_viewer, clamp=clamp)
    ref = reference_render(d)
    ref_mask = reference_gbuffer(d)["mask"]
    pf64 = pf_image(d, "float64")
    pf_mask = covered(pf64)
    assert ref_mask.sum() > 50, "the sphere should cover a good part of the image"
    assert np.sum(ref_mask != pf_mask) <= 3, "coverage differs beyond silhouette pixels"
    both = ref_mask & pf_mask
    err64 = np.abs(pf64 - ref)[both].max()
    assert err64 <= 1e-9, err64
    np.testing.assert_array_equal(pf64[~ref_mask & ~pf_mask], ref[~ref_mask & ~pf_mask])
    message = f"parity seed {seed}: float64 {err64:.2e}"
    if seed in FLOAT32_SEEDS:  # float32 costs a compile per case; two cases suffice
        pf32 = pf_image(d, "float32").astype(float)
        err32 = (np.abs(pf32 - ref) / np.maximum(1.0, np.abs(ref)))[both].max()
        assert err32 <= 1e-3, err32
        message += f", float32 (relative) {err32:.2e}"
    print(message)


def test_float64_render_has_float64_precision_with_the_process_flag_off():
    """render(dtype="float64") turns JAX's 64-bit types on for its own call only: in a
    process with them off (every user's, unlike this suite's) its image still agrees
    with the NumPy reference to 1e-9, not float32's 1e-6.  render once lost that scope
    (a decorator left on a helper inserted above it) and gave float32 values typed
    float64, and a float64 fit of them stopped at 2e-8 relative error."""
    seed, kinds, projection, model, local_viewer, clamp = PARITY_CASES[0]
    d = random_scene(seed, kinds, projection=projection, model=model,
                     local_viewer=local_viewer, clamp=clamp)
    ref = reference_render(d)
    with jax.enable_x64(False):
        img = pf_image(d, "float64")
    both = reference_gbuffer(d)["mask"] & covered(img)
    assert img.dtype == np.float64 and both.sum() > 50
    assert np.abs(img - ref)[both].max() <= 1e-9


def test_reference_camera_matches_gbuffer_positions():
    """The reference's own rays (gluLookAt/gluPerspective inverse) hit the same points."""
    d = random_scene(11, ("point",), projection="perspective", model="blinn-phong",
                     local_viewer=True, clamp=False)
    shader = make_shader(scene_from_dict(d), "float64")
    gb = reference_gbuffer(d)
    assert shader.gbuffer.num_samples == gb["P"].shape[0]
    np.testing.assert_allclose(shader.gbuffer.position, gb["P"], atol=1e-12)
    np.testing.assert_allclose(shader.gbuffer.normal, gb["N"], atol=1e-12)
    np.testing.assert_allclose(shader.gbuffer.view, gb["V"], atol=1e-12)


def test_reference_shade_matches_shader_on_w1_like_samples():
    """``reference_shade`` (the benchmark's baseline) equals the shader on its G-buffer,
    here with a table material by name (translucent alpha) and an overridden field."""
    d = random_scene(12, ALL, projection="perspective", model="blinn-phong",
                     local_viewer=True, clamp=False)
    d["material"] = {"name": "stenseth/pearl", "shininess": 20.0}
    shader = make_shader(scene_from_dict(d), "float64")
    gb = shader.gbuffer
    ours = np.asarray(shader(as_dtype(scene_from_dict(d).material, "float64"))).T
    ref = reference_shade(gb.position, gb.normal, gb.view, d)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)


def test_phong_small_shininess_parity():
    """For 0 < n << 1, max(R·V, 0)^n is 0 where R·V ≤ 0 (the contract), not ≈ 1."""
    d = ortho_unit_sphere(
        [{"type": "directional", "direction": [-1, 0, -0.3], "diffuse": [0, 0, 0]}],
        {"ambient": [0, 0, 0], "diffuse": [0.5, 0.5, 0.5], "specular": [0.7, 0.7, 0.7],
         "shininess": 0.01}, size=33, model="phong")
    ref = reference_render(d)
    ours = pf_image(d)
    mask = covered(ref) & covered(ours)
    assert np.abs(ours - ref)[mask].max() <= 1e-6


# ----------------------------------------------------------------------------- hand-computed
#
# One 9×9 orthographic view of the unit sphere holds every hand-test light; a pixel is
# computed with all other lights' colours set to zero (prune=False keeps their terms, which
# then add exact zeros), so one compiled shader serves every hand test.


HAND_MATERIAL = {"ambient": [0.1, 0.2, 0.3, 1.0], "diffuse": [0.5, 0.4, 0.3, 0.9],
                 "specular": [0.6, 0.7, 0.8, 1.0], "shininess": 10.0}
HAND_COLOURS = {"ambient": [0.2, 0.1, 0.05], "diffuse": [0.9, 0.8, 0.7],
                "specular": [1.0, 0.5, 0.25]}
KA = np.array([0.1, 0.2, 0.3])
KD = np.array([0.5, 0.4, 0.3])
KS = np.array([0.6, 0.7, 0.8])
LA, LD, LS = (np.array(HAND_COLOURS[k]) for k in ("ambient", "diffuse", "specular"))


def light(kind: str, **fields) -> dict:
    return {"type": kind, **HAND_COLOURS, **fields}


HAND_LIGHTS = {
    "directional": light("directional", direction=[-1, 0, -1]),
    "point": light("point", position=[3, 0, 5], attenuation=[0.5, 0.1, 0.02]),
    "spot": light("spot", position=[0, 4, 4], direction=[0, -1, -1], exponent=8.0,
                  attenuation=[1, 0, 0.04], cutoff_deg=20),
    "narrow spot": light("spot", position=[0, 4, 4], direction=[0, -1, -1], exponent=8.0,
                         attenuation=[1, 0, 0.04], cutoff_deg=5),
    "tube": light("tube", start=[-3, 0, 5], end=[3, 0, 5], samples=2, attenuation=[1, 0.1, 0]),
    "spot 90 behind, e=0": light("spot", position=[0, 0, 3], direction=[0, 0, 1],
                                 cutoff_deg=90, exponent=0.0),
    "spot 90 behind, e=2": light("spot", position=[0, 0, 3], direction=[0, 0, 1],
                                 cutoff_deg=90, exponent=2.0),
}
CENTRE = 4 * 9 + 4  # flat index of the centre pixel of the 9×9 view


@functools.cache
def _hand_shader(model: str):
    scene = scene_from_dict(ortho_unit_sphere(list(HAND_LIGHTS.values()), HAND_MATERIAL,
                                              model=model))
    shader = make_shader(scene, "float64", prune=False)
    gb = shader.gbuffer
    (k,) = np.nonzero(gb.pixel_index == CENTRE)[0]
    np.testing.assert_allclose(gb.position[k], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(gb.normal[k], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(gb.view[k], [0, 0, 1], atol=1e-15)
    return scene, shader, k


def hand_values(only: str | None, model: str = "blinn-phong", global_ambient=(0, 0, 0),
                material: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(centre RGBA, all samples' RGBA (n, 4)) with only light ``only`` switched on."""
    scene, shader, k = _hand_shader(model)
    lights = as_dtype(scene.lights, "float64")
    names = list(HAND_LIGHTS)
    off = [i for i, name in enumerate(names) if name != only]
    zero = jnp.zeros(3, jnp.float64)
    lights = eqx.tree_at(
        lambda ls: [getattr(ls[i], c) for i in off for c in ("ambient", "diffuse", "specular")],
        lights, [zero] * (3 * len(off)))
    mat = scene.material if material is None else \
        scene_from_dict(ortho_unit_sphere([], material)).material
    values = np.asarray(shader(as_dtype(mat, "float64"), lights,
                               jnp.asarray(global_ambient, jnp.float64))).T
    return values[k], values


def test_hand_pixel_global_ambient_and_emission():
    """rgb = ke + ka ⊙ A_global = (0.05 + 0.1·0.2, 0 + 0.2·0.3, 0.1 + 0.3·0.4); alpha = 0.9."""
    px, _ = hand_values(None, global_ambient=(0.2, 0.3, 0.4),
                        material=dict(HAND_MATERIAL, emission=[0.05, 0.0, 0.1]))
    np.testing.assert_allclose(px, [0.07, 0.06, 0.22, 0.9], atol=1e-12)


@pytest.mark.parametrize("model", ["blinn-phong", "phong"])
def test_hand_pixel_directional(model):
    """direction (−1, 0, −1): L = (1, 0, 1)/√2, N·L = 0.70711, att = spot = 1.

    Blinn-Phong: H = (0.70711, 0, 1.70711)/1.84776, N·H = cos 22.5° = 0.92388, s = N·H^10.
    Phong: R = 2(N·L)N − L = (−0.70711, 0, 0.70711), R·V = 0.70711, s = 0.70711^10 = 1/32.
    """
    px, _ = hand_values("directional", model)
    n_dot_l = 1 / math.sqrt(2)  # 0.7071067811865476
    if model == "blinn-phong":
        n_dot_h = (1 + 1 / math.sqrt(2)) / math.sqrt(2 + math.sqrt(2))  # 0.9238795325112867
        assert n_dot_h == pytest.approx(math.cos(math.radians(22.5)), abs=1e-15)
        s = n_dot_h**10  # 0.45292...
    else:
        s = 1 / 32  # (1/√2)^10
    expected = KA * LA + n_dot_l * KD * LD + s * KS * LS
    np.testing.assert_allclose(px[:3], expected, atol=1e-12)
    assert px[3] == pytest.approx(0.9)


def test_hand_pixel_point():
    """position (3, 0, 5), attenuation (0.5, 0.1, 0.02): d = 5, att = 1/(0.5 + 0.5 + 0.5) = 2/3;
    L = (0.6, 0, 0.8), N·L = 0.8; H ∝ (0.6, 0, 1.8), N·H = 3/√10 = 0.948683, s = 0.59049."""
    px, _ = hand_values("point")
    att = 1 / 1.5
    n_dot_l = 0.8
    s = 3**10 / 10**5  # (3/√10)^10 = 59049/100000
    expected = att * (KA * LA + n_dot_l * KD * LD + s * KS * LS)
    np.testing.assert_allclose(px[:3], expected, atol=1e-12)


def test_hand_pixel_spot_inside_and_outside_cone():
    """position (0, 4, 4), direction (0, −1, −1)/√2, attenuation (1, 0, 0.04), exponent 8:
    d = 5, att = 1/(1 + 0.04·25) = 0.5; L = (0, 0.8, 0.6), −L·D = 1.4/√2 = 0.989949;
    cutoff 20° (cos = 0.939693): inside, spot = 0.989949^8 = 0.922368; N·L = 0.6;
    H ∝ (0, 0.8, 1.6), N·H = 2/√5, s = (2/√5)^10 = 1024/3125 = 0.32768.
    With cutoff 5° (cos = 0.996195) the pixel is outside the cone: black."""
    px, _ = hand_values("spot")
    att = 0.5
    spot_factor = (1.4 / math.sqrt(2)) ** 8
    assert spot_factor == pytest.approx(0.922368, abs=1e-6)
    expected = att * spot_factor * (KA * LA + 0.6 * KD * LD + (1024 / 3125) * KS * LS)
    np.testing.assert_allclose(px[:3], expected, atol=1e-12)

    px, samples = hand_values("narrow spot")
    np.testing.assert_array_equal(px[:3], 0.0)
    assert samples[:, :3].max() > 0.1, "the narrow cone still lights the samples on its axis"


def test_hand_pixel_tube_two_nodes():
    """start (−3, 0, 5), end (3, 0, 5), samples 2, attenuation (1, 0.1, 0): midpoint nodes at
    (∓1.5, 0, 5), each with half the colours.  For both: delta = (∓1.5, 0, 4),
    d = √18.25 = 4.272002, att = 1/(1 + 0.4272002) = 0.700673; L = (∓0.351123, 0, 0.936329),
    N·L = 0.936329; H ∝ (∓0.351123, 0, 1.936329), N·H = 1.936329/1.967907 = 0.983954."""
    px, _ = hand_values("tube")
    d = math.sqrt(1.5**2 + 4**2)
    att = 1 / (1 + 0.1 * d)
    n_dot_l = 4 / d
    n_dot_h = (1 + n_dot_l) / math.sqrt((1.5 / d) ** 2 + (1 + n_dot_l) ** 2)
    assert (d, att, n_dot_h) == pytest.approx((4.272002, 0.700673, 0.983954), abs=1e-6)
    one_node = att * (KA * LA + n_dot_l * KD * LD + n_dot_h**10 * KS * LS)
    expected = 0.5 * one_node + 0.5 * one_node
    np.testing.assert_allclose(px[:3], expected, atol=1e-12)


def test_hand_pixel_spot_90_half_space_behind():
    """A 90° spot at (0, 0, 3) pointing +z, away from P = (0, 0, 1): −L·D = −1, c = 0;
    DESIGN.md: c ≥ cos 90° = 0 holds, so spot = 0^0 = 1 with exponent 0."""
    px, _ = hand_values("spot 90 behind, e=0")
    expected = KA * LA + 1.0 * KD * LD + 1.0 * KS * LS  # L = V = N = H: N·L = N·H = 1
    np.testing.assert_allclose(px[:3], expected, atol=1e-12)


def test_spot_90_behind_with_positive_exponent_is_dark():
    """Behind a 90° spot with e > 0 the factor is 0^e = 0 (both readings agree)."""
    px, _ = hand_values("spot 90 behind, e=2")
    np.testing.assert_allclose(px[:3], 0.0, atol=1e-15)


# ----------------------------------------------------------------------------- limits


def _all_lights_scene(**extra) -> dict:
    """Parity case 6 (so its compiled shader is reused), with changes."""
    d = random_scene(6, ALL, projection="perspective", model="blinn-phong", local_viewer=True,
                     clamp=False)
    d.update(extra)
    return d


def test_zero_specular_material_has_no_highlight():
    """ks = 0 gives the same image as zero specular light colours (and differs from ks > 0)."""
    d = _all_lights_scene()
    no_ks = copy.deepcopy(d)
    no_ks["material"]["specular"] = [0, 0, 0, 1]
    no_ls = copy.deepcopy(d)
    for x in no_ls["lights"]:
        x["specular"] = [0, 0, 0]
    a, b, full = pf_image(no_ks), pf_image(no_ls), pf_image(d)
    np.testing.assert_allclose(a, b, atol=1e-14)
    assert np.abs(full - a).max() > 0.05


@pytest.mark.parametrize("exponent", [0.0, 3.7, 1000.0])
def test_spot_180_equals_point(exponent):
    """A spot with cutoff 180 is a point light whatever its exponent and direction."""
    base = _all_lights_scene(lights=[])
    point = {"type": "point", "position": [1.5, 1.0, 3.0], "attenuation": [1, 0.1, 0.05],
             **HAND_COLOURS}
    spot = dict(point, type="spot", direction=[0.3, -1, 0.2], cutoff_deg=180,
                exponent=exponent)
    a = pf_image(dict(base, lights=[point]))
    b = pf_image(dict(base, lights=[spot]))
    np.testing.assert_allclose(a, b, atol=1e-15)
    assert a[..., :3].max() > 0.1


def test_spot_90_exponent_0_equals_point_in_front():
    """In front of a 90° spot with exponent 0 the factor is c^0 = 1 (a point light)."""
    base = ortho_unit_sphere([], HAND_MATERIAL, size=21)
    point = {"type": "point", "position": [0, 0, 3], **HAND_COLOURS}
    spot = dict(point, type="spot", direction=[0, 0, -1], cutoff_deg=90, exponent=0.0)
    a, b = pf_image(dict(base, lights=[point])), pf_image(dict(base, lights=[spot]))
    # Every visible point has z <= 1 < 3, so it lies in front of the spot (−L·D = L_z > 0).
    np.testing.assert_allclose(a, b, atol=1e-15)
    assert a[..., :3].max() > 0.1


def test_tube_with_one_sample_is_a_point_at_its_midpoint():
    base = _all_lights_scene(lights=[])
    tube = {"type": "tube", "start": [-1.0, 2.0, 2.0], "end": [2.0, 1.0, 3.0], "samples": 1,
            "attenuation": [1, 0.1, 0.05], **HAND_COLOURS}
    point = {"type": "point", "position": [0.5, 1.5, 2.5], "attenuation": [1, 0.1, 0.05],
             **HAND_COLOURS}
    a, b = pf_image(dict(base, lights=[tube])), pf_image(dict(base, lights=[point]))
    np.testing.assert_allclose(a, b, atol=1e-14)
    assert a[..., :3].max() > 0.1


def _tube_scene(samples: int) -> dict:
    return {"image": {"width": 32, "height": 32},
            "camera": {"eye": [0, 0, 4], "fov_y_deg": 40},
            "geometry": {"type": "sphere"}, "global_ambient": [0, 0, 0],
            "material": {"ambient": [0.2, 0.2, 0.2], "diffuse": [0.6, 0.5, 0.4],
                         "specular": [0.5, 0.5, 0.5], "shininess": 20},
            "lights": [{"type": "tube", "start": [-2, 1.5, 1.5], "end": [2, 1.5, 1.0],
                        "samples": samples, "attenuation": [1, 0.2, 0.1],
                        "ambient": [0.3, 0.3, 0.3], "diffuse": [1, 1, 1],
                        "specular": [1, 1, 1]}]}


def test_tube_quadrature_converges_like_n_minus_2():
    """Max |shade(N) − shade(4096)| over the sphere's pixels (float64, midpoint rule):

    ======= ==========
    samples max error
    ======= ==========
    1       3.96e-01
    2       7.78e-02
    4       1.50e-02
    8       9.66e-04
    16      2.42e-04
    32      6.03e-05
    64      1.51e-05
    ======= ==========

    The log-log slope over N = 8…64 is −2.00 (the midpoint rule's O(N⁻²)).
    """
    def shade(samples: int) -> np.ndarray:
        scene = scene_from_dict(_tube_scene(samples))
        shader = make_shader(scene, "float64")
        material = as_dtype(scene.material, "float64")
        return np.asarray(_compile(lambda m: shader(m), material)(material))

    reference = shade(4096)
    counts = [1, 2, 4, 8, 16, 32, 64]
    errors = [float(np.abs(shade(n) - reference).max()) for n in counts]
    print("\nsamples  max error")
    for n, e in zip(counts, errors, strict=True):
        print(f"{n:7d}  {e:.3e}")
    assert all(b < a for a, b in zip(errors, errors[1:], strict=False)), errors
    slope = np.polyfit(np.log(counts[3:]), np.log(errors[3:]), 1)[0]
    print(f"slope (N = 8..64): {slope:.3f}")
    assert -2.5 <= slope <= -1.5, slope


def test_shininess_zero_gives_full_specular_where_lit():
    """n = 0: s = 0^0 = 1 wherever N·L > 0, so the specular term is ks ⊙ Ls there, 0 elsewhere."""
    d = ortho_unit_sphere([{"type": "directional", "direction": [-1, -0.5, 0.2],
                            "diffuse": [0, 0, 0], "specular": [0.9, 0.6, 0.3]}],
                          dict(HAND_MATERIAL, shininess=0.0), size=25)
    no_ks = copy.deepcopy(d)
    no_ks["material"]["specular"] = [0, 0, 0, 1]
    spec = pf_image(d)[..., :3] - pf_image(no_ks)[..., :3]
    gb = reference_gbuffer(d)
    n_dot_l = gb["N"] @ (np.array([1, 0.5, -0.2]) / np.linalg.norm([1, 0.5, -0.2]))
    lit = n_dot_l > 0
    assert 10 < lit.sum() < lit.size - 10, "both lit and unlit samples are needed"
    expected = np.where(lit[:, None], KS * np.array([0.9, 0.6, 0.3]), 0.0)
    np.testing.assert_allclose(spec[gb["mask"]], expected, atol=1e-14)


def test_emission_adds_a_constant():
    d = _all_lights_scene()
    glow = copy.deepcopy(d)
    glow["material"]["emission"] = [0.3, 0.2, 0.1]
    d["material"]["emission"] = [0, 0, 0]
    a, b = pf_image(d), pf_image(glow)
    mask = covered(a)
    np.testing.assert_allclose((b - a)[mask], np.tile([0.3, 0.2, 0.1, 0.0], (mask.sum(), 1)),
                               atol=1e-14)
    np.testing.assert_array_equal(a[~mask], b[~mask])


def test_alpha_is_diffuse_alpha_and_background_elsewhere():
    d = _all_lights_scene()
    d["material"]["diffuse"] = d["material"]["diffuse"][:3] + [0.37]
    d["image"]["background"] = [0.1, 0.2, 0.3, 0.4]
    image = pf_image(d)
    mask = reference_gbuffer(d)["mask"]
    assert 0 < mask.sum() < mask.size
    np.testing.assert_array_equal(image[mask][:, 3], 0.37)
    np.testing.assert_array_equal(image[~mask], np.tile([0.1, 0.2, 0.3, 0.4], ((~mask).sum(), 1)))


def test_clamp_keeps_covered_pixels_in_unit_range_and_not_background():
    d = _all_lights_scene()
    for x in d["lights"]:
        x["diffuse"] = [4.0, 3.0, 2.0]
    d["material"]["diffuse"] = [0.9, 0.9, 0.9, 1.5]
    d["image"]["background"] = [2.0, -0.5, 0.5, 1.0]
    raw = pf_image(d)
    clamped = pf_image(dict(d, clamp=True))
    mask = reference_gbuffer(d)["mask"]
    assert raw[mask].max() > 1.5, "the unclamped image must exceed 1 for the test to mean much"
    assert clamped[mask].min() >= 0.0 and clamped[mask].max() <= 1.0
    np.testing.assert_allclose(clamped[mask], np.clip(raw[mask], 0, 1), atol=1e-15)
    np.testing.assert_array_equal(clamped[~mask][:, :], np.tile([2.0, -0.5, 0.5, 1.0],
                                                                ((~mask).sum(), 1)))


# ----------------------------------------------------------------------------- gradients


def _leaf_names(tree) -> list[str]:
    """One name per scalar of ``ravel_pytree(tree)`` (e.g. ``[1][2].exponent``)."""
    names = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        base = jax.tree_util.keystr(path)
        size = int(np.size(leaf))
        names += [base] if np.ndim(leaf) == 0 else [f"{base}[{i}]" for i in range(size)]
    return names


def _fd_check(scene_dict: dict, seed: int = 0) -> tuple[float, list[str]]:
    """Central differences vs jax.grad of a weighted image sum w.r.t. every material, light
    and global-ambient scalar; returns (max relative error, parameter names).

    Step h = 1e-5·max(|x|, 1): with a loss of ~700 the rounding error of a difference is
    ~eps·700/h ≈ 1e-8 (relative ~1e-8 for the smallest gradients), the truncation error
    ~h² ≈ 1e-10; at h = 1e-6 rounding already reaches ~3e-7 for gradients of ~0.4.
    """
    scene = scene_from_dict(scene_dict)
    shader = make_shader(scene, "float64", prune=False)
    params = (as_dtype(scene.material, "float64"), as_dtype(scene.lights, "float64"),
              jnp.asarray(scene.global_ambient, jnp.float64))
    flat, unravel = ravel_pytree(params)
    weights = jnp.asarray(np.random.default_rng(seed).uniform(
        0.5, 1.5, (4, shader.gbuffer.num_samples)))

    def loss(x):
        material, lights, ga = unravel(x)
        return jnp.sum(weights * shader(material, lights, ga))

    value_fn = _compile(loss, flat)
    grad = np.asarray(_compile(jax.grad(loss), flat)(flat))
    x0 = np.asarray(flat)
    names = _leaf_names(params)
    assert len(names) == x0.size
    errors = []
    for i in range(x0.size):
        h = 1e-5 * max(abs(x0[i]), 1.0)
        up, down = x0.copy(), x0.copy()
        up[i] += h
        down[i] -= h
        fd = (float(value_fn(up)) - float(value_fn(down))) / (2 * h)
        errors.append(float(relative_error(fd, grad[i], floor=1e-3)))
        assert errors[-1] <= 1e-6, (names[i], fd, grad[i])
    nonzero = np.abs(grad) > 0
    # Only kd.alpha reaches the alpha channel; ka.alpha and ks.alpha have no effect at all.
    assert nonzero.sum() == x0.size - 2, [n for n, z in zip(names, nonzero, strict=True) if not z]
    return max(errors), names


FD_SCENE = {
    "image": {"width": 28, "height": 24},
    "camera": {"eye": [0.3, 0.4, 4.0], "target": [0, 0, 0], "fov_y_deg": 35},
    "geometry": {"type": "sphere", "center": [0.1, -0.1, 0], "radius": 1.0},
    "global_ambient": [0.15, 0.2, 0.25],
    "model": "blinn-phong",
    "lights": [
        {"type": "directional", "direction": [-1.0, -0.7, -1.2], "ambient": [0.05, 0.04, 0.03],
         "diffuse": [0.7, 0.6, 0.5], "specular": [0.8, 0.7, 0.9]},
        {"type": "point", "position": [-2.0, 1.0, 2.5], "attenuation": [0.9, 0.12, 0.03],
         "ambient": [0.02, 0.03, 0.04], "diffuse": [0.5, 0.6, 0.7], "specular": [0.6, 0.5, 0.4]},
        {"type": "spot", "position": [1.5, 2.5, 3.0], "direction": [-1.4, -2.6, -3.0],
         "cutoff_deg": 25.0, "exponent": 6.0, "attenuation": [1.0, 0.05, 0.02],
         "ambient": [0.03, 0.02, 0.01], "diffuse": [0.9, 0.8, 0.6], "specular": [0.7, 0.8, 0.9]},
        {"type": "tube", "start": [-1.5, 3.0, 1.0], "end": [1.0, 2.5, 2.0], "samples": 5,
         "attenuation": [1.0, 0.1, 0.04], "ambient": [0.04, 0.04, 0.04],
         "diffuse": [0.8, 0.8, 0.8], "specular": [0.9, 0.9, 0.9]},
    ],
    "material": {"ambient": [0.21, 0.17, 0.09, 0.8], "diffuse": [0.62, 0.48, 0.27, 0.7],
                 "specular": [0.55, 0.51, 0.38, 0.9], "shininess": 23.0,
                 "emission": [0.01, 0.02, 0.03]},
}


def test_finite_differences_every_parameter_sphere():
    """jax.grad matches central differences for all 83 scalars of a Blinn-Phong sphere scene
    with every light type: material (ka, kd, ks RGBA, shininess, emission), directional
    direction and colours, point position/attenuation/colours, spot position, direction,
    exponent, attenuation, colours, tube start/end/attenuation/colours, global ambient.

    Max relative error seen: 1.5e-8 (h = 1e-5 relative; tolerance 1e-6).
    """
    max_err, names = _fd_check(FD_SCENE)
    assert len(names) == 16 + 12 + 15 + 19 + 18 + 3
    print(f"FD sphere: {len(names)} parameters, max relative error {max_err:.2e}")


def test_finite_differences_teapot_phong():
    """The same check on the Utah teapot with the Phong model (a directional and a spot
    light, to keep the compile short)."""
    teapot = pytest.importorskip("phongfit.geometry.teapot",
                                 reason="phongfit.geometry.teapot is missing")
    if not hasattr(teapot, "tessellate_teapot"):
        pytest.skip("phongfit.geometry.teapot has no tessellate_teapot yet")
    d = dict(FD_SCENE, model="phong",
             geometry={"type": "teapot", "size": 1.0, "tessellation": 4},
             camera={"eye": [0.5, 1.5, 3.5], "target": [0, 0.1, 0], "fov_y_deg": 35},
             image={"width": 24, "height": 20},
             lights=[FD_SCENE["lights"][0], FD_SCENE["lights"][2]])
    max_err, names = _fd_check(d, seed=1)
    print(f"FD teapot (phong): {len(names)} parameters, max relative error {max_err:.2e}")


# ----------------------------------------------------------------------------- degenerate cases


DEGENERATE_LIGHTS = [
    # N·L = 0 exactly on the centre column (normals there have x = 0).
    {"type": "directional", "direction": [-1.0, 0.0, 0.0]},
    # At the centre pixel P = N = V = (0, 0, 1); light travelling +z: L = (0, 0, −1) = −V.
    {"type": "directional", "direction": [0.0, 0.0, 1.0]},
    # A light on the surface point (d → 0, clamped at 1e-6) with kc = 0.
    {"type": "point", "position": [0.0, 0.0, 1.0], "attenuation": [0.0, 0.0, 1.0],
     "ambient": [0.1, 0.1, 0.1]},
    # Cutoff 0: only the centre pixel is on the axis (c = 1 = cos 0).
    {"type": "spot", "position": [0, 0, 3], "direction": [0, 0, -1], "cutoff_deg": 0,
     "exponent": 0.0},
    # Cutoff 90 at the sphere centre, axis +x: half the samples are behind it (c = 0), and
    # at the centre pixel L = (0, 0, −1) = −V again.
    {"type": "spot", "position": [0, 0, 0], "direction": [1, 0, 0], "cutoff_deg": 90,
     "exponent": 0.0, "ambient": [0.1, 0.1, 0.1]},
]
SPOTS = (3, 4)
SHININESS = [0.0, 1e-3, 0.5, 1.0, 128.0, 1e4, 1e6]


@pytest.mark.parametrize(("dtype", "model"), [("float32", "blinn-phong"), ("float64", "phong")])
def test_values_and_gradients_finite_at_degenerate_points(dtype, model):
    """N·L = 0, L = −V, d → 0 with kc = 0, spot cutoffs 0 and 90 with exponents 0 and 1e4,
    shininess from 0 to 1e6: every value and every gradient (material, lights, ambient) is
    finite.  (Two dtype/model pairs: each costs a gradient compile of several seconds; the
    half vector's normalisation, the risky part at L = −V, is Blinn-Phong's, and float32
    is the dtype that could overflow.)"""
    d = ortho_unit_sphere(DEGENERATE_LIGHTS, {"ambient": [0.2, 0.2, 0.2], "diffuse": [0.6] * 3,
                                              "specular": [0.5] * 3}, size=9, model=model,
                          global_ambient=[0.1, 0.1, 0.1])
    scene = scene_from_dict(d)
    shader = make_shader(scene, dtype, prune=False)
    gb = shader.gbuffer
    assert np.any(gb.normal[:, 0] == 0.0), "some normals must be exactly ⟂ to L = +x"
    centre = np.nonzero(gb.pixel_index == 4 * 9 + 4)[0][0]
    np.testing.assert_array_equal(gb.position[centre], [0, 0, 1])  # lights exactly on P
    np.testing.assert_array_equal(gb.view[centre], [0, 0, 1])  # L = (0, 0, −1) = −V there

    def total(params):
        return jnp.sum(shader(*params))

    base = (as_dtype(scene.material, dtype), as_dtype(scene.lights, dtype),
            jnp.asarray(scene.global_ambient, dtype))
    # The sum of the image is finite iff every value is (no overflow at these magnitudes).
    fn = _compile(jax.value_and_grad(total), base)
    for n in SHININESS:
        for exponent in (0.0, 1e4):
            params = eqx.tree_at(
                lambda p: [p[0].shininess] + [p[1][i].exponent for i in SPOTS], base,
                [jnp.asarray(n, dtype)] + [jnp.asarray(exponent, dtype)] * len(SPOTS))
            value, grads = fn(params)
            assert np.isfinite(float(value)), (n, exponent, "values")
            flat = np.asarray(ravel_pytree(grads)[0])
            assert np.all(np.isfinite(flat)), (n, exponent, "gradients")


def test_pruned_shader_refuses_lights_it_cannot_show():
    """A shader compiled without a zero-coloured term says so instead of ignoring the
    light it is given; prune=False keeps the term (and then shows it)."""
    import equinox as eqx

    from phongfit.errors import InputError
    from phongfit.render import make_shader
    from phongfit.scene import default_scene

    scene = default_scene()
    lights = list(scene.lights)
    lit = [eqx.tree_at(lambda x: x.ambient, lights[0], np.array([0.1, 0.1, 0.1]))] + lights[1:]
    with pytest.raises(InputError, match="light 0's ambient colour is non-zero"):
        make_shader(scene)(scene.material, lit)
    with pytest.raises(InputError, match="compiled for 3 light"):
        make_shader(scene)(scene.material, lights[:1])
    full = make_shader(scene, "float64", prune=False)
    brighter = np.asarray(full(scene.material, lit)) - np.asarray(full(scene.material))
    ka = np.asarray(scene.material.ambient)[:3]
    np.testing.assert_allclose(brighter[:3], np.repeat(0.1 * ka[:, None], brighter.shape[1], 1),
                               rtol=1e-9)

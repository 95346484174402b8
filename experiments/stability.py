r"""Numerical stability at the extremes: finite values and gradients, float32 against
float64, and fits that start at degenerate materials.

The grid (:func:`grid_points`) is the product of

* **cases** (:func:`cases`): one scene each, built so that a degeneracy is hit *exactly*
  at known samples (orthographic views of odd size put the centre pixel on the axis, so
  there P = N = V = (0, 0, 1) on the unit sphere).  Every scene also has a generic
  ``KEY`` light so that its image has diffuse light and a highlight:

  - ``baseline`` — the key light alone;
  - N·L → 0 — a directional light with L = +x (N·L = 0 exactly on the centre column)
    and one with N·L = 1e-7 there;
  - grazing views — a sphere framed so that the rim pixels' centres lie at radius
    1 − 1e-12 (N·V ≈ 1.4e-6), and ``grazing_probe``: hand-made samples with N·V = 0,
    N·L = 0 and L = −V exactly (a G-buffer of six samples, no image);
  - ``highlight_probe`` — samples whose normals lie 0 … 3e-2 rad from the key light's
    half vector (the peak of b^n, where float32 loses accuracy at large n);
  - L = −V — a directional light travelling +z towards the (non-local) viewer, and a
    point light straight behind the sphere seen by a local (perspective) viewer;
  - a point light at the surface (d = 0 at the centre sample, attenuation kc = 0 with
    (kl, kq) = (1, 0), (0, 1), (1, 1)) and one 1e-7 off it (inside the d ≥ 1e-6 clamp);
  - spotlights with cutoff 0°, 90° and 180° and exponent 0, 128 and 1e4 (cutoff 0 and
    180: on the view axis, the centre sample exactly on the spot axis; 90: axis +x, so
    the centre column has c = 0 exactly and the left half lies behind the spot);
  - teapot cusps — ``glutSolidTeapot(1)`` seen from straight above (the lid's knob apex)
    and from below (the bottom centre): the collapsed patch rows, where the G-buffer
    uses the limit normal ±y; a light along the view axis makes L = V = N there.

* **materials** ``base`` (ka, kd, ks non-zero), ``ks0`` (ks = 0) and ``kd0`` (kd = 0);
* **shininess** 0, 1e-3, 0.5, 1, 128, 1e3, 1e4, 1e5, 1e6;
* **models** Blinn-Phong and Phong; **dtypes** float32 and float64.

Per point (:func:`evaluate`): the shaded samples and the gradient of a fixed random
weighting of them with respect to every leaf of (material, lights, global ambient) —
the material's colours and shininess, light directions, positions, attenuation, spot
exponents and colours — computed with ``jax.value_and_grad``; whether all are finite;
float32's error against float64 (values: max |Δ| and max |Δ| / max |value|; gradients:
the worst leaf's max |Δ| / max |∂|); and float64's deviation from the independent NumPy
reference ``experiments/numpy_reference.py`` (written from DESIGN.md).

Fits (:func:`run_fits`): on the ``fit`` cases (``baseline``, the point light on the
surface with kc = 0, kl = 1, the 90° spot with exponent 0 and the teapot's lid),
:func:`phongfit._fit.fit` with solvers
``varpro`` (the default) and ``lm``, free ``ka, kd, ks, shininess``, starting at the grid
point's material, on two targets rendered in float64: ``generic`` (the ``base`` material
with n = 20) and ``self`` (the start material itself).  Outcome (:func:`classify_fit`):

* ``recovered`` — converged, the image reproduced (RMS residual ≤ 1e-3 × the median
  target entry: the scenes with a light on the surface have one pixel 1e4–1e5 times the
  others, which would dominate an RMS) and
  every fitted parameter within 1e-3 (relative; absolute below 0.01) of the truth;
* ``reproduced`` — converged and the image reproduced, but a fitted parameter is off
  (the target hardly determines it, e.g. n = 1e-3 against n = 0, or float32 cannot
  resolve it next to a pixel 1e4 times brighter);
* ``stopped`` — not converged (``FitResult.converged`` false: a clear stop);
* ``false convergence`` — reported converged but the image is *not* reproduced;
* ``error`` / ``non-finite`` — an exception, or NaN/Inf in the result.

Usage::

    python experiments/stability.py [--quick] [--out DIR]

writes ``summary.csv`` (one row per factor level), ``summary.md``, ``points.csv`` (one
row per render point), ``fits.csv`` (one row per fit) and ``timing.txt`` to DIR (default
``experiments/results/stability``); only ``timing.txt`` and the ``time_s`` column of
``fits.csv`` vary between runs.  ``--quick`` runs 9 cases × 4 shininess values and 64
fits on the baseline scene (a smoke test).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

if __name__ == "__main__":  # as a script: the checkout's `experiments` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments._common import (  # noqa: E402
    add_output_options,
    bootstrap,
    output_folder,
    write_csv,
    write_text,
)

bootstrap(fast_compile=__name__ == "__main__")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.flatten_util import ravel_pytree  # noqa: E402

import phongfit  # noqa: E402,F401
from experiments.reports.stability import (  # noqa: E402
    Definitions,
    point_label,
    point_nonfinite,
    summary_markdown,
)
from phongfit.benchmark.numpy_reference import reference_shade  # noqa: E402
from phongfit.geometry.gbuffer import GBuffer  # noqa: E402
from phongfit.metrics import relative_error  # noqa: E402
from phongfit.progress import Progress  # noqa: E402
from phongfit.render import as_dtype, compute_gbuffer, render, scene_plan  # noqa: E402
from phongfit.scene import Material, Scene, material_from_dict, scene_from_dict  # noqa: E402
from phongfit.shading import shade  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COMMAND = "python experiments/stability.py"

SHININESS = (0.0, 1e-3, 0.5, 1.0, 128.0, 1e3, 1e4, 1e5, 1e6)
MATERIALS = ("base", "ks0", "kd0")
MODELS = ("blinn-phong", "phong")
DTYPES = ("float32", "float64")
SOLVERS = ("varpro", "lm")
TARGETS = ("generic", "self")
SPOT_CUTOFFS = (0.0, 90.0, 180.0)
SPOT_EXPONENTS = (0.0, 128.0, 1e4)
KC0_ATTENUATIONS = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 1.0))
GENERIC_SHININESS = 20.0  # the generic target's n
FREE = ("ka", "kd", "ks", "shininess")
RESIDUAL_TOL = 1e-3  # image reproduced: RMS residual ≤ this × the median target entry
PARAM_TOL = 1e-3  # parameter recovered: relative error (absolute below PARAM_FLOOR)
PARAM_FLOOR = 0.01
SIZE = 17  # sphere images (odd: the centre pixel's ray is the view axis)
TEAPOT_SIZE = (25, 17)
GRAD_SEED = 20240601

KEY = {"type": "directional", "direction": [-1.0, -1.0, -2.0], "ambient": [0.05, 0.05, 0.05],
       "diffuse": [0.8, 0.8, 0.8], "specular": [1.0, 1.0, 1.0]}
"""The generic key light of every scene (L = (1, 1, 2)/√6: a highlight upper right)."""

FACTORS = {
    "baseline": "baseline (key light only)",
    "n_dot_l": "N·L → 0",
    "grazing_view": "grazing view (N·V → 0)",
    "behind": "L = −V (light behind, facing the viewer)",
    "point_at_surface": "point light at the surface (d → 0, kc = 0)",
    "spot": "spotlight cutoff / exponent",
    "teapot_cusp": "teapot cusps (limit normals)",
    "highlight": "highlight peak samples (θ ≤ 3e-2 rad from H)",
}


# --------------------------------------------------------------------------- materials


def material_dict(label: str, shininess: float) -> dict:
    """The scene-file material of a grid label: ``base``, ``ks0`` (ks = 0), ``kd0`` (kd = 0)."""
    d = {"ambient": [0.2, 0.15, 0.1, 1.0], "diffuse": [0.6, 0.45, 0.3, 1.0],
         "specular": [0.5, 0.5, 0.45, 1.0], "shininess": float(shininess),
         "emission": [0.0, 0.0, 0.0]}
    if label == "ks0":
        d["specular"] = [0.0, 0.0, 0.0, 1.0]
    elif label == "kd0":
        d["diffuse"] = [0.0, 0.0, 0.0, 1.0]
    elif label != "base":
        raise ValueError(f"unknown material label {label!r}")
    return d


def material_of(label: str, shininess: float) -> Material:
    """The :class:`Material` of :func:`material_dict`."""
    return material_from_dict(material_dict(label, shininess))[0]


# --------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class Case:
    """One scene of the grid (see the module docstring).

    ``scene`` is a scene-file object without ``material`` and ``model``; ``probe``:
    "degenerate" or "highlight" to shade :func:`probe_gbuffer` samples instead of the
    scene's G-buffer; ``fit``: also run fits.
    """

    name: str
    factor: str
    scene: dict = field(compare=False)
    note: str = ""
    probe: str = ""
    fit: bool = False
    reference_note: str = ""  # why the NumPy reference is expected to differ, if it does


def sphere_scene(lights: Sequence[dict], size: int = SIZE, ortho_height: float = 2.25,
                 key: bool = True, **extra) -> dict:
    """An orthographic view of the unit sphere from +z (non-local viewer, V = +z)."""
    d = {"image": {"width": size, "height": size},
         "camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "up": [0, 1, 0],
                    "projection": "orthographic", "ortho_height": ortho_height},
         "geometry": {"type": "sphere", "center": [0, 0, 0], "radius": 1},
         "local_viewer": False, "global_ambient": [0.2, 0.2, 0.2],
         "lights": ([KEY] if key else []) + [dict(x) for x in lights]}
    d.update(extra)
    return d


def grazing_height(size: int = SIZE, gap: float = 1e-12) -> float:
    """``ortho_height`` that puts the outermost pixel centres of an odd ``size`` at
    radius 1 − ``gap`` on the centre row and column (N·V ≈ √(2·gap) there)."""
    return 2.0 * (1.0 - gap) * size / (size - 1)


def teapot_scene(side: str, lights: Sequence[dict], key: bool = True) -> dict:
    """``glutSolidTeapot(1)`` seen straight from above (``side="lid"``: the knob apex on
    the centre pixel) or below (``"bottom"``: the bottom centre), orthographic."""
    w, h = TEAPOT_SIZE
    sign = 1.0 if side == "lid" else -1.0
    return {"image": {"width": w, "height": h},
            "camera": {"eye": [0, 5 * sign, 0], "target": [0, 0, 0], "up": [0, 0, -sign],
                       "projection": "orthographic", "ortho_height": 2.4},
            "geometry": {"type": "teapot", "size": 1.0, "tessellation": 6},
            "local_viewer": False, "global_ambient": [0.2, 0.2, 0.2],
            "lights": ([dict(KEY, direction=[-1.0, -2.0 * sign, -1.0])] if key else [])
            + [dict(x) for x in lights]}


def _spot(cutoff: float, exponent: float) -> dict:
    axis = [1.0, 0.0, 0.0] if cutoff == 90.0 else [0.0, 0.0, -1.0]
    return {"type": "spot", "position": [0.0, 0.0, 3.0], "direction": axis,
            "cutoff_deg": cutoff, "exponent": exponent, "ambient": [0.1, 0.1, 0.1],
            "diffuse": [0.7, 0.7, 0.7], "specular": [0.7, 0.7, 0.7]}


def _num(x: float) -> str:
    return f"{x:g}".replace("+", "")


def cases(key: bool = True) -> list[Case]:
    """Every case of the grid, in a fixed order (``key=False`` drops the key light)."""
    side_light = {"type": "directional", "direction": [-1.0, 0.0, 0.0],
                  "ambient": [0.05, 0.05, 0.05]}
    out = [
        Case("baseline", "baseline", sphere_scene([], key=True), "the key light alone",
             fit=True),
        Case("ndotl_zero", "n_dot_l", sphere_scene([side_light], key=key),
             "L = +x: N·L = 0 exactly on the centre column"),
        Case("ndotl_tiny", "n_dot_l",
             sphere_scene([dict(side_light, direction=[-1.0, 0.0, -1e-7])], key=key),
             "N·L = 1e-7 on the centre column"),
        Case("grazing_rim", "grazing_view",
             sphere_scene([dict(side_light, direction=[-1.0, -0.37, 0.0])], key=key,
                          ortho_height=grazing_height()),
             "rim pixel centres at r = 1 − 1e-12 (N·V ≈ 1.4e-6), light along the rim"),
        Case("grazing_probe", "grazing_view", sphere_scene([side_light], key=key),
             "hand-made samples: N·V = 0, N·L = 0, L = −V exactly", probe="degenerate"),
        Case("highlight_probe", "highlight", sphere_scene([], key=True),
             "samples at θ = 0 … 3e-2 rad from the key light's H (the peak of b^n)",
             probe="highlight"),
        Case("behind_directional", "behind",
             sphere_scene([{"type": "directional", "direction": [0.0, 0.0, 1.0],
                            "ambient": [0.1, 0.1, 0.1]}], key=key),
             "L = −V = (0, 0, −1) at every sample (non-local viewer)"),
        Case("behind_point_local", "behind",
             sphere_scene([{"type": "point", "position": [0.0, 0.0, -3.0],
                            "ambient": [0.1, 0.1, 0.1]}], key=key, local_viewer=True,
                          camera={"eye": [0, 0, 5], "target": [0, 0, 0], "up": [0, 1, 0],
                                  "fov_y_deg": 30}),
             "local viewer, light behind the sphere: L = −V exactly at the centre"),
    ]
    for att in KC0_ATTENUATIONS:
        out.append(Case(
            f"point_surface_kc0_kl{_num(att[1])}_kq{_num(att[2])}", "point_at_surface",
            sphere_scene([{"type": "point", "position": [0.0, 0.0, 1.0],
                           "attenuation": list(att), "ambient": [0.1, 0.1, 0.1]}], key=key),
            f"light on the centre sample (d = 0), attenuation {list(att)}",
            fit=att == (0.0, 1.0, 0.0)))
    out.append(Case(
        "point_near_surface_kq", "point_at_surface",
        sphere_scene([{"type": "point", "position": [0.0, 0.0, 1.0 + 1e-7],
                       "attenuation": [0.0, 0.0, 1.0], "ambient": [0.1, 0.1, 0.1]}], key=key),
        "light 1e-7 above the centre sample (inside the d ≥ 1e-6 clamp), kq only"))
    for cutoff in SPOT_CUTOFFS:
        for e in SPOT_EXPONENTS:
            out.append(Case(f"spot_c{_num(cutoff)}_e{_num(e)}", "spot",
                            sphere_scene([_spot(cutoff, e)], key=key),
                            f"cutoff {cutoff:g}°, exponent {e:g}",
                            fit=(cutoff, e) == (90.0, 0.0)))
    for side in ("lid", "bottom"):
        axis = [0.0, -1.0 if side == "lid" else 1.0, 0.0]
        out.append(Case(f"teapot_{side}", "teapot_cusp",
                        teapot_scene(side, [{"type": "directional", "direction": axis,
                                             "ambient": [0.05, 0.05, 0.05],
                                             "diffuse": [0.5, 0.5, 0.5],
                                             "specular": [0.5, 0.5, 0.5]}], key=key),
                        f"{side} cusp on the centre pixel, L = V = N there",
                        fit=side == "lid"))
    return out


def case_by_name(name: str, key: bool = True) -> Case:
    """The case called ``name``."""
    for c in cases(key):
        if c.name == name:
            return c
    raise KeyError(name)


def case_scene(case: Case, model: str = "blinn-phong", material: str = "base",
               shininess: float = 1.0) -> Scene:
    """The :class:`Scene` of a case with a model and a grid material."""
    return scene_from_dict(dict(case.scene, model=model,
                                material=material_dict(material, shininess)))


PROBE_SAMPLES = (
    # (N, V): with L = +x (the probe light) and P = (0, 0, 1)
    ((0.0, 0.0, 1.0), (0.0, 0.0, 1.0)),  # N·L = 0
    ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),  # N·V = 0, N·L = 1 (grazing view, head-on light)
    ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),  # N·V = 0 and N·L = 0
    ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0)),  # L = −V exactly (N·V = N·L = 0)
    ((0.6, 0.0, 0.8), (0.0, 0.0, 1.0)),  # generic
    ((0.0, 0.0, 1.0), (-0.99999999995, 0.0, 1e-5)),  # L ≈ −V: |L + V| ≈ 1e-5
)


HIGHLIGHT_ANGLES = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2)
"""Angles (rad) between N and the key light's half vector of the ``highlight`` probe."""


def key_half_vector() -> np.ndarray:
    """H of the :data:`KEY` light for the view vector V = +z."""
    light = -np.asarray(KEY["direction"], float)
    light /= np.linalg.norm(light)
    h = light + np.array([0.0, 0.0, 1.0])
    return h / np.linalg.norm(h)


def probe_gbuffer(kind: str = "degenerate") -> GBuffer:
    """Hand-made samples at P = (0, 0, 1) as a k×1 G-buffer: ``degenerate``
    (:data:`PROBE_SAMPLES`) or ``highlight`` (normals tilted by :data:`HIGHLIGHT_ANGLES`
    from :func:`key_half_vector` in two directions, V = +z; N = H is also Phong's peak,
    R = V)."""
    if kind == "degenerate":
        normals = np.array([s[0] for s in PROBE_SAMPLES], float)
        views = np.array([s[1] for s in PROBE_SAMPLES], float)
    elif kind == "highlight":
        h = key_half_vector()
        u = np.cross(h, [0.0, 0.0, 1.0])
        u /= np.linalg.norm(u)
        w = np.cross(h, u)
        normals = np.array([np.cos(a) * h + np.sin(a) * t for t in (u, w)
                            for a in HIGHLIGHT_ANGLES])
        views = np.tile([0.0, 0.0, 1.0], (len(normals), 1))
    else:
        raise ValueError(f"unknown probe {kind!r}")
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    views /= np.linalg.norm(views, axis=1, keepdims=True)
    k = len(normals)
    return GBuffer(width=k, height=1, pixel_index=np.arange(k),
                   position=np.tile([0.0, 0.0, 1.0], (k, 1)), normal=normals, view=views)


def case_gbuffer(case: Case, scene: Scene) -> GBuffer:
    """The G-buffer a case is shaded on."""
    return probe_gbuffer(case.probe) if case.probe else compute_gbuffer(scene)


# --------------------------------------------------------------------------- the grid


@dataclass(frozen=True)
class Config:
    """What to run."""

    cases: tuple[str, ...]
    materials: tuple[str, ...]
    shininess: tuple[float, ...]
    models: tuple[str, ...]
    dtypes: tuple[str, ...]
    fit_cases: tuple[str, ...]
    fit_dtypes: tuple[str, ...]
    fit_materials: tuple[str, ...]
    fit_shininess: tuple[float, ...]
    mode: str


def full_config() -> Config:
    names = tuple(c.name for c in cases())
    return Config(cases=names, materials=MATERIALS, shininess=SHININESS, models=MODELS,
                  dtypes=DTYPES, fit_cases=tuple(c.name for c in cases() if c.fit),
                  fit_dtypes=DTYPES, fit_materials=MATERIALS, fit_shininess=SHININESS,
                  mode="full")


def quick_config() -> Config:
    return Config(
        cases=("baseline", "ndotl_zero", "grazing_probe", "highlight_probe", "behind_directional",
               "point_surface_kc0_kl0_kq1", "spot_c90_e128", "spot_c0_e10000",
               "teapot_lid"),
        materials=MATERIALS, shininess=(0.0, 0.5, 128.0, 1e6), models=MODELS, dtypes=DTYPES,
        fit_cases=("baseline",), fit_dtypes=("float32",), fit_materials=("base", "ks0"),
        fit_shininess=(0.0, 0.5, 128.0, 1e6), mode="quick")


@dataclass(frozen=True)
class GridPoint:
    """One render point: a case, a material label, a shininess, a model, a dtype."""

    case: str
    material: str
    shininess: float
    model: str
    dtype: str


def grid_points(cfg: Config) -> list[GridPoint]:
    """Every render point of a configuration (case-major, dtype-minor)."""
    return [GridPoint(c, m, n, model, dt) for c in cfg.cases for model in cfg.models
            for m in cfg.materials for n in cfg.shininess for dt in cfg.dtypes]


# --------------------------------------------------------------------------- one point


@functools.cache
def _value_and_grad(plan):
    def loss(params, normal, view, points, weights):
        material, lights, ga = params
        values = shade(plan, normal, view, points, lights, ga, material)
        return jnp.sum(weights * values), values

    return jax.jit(jax.value_and_grad(loss, has_aux=True))


_EXECUTABLES: dict = {}


def _executable(plan, args):
    """The compiled value-and-gradient program for ``plan`` and ``args`` (XLA's lowest
    backend optimisation level: values, not speed, matter here)."""
    leaves, tree = jax.tree.flatten(args)
    sig = (plan, tree, tuple((x.shape, str(x.dtype)) for x in leaves))
    exe = _EXECUTABLES.get(sig)
    if exe is None:
        exe = _value_and_grad(plan).lower(*args).compile(
            {"xla_backend_optimization_level": 0})
        _EXECUTABLES[sig] = exe
    return exe


@dataclass(frozen=True)
class Evaluation:
    """Shaded samples (4, n) and the flat gradient of one point, as float64 NumPy."""

    values: np.ndarray
    grads: np.ndarray
    leaf_sizes: tuple[int, ...]
    values_finite: bool
    grads_finite: bool
    nonfinite_values: int
    nonfinite_grads: int


def grad_weights(n: int) -> np.ndarray:
    """The fixed random weighting (4, n) whose sum the gradient is taken of."""
    return np.random.default_rng(GRAD_SEED).uniform(0.5, 1.5, (4, n))


def evaluate(scene: Scene, gbuffer: GBuffer, materials: Iterable[Material],
             dtype: str) -> list[Evaluation]:
    """Values and gradients (material, lights, global ambient) of each material shaded on
    ``gbuffer`` in ``dtype``; one compilation for all (nothing pruned, so zero colours
    stay differentiable)."""
    plan = scene_plan(scene, prune=False)
    fields = tuple(jnp.asarray(a.T, dtype) for a in (gbuffer.normal, gbuffer.view,
                                                      gbuffer.position))
    weights = jnp.asarray(grad_weights(gbuffer.num_samples), dtype)
    lights = as_dtype(scene.lights, dtype)
    ga = jnp.asarray(scene.global_ambient, dtype)
    out = []
    for mat in materials:
        args = ((as_dtype(mat, dtype), lights, ga), *fields, weights)
        (_, values), grads = _executable(plan, args)(*args)
        flat = np.asarray(ravel_pytree(grads)[0], float)
        sizes = tuple(int(np.size(x)) for x in jax.tree.leaves(grads))
        v = np.asarray(values, float)
        out.append(Evaluation(values=v, grads=flat, leaf_sizes=sizes,
                              values_finite=bool(np.all(np.isfinite(v))),
                              grads_finite=bool(np.all(np.isfinite(flat))),
                              nonfinite_values=int(np.sum(~np.isfinite(v))),
                              nonfinite_grads=int(np.sum(~np.isfinite(flat)))))
    return out


def value_errors(low: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """(max |low − ref|, that / max |ref|): the absolute and peak-relative error."""
    diff = np.abs(np.asarray(low, float) - np.asarray(ref, float))
    if not np.all(np.isfinite(diff)):
        return math.inf, math.inf
    peak = float(np.max(np.abs(ref))) if np.size(ref) else 0.0
    worst = float(np.max(diff)) if diff.size else 0.0
    return worst, worst / peak if peak > 0 else (0.0 if worst == 0 else math.inf)


def grad_error(low: Evaluation, ref: Evaluation) -> float:
    """The worst leaf's max |Δ∂| / max |∂| (a leaf whose float64 gradient is below 1e-6 of
    the largest is measured against that floor)."""
    if not (low.grads_finite and ref.grads_finite):
        return math.inf
    floor = 1e-6 * float(np.max(np.abs(ref.grads))) if ref.grads.size else 0.0
    worst, start = 0.0, 0
    for size in ref.leaf_sizes:
        a, b = low.grads[start:start + size], ref.grads[start:start + size]
        start += size
        scale = max(float(np.max(np.abs(b))), floor)
        if scale > 0:
            worst = max(worst, float(np.max(np.abs(a - b))) / scale)
    return worst


def reference_values(case: Case, model: str, material: str, shininess: float,
                     gbuffer: GBuffer) -> np.ndarray:
    """The NumPy reference's RGBA (4, n) of the same samples (float64)."""
    d = dict(case.scene, model=model, material=material_dict(material, shininess))
    return reference_shade(gbuffer.position, gbuffer.normal, gbuffer.view, d).T


def run_case(case: Case, model: str, cfg: Config) -> list[dict]:
    """Every (material, shininess) of one case and model, in every dtype: one row per
    (material, shininess) with both dtypes' results and the comparisons."""
    scene = case_scene(case, model)
    gb = case_gbuffer(case, scene)
    combos = [(m, n) for m in cfg.materials for n in cfg.shininess]
    mats = [material_of(m, n) for m, n in combos]
    evals = {dt: evaluate(scene, gb, mats, dt) for dt in cfg.dtypes}
    rows = []
    for k, (m, n) in enumerate(combos):
        row = {"case": case.name, "factor": case.factor, "material": m, "shininess": n,
               "model": model, "samples": gb.num_samples}
        for dt in cfg.dtypes:
            e = evals[dt][k]
            tag = "f32" if dt == "float32" else "f64"
            row.update({f"values_finite_{tag}": e.values_finite,
                        f"grads_finite_{tag}": e.grads_finite,
                        f"nonfinite_{tag}": e.nonfinite_values + e.nonfinite_grads,
                        f"max_value_{tag}": float(np.max(np.abs(e.values))),
                        f"max_grad_{tag}": float(np.max(np.abs(e.grads)))})
        if "float32" in evals and "float64" in evals:
            lo, hi = evals["float32"][k], evals["float64"][k]
            row["f32_abs"], row["f32_rel"] = value_errors(lo.values, hi.values)
            row["f32_grad_rel"] = grad_error(lo, hi)
        if "float64" in evals:
            ref = reference_values(case, model, m, n, gb)
            row["ref_abs"], row["ref_rel"] = value_errors(evals["float64"][k].values, ref)
        rows.append(row)
    return rows


def run_renders(cfg: Config, progress: Callable[[str], None] | None = None) -> list[dict]:
    """All render points of ``cfg`` (rows of :func:`run_case`)."""
    rows = []
    by_name = {c.name: c for c in cases()}
    for name in cfg.cases:
        for model in cfg.models:
            rows += run_case(by_name[name], model, cfg)
            if progress is not None:
                progress(f"{name}/{model}")
    return rows


# --------------------------------------------------------------------------- fits


def classify_fit(converged: bool, finite: bool, rel_residual: float,
                 param_error: float) -> str:
    """The outcome of one fit (see the module docstring)."""
    if not finite:
        return "non-finite"
    if not converged:
        return "stopped"
    if not rel_residual <= RESIDUAL_TOL:
        return "false convergence"
    return "recovered" if param_error <= PARAM_TOL else "reproduced"


def _param_error(result, truth: np.ndarray) -> tuple[float, str]:
    """The worst fitted parameter's error (relative, absolute below PARAM_FLOOR)."""
    from phongfit._fit import NAMES

    worst, name = 0.0, ""
    for j in np.flatnonzero(result.free):
        t = float(truth[j])
        err = float(relative_error(float(result.x[j]), t, floor=PARAM_FLOOR))
        if not err <= worst:
            worst, name = err, NAMES[j]
    return worst, name


def fit_point(case: Case, model: str, dtype: str, solver: str, material: str,
              shininess: float, target: str) -> dict:
    """One fit: start at the grid material, target ``generic`` or ``self`` (module
    docstring); the row records the outcome, errors and the held parameters' reasons."""
    from phongfit._fit import View, fit, to_vector

    scene = case_scene(case, model)
    start = material_of(material, shininess)
    truth = material_of("base", GENERIC_SHININESS) if target == "generic" else start
    image = np.asarray(render(scene, dtype="float64", material=truth), float)
    entries = np.abs(image[compute_gbuffer(scene).mask][:, :3])
    scale = float(np.median(entries))  # a typical pixel (a singular one would dominate RMS)
    if not scale > 0:
        scale = float(np.sqrt(np.mean(entries ** 2)))
    row = {"case": case.name, "factor": case.factor, "model": model, "dtype": dtype,
           "solver": solver, "target": target, "material": material, "shininess": shininess,
           "truth_shininess": float(truth.shininess)}
    t = time.perf_counter()
    try:
        result = fit(View(image, scene), start=start, solver=solver, dtype=dtype, free=FREE)
    except Exception as e:  # noqa: BLE001 (an exception is an outcome here)
        row.update({"outcome": "error", "error": f"{type(e).__name__}: {e}"})
        return row
    rel_res = result.residual_rms / scale if scale > 0 else result.residual_rms
    finite = bool(np.all(np.isfinite(result.x)) and math.isfinite(result.residual_rms))
    perr, pname = _param_error(result, to_vector(truth))
    held = {k: v for k, v in result.reasons.items() if k in ("shininess", "ks.r", "kd.r")}
    row.update({
        "outcome": classify_fit(result.converged, finite, rel_res, perr),
        "converged": result.converged, "iterations": result.iterations,
        "fitted_shininess": result.value("shininess"), "fitted_ks_r": result.value("ks.r"),
        "rel_residual": rel_res, "param_error": perr, "worst_param": pname,
        "held": "; ".join(f"{k}: {v}" for k, v in held.items()),
        "time_s": time.perf_counter() - t})
    return row


def fit_jobs(cfg: Config) -> list[tuple]:
    """(case, model, dtype, solver, material, shininess, target) of every fit."""
    return [(c, model, dt, solver, m, n, target) for c in cfg.fit_cases
            for model in cfg.models for dt in cfg.fit_dtypes for solver in SOLVERS
            for target in TARGETS for m in cfg.fit_materials for n in cfg.fit_shininess]


def run_fits(cfg: Config, progress: Callable[[str], None] | None = None) -> list[dict]:
    """Every fit of ``cfg`` (rows of :func:`fit_point`)."""
    by_name = {c.name: c for c in cases()}
    rows = []
    for c, model, dt, solver, m, n, target in fit_jobs(cfg):
        rows.append(fit_point(by_name[c], model, dt, solver, m, n, target))
        if progress is not None:
            progress(f"{c}/{model}/{dt}/{solver}")
    return rows


# --------------------------------------------------------------------------- summary

POINT_COLUMNS = ("case", "factor", "material", "shininess", "model", "samples",
                 "values_finite_f32", "grads_finite_f32", "values_finite_f64",
                 "grads_finite_f64", "nonfinite_f32", "nonfinite_f64", "max_value_f32",
                 "max_value_f64", "max_grad_f64", "f32_abs", "f32_rel", "f32_grad_rel",
                 "ref_abs", "ref_rel")
FIT_COLUMNS = ("case", "factor", "model", "dtype", "solver", "target", "material",
               "shininess", "truth_shininess", "outcome", "converged", "iterations",
               "fitted_shininess", "fitted_ks_r", "rel_residual", "param_error",
               "worst_param", "held", "error", "time_s")
OUTCOMES = ("recovered", "reproduced", "stopped", "false convergence", "error", "non-finite")
SUMMARY_COLUMNS = ("axis", "level", "points", "nonfinite_points", "median_f32_rel",
                   "worst_f32_rel", "worst_f32_rel_at", "worst_f32_grad_rel",
                   "worst_f32_grad_rel_at",
                   "worst_ref_rel", "fits") + tuple(f"fits_{o.replace(' ', '_')}"
                                                     for o in OUTCOMES)


def _worst(rows: list[dict], key: str) -> tuple[float, str]:
    best, at = float("nan"), ""
    for r in rows:
        v = r.get(key)
        if v is None:
            continue
        if math.isnan(best) or v > best:
            best, at = v, point_label(r)
    return best, at


def summary_rows(points: list[dict], fits: list[dict]) -> list[dict]:
    """One row per level of each axis (factor, case, material, shininess, model, and for
    fits also solver and dtype), plus ``all``."""
    out = []
    axes = (("all", lambda r: "all"), ("factor", lambda r: r["factor"]),
            ("case", lambda r: r["case"]), ("material", lambda r: r["material"]),
            ("shininess", lambda r: f"{r['shininess']:g}"), ("model", lambda r: r["model"]),
            ("solver", lambda r: r.get("solver")), ("dtype", lambda r: r.get("dtype")),
            ("target", lambda r: r.get("target")))
    for axis, key in axes:
        levels: dict[str, tuple[list, list]] = {}
        for r in points:
            lv = key(r)
            if lv is not None:
                levels.setdefault(lv, ([], []))[0].append(r)
        for r in fits:
            lv = key(r)
            if lv is not None:
                levels.setdefault(lv, ([], []))[1].append(r)
        for lv, (p, f) in levels.items():
            row = {"axis": axis, "level": lv, "points": len(p),
                   "nonfinite_points": sum(point_nonfinite(r) for r in p), "fits": len(f)}
            if p:
                rel = [r["f32_rel"] for r in p if r.get("f32_rel") is not None]
                row["median_f32_rel"] = float(np.median(rel)) if rel else float("nan")
                row["worst_f32_rel"], row["worst_f32_rel_at"] = _worst(p, "f32_rel")
                row["worst_f32_grad_rel"], row["worst_f32_grad_rel_at"] = _worst(
                    p, "f32_grad_rel")
                row["worst_ref_rel"] = _worst(p, "ref_rel")[0]
            for o in OUTCOMES:
                row[f"fits_{o.replace(' ', '_')}"] = sum(r["outcome"] == o for r in f)
            out.append(row)
    return out


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_output_options(parser, "a small smoke-test grid")
    parser.add_argument("--no-fits", action="store_true", help="render points only")
    parser.add_argument("--quiet", action="store_true", help="no progress")
    args = parser.parse_args(argv)
    cfg = quick_config() if args.quick else full_config()
    out = output_folder(args, "stability")
    out_label = "" if args.out is None else f" --out {args.out}"

    t0 = time.perf_counter()
    with Progress("stability: renders", total=len(cfg.cases) * len(cfg.models),
                  quiet=args.quiet) as p:
        points = run_renders(cfg, lambda note: p.advance(note=note))
    t_render = time.perf_counter() - t0
    fits: list[dict] = []
    if not args.no_fits:
        with Progress("stability: fits", total=len(fit_jobs(cfg)), quiet=args.quiet) as p:
            fits = run_fits(cfg, lambda note: p.advance(note=note))
    t_fit = time.perf_counter() - t0 - t_render
    summary = summary_rows(points, fits)
    write_csv(out / "points.csv", points, POINT_COLUMNS)
    write_csv(out / "fits.csv", fits, FIT_COLUMNS)
    write_csv(out / "summary.csv", summary, SUMMARY_COLUMNS)
    defs = Definitions(command=COMMAND, solvers=SOLVERS, models=MODELS, factors=FACTORS,
                       outcomes=OUTCOMES, residual_tol=RESIDUAL_TOL, param_tol=PARAM_TOL,
                       reference_notes={c.name: c.reference_note for c in cases()})
    write_text(out / "summary.md", summary_markdown(cfg, points, fits, summary, defs, out_label))
    total = time.perf_counter() - t0
    write_text(out / "timing.txt",
               f"mode {cfg.mode}: renders {t_render:.1f} s, fits {t_fit:.1f} s, "
               f"total {total:.1f} s (this machine; not deterministic)\n")
    bad = sum(point_nonfinite(r) for r in points)
    if not args.quiet:
        print(f"stability ({cfg.mode}): {len(points)} points ({bad} non-finite), "
              f"{len(fits)} fits in {total:.1f} s -> {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

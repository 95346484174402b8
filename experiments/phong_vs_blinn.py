r"""Phong vs Blinn-Phong exponents: β ≈ 4α, and where it breaks.

For a Phong render of exponent α (specular only: kd = ka = 0, one white directional
light, ks = 1) the Blinn-Phong exponent β that reproduces it best is fitted, with ks
free, and the other way round (α fitted to Blinn renders of exponent β).  θd is half
the angle between L and V.  Views:

* ``sphere/orthographic`` — unit sphere, non-local viewer V = +z, L in the x-z plane
  at 2θd from V (θd is the same at every pixel);
* ``sphere/perspective`` — the same sphere seen from (0, 0, 5) with a local viewer;
  L is placed so that θd is the local half angle at the highlight's centre (the point
  where N = H);
* ``teapot/orthographic`` — ``glutSolidTeapot(1)``, non-local viewer V = +z, L in the
  y-z plane (light from above): θd = 22.5° is the teapots.c light (0, 3, 3).

The fit.  With the shading terms of a view computed once (``shading_terms``), the
candidate image is ``ks·S(e)`` with ``S = terms.specular(e)``; for a given exponent
the least-squares ks is closed-form, ``ks = <T, S>/<S, S>``, and what is minimised
is the relative RMS residual ``‖T − ks·S‖ / ‖T‖`` over the covered pixels — in log e,
first on a coarse grid of ratios, then by golden-section search in the bracket around
the grid's minimum (``phongfit.lobe_fit``, the search ``phongfit convert`` uses too).
Everything is float64.

Resolution.  The views are rendered once at a high resolution; each fit uses a
regular sub-grid of it (every s-th row and column, i.e. a lower-resolution image, the
coarsest whose measured finest structure ``lobe_px`` — see :func:`lobe_width_px` — is
>= 2.5 pixels) and only the pixels where the target or *any* candidate in the search
range exceeds ``EPS`` of its peak (b**e is decreasing in e for b in [0, 1], so the
smallest candidate bounds them all; the pruned pixels change the sums by less than EPS²
each).  In full mode every fit is repeated at half that resolution; ``change_half_res``
in runs.csv is the relative change of the fitted exponent, and fits that move by more
than 2% (or whose optimum sits on the search grid's edge) are not ``trusted`` and are
left out of the summary's statistics.

Usage (from the repository root)::

    python experiments/phong_vs_blinn.py [--quick] [--out DIR]

writes ``runs.csv``, ``ratio_vs_alpha.png``, ``ratio_vs_theta.png``, ``lobes.png`` and
``summary.md`` to DIR (default ``experiments/results/phong_vs_blinn``).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

if __name__ == "__main__":  # as a script: the checkout's `experiments` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments._common import (  # noqa: E402
    add_output_options,
    bootstrap,
    output_folder,
    write_csv,
    write_figure,
    write_text,
)

bootstrap()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

from experiments.reports.phong_vs_blinn import Definitions, summary_text  # noqa: E402
from phongfit.convert import (  # noqa: E402
    LARGE_ALPHA_SLOPE,
    blinn_to_phong_exponent,
    half_maximum_blinn_exponent,
    phong_to_blinn_exponent,
)
from phongfit.lobe_fit import fit_parameter, scaled_residual  # noqa: E402
from phongfit.render import compute_gbuffer, scene_plan  # noqa: E402
from phongfit.scene import Scene, scene_from_dict  # noqa: E402
from phongfit.shading import ShadingTerms, shading_terms  # noqa: E402

EPS = 1e-7  # pixels where target and every candidate are below EPS (peak 1) are dropped
MIN_LOBE_PX = 2.5  # the stride keeps the narrowest lobe at least this wide (std, pixels)
RATIO_GRID = tuple(float(x) for x in np.geomspace(1 / 8, 16, 15))  # candidate/target, step √2
XTOL = 1e-7  # the golden section's bracket on log(exponent)
DIRECTIONS = {"phong->blinn": ("phong", "blinn-phong"), "blinn->phong": ("blinn-phong", "phong")}
PERSPECTIVE_EYE_DISTANCE = 5.0
KNOWN = {  # shared/data/README.md: (theta_d, ratio) of whole-sphere fits
    "teapots.c light (θd = 22.5°)": (22.5, 3.7),
    "L 79° from V (θd = 39.5°)": (39.5, 3.1),
}


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class ViewSpec:
    """One geometry + camera: name, base resolution and the stride limit."""

    geometry: str  # "sphere" | "teapot"
    projection: str  # "orthographic" | "perspective"
    width: int
    height: int
    max_stride: int

    @property
    def name(self) -> str:
        return f"{self.geometry}/{self.projection}"


@dataclass(frozen=True)
class Config:
    """What to run: exponents, half angles, views, figure cases."""

    alphas: tuple[float, ...]
    thetas: tuple[float, ...]
    views: tuple[ViewSpec, ...]
    lobe_alpha: float
    lobe_cases: tuple[tuple[str, float], ...]  # (view name, theta_d)
    display_width: int = 240
    mode: str = "full"
    check_resolution: bool = True  # repeat every fit at half the resolution


def full_config() -> Config:
    alphas = tuple(float(10 ** (k / 4)) for k in range(13))  # 1 … 1000, 4 per decade
    return Config(
        alphas=alphas,
        thetas=(0.0, 10.0, 22.5, 30.0, 39.5, 50.0, 60.0, 70.0, 80.0),
        views=(ViewSpec("sphere", "orthographic", 1000, 1000, 3),
               ViewSpec("sphere", "perspective", 1000, 1000, 3),
               ViewSpec("teapot", "orthographic", 1600, 848, 3)),
        lobe_alpha=alphas[6],
        lobe_cases=(("sphere/orthographic", 0.0), ("sphere/orthographic", 39.5),
                    ("sphere/orthographic", 70.0), ("teapot/orthographic", 22.5)),
    )


def quick_config() -> Config:
    """A small grid at low resolution, without the half-resolution refits (smoke tests)."""
    return Config(
        alphas=(1.0, 10.0, 100.0, 1000.0),
        thetas=(0.0, 22.5, 39.5, 80.0),
        views=(ViewSpec("sphere", "orthographic", 240, 240, 1),
               ViewSpec("sphere", "perspective", 240, 240, 1),
               ViewSpec("teapot", "orthographic", 360, 191, 1)),
        lobe_alpha=10.0,
        lobe_cases=(("sphere/orthographic", 39.5), ("teapot/orthographic", 22.5)),
        display_width=120,
        mode="quick",
        check_resolution=False,
    )


# --------------------------------------------------------------------------- scenes


def orthographic_light(theta_d: float, plane: str) -> np.ndarray:
    """Unit L at 2θd from V = +z, in the x-z (``"xz"``) or y-z (``"yz"``) plane."""
    t = math.radians(2.0 * theta_d)
    return np.array([math.sin(t), 0.0, math.cos(t)] if plane == "xz"
                    else [0.0, math.sin(t), math.cos(t)])


def perspective_light(theta_d: float, distance: float = PERSPECTIVE_EYE_DISTANCE) -> np.ndarray:
    """Unit L for the unit sphere seen from (0, 0, d) with a local viewer, such that at
    the highlight's centre P = N (where N = H) the local half angle ∠(N, V) is θd.

    P = (sin φ, 0, cos φ); φ solves ∠(P, normalize(E − P)) = θd; L = 2(N·V)N − V.
    """
    eye = np.array([0.0, 0.0, distance])

    def normal_view(phi: float) -> tuple[np.ndarray, np.ndarray]:
        n = np.array([math.sin(phi), 0.0, math.cos(phi)])
        v = eye - n
        return n, v / np.linalg.norm(v)

    target = math.radians(theta_d)
    if target == 0.0:
        return np.array([0.0, 0.0, 1.0])

    def gap(phi: float) -> float:
        n, v = normal_view(phi)
        return math.acos(min(1.0, float(n @ v))) - target

    phi = brentq(gap, 0.0, math.acos(1.0 / distance) - 1e-9, xtol=1e-14)
    n, v = normal_view(phi)
    light = 2.0 * float(n @ v) * n - v
    return light / np.linalg.norm(light)


def light_vector(view: ViewSpec, theta_d: float) -> np.ndarray:
    """The unit vector towards the light for ``view`` at half angle ``theta_d``."""
    if view.geometry == "teapot":
        return orthographic_light(theta_d, "yz")
    if view.projection == "perspective":
        return perspective_light(theta_d)
    return orthographic_light(theta_d, "xz")


def camera_dict(view: ViewSpec) -> dict:
    """Scene-file camera of a view (the sphere fills the frame; the teapot is centred)."""
    if view.geometry == "teapot":
        return {"eye": [0.1, 0.04, 10.0], "target": [0.1, 0.04, 0.0],
                "projection": "orthographic", "ortho_height": 1.75}
    if view.projection == "perspective":
        fov = 2.0 * math.degrees(math.asin(1.0 / PERSPECTIVE_EYE_DISTANCE)) * 1.04
        return {"eye": [0.0, 0.0, PERSPECTIVE_EYE_DISTANCE], "fov_y_deg": fov}
    return {"eye": [0.0, 0.0, 10.0], "projection": "orthographic", "ortho_height": 2.08}


def make_scene(view: ViewSpec, theta_d: float, model: str, exponent: float = 1.0,
               width: int | None = None, height: int | None = None) -> Scene:
    """Specular-only scene: kd = ka = 0, ks = 1 (grey), one white directional light."""
    light = light_vector(view, theta_d)
    return scene_from_dict({
        "image": {"width": width or view.width, "height": height or view.height},
        "camera": camera_dict(view),
        "geometry": {"type": view.geometry},
        "model": model,
        "local_viewer": view.projection == "perspective",
        "global_ambient": [0.0, 0.0, 0.0],
        "lights": [{"type": "directional", "direction": (-light).tolist(),
                    "ambient": [0, 0, 0], "diffuse": [0, 0, 0], "specular": [1, 1, 1]}],
        "material": {"ambient": [0, 0, 0], "diffuse": [0, 0, 0], "specular": [1, 1, 1],
                     "shininess": exponent},
    })


# --------------------------------------------------------------------------- shading data


class ViewData(NamedTuple):
    """A view's G-buffer as float64 (3, m) device arrays — the n samples padded to
    m = bucket(n) by repeating the first, so that few shapes are compiled — plus the n
    samples' pixel rows/cols and the scale (pixels per unit of curvature radius) used to
    predict lobe widths."""

    spec: ViewSpec
    normal: jnp.ndarray
    view: jnp.ndarray
    points: jnp.ndarray
    rows: np.ndarray
    cols: np.ndarray
    scale_px: float
    shape: tuple[int, int]


def load_view(spec: ViewSpec, width: int | None = None, height: int | None = None) -> ViewData:
    """Compute the G-buffer of ``spec`` (once; lights and model do not change it)."""
    scene = make_scene(spec, 0.0, "phong", width=width, height=height)
    gb = compute_gbuffer(scene)
    w = scene.image.width
    rows, cols = np.divmod(gb.pixel_index, w)
    if spec.geometry == "sphere":
        scale = math.sqrt(gb.num_samples / math.pi)  # disc radius in pixels
    else:  # the teapot's body: curvature radius ~0.5 world units
        scale = 0.5 * scene.image.height / scene.camera.ortho_height
    extra = bucket(gb.num_samples) - gb.num_samples
    arrays = (jnp.asarray(np.ascontiguousarray(np.pad(a, ((0, extra), (0, 0)), "edge").T),
                          jnp.float64) for a in (gb.normal, gb.view, gb.position))
    return ViewData(spec, *arrays, rows=rows, cols=cols, scale_px=scale,
                    shape=(scene.image.height, w))


@functools.lru_cache(maxsize=8)
def _terms_fn(plan):
    return jax.jit(lambda n, v, p, lights, ga: shading_terms(plan, n, v, p, lights, ga))


class Terms(NamedTuple):
    """Shading terms of every sample of a view: on the device and as NumPy arrays (so
    that taking subsets compiles nothing)."""

    device: ShadingTerms
    host: ShadingTerms


def view_terms(data: ViewData, theta_d: float, model: str) -> Terms:
    """Shading terms of every sample of ``data`` for one light position and model."""
    scene = make_scene(data.spec, theta_d, model)
    plan = scene_plan(scene)
    lights = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), scene.lights)
    terms = _terms_fn(plan)(data.normal, data.view, data.points, lights, jnp.zeros(3))
    return Terms(terms, jax.tree.map(np.asarray, terms))


def take_samples(terms: ShadingTerms, idx: np.ndarray) -> ShadingTerms:
    """The specular terms of the samples ``idx`` only, on the device (ambient and
    diffuse, absent from these scenes, are dropped)."""
    return ShadingTerms(None, None, tuple(jnp.asarray(w[:, idx]) for w in terms.spec_weight),
                        tuple(jnp.asarray(b[:, idx]) for b in terms.spec_base),
                        tuple(jnp.asarray(c) for c in terms.spec_colour),
                        num_samples=int(idx.shape[0]))


def first_light_arrays(terms: ShadingTerms) -> tuple[np.ndarray, np.ndarray]:
    """(weight, base) of the single directional light, as (n,) NumPy arrays."""
    return np.asarray(terms.spec_weight[0][0]), np.asarray(terms.spec_base[0][0])


# --------------------------------------------------------------------------- the fit


@jax.jit
def _image(terms: ShadingTerms, exponent):
    """Grey specular image S(e) of ks = 1 (channel 0; the three channels are equal)."""
    return terms.specular(exponent)[0]


@jax.jit
def _residual(terms: ShadingTerms, target, mask, log_e):
    """(relative RMS residual, ks) of the best ks·S(exp(log_e)) against ``target``."""
    return scaled_residual(terms.specular(jnp.exp(log_e))[0] * mask, target)


class Fit(NamedTuple):
    exponent: float
    residual: float
    ks: float
    at_bound: bool


def residual_at(cand: ShadingTerms, target, mask, exponent: float) -> tuple[float, float]:
    """(relative residual, ks) of the candidate at ``exponent`` with the best ks."""
    r, ks = _residual(cand, target, mask, math.log(exponent))
    return float(r), float(ks)


def fit_exponent(cand: ShadingTerms, target, mask, grid: Iterable[float]) -> Fit:
    """Minimise the relative residual over log(exponent): coarse grid, then golden section
    (``phongfit.lobe_fit.fit_parameter``)."""
    f = fit_parameter(lambda e: residual_at(cand, target, mask, e), grid=list(grid),
                      rtol=XTOL)
    return Fit(f.value, f.residual, f.scale, f.at_bound)


def bucket(n: int) -> int:
    """Padded sample count (powers of two from 8192: few shapes, few compilations)."""
    return max(8192, 1 << (max(n, 1) - 1).bit_length())


def lobe_sigma(direction: str, exponent: float, theta_d: float) -> float:
    """Predicted std (radians of normal) of the narrowest lobe near the optimum, including
    the half width of the lit and visible band at large θd."""
    c = max(math.cos(math.radians(theta_d)), 1e-3)
    if direction == "phong->blinn":
        sigma = 1.0 / math.sqrt(4.0 * exponent)  # Phong, in the plane of incidence
    else:
        sigma = math.sqrt(c / exponent)  # the Phong candidate at α ≈ β/(4 cos θd)
    return min(sigma, 0.5 * (math.pi / 2 - math.radians(theta_d)) + 1e-3)


def choose_stride(data: ViewData, direction: str, exponent: float, theta_d: float) -> int:
    """Largest sub-grid step keeping the narrowest (foreshortened) lobe >= MIN_LOBE_PX."""
    c = math.cos(math.radians(theta_d))
    sigma_px = data.scale_px * c * lobe_sigma(direction, exponent, theta_d)
    return int(np.clip(math.floor(sigma_px / MIN_LOBE_PX), 1, data.spec.max_stride))


def select(data: ViewData, tw, tb, cw, cb, e_target: float, e_low: float,
           stride: int) -> np.ndarray:
    """Indices of the samples on the stride sub-grid where the target or any candidate
    with exponent >= e_low exceeds EPS (and the light reaches the surface)."""
    n = data.rows.size  # the padding is never selected
    tw, tb, cw, cb = tw[:n], tb[:n], cw[:n], cb[:n]
    on_grid = ((data.rows % stride) == stride // 2) & ((data.cols % stride) == stride // 2)
    lit = (tw > 0) | (cw > 0)
    bright = (tb >= EPS ** (1.0 / e_target)) | (cb >= EPS ** (1.0 / e_low))
    return np.flatnonzero(on_grid & lit & bright)


def pad(idx: np.ndarray) -> tuple[np.ndarray, jnp.ndarray]:
    """Pad indices to :func:`bucket` size (repeating the first) and the matching mask."""
    n = idx.size
    size = bucket(n)
    full = np.concatenate([idx, np.full(size - n, idx[0] if n else 0, idx.dtype)])
    mask = np.zeros(size)
    mask[:n] = 1.0
    return full, jnp.asarray(mask)


class Problem(NamedTuple):
    """One fit's data: candidate terms on the selected samples, target image, mask."""

    cand: ShadingTerms
    target: jnp.ndarray
    mask: jnp.ndarray
    idx: np.ndarray  # the selected samples (unpadded)


def build_problem(data: ViewData, target_terms: Terms, cand_terms: Terms, e_target: float,
                  e_low: float, stride: int) -> Problem:
    """Select samples for a fit, render the target and gather the candidate's terms."""
    tw, tb = first_light_arrays(target_terms.host)
    cw, cb = first_light_arrays(cand_terms.host)
    idx = select(data, tw, tb, cw, cb, e_target, e_low, stride)
    full, mask = pad(idx)
    target = np.asarray(_image(target_terms.device, e_target))[full] * np.asarray(mask)
    return Problem(take_samples(cand_terms.host, full), jnp.asarray(target), mask, idx)


def lobe_width_px(data: ViewData, problem: Problem, stride: int) -> float:
    r"""Measured width (std, pixels of the sub-grid image) of the target's finest structure:
    :math:`\sqrt{\sum T^2 / (2 \max_d \sum (\Delta_d T)^2)}` over the four neighbour
    directions d (diagonals per unit length) — exactly σ for a Gaussian of std σ ≫ 1 px
    across its narrow axis, about 0.5 or less for sub-pixel highlights and sharp cuts."""
    img = np.zeros(data.shape)
    n = problem.idx.size
    img[data.rows[problem.idx], data.cols[problem.idx]] = np.asarray(problem.target)[:n]
    sub = img[stride // 2::stride, stride // 2::stride]
    diffs = (np.sum(np.diff(sub, axis=1) ** 2), np.sum(np.diff(sub, axis=0) ** 2),
             0.5 * np.sum((sub[1:, 1:] - sub[:-1, :-1]) ** 2),
             0.5 * np.sum((sub[1:, :-1] - sub[:-1, 1:]) ** 2))
    return math.sqrt(float(np.sum(sub**2)) / (2.0 * max(max(diffs), 1e-300)))


def run_fit(data: ViewData, terms: dict, direction: str, e_target: float, theta_d: float,
            stride: int | None = None) -> tuple[Fit, Problem, int, float]:
    """Fit the other model's exponent to the target of ``direction``.

    Returns (fit, problem, stride, lobe_px).  Without ``stride`` the sub-grid step is
    predicted from the lobe width and reduced where the measured width (lobe_width_px)
    falls below MIN_LOBE_PX; the grid is widened (twice at most, by 8×) where the
    minimum sits on its edge.
    """
    t_model, c_model = DIRECTIONS[direction]
    ratios = np.asarray(RATIO_GRID) if direction == "phong->blinn" else 1.0 / np.asarray(
        RATIO_GRID)
    grid = e_target * ratios
    s = choose_stride(data, direction, e_target, theta_d) if stride is None else stride
    problem = build_problem(data, terms[t_model], terms[c_model], e_target, grid.min(), s)
    width = lobe_width_px(data, problem, s)
    if stride is None and s > 1 and width < MIN_LOBE_PX:
        s = max(1, int(s * width / MIN_LOBE_PX))
        problem = build_problem(data, terms[t_model], terms[c_model], e_target, grid.min(), s)
        width = lobe_width_px(data, problem, s)
    for attempt in range(3):
        if attempt:
            problem = build_problem(data, terms[t_model], terms[c_model], e_target,
                                    float(grid.min()), s)
        fit = fit_exponent(problem.cand, problem.target, problem.mask, grid)
        if not fit.at_bound:
            break
        step = np.geomspace(1.0, 8.0, 9)[1:]
        low = fit.exponent < math.sqrt(grid.min() * grid.max())
        grid = (np.concatenate([grid.min() / step[::-1], grid]) if low
                else np.concatenate([grid, grid.max() * step]))
    return fit, problem, s, width


# --------------------------------------------------------------------------- experiment


def local_theta(data: ViewData, terms: dict, light: np.ndarray) -> float:
    """θd at the Phong peak (half the angle between L and V there), degrees."""
    _, base = first_light_arrays(terms["phong"].host)
    i = int(np.argmax(base[:data.rows.size]))
    v = np.asarray(data.view[:, i])
    return 0.5 * math.degrees(math.acos(float(np.clip(v @ light, -1.0, 1.0))))


def fit_row(data: ViewData, terms: dict, direction: str, e_target: float, theta_d: float,
            theta_local: float, check_resolution: bool = True) -> dict:
    """One fit and everything runs.csv records about it."""
    fit, problem, stride, width = run_fit(data, terms, direction, e_target, theta_d)
    if direction == "phong->blinn":
        alpha, beta = e_target, fit.exponent
        rule4 = LARGE_ALPHA_SLOPE * alpha
        mapped = float(phong_to_blinn_exponent(alpha, theta_d))
    else:
        alpha, beta = fit.exponent, e_target
        rule4 = beta / LARGE_ALPHA_SLOPE
        mapped = float(blinn_to_phong_exponent(beta, theta_d))
    r4, _ = residual_at(problem.cand, problem.target, problem.mask, rule4)
    rmap, _ = residual_at(problem.cand, problem.target, problem.mask, mapped)
    change = math.nan
    if check_resolution:
        half, _, _, _ = run_fit(data, terms, direction, e_target, theta_d, stride=2 * stride)
        change = half.exponent / fit.exponent - 1.0
    return {
        "geometry": data.spec.geometry, "projection": data.spec.projection,
        "direction": direction, "alpha": alpha, "theta_d_deg": theta_d,
        "theta_d_local_deg": theta_local, "beta": beta, "ratio": beta / alpha,
        "residual": fit.residual, "ks": fit.ks, "at_bound": int(fit.at_bound),
        "residual_4alpha": r4, "mapped": mapped,
        "mapping_error": (mapped / fit.exponent - 1.0), "residual_mapped": rmap,
        "stride": stride, "lobe_px": width, "n_samples": int(problem.idx.size),
        "change_half_res": change,
    }


def reverse_target(alpha: float, theta_d: float) -> float:
    """Blinn exponent of the reverse fits: β = 4α·cos θd, so the fitted α is near the grid."""
    return LARGE_ALPHA_SLOPE * alpha * math.cos(math.radians(theta_d))


def run_view(spec: ViewSpec, cfg: Config, log) -> list[dict]:
    """All fits of one view: every θd, both directions, every exponent."""
    data = load_view(spec)
    rows = []
    for theta_d in cfg.thetas:
        terms = {m: view_terms(data, theta_d, m) for m in ("phong", "blinn-phong")}
        theta_local = local_theta(data, terms, light_vector(spec, theta_d))
        for direction in DIRECTIONS:
            for alpha in cfg.alphas:
                e_target = alpha if direction == "phong->blinn" else reverse_target(alpha,
                                                                                    theta_d)
                rows.append(fit_row(data, terms, direction, e_target, theta_d, theta_local,
                                    cfg.check_resolution))
        log(f"  {spec.name} θd = {theta_d:g}°: done")
    return rows


# --------------------------------------------------------------------------- candidate mappings


def candidate_ratios(alpha, theta_d) -> dict[str, np.ndarray]:
    """β/α of the closed forms compared in the summary and the figures."""
    a = np.asarray(alpha, float)
    c = np.cos(np.radians(np.asarray(theta_d, float)))
    return {
        "4α": np.full(np.broadcast(a, c).shape, LARGE_ALPHA_SLOPE),
        "4α·cos²θd": 4.0 * c**2 + 0 * a,
        "2α(1+cos²θd)": 2.0 * (1.0 + c**2) + 0 * a,
        "4α·cosθd": 4.0 * c + 0 * a,
        "recommended": np.vectorize(phong_to_blinn_exponent)(a, np.degrees(np.arccos(c))) / a,
    }


# --------------------------------------------------------------------------- output: CSV

CSV_FIELDS = ("geometry", "projection", "direction", "alpha", "theta_d_deg", "theta_d_local_deg",
              "beta", "ratio", "residual", "ks", "at_bound", "residual_4alpha", "mapped",
              "mapping_error", "residual_mapped", "stride", "lobe_px", "n_samples",
              "change_half_res", "trusted")


def csv_rows(rows: list[dict]) -> list[dict]:
    """runs.csv's rows: every fit with its ``trusted`` flag (0/1)."""
    return [{**r, "trusted": int(trusted(r))} for r in rows]


def select_rows(rows: list[dict], view: str | None = None, direction: str = "phong->blinn",
                **equal) -> list[dict]:
    """Rows of one view ("geometry/projection") and direction matching ``equal``."""
    out = []
    for r in rows:
        if view is not None and f"{r['geometry']}/{r['projection']}" != view:
            continue
        if r["direction"] != direction:
            continue
        if all(abs(r[k] - v) < 1e-9 for k, v in equal.items()):
            out.append(r)
    return out


# --------------------------------------------------------------------------- output: figures


def _theta_colours(thetas):
    import matplotlib.pyplot as plt

    cmap = plt.get_cmap("viridis")
    return {t: cmap(i / max(1, len(thetas) - 1)) for i, t in enumerate(thetas)}


def plot_ratio_vs_alpha(rows: list[dict], cfg: Config, path: Path) -> None:
    """β/α against α, one panel per view, one colour per θd (fits and closed forms)."""
    import matplotlib.pyplot as plt

    thetas = [t for t in (0.0, 22.5, 39.5, 60.0, 80.0) if t in cfg.thetas]
    colours = _theta_colours(thetas)
    a = np.geomspace(min(cfg.alphas), max(cfg.alphas), 200)
    fig, axes = plt.subplots(1, len(cfg.views), figsize=(5.2 * len(cfg.views), 4.6),
                             sharey=True, squeeze=False)
    for ax, spec in zip(axes[0], cfg.views, strict=True):
        for t in thetas:
            col = colours[t]
            fwd = select_rows(rows, spec.name, theta_d_deg=t)
            rev = select_rows(rows, spec.name, "blinn->phong", theta_d_deg=t)
            ax.plot([r["alpha"] for r in fwd], [r["ratio"] for r in fwd], "o-", color=col,
                    ms=4, lw=1.2, label=f"θd = {t:g}°")
            ax.plot([r["alpha"] for r in rev], [r["ratio"] for r in rev], "s", mfc="none",
                    color=col, ms=5)
            ax.plot(a, candidate_ratios(a, t)["recommended"], "-", color=col, lw=0.7, alpha=0.7)
            ax.axhline(4.0 * math.cos(math.radians(t)) ** 2, color=col, ls=":", lw=0.9)
        hm = np.asarray(half_maximum_blinn_exponent(a)) / a
        ax.plot(a, hm, "-.", color="0.5", lw=0.9)
        ax.axhline(4.0, color="k", ls="--", lw=0.9)
        ax.plot([1.0], [float(half_maximum_blinn_exponent(1.0))], "*", color="crimson", ms=10)
        ax.set_xscale("log")
        ax.set_ylim(0.0, 7.5)
        ax.set_xlabel("Phong exponent α (given, or fitted in the reverse fits)")
        ax.set_title(spec.name)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("β / α (fitted Blinn-Phong exponent over Phong exponent)")
    from matplotlib.lines import Line2D

    style = [Line2D([], [], color="0.3", marker="o", ms=4, label="fit: β to Phong(α)"),
             Line2D([], [], color="0.3", marker="s", mfc="none", ls="none",
                    label="reverse fit: α to Blinn(β)"),
             Line2D([], [], color="0.3", lw=0.7, label="recommended β(α, θd)"),
             Line2D([], [], color="0.3", ls=":", label="4α·cos²θd"),
             Line2D([], [], color="k", ls="--", label="β = 4α"),
             Line2D([], [], color="0.5", ls="-.", label="half-maximum match (θd = 0)"),
             Line2D([], [], color="crimson", marker="*", ls="none", ms=9,
                    label="README: 4.8 at α = 1")]
    axes[0][0].legend(loc="upper right", fontsize=7)
    axes[0][-1].legend(handles=style, loc="upper right", fontsize=7)
    fig.suptitle("Blinn-Phong exponent equivalent to Phong: β/α against α (least squares, "
                 "ks free)")
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.12, top=0.88, wspace=0.05)
    write_figure(fig, path, dpi=110)


def plot_ratio_vs_theta(rows: list[dict], cfg: Config, path: Path) -> None:
    """β/α against θd for several α, one panel per view, with the closed forms."""
    import matplotlib.pyplot as plt

    alphas = [a for a in cfg.alphas if any(abs(a - x) < 1e-9 for x in (1, 10, 100, 1000))]
    cmap = plt.get_cmap("plasma")
    t = np.linspace(0.0, max(cfg.thetas), 200)
    fig, axes = plt.subplots(1, len(cfg.views), figsize=(5.2 * len(cfg.views), 4.6),
                             sharey=True, squeeze=False)
    for ax, spec in zip(axes[0], cfg.views, strict=True):
        for i, a in enumerate(alphas):
            col = cmap(0.85 * i / max(1, len(alphas) - 1))
            fwd = select_rows(rows, spec.name, alpha=a)
            ax.plot([r["theta_d_deg"] for r in fwd], [r["ratio"] for r in fwd], "o-",
                    color=col, ms=4, lw=1.2, label=f"fit, α = {a:g}")
            ax.plot(t, candidate_ratios(a, t)["recommended"], "-", color=col, lw=0.7,
                    alpha=0.7)
        ref = candidate_ratios(1e9, t)
        ax.plot(t, ref["4α"], "k--", lw=0.9, label="β = 4α")
        ax.plot(t, ref["4α·cos²θd"], "k:", lw=0.9, label="4α·cos²θd")
        ax.plot(t, ref["2α(1+cos²θd)"], "-.", color="0.5", lw=0.9, label="2α(1+cos²θd)")
        ax.plot(t, ref["4α·cosθd"], "-", color="k", lw=1.6, alpha=0.35,
                label="4α·cosθd (derived, α→∞)")
        for td, ratio in KNOWN.values():
            ax.plot([td], [ratio], "*", color="crimson", ms=10,
                    label="README known results" if td == 22.5 else None)
        ax.set_ylim(0.0, 7.5)
        ax.set_xlabel("θd = ½·∠(L, V) (degrees)")
        ax.set_title(spec.name)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("β / α (fitted Blinn-Phong exponent over Phong exponent)")
    axes[0][0].legend(loc="lower left", fontsize=7)
    fig.suptitle("β/α against the half angle θd (thin lines: recommended mapping at that α)")
    fig.subplots_adjust(left=0.06, right=0.99, bottom=0.12, top=0.88, wspace=0.05)
    write_figure(fig, path, dpi=110)


def spec_by_name(cfg: Config, name: str) -> ViewSpec:
    return next(v for v in cfg.views if v.name == name)


def lobe_images(cfg: Config, name: str, theta_d: float, alpha: float, beta: float):
    """Images (H, W) of Phong α, best-ks Blinn at β and at 4α, and their ks/residuals."""
    spec = spec_by_name(cfg, name)
    w = cfg.display_width * (2 if spec.geometry == "teapot" else 1)
    h = int(round(w * spec.height / spec.width))
    data = load_view(spec, w, h)
    terms = {m: view_terms(data, theta_d, m).device for m in ("phong", "blinn-phong")}
    n = data.rows.size
    phong = np.asarray(_image(terms["phong"], alpha))[:n]

    def best(exponent):
        m = np.asarray(_image(terms["blinn-phong"], exponent))[:n]
        ks = float(phong @ m / (m @ m))
        return ks * m, ks, float(np.linalg.norm(phong - ks * m) / np.linalg.norm(phong))

    def to_image(values):
        img = np.zeros(h * w)
        img[data.rows * w + data.cols] = values
        return img.reshape(h, w)

    fit, ks_fit, r_fit = best(beta)
    four, ks_four, r_four = best(LARGE_ALPHA_SLOPE * alpha)
    return ([to_image(x) for x in (phong, fit, four, phong - fit, phong - four)],
            (ks_fit, r_fit, ks_four, r_four))


def plot_lobes(rows: list[dict], cfg: Config, path: Path) -> None:
    """One row per case: Phong α, Blinn at the fitted β, Blinn at 4α, and differences."""
    import matplotlib.pyplot as plt

    cases = [(n, t) for n, t in cfg.lobe_cases if select_rows(rows, n, theta_d_deg=t,
                                                              alpha=cfg.lobe_alpha)]
    fig, axes = plt.subplots(len(cases), 5, figsize=(19, 3.4 * len(cases) + 0.6),
                             squeeze=False, gridspec_kw={"left": 0.04, "right": 0.93,
                                                         "top": 1 - 0.7 / (3.4 * len(cases)),
                                                         "bottom": 0.02, "wspace": 0.1,
                                                         "hspace": 0.3})
    a = cfg.lobe_alpha
    for row_axes, (name, t) in zip(axes, cases, strict=True):
        beta = select_rows(rows, name, theta_d_deg=t, alpha=a)[0]["beta"]
        imgs, (ks_f, r_f, ks_4, r_4) = lobe_images(cfg, name, t, a, beta)
        vmax = max(float(imgs[0].max()), 1e-12)
        dmax = max(float(np.abs(imgs[3]).max()), float(np.abs(imgs[4]).max()), 1e-12)
        titles = (f"Phong α = {a:.3g}", f"Blinn β = {beta:.4g} (fit), ks = {ks_f:.3f}",
                  f"Blinn β = 4α = {4 * a:.4g}, ks = {ks_4:.3f}",
                  f"Phong − Blinn(fit): rel. RMS {r_f:.3f}",
                  f"Phong − Blinn(4α): rel. RMS {r_4:.3f}")
        for j, (ax, img, title) in enumerate(zip(row_axes, imgs, titles, strict=True)):
            if j < 3:
                im = ax.imshow(img, cmap="magma", vmin=0.0, vmax=vmax)
            else:
                im = ax.imshow(img, cmap="RdBu_r", vmin=-dmax, vmax=dmax)
            if j in (2, 4):
                fig.colorbar(im, ax=list(row_axes[:3] if j == 2 else row_axes[3:]),
                             fraction=0.03, pad=0.01,
                             label="radiance ks·S (linear)" if j == 2 else
                             "Phong − Blinn (signed, linear)")
            ax.set_title(title, fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
        row_axes[0].set_ylabel(f"{name}\nθd = {t:g}°", fontsize=9)
    fig.suptitle("Specular-only renders (grey, one directional light): Phong vs Blinn-Phong "
                 "at the fitted β and at 4α (ks least-squares in both)")
    write_figure(fig, path, dpi=100)


# --------------------------------------------------------------------------- trust

MAX_CHANGE = 0.02  # fits that move more than this at half the resolution are not trusted


def trusted(r: dict) -> bool:
    """An interior optimum that moves by at most MAX_CHANGE at half the resolution (NaN:
    not checked, quick mode)."""
    return not r["at_bound"] and not abs(r["change_half_res"]) > MAX_CHANGE


# --------------------------------------------------------------------------- main


def run(cfg: Config, out: Path, log=print) -> list[dict]:
    """Run every fit, write runs.csv, the figures and summary.md into ``out``."""
    start, cpu_start = time.perf_counter(), time.process_time()
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for spec in cfg.views:
        rows += run_view(spec, cfg, log)
    write_csv(out / "runs.csv", csv_rows(rows), CSV_FIELDS)
    plot_ratio_vs_alpha(rows, cfg, out / "ratio_vs_alpha.png")
    plot_ratio_vs_theta(rows, cfg, out / "ratio_vs_theta.png")
    plot_lobes(rows, cfg, out / "lobes.png")
    command = ". .venv/bin/activate && python experiments/phong_vs_blinn.py" + (
        " --quick" if cfg.mode == "quick" else "")
    runtime = time.perf_counter() - start
    cpu = time.process_time() - cpu_start
    defs = Definitions(select_rows=select_rows, trusted=trusted,
                       candidate_ratios=candidate_ratios, reverse_target=reverse_target,
                       eps=EPS, known=KNOWN, min_lobe_px=MIN_LOBE_PX, max_change=MAX_CHANGE)
    write_text(out / "summary.md", summary_text(defs, rows, cfg, runtime, command, cpu))
    log(f"wrote {out} ({len(rows)} fits, {runtime:.0f} s)")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_output_options(parser, "small grid (~20 s), for tests")
    args = parser.parse_args(argv)
    run(quick_config() if args.quick else full_config(), output_folder(args, "phong_vs_blinn"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

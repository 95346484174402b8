r"""The demo's numbers: its scenes, the target, the fits and everything computed from them.

Every number on the page comes from here, through the library: renders from
:func:`phongfit.render.make_shader`, the ADS terms from
:func:`phongfit.shading.shading_terms` / :func:`~phongfit.shading.combine`, the fits,
standard errors and identifiability from :func:`phongfit.fit` and its
:class:`~phongfit.FitResult` (with ``history=True``: every iterate of the
Levenberg-Marquardt solver, :mod:`phongfit._fit.history`).  The parameter vectors x are
the fitter's (``FitResult.x``, ``to_vector``); :func:`index_of` names their entries.

One number goes below the fit's face: section 6's standard error of n *forced* free,
which no fit reports (the fitter holds an unidentifiable n), from the fitter's own
information matrix and Gauss-Newton covariance (``_fit.jacobian``, ``_fit.uncertainty``)
in :func:`_lesson_compute`.

Nothing here draws or writes: :mod:`.figures` draws, :mod:`.sections` and :mod:`.live`
write the page.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import InputError
from ..metrics import relative_error
from .settings import (
    DEFAULT_MATERIAL,
    DEFAULT_SIZE,
    FIT_SOLVER,
    FREE,
    GEOMETRIES,
    LESSON_SOLVER,
    LESSON_SPOT,
    NOISE_SIGMA,
    REL_FLOOR,
    SEED,
    START,
)


@dataclass
class FitRun:
    """A fit shown frame by frame: the estimate after each solver iteration and the result."""

    xs: list[np.ndarray]  # (16,) physical vectors, xs[0] the start, xs[-1] the result
    losses: list[float]  # the page's loss (MSE over the object's pixels) of each
    result: object  # the FitResult
    kinds: list[str] = field(default_factory=list)  # each row's step kind (fit/history.py)


@dataclass
class Demo:
    """What the sections share: the scene, its compiled shader, the target and the fit."""

    scene: object
    material_name: str
    geometry: str
    truth: object  # Material
    x_true: np.ndarray
    shader: object
    target: np.ndarray  # (H, W, 4) linear RGBA, noisy
    y: np.ndarray  # (4, n) target at the G-buffer's samples
    quiet: bool
    frames: int
    main: FitRun | None = None
    lesson: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)  # numbers one section passes to a later one


def _image_spec(scene, size: int):
    width = max(8, int(round(size * 4 / 3)))
    return replace(scene.image, width=width, height=max(6, int(size)))


def demo_scene(geometry: str = "teapot", material: str = DEFAULT_MATERIAL,
               size: int = DEFAULT_SIZE):
    """The demo's scene: the built-in default scene (teapot or a unit sphere), resized."""
    from ..material import get_material
    from ..scene import Sphere, default_scene

    if geometry not in GEOMETRIES:
        raise InputError(f"--geometry: expected one of {', '.join(GEOMETRIES)}, got {geometry!r}")
    mat = get_material(material)
    scene = default_scene()
    changes = {"material": mat, "material_name": material, "image": _image_spec(scene, size)}
    if geometry == "sphere":
        changes["geometry"] = Sphere(center=(0.0, 0.0, 0.0), radius=1.0)
    return scene.replace(**changes)


def lesson_scene(scene, geometry: str):
    """Section 6's scene: the same object and camera under one moved spotlight (no visible
    highlight) and the global ambient."""
    from ..scene import SpotLight

    pos, aim = LESSON_SPOT[geometry]
    pos = np.asarray(pos, float)
    spot = SpotLight(position=pos, direction=np.asarray(aim, float) - pos, exponent=np.array(0.0),
                     attenuation=np.array([1.0, 0.0, 0.0]), ambient=np.zeros(3),
                     diffuse=np.ones(3), specular=np.ones(3), cutoff_deg=30.0)
    return scene.replace(lights=(spot,))


def material_of(x):
    """The Material of a parameter vector x."""
    from .._fit import to_material

    return to_material(np.asarray(x, float))


def shade_values(shader, x) -> np.ndarray:
    """The shader's RGBA (4, n) at the samples for the parameter vector x."""
    from ..render import as_dtype

    return np.asarray(shader(as_dtype(material_of(x), shader.dtype)), float)


def composite(shader, values: np.ndarray, background=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """The (H, W, 4) image of the samples' RGBA ``values`` (4, n) over ``background``."""
    return np.asarray(shader.gbuffer.composite(np.asarray(values, np.float32).T, background),
                      float)


def page_loss(values: np.ndarray, y: np.ndarray) -> float:
    """The page's loss: mean squared RGB difference over the object's pixels."""
    return float(np.mean((np.asarray(values)[:3] - np.asarray(y)[:3]) ** 2))


@functools.cache
def _jitted():
    """The demo's jitted helpers (built once; each compiles once per scene structure)."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from ..shading import combine, shading_terms

    terms = jax.jit(shading_terms, static_argnums=0)

    def landscape(terms_, material, y, ks_scale, log_n):
        """MSE over a grid of (ks scale, log n), vmapped in batches (lax.map)."""
        def one(p):
            m = dataclasses.replace(material, specular=material.specular * p[0],
                                    shininess=jnp.exp(p[1]))
            v = combine(terms_, m)
            return jnp.mean((v[:3] - y[:3]) ** 2)

        return jax.lax.map(one, jnp.stack([ks_scale, log_n], axis=1), batch_size=64)

    def specular(terms_, n):
        return terms_.specular(n)

    return {"terms": terms, "landscape": jax.jit(landscape), "specular": jax.jit(specular)}


def shading_terms_of(shader, scene):
    """The material-independent shading terms of ``shader``'s samples."""
    import jax.numpy as jnp

    from ..render import as_dtype

    gb, dt = shader.gbuffer, shader.dtype
    fields = [jnp.asarray(a.T, dt) for a in (gb.normal, gb.view, gb.position)]
    return _jitted()["terms"](shader.plan, *fields, as_dtype(scene.lights, dt),
                              jnp.asarray(scene.global_ambient, dt))


def _noisy_target(shader, x_true, sigma: float, seed: int) -> np.ndarray:
    clean = composite(shader, shade_values(shader, x_true))
    rng = np.random.default_rng(seed)
    covered = clean[..., 3:4] > 0
    noisy = clean.copy()
    noisy[..., :3] += np.where(covered, rng.normal(0.0, sigma, clean[..., :3].shape), 0.0)
    return noisy


def start_material():
    """The fit's start, :data:`START` as a Material."""
    from ..scene import material_from_dict

    return material_from_dict(START)[0]


def _fit_history(shader, scene, target, y) -> FitRun:
    """The fit from :data:`START` with every iteration recorded (``history=True``)."""
    from .._fit import fit

    result = fit(target, scene, solver=FIT_SOLVER, free=list(FREE), start=start_material(),
                 noise_sigma=NOISE_SIGMA, seed=SEED, history=True)
    rows = result.history["iterations"]
    xs = [np.asarray(r["x"], float) for r in rows]
    return FitRun(xs=xs, losses=[page_loss(shade_values(shader, x), y) for x in xs], result=result,
                  kinds=[r["kind"] for r in rows])


def free_names(result) -> list[str]:
    """The names of the parameters ``result`` fitted (the rest it held)."""
    from .._fit import NAMES

    return [n for n, f in zip(NAMES, result.free, strict=True) if f]


def index_of(name: str) -> int:
    """The position of parameter ``name`` (e.g. ``"ks.r"``) in a parameter vector."""
    from .._fit import NAMES

    return NAMES.index(name)


def _free_idx() -> list[int]:
    return [index_of(n) for n in FREE]


def relative_errors(xs, x_true) -> np.ndarray:
    """|x − truth| / max(|truth|, REL_FLOOR) of the free parameters, per row of ``xs``."""
    idx = _free_idx()
    xs = np.atleast_2d(np.asarray(xs, float))
    return relative_error(xs[:, idx], x_true[idx], floor=REL_FLOOR)


def landscape(shader, scene, y, base_x, ks_range, logn_range, grid: int):
    """Loss on a (ks scale, log n) grid around ``base_x`` (its ks scaled, n replaced)."""
    import jax.numpy as jnp

    from ..render import as_dtype

    terms = shading_terms_of(shader, scene)
    s = np.linspace(*ks_range, grid)
    t = np.linspace(*logn_range, grid)
    S, T = np.meshgrid(s, t)  # rows: log n, columns: ks scale
    dt = shader.dtype
    loss = _jitted()["landscape"](terms, as_dtype(material_of(base_x), dt), jnp.asarray(y, dt),
                                  jnp.asarray(S.ravel(), dt), jnp.asarray(T.ravel(), dt))
    return s, t, np.asarray(loss, float).reshape(S.shape), terms


def ks_mean(x) -> float:
    """The mean of x's specular R, G, B (the landscapes' ks axis)."""
    return float(np.mean(np.asarray(x)[[index_of("ks.r"), index_of("ks.g"), index_of("ks.b")]]))


def landscape_ranges(x_true, xs):
    """The (ks scale, log n) ranges of a landscape holding the truth and the path ``xs``."""
    ks_t = ks_mean(x_true)
    n_t = float(x_true[index_of("shininess")])
    ks_all = [ks_t] + [ks_mean(x) for x in xs]
    n_all = [n_t] + [float(np.asarray(x)[index_of("shininess")]) for x in xs]
    hi = max(2.0, 1.15 * max(ks_all) / max(ks_t, 1e-9))
    lo_n = max(0.3, 0.7 * min(n_all))
    hi_n = max(4 * n_t, 1.4 * max(n_all))
    return (0.0, hi), (math.log(lo_n), math.log(hi_n))


def correlation(result, a: str, b: str) -> float | None:
    """The fit's correlation of parameters ``a`` and ``b`` (None unless both were fitted)."""
    names = result.correlation.get("names", [])
    if a in names and b in names:
        return float(np.asarray(result.correlation["matrix"])[names.index(a), names.index(b)])
    return None


def _lesson_compute(demo: Demo) -> dict:
    """Section 6's numbers: the moved light's target, the fit from the recovered material,
    the largest specular contribution, and n's standard error if it were forced free."""
    from .._fit import View, build_problem, fit, to_vector
    from .._fit.jacobian import information
    from .._fit.uncertainty import gauss_newton
    from ..render import make_shader

    scene = lesson_scene(demo.scene, demo.geometry)
    shader = make_shader(scene)
    target = _noisy_target(shader, demo.x_true, NOISE_SIGMA, SEED + 1)
    y = shader.gbuffer.select(target).T
    start = demo.main.result.material
    result = fit(target, scene, solver=LESSON_SOLVER, free=list(FREE), start=start,
                 noise_sigma=NOISE_SIGMA, seed=SEED, history=True)
    rows = result.history["iterations"]
    xs = [to_vector(start)] + [np.asarray(r["x"], float) for r in rows[1:]]
    run = FitRun(xs=xs, losses=[page_loss(shade_values(shader, x), y) for x in xs], result=result,
                 kinds=[r["kind"] for r in rows])
    terms = shading_terms_of(shader, scene)
    j = index_of("shininess")
    ks = demo.x_true[[index_of("ks.r"), index_of("ks.g"), index_of("ks.b")]]
    spec = np.asarray(_jitted()["specular"](terms, np.float32(demo.x_true[j]))) \
        if terms.spec_weight is not None else np.zeros((3, 1))
    max_spec = float(np.max(ks[:, None] * spec))
    lit = float(np.mean(np.asarray(terms.diffuse).max(axis=0) > 0.05)) \
        if terms.diffuse is not None else 0.0
    # The standard error n would have if it were forced free at the solution (the library's
    # information matrix and Gauss-Newton covariance, as the fitter computes them).
    problem, _ = build_problem([View(target, scene, sigma=NOISE_SIGMA)])
    x = np.asarray(result.x, float)
    info = information(problem, x)
    forced = np.zeros(len(x), bool)
    forced[[index_of(n) for n in FREE]] = True
    unc = gauss_newton(np.asarray(info.F), forced, x, rss=float(info.rss),
                       entries=int(info.entries), inv_w2=float(info.inv_w2), sigma_known=True)
    return {"scene": scene, "shader": shader, "target": target, "y": y, "run": run,
            "max_spec": max_spec, "lit": lit, "forced_se": unc.stderr}


def variation_along_n(s, t, loss, ks_scale: float, n_lo: float, n_hi: float) -> float:
    """Range of the loss along n in [n_lo, n_hi] at the grid column nearest ``ks_scale``."""
    col = int(np.argmin(np.abs(s - ks_scale)))
    rows = (t >= math.log(n_lo)) & (t <= math.log(n_hi))
    return float(np.ptp(loss[rows, col])) if rows.any() else float("nan")


def _lesson_live(demo: Demo) -> dict:
    """The identifiability widget: the lesson's spotlight, aimed at the point of the
    surface that mirrors it into the eye (slider 0, a highlight) or as in section 6 (slider
    1, none), and the library's Gauss-Newton standard error of n at slider 0 (a check of
    the page's own computation)."""
    from .._fit import View, cramer_rao
    from ..render import make_shader
    from ..scene import light_to_dict

    spot = demo.lesson["scene"].lights[0]
    gb = demo.shader.gbuffer
    pos = np.asarray(spot.position, float)
    to_light = pos[None] - gb.position
    to_light /= np.linalg.norm(to_light, axis=1, keepdims=True)
    half = to_light + gb.view
    half /= np.linalg.norm(half, axis=1, keepdims=True)
    facing = np.einsum("ij,ij->i", gb.normal, to_light) > 0
    score = np.where(facing, np.einsum("ij,ij->i", gb.normal, half), -np.inf)
    aim_highlight = gb.position[int(np.argmax(score))]
    aim_hidden = pos + np.asarray(spot.direction, float)
    lit = demo.lesson["scene"].replace(lights=(replace(spot, direction=aim_highlight - pos),))
    clean = composite(make_shader(lit), shade_values(make_shader(lit), demo.x_true))
    se = cramer_rao([View(clean, lit)], material_of(demo.x_true), NOISE_SIGMA, free=list(FREE))
    return {"spot": light_to_dict(spot), "aim_highlight": aim_highlight.tolist(),
            "aim_hidden": aim_hidden.tolist(), "sigma": NOISE_SIGMA,
            "library_se_highlight": se.get("shininess")}


def _phong_table(demo: Demo) -> dict:
    """α on the page's slider and the Blinn-Phong exponent of
    :func:`~phongfit.convert.phong_to_blinn_exponent` at the scene's θd (key light, view
    towards the camera target)."""
    from ..convert import half_angle_deg, phong_to_blinn_exponent
    from ..scene import DirectionalLight

    cam = demo.scene.camera
    key = next((x for x in demo.scene.lights if isinstance(x, DirectionalLight)), None)
    view = np.asarray(cam.eye, float) - np.asarray(cam.target, float)
    theta = half_angle_deg(-np.asarray(key.direction, float), view) if key is not None else 0.0
    alpha = np.unique(np.concatenate([np.geomspace(1, 1000, 61),
                                      [float(demo.x_true[index_of("shininess")])]]))
    beta = np.asarray(phong_to_blinn_exponent(alpha, theta), float)
    start = int(np.argmin(np.abs(alpha - demo.x_true[index_of("shininess")])))
    return {"theta_d_deg": theta, "alpha": alpha.tolist(), "beta": beta.tolist(),
            "start": start}

def phong_renders(demo: Demo) -> dict:
    """Section 7's renders: the true material under Phong and under Blinn-Phong at α and
    4α (α the true shininess), keyed (model, "1" | "4"), and both shaders."""
    from ..render import make_shader

    phong = make_shader(demo.scene.replace(model="phong"))
    blinn = demo.shader
    j = index_of("shininess")
    alpha = float(demo.x_true[j])
    renders = {}
    for k, mult in (("1", 1.0), ("4", 4.0)):
        x = demo.x_true.copy()
        x[j] = alpha * mult
        renders[("phong", k)] = shade_values(phong, x)
        renders[("blinn", k)] = shade_values(blinn, x)
    return {"phong": phong, "blinn": blinn, "alpha": alpha, "renders": renders}


def rms_difference(a: np.ndarray, b: np.ndarray) -> float:
    """√(mean (a − b)²) over the RGB of two (4, n) renders."""
    return float(np.sqrt(np.mean((a[:3] - b[:3]) ** 2)))


def ads_decomposition(demo: Demo) -> dict:
    """Section 8: the true material's ambient (with the emission), diffuse and specular
    parts at the samples (each (3, n)) from the renderer's shading terms, the render's RGB
    and alpha, and the largest |ambient + diffuse + specular − render|."""
    shader, x = demo.shader, demo.x_true
    terms = shading_terms_of(shader, demo.scene)
    m = material_of(x)
    col = lambda v: np.asarray(v, float)[:3, None]  # noqa: E731
    n = terms.num_samples
    zero = np.zeros((3, n))
    emission = np.broadcast_to(col(m.emission), (3, n))
    ambient = col(m.ambient) * np.asarray(terms.ambient) if terms.ambient is not None else zero
    diffuse = col(m.diffuse) * np.asarray(terms.diffuse) if terms.diffuse is not None else zero
    spec = np.asarray(_jitted()["specular"](terms, np.float32(m.shininess))) \
        if terms.spec_weight is not None else zero
    specular = col(m.specular) * spec
    render = shade_values(shader, x)
    total = emission + ambient + diffuse + specular
    return {"ambient": emission + ambient, "diffuse": diffuse, "specular": specular,
            "render": render[:3], "alpha": render[3:4],
            "max_abs_error": float(np.max(np.abs(total - render[:3]))),
            "emits": bool(np.any(np.asarray(m.emission) != 0))}


def build_demo(scene, material: str, geometry: str, quiet: bool, frames: int, progress) -> Demo:
    """Render the target and run the two fits (the heavy part)."""
    from .._fit import to_vector
    from ..render import make_shader

    shader = make_shader(scene)
    x_true = to_vector(scene.material)
    target = _noisy_target(shader, x_true, NOISE_SIGMA, SEED)
    y = shader.gbuffer.select(target).T
    progress.advance(note="target")
    demo = Demo(scene=scene, material_name=material, geometry=geometry, truth=scene.material,
                x_true=x_true, shader=shader, target=target, y=y, quiet=quiet, frames=frames)
    demo.main = _fit_history(shader, scene, target, y)
    progress.advance(note="fit")
    demo.lesson = _lesson_compute(demo)
    demo.notes["lesson_live"] = _lesson_live(demo)
    demo.notes["library_se_highlight"] = demo.notes["lesson_live"]["library_se_highlight"]
    table = _phong_table(demo)
    demo.notes.update(phong_table=table, theta_d_deg=table["theta_d_deg"],
                      phong_alpha=table["alpha"], phong_start=table["start"])
    progress.advance(note="fit without highlight")
    return demo


__all__ = ["FitRun", "Demo", "demo_scene", "lesson_scene", "material_of", "shade_values",
           "composite", "page_loss", "shading_terms_of", "start_material", "free_names",
           "index_of", "relative_errors", "landscape", "ks_mean", "landscape_ranges",
           "correlation", "variation_along_n", "phong_renders", "rms_difference",
           "ads_decomposition", "build_demo"]

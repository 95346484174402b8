r"""``phongfit demo``: a self-contained teaching web page about ADS shading and fitting.

:func:`run_demo` renders a built-in scene (the default scene's gold Utah teapot, or a
sphere, under its global ambient, directional, spot and tube lights), fits the material
back from a noisy render and writes ``DIR/index.html`` with its images in ``DIR/assets/``
(PNG figures and the fit animation ``fit.gif``).  The page opens offline from ``file://``:
no external files, relative links only.  Without JavaScript it is a static report; with
it, ``assets/shade.js`` (a port of the lighting equation, checked against ``phongfit
render`` in ``tests/test_demo_browser.py``) re-renders the embedded G-buffer
(``assets/data.js``) live, and ``assets/app.js`` drives the interactive parts.  Its
sections:

1. the scene (a 3-D schematic with the lights) and the target image;
2. be the optimiser (the live view ``<canvas id="live">`` with sliders, loss and relative
   errors; the fit's recorded iterations played back) and the fit converging
   (animation: estimate, target, signed residual);
3. loss and every parameter against iteration, true values dashed;
4. table: true, recovered, standard error, relative error;
5. the loss landscape over (ks, shininess) with the optimiser's path;
6. identifiability: the lights moved so that no highlight is visible;
7. Phong against Blinn-Phong at α and 4α;
8. the ADS decomposition, with the measured error of ambient + diffuse + specular.

Every number comes from the library: renders from :func:`phongfit.render.make_shader`,
the ADS terms from :func:`phongfit.shading.shading_terms` / :func:`~phongfit.shading.combine`,
the fit, standard errors and identifiability from :func:`phongfit._fit.fit`.  The
animation and the page's playback show the Levenberg-Marquardt fit's own iterations,
recorded by ``fit(..., solver="lm", history=True)`` (:mod:`phongfit._fit.history`): one
frame per iteration the solver took, no restarts.  Section 6 runs the same solver to
convergence without a highlight.  The URL fragment
``index.html#ka=r,g,b&kd=r,g,b&ks=r,g,b&n=x&model=blinn-phong|phong`` sets the live
material; ``assets/scene.json`` is the scene the live view draws (its material aside).

Each section is one small function returning a :class:`Fragment` (HTML + the files it
wrote).  The page is built in a temporary folder beside ``DIR`` and moved into place
at the end (:func:`_publish`), so a failure never leaves a half-written page.
"""

from __future__ import annotations

import base64
import functools
import html
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ._x64 import scoped
from .errors import InputError

DEFAULT_DIR = "phongfit-demo"
DEFAULT_MATERIAL = "gold"
GEOMETRIES = ("teapot", "sphere")
DEFAULT_SIZE = 160  # image height in pixels (width 4/3 of it, as the default scene)
NOISE_SIGMA = 0.005  # Gaussian noise added to the target (linear units)
SEED = 0
FIT_SOLVER = "lm"  # its iterations are recorded (fit(..., history=True))
LESSON_SOLVER = "lm"
MAX_FRAMES = 24  # animation frames at most (the fit's iterations, evenly thinned beyond)
FREE = ("ka.r", "ka.g", "ka.b", "kd.r", "kd.g", "kd.b", "ks.r", "ks.g", "ks.b", "shininess")
# The start: a dull grey plastic with a broad, dim highlight, far from gold (its
# brightest pixel stays below 1: nothing saturates; section 2 says the measured value).
START = {"ambient": [0.1, 0.1, 0.1, 1.0], "diffuse": [0.35, 0.35, 0.35, 1.0],
         "specular": [0.25, 0.25, 0.25, 1.0], "shininess": 4.0}
SHININESS_RANGE = (0.1, 10000.0)  # the page's log slider
PLAYBACK_MS = 700  # per iteration in the page's playback
WEB = Path(__file__).parent / "web"  # shade.js, app.js
LANDSCAPE_GRID = 36  # points per axis of the loss landscape
ASSETS = "assets"
NARROW_PAGE_PX = 752  # the content width of an 800 px wide window (1.5em padding)
MIN_TEXT_PX = 11.0  # smallest text of a figure there
BACKGROUND = (0.13, 0.13, 0.14)  # display background of renders (sRGB)

# Section 6: on a smooth convex surface every directional or point light makes a
# highlight where N = H, so the "moved" light is a spotlight whose cone misses that
# point.  (position, aim) per geometry, cutoff 30° as the default scene's spot.
LESSON_SPOT = {
    "teapot": ((0.4, 1.39, 0.69), (1.0, 0.4, 1.0)),
    "sphere": ((0.41, 0.86, 2.31), (-1.5, 0.8, 1.0)),
}


# --------------------------------------------------------------------------- small types


@dataclass
class Fragment:
    """One section of the page: its id, title, HTML body and the files it wrote."""

    id: str
    title: str
    html: str
    files: list[str] = field(default_factory=list)


@dataclass
class _Assets:
    """The asset folder being written; names are relative to the page."""

    root: Path
    written: list[str] = field(default_factory=list)

    def path(self, name: str) -> tuple[Path, str]:
        rel = f"{ASSETS}/{name}"
        self.written.append(rel)
        return self.root / rel, rel

    def figure(self, name: str, fig, dpi: int = 100) -> str:
        """Save ``fig``; its smallest text must be >= :data:`MIN_TEXT_PX` pixels on a
        page :data:`NARROW_PAGE_PX` wide, where the figure is shown at most that wide."""
        from matplotlib.text import Text

        sizes = [t.get_fontsize() for t in fig.findobj(Text) if t.get_visible()
                 and t.get_text().strip()]
        width = fig.get_figwidth() * dpi
        smallest = min(sizes, default=12) * dpi / 72 * min(1.0, NARROW_PAGE_PX / width)
        if smallest < MIN_TEXT_PX:
            raise RuntimeError(f"demo: {name}: text of {smallest:.1f} px at a "
                               f"{NARROW_PAGE_PX} px wide page")
        p, rel = self.path(name)
        fig.savefig(p, dpi=dpi, facecolor="white")
        return rel

    def rgb(self, name: str, image: np.ndarray) -> str:
        from PIL import Image

        p, rel = self.path(name)
        Image.fromarray(_to_uint8(image)).save(p, optimize=True)
        return rel

    def gif(self, name: str, frames: list[np.ndarray], durations: list[int]) -> str:
        from PIL import Image

        p, rel = self.path(name)
        imgs = [Image.fromarray(_to_uint8(f)).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
                for f in frames]
        imgs[0].save(p, save_all=True, append_images=imgs[1:], duration=durations, loop=0,
                     disposal=1, optimize=False)
        return rel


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


# --------------------------------------------------------------------------- display helpers


def _to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(image, float) * 255.0), 0, 255).astype(np.uint8)


def _display(image: np.ndarray, background=BACKGROUND) -> np.ndarray:
    """Linear straight RGBA (H, W, 4) → sRGB RGB in [0, 1] over ``background``."""
    from .io import srgb_encode

    rgb = srgb_encode(np.clip(np.asarray(image[..., :3], float), 0.0, 1.0))
    a = np.clip(np.asarray(image[..., 3:4], float), 0.0, 1.0)
    return rgb * a + np.asarray(background, float) * (1.0 - a)


def _heat(signed: np.ndarray, scale: float, mask: np.ndarray) -> np.ndarray:
    """A signed field (H, W) as RGB (red positive, blue negative) on a grey background."""
    from matplotlib import colormaps

    t = np.clip(0.5 + 0.5 * signed / max(scale, 1e-12), 0.0, 1.0)
    rgb = colormaps["RdBu_r"](t)[..., :3]
    return np.where(mask[..., None], rgb, np.asarray(BACKGROUND))


def _log_ticks(axis) -> None:
    """A log axis with a few plain-number labels and unlabelled minor ticks."""
    from matplotlib.ticker import LogLocator, NullFormatter, StrMethodFormatter

    axis.set_major_locator(LogLocator(base=10, numticks=5))
    axis.set_major_formatter(StrMethodFormatter("{x:g}"))
    axis.set_minor_formatter(NullFormatter())


def _figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), layout="constrained")


def _fmt(v: float | None, digits: int = 4) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    return f"{v:.{digits}g}"


def _esc(s: str) -> str:
    return html.escape(str(s), quote=True)


def _img(src: str, alt: str, cls: str = "") -> str:
    c = f' class="{cls}"' if cls else ""
    return f'<img src="{_esc(src)}" alt="{_esc(alt)}"{c}>'


def _para(*sentences: str) -> str:
    return "<p>" + " ".join(sentences) + "</p>"


# --------------------------------------------------------------------------- library glue


def _image_spec(scene, size: int):
    width = max(8, int(round(size * 4 / 3)))
    return replace(scene.image, width=width, height=max(6, int(size)))


def demo_scene(geometry: str = "teapot", material: str = DEFAULT_MATERIAL,
               size: int = DEFAULT_SIZE):
    """The demo's scene: the built-in default scene (teapot or a unit sphere), resized."""
    from .material import get_material
    from .scene import Sphere, default_scene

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
    from .scene import SpotLight

    pos, aim = LESSON_SPOT[geometry]
    pos = np.asarray(pos, float)
    spot = SpotLight(position=pos, direction=np.asarray(aim, float) - pos, exponent=np.array(0.0),
                     attenuation=np.array([1.0, 0.0, 0.0]), ambient=np.zeros(3),
                     diffuse=np.ones(3), specular=np.ones(3), cutoff_deg=30.0)
    return scene.replace(lights=(spot,))


def _material(x):
    from ._fit import to_material

    return to_material(np.asarray(x, float))


def _values(shader, x) -> np.ndarray:
    """The shader's RGBA (4, n) at the samples for the parameter vector x."""
    from .render import as_dtype

    return np.asarray(shader(as_dtype(_material(x), shader.dtype)), float)


def _image(shader, values: np.ndarray, background=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    return np.asarray(shader.gbuffer.composite(np.asarray(values, np.float32).T, background),
                      float)


def _loss(values: np.ndarray, y: np.ndarray) -> float:
    """The page's loss: mean squared RGB difference over the object's pixels."""
    return float(np.mean((np.asarray(values)[:3] - np.asarray(y)[:3]) ** 2))


@functools.cache
def _jitted():
    """The demo's jitted helpers (built once; each compiles once per scene structure)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from .shading import combine, shading_terms

    terms = jax.jit(shading_terms, static_argnums=0)

    def landscape(terms_, material, y, ks_scale, log_n):
        """MSE over a grid of (ks scale, log n), vmapped in batches (lax.map)."""
        def one(p):
            m = eqx.tree_at(lambda m: (m.specular, m.shininess), material,
                            (material.specular * p[0], jnp.exp(p[1])))
            v = combine(terms_, m)
            return jnp.mean((v[:3] - y[:3]) ** 2)

        return jax.lax.map(one, jnp.stack([ks_scale, log_n], axis=1), batch_size=64)

    def specular(terms_, n):
        return terms_.specular(n)

    return {"terms": terms, "landscape": jax.jit(landscape), "specular": jax.jit(specular)}


def _terms(shader, scene):
    """The material-independent shading terms of ``shader``'s samples."""
    import jax.numpy as jnp

    from .render import as_dtype

    gb, dt = shader.gbuffer, shader.dtype
    fields = [jnp.asarray(a.T, dt) for a in (gb.normal, gb.view, gb.position)]
    return _jitted()["terms"](shader.plan, *fields, as_dtype(scene.lights, dt),
                              jnp.asarray(scene.global_ambient, dt))


def _noisy_target(shader, x_true, sigma: float, seed: int) -> np.ndarray:
    clean = _image(shader, _values(shader, x_true))
    rng = np.random.default_rng(seed)
    covered = clean[..., 3:4] > 0
    noisy = clean.copy()
    noisy[..., :3] += np.where(covered, rng.normal(0.0, sigma, clean[..., :3].shape), 0.0)
    return noisy


def start_material():
    """The fit's start, :data:`START` as a Material."""
    from .scene import material_from_dict

    return material_from_dict(START)[0]


def _fit_history(shader, scene, target, y) -> FitRun:
    """The fit from :data:`START` with every iteration recorded (``history=True``)."""
    from ._fit import fit

    result = fit(target, scene, solver=FIT_SOLVER, free=list(FREE), start=start_material(),
                 noise_sigma=NOISE_SIGMA, seed=SEED, history=True)
    rows = result.history["iterations"]
    xs = [np.asarray(r["x"], float) for r in rows]
    return FitRun(xs=xs, losses=[_loss(_values(shader, x), y) for x in xs], result=result,
                  kinds=[r["kind"] for r in rows])


def _free_names(result) -> list[str]:
    from ._fit import NAMES

    return [n for n, f in zip(NAMES, result.free, strict=True) if f]


def _index(name: str) -> int:
    from ._fit import NAMES

    return NAMES.index(name)


# --------------------------------------------------------------------------- section 1: scene


def _cone(ax, P, apex, axis, cutoff_deg: float, length: float, colour) -> None:
    """A spotlight's cone on a 3-D axes: translucent surface, rim and four edges."""
    t = math.tan(math.radians(cutoff_deg))
    u = np.cross(axis, [0.0, 1.0, 0.0] if abs(axis[1]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    phi = np.linspace(0, 2 * np.pi, 33)
    rim = apex + length * (axis[None] + t * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v))
    s = np.linspace(0, 1, 2)[:, None, None]
    surf = apex + s * (rim[None] - apex)  # (2, 33, 3)
    ax.plot_surface(*P(surf), color=colour, alpha=0.15, linewidth=0, shade=False)
    ax.plot(*P(rim), color=colour, linewidth=1.0)
    for k in range(0, 32, 8):
        ax.plot(*P(np.stack([apex, rim[k]])), color=colour, linewidth=0.9, linestyle="--")


def _schematic(ax, scene) -> None:
    """A 3-D schematic of the scene on ``ax``: the object (in its material's diffuse +
    ambient colour), the lights (the spotlight with its cone) and the camera.

    Plot axes: (x, −z, y) of the scene, so that the scene's up (y) is up on the plot."""
    from .io import srgb_encode

    m = scene.material
    base = np.clip(np.asarray(m.diffuse, float)[:3] + np.asarray(m.ambient, float)[:3], 0, 1)
    colour = tuple(float(v) for v in srgb_encode(base))
    edge = tuple(0.6 * c for c in colour)
    from .scene import DirectionalLight, PointLight, Sphere, SpotLight, Teapot, TubeLight

    def P(p):
        p = np.asarray(p, float)
        return p[..., 0], -p[..., 2], p[..., 1]

    g = scene.geometry
    if isinstance(g, Teapot):
        from .geometry.teapot import tessellate_teapot

        mesh = tessellate_teapot(g.size, 4)
        X, Y, Z = P(mesh.vertices)
        ax.plot_trisurf(X, Y, Z, triangles=mesh.faces, color=colour, alpha=0.85,
                        linewidth=0.1, edgecolor=edge, shade=True)
    elif isinstance(g, Sphere):
        u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 30), np.linspace(0, np.pi, 16))
        pts = np.stack([np.cos(u) * np.sin(v), np.cos(v), np.sin(u) * np.sin(v)], -1)
        X, Y, Z = P(np.asarray(g.center) + g.radius * pts)
        ax.plot_surface(X, Y, Z, color=colour, alpha=0.85, linewidth=0, shade=True)
    target = np.asarray(scene.camera.target, float)
    for i, light in enumerate(scene.lights):
        c = f"C{i}"
        if isinstance(light, DirectionalLight):
            d = np.asarray(light.direction, float)
            d = d / np.linalg.norm(d)
            tail = target - 3.0 * d
            ax.quiver(*P(tail), *P(1.8 * d), color=c, linewidth=3, arrow_length_ratio=0.25)
            ax.text(*P(tail), " directional", color=c, fontsize=9)
        elif isinstance(light, SpotLight):
            p = np.asarray(light.position, float)
            d = np.asarray(light.direction, float)
            d = d / np.linalg.norm(d)
            ax.scatter(*P(p), color=c, s=50, marker="o")
            ax.quiver(*P(p), *P(1.2 * d), color=c, linewidth=2, arrow_length_ratio=0.25)
            if light.cutoff_deg < 90:  # the cone, down to the object's depth along the axis
                _cone(ax, P, p, d, light.cutoff_deg,
                      max(float(np.dot(target - p, d)), 1.0), c)
            ax.text(*P(p), f" spot ({light.cutoff_deg:g}°)", color=c, fontsize=9)
        elif isinstance(light, TubeLight):
            seg = np.stack([np.asarray(light.start, float), np.asarray(light.end, float)])
            ax.plot(*P(seg), color=c, linewidth=4)
            ax.text(*P(seg[1]), f" tube ({light.samples} samples)", color=c, fontsize=9)
        elif isinstance(light, PointLight):
            ax.scatter(*P(light.position), color=c, s=50, marker="*")
            ax.text(*P(light.position), " point", color=c, fontsize=9)
    eye = np.asarray(scene.camera.eye, float)
    ax.scatter(*P(eye), color="k", s=60, marker="s")
    ax.plot(*P(np.stack([eye, target])), color="k", linewidth=0.8, linestyle=":")
    ax.text(*P(eye), " camera (viewer)", color="k", fontsize=9)
    ax.set_xlim(-3, 3)
    ax.set_ylim(-5, 3)
    ax.set_zlim(-1.5, 3.5)
    ax.set_box_aspect((6, 8, 5))
    ax.view_init(elev=22, azim=-35)
    ax.set_xlabel("x")
    ax.set_ylabel("−z")
    ax.set_zlabel("y (up)")
    ax.tick_params(labelsize=8.5)


def section_scene(demo: Demo, assets: _Assets) -> Fragment:
    scene = demo.scene
    fig = _figure(6.0, 4.3)
    ax = fig.add_subplot(projection="3d")
    _schematic(ax, scene)
    ga = scene.global_ambient
    ax.set_title(f"global ambient {ga[0]:g}, {ga[1]:g}, {ga[2]:g} (reaches everywhere)",
                 fontsize=10)
    schematic = assets.figure("scene.png", fig)
    target = assets.rgb("target.png", _display(demo.target))
    m = demo.truth
    kinds = ", ".join(sorted({type(x).__name__.replace("Light", "").lower()
                              for x in scene.lights}))
    text = _para(
        f"A lighting model needs the light sources, the material, the location of the viewer "
        f"and the surface orientation. Here a {_esc(demo.material_name)} {demo.geometry} is lit "
        f"by the global ambient light and by {len(scene.lights)} light sources ({kinds}): "
        "arrows show where the directional light travels and the spotlight points (its cone "
        "drawn to the object's depth), the bar is the distributed (tube) light, the object is "
        "drawn in its diffuse + ambient colour, and the camera is a local viewer.",
        f"The target image is what the renderer computes with the true material "
        f"(shininess {float(m.shininess):g}, model {scene.model}), plus Gaussian noise of "
        f"σ = {NOISE_SIGMA:g} like a real photograph; the fit must recover the material from "
        "it alone.")
    body = (text + '<div class="row">'
            + _img(schematic, "3-D schematic of the scene: the object at the origin, the "
                   "directional light as an arrow, the spotlight with its cone, the tube light "
                   "as a bar and the camera as a square") +
            _img(target, f"target image: the {demo.material_name} {demo.geometry} rendered "
                 "with the true material plus noise", "render") + "</div>")
    return Fragment("scene", "1. The scene and the target", body, [schematic, target])


# --------------------------------------------------------------------------- section 2: animation


def _residual_scale(demo: Demo) -> float:
    first = _values(demo.shader, demo.main.xs[0])
    r = np.mean(first[:3] - demo.y[:3], axis=0)
    return float(max(np.quantile(np.abs(r), 0.98), 0.02))


def _frame(demo: Demo, x, step: int, loss: float, scale: float, upscale: int) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    values = _values(demo.shader, x)
    est = _display(_image(demo.shader, values))
    tgt = _display(demo.target)
    mask = demo.shader.gbuffer.coverage > 0
    resid_samples = np.mean(values[:3] - demo.y[:3], axis=0)
    resid = np.zeros(mask.shape)
    resid.reshape(-1)[demo.shader.gbuffer.pixel_index] = resid_samples
    heat = _heat(resid, scale, mask)
    gap = np.ones((est.shape[0], 4, 3))
    row = np.concatenate([est, gap, tgt, gap, heat], axis=1)
    if upscale > 1:
        row = np.repeat(np.repeat(row, upscale, axis=0), upscale, axis=1)
    header = 22
    canvas = np.ones((row.shape[0] + header, row.shape[1], 3))
    canvas[header:] = row
    img = Image.fromarray(_to_uint8(canvas))
    draw = ImageDraw.Draw(img)
    try:
        font = ImageFont.load_default(size=12)
    except TypeError:  # old Pillow
        font = ImageFont.load_default()
    w = (row.shape[1] - 8 * upscale) // 3
    labels = [f"estimate, step {step}", "target", f"residual (±{scale:.2g})"]
    for i, label in enumerate(labels):
        draw.text((i * (w + 4 * upscale) + 3, 4), label, fill=(0, 0, 0), font=font)
    if img.width > 450:
        draw.text((img.width - 3, 4), f"loss {loss:.2e}", fill=(90, 90, 90), font=font,
                  anchor="ra")
    return np.asarray(img, float) / 255.0


def _shown_frames(count: int, most: int) -> list[int]:
    """Indices of the iterations shown in the GIF: all, or ``most`` evenly spaced ones
    (the first and the last always)."""
    if count <= most:
        return list(range(count))
    return sorted({int(round(v)) for v in np.linspace(0, count - 1, most)})


def _slider(param: str, label: str, value: float) -> str:
    key = param.replace(".", "-")
    return (f'<label>{_esc(label)} <input type="range" min="0" max="1" step="0.001" '
            f'value="{value:.3f}" data-param="{param}" aria-label="{_esc(param)}"> '
            f'<output id="v-{key}"></output></label>')


def _live_controls(demo: Demo) -> str:
    """The live view, its controls and the playback (hidden until app.js runs)."""
    w, h = demo.scene.image.width, demo.scene.image.height
    groups = []
    for g, title in (("ka", "ambient ka"), ("kd", "diffuse kd"), ("ks", "specular ks")):
        sliders = "".join(_slider(f"{g}.{c}", c.upper(), 0.0) for c in "rgb")
        groups.append(f'<fieldset><legend>{title} <input type="color" id="pick-{g}" '
                      f'aria-label="{g} as a colour"></legend>{sliders}</fieldset>')
    lo, hi = SHININESS_RANGE
    groups.append(
        '<fieldset><legend>shininess n (log scale)</legend><label>n <input type="range" '
        'id="n-slider" min="0" max="1000" step="1" aria-label="shininess"> <output '
        f'id="n-value"></output></label><span class="small">{lo:g} … {hi:g}</span></fieldset>')
    groups.append(
        '<fieldset><legend>model and light</legend><label>model <select id="model">'
        '<option value="blinn-phong">Blinn-Phong (N·H)^n</option><option value="phong">'
        'Phong (R·V)^n</option></select></label><div id="light-controls"><label>key light '
        'azimuth <input type="range" id="light-az" min="-180" max="180" step="1"></label>'
        '<label>elevation <input type="range" id="light-el" min="-89" max="89" step="1">'
        '</label> <output id="light-value"></output></div></fieldset>')
    rel = "".join(f'<span>{_esc(n)} <b id="rel-{n.replace(".", "-")}">—</b></span>'
                  for n in FREE)
    return (
        '<div class="interactive" hidden>'
        "<h3>Be the optimiser</h3>"
        "<p>Move the sliders until your material (left) matches the target (right). Each "
        "colour box shows a coefficient as a colour (sRGB-encoded) and sets all three "
        "channels when you pick one. The loss is the mean squared difference of the linear "
        "RGB over the object, as the fitter sees it; below it, how far each parameter is "
        "from the truth.</p>"
        '<div class="row"><figure><canvas id="live" width="' + str(w) + '" height="'
        + str(h) + '" class="render"></canvas><figcaption>live: your material</figcaption>'
        '</figure><figure><img src="assets/target.png" class="render" alt="the target '
        'image again, beside the live view"><figcaption>target</figcaption></figure></div>'
        '<div class="controls">' + "".join(groups) + "</div>"
        '<p>loss (MSE): <b id="loss">—</b> (the noise alone gives σ² = '
        f'{NOISE_SIGMA ** 2:.1e})</p>'
        f'<p class="relerr">relative error: {rel}</p>'
        '<p><button id="watch" type="button">watch phongfit fit it</button> '
        '<button id="reset" type="button">back to the start</button> '
        '<span id="playback-status"></span></p>'
        '<canvas id="losscurve" width="480" height="200" class="plot"></canvas>'
        "</div>")


def section_animation(demo: Demo, assets: _Assets) -> Fragment:
    run = demo.main
    scale = _residual_scale(demo)
    h = demo.target.shape[0]
    upscale = 2 if h < 150 else 1
    shown = _shown_frames(len(run.xs), demo.frames)
    frames = [_frame(demo, run.xs[k], k, run.losses[k], scale, upscale) for k in shown]
    durations = ([1500] + [1000] * (len(frames) - 2) + [3000]) if len(frames) > 1 else [3000]
    gif = assets.gif("fit.gif", frames, durations[:len(frames)])
    last = assets.rgb("fit_final.png", frames[-1])
    result = run.result
    steps = int(result.iterations)
    conv = (f"The solver converged after {steps} iterations ({_esc(result.solver)}: "
            f"{result.evaluations} evaluations)." if result.converged else
            f"The solver stopped after {steps} iterations without converging.")
    thinned = ("" if len(shown) == len(run.xs) else
               f" The GIF shows {len(shown)} of the {len(run.xs)} recorded iterations.")
    start_max = float(np.max(_values(demo.shader, run.xs[0])[:3]))
    text = _para(
        "The fitter starts from a dull grey plastic with a broad, dim highlight (its brightest "
        f"pixel is {start_max:.2f} in linear units, nothing saturates) and changes the "
        "ambient, diffuse and specular coefficients and the shininess until the render matches "
        "the target.",
        "Each frame is one iteration the library's Levenberg-Marquardt solver took, recorded "
        "by <code>fit(..., history=True)</code>: the current estimate, the target, and the "
        "signed residual (red where the estimate is too bright, blue where it is too dark). "
        "Its first step only evaluates the start, and the last frame is the exact linear "
        "solve of the colours at the fitted shininess (the fit's answer).", conv + thinned)
    body = (_live_controls(demo) + "<h3>The fit converging</h3>" + text + '<div class="row">'
            + _img(gif, "animation of the fit: estimate, target and "
                   "signed residual heat map, one frame per solver iteration", "anim") + "</div>"
            + f'<p class="small">The animation is also a file for slides: <a href="{gif}">'
            f'fit.gif</a> ({len(frames)} frames); last frame: <a href="{last}">fit_final.png'
            "</a>.</p>")
    return Fragment("animation", "2. Be the optimiser; the fit converging", body, [gif, last])


# --------------------------------------------------------------------------- section 3: traces


def section_traces(demo: Demo, assets: _Assets) -> Fragment:
    run = demo.main
    xs = np.asarray(run.xs)
    it = np.arange(len(xs))
    fig = _figure(7.5, 7.6)
    axes = fig.subplots(3, 2)
    ax = axes[0, 0]
    ax.semilogy(it, run.losses, "o-", color="k")
    ax.axhline(NOISE_SIGMA ** 2, color="k", linestyle="--", linewidth=1)
    ax.set_title("loss (MSE); dashed: noise σ²", fontsize=10)
    groups = [("ka", "ambient ka"), ("kd", "diffuse kd"), ("ks", "specular ks")]
    for ax, (g, title) in zip([axes[0, 1], axes[1, 0], axes[1, 1]], groups, strict=True):
        for c, col in zip("rgb", ("tab:red", "tab:green", "tab:blue"), strict=True):
            j = _index(f"{g}.{c}")
            ax.plot(it, xs[:, j], "o-", color=col, markersize=3, label=f"{g}.{c}")
            ax.axhline(demo.x_true[j], color=col, linestyle="--", linewidth=1)
        ax.set_title(title + " (R, G, B)", fontsize=10)
        ax.legend(fontsize=8.5, loc="best")
    ax = axes[2, 0]
    j = _index("shininess")
    ax.semilogy(it, xs[:, j], "o-", color="tab:purple", markersize=3)
    _log_ticks(ax.yaxis)
    ax.axhline(demo.x_true[j], color="tab:purple", linestyle="--", linewidth=1)
    ax.set_title("shininess n (log scale)", fontsize=10)
    ax = axes[2, 1]
    rel = _relative_errors(xs, demo.x_true)
    ax.semilogy(it, np.maximum(np.max(rel, axis=1), 1e-6), "o-", color="tab:gray")
    ax.set_title("largest relative error", fontsize=10)
    for ax in axes.flat:
        ax.set_xlabel("iteration", fontsize=9)
        ax.tick_params(labelsize=8.5)
        ax.grid(alpha=0.3)
    src = assets.figure("traces.png", fig)
    within = _iterations_to_within(run, demo.x_true, 0.01)
    text = _para(
        "The loss and every fitted parameter against the solver's iteration; dashed lines are "
        "the true values.",
        f"The loss falls to the noise floor σ² = {NOISE_SIGMA ** 2:.1e}: below it the "
        "remaining difference is the noise, which no material can explain.",
        within)
    body = text + _img(src, "plots of the loss and of every parameter against iteration, with "
                       "the true values as dashed lines", "wide")
    return Fragment("traces", "3. Loss and parameters against iteration", body, [src])


def _free_idx() -> list[int]:
    return [_index(n) for n in FREE]


REL_FLOOR = 0.01  # errors of parameters whose true value is (near) 0 are relative to this


def _relative_errors(xs, x_true) -> np.ndarray:
    """|x − truth| / max(|truth|, REL_FLOOR) of the free parameters, per row of ``xs``."""
    idx = _free_idx()
    xs = np.atleast_2d(np.asarray(xs, float))
    return np.abs(xs[:, idx] - x_true[idx]) / np.maximum(np.abs(x_true[idx]), REL_FLOOR)


def _iterations_to_within(run: FitRun, x_true, tol: float) -> str:
    """When every parameter came within ``tol`` of the truth, or which did not (their
    final errors with enough digits that "above 1 %" never reads "1.0 %")."""
    rel = _relative_errors(run.xs, x_true)
    ok = _from_here_on(np.all(rel <= tol, axis=1))
    if ok.any():
        k = int(np.argmax(ok))
        return (f"Every parameter is within {tol:.0%} of its true value from iteration {k} "
                "on.")
    off = [i for i, r in enumerate(rel[-1]) if r > tol]
    rest = _from_here_on(np.all(np.delete(rel, off, axis=1) <= tol, axis=1))
    k = int(np.argmax(rest)) if rest.any() else None
    worst = ", ".join(f"{FREE[i]} ends {_pct(rel[-1, i], tol)} off" for i in off)
    head = (f"From iteration {k} on, all parameters but {', '.join(FREE[i] for i in off)} are "
            f"within {tol:.0%} of their true values; " if k is not None else "")
    return (head + worst + ": the noise moves a small coefficient by about its standard "
            "error (section 4).")


def _from_here_on(ok: np.ndarray) -> np.ndarray:
    """ok[k] and every later ok: the iterations from which a condition holds to the end."""
    return np.logical_and.accumulate(ok[::-1])[::-1]


def _pct(r: float, tol: float) -> str:
    """A percentage with as many digits as it takes to differ visibly from ``tol``."""
    for digits in (1, 2, 3, 4):
        text = f"{100 * r:.{digits}f}"
        if float(text) > 100 * tol:
            return text + " %"
    return f"{100 * r:.4g} %"


# --------------------------------------------------------------------------- section 4: table


def _table(result, x_true, names) -> str:
    rows = []
    for name in names:
        j = _index(name)
        true, rec = float(x_true[j]), float(result.x[j])
        se = float(result.stderr[j])
        fitted = bool(result.free[j])
        rel = abs(rec - true) / max(abs(true), REL_FLOOR) if fitted else float("nan")
        ident = "yes" if result.identifiable[j] else "<b>no</b>"
        shown = f"{rec:.5g}" if fitted else f"held at {rec:.5g} (start)"
        rows.append(f"<tr><td>{_esc(name)}</td><td>{true:.5g}</td><td>{shown}</td>"
                    f"<td>{'±' + _fmt(se, 2) if math.isfinite(se) else 'none'}</td>"
                    f"<td>{_fmt(rel * 100, 2) + ' %' if math.isfinite(rel) else '—'}</td>"
                    f"<td>{ident}</td></tr>")
    return ("<table><thead><tr><th>parameter</th><th>true</th><th>recovered</th>"
            "<th>standard error</th><th>relative error*</th><th>identifiable</th></tr></thead>"
            "<tbody>" + "".join(rows) + "</tbody></table>"
            f'<p class="small">* |recovered − true| / max(|true|, {REL_FLOOR:g}); the floor '
            "keeps coefficients that are truly 0 from dividing by zero.</p>")


def section_table(demo: Demo, assets: _Assets) -> Fragment:
    result = demo.main.result
    held = [f"{_esc(k)}" for k in result.reasons]
    recovered = ", ".join(_free_names(result))
    text = _para(
        f"The material recovered from the target with its standard errors, from the fitter's "
        f"Gauss-Newton covariance (noise σ = {NOISE_SIGMA:g} given), and the relative error "
        "of each parameter.",
        f"Recovered: {_esc(recovered)}.",
        "The other entries of the material are held at their start value, each with the "
        f"fitter's reason: {', '.join(held)} (e.g. {_esc(next(iter(result.reasons.values()), ''))}"
        ").")
    return Fragment("table", "4. True and recovered material",
                    text + _table(result, demo.x_true, FREE), [])


# --------------------------------------------------------------------------- section 5: landscape


def _landscape(shader, scene, y, base_x, ks_range, logn_range, grid: int):
    """Loss on a (ks scale, log n) grid around ``base_x`` (its ks scaled, n replaced)."""
    import jax.numpy as jnp

    from .render import as_dtype

    terms = _terms(shader, scene)
    s = np.linspace(*ks_range, grid)
    t = np.linspace(*logn_range, grid)
    S, T = np.meshgrid(s, t)  # rows: log n, columns: ks scale
    dt = shader.dtype
    loss = _jitted()["landscape"](terms, as_dtype(_material(base_x), dt), jnp.asarray(y, dt),
                                  jnp.asarray(S.ravel(), dt), jnp.asarray(T.ravel(), dt))
    return s, t, np.asarray(loss, float).reshape(S.shape), terms


def _ks_mean(x) -> float:
    return float(np.mean(np.asarray(x)[[_index("ks.r"), _index("ks.g"), _index("ks.b")]]))


def _plot_landscape(ax, s, t, loss, ks_ref: float, path_xs, x_true, title: str, levels=None):
    """Filled contours of log10 loss over (mean ks, n), the path and the truth.  ``levels``
    (log10 values) lets two landscapes share one colour scale."""
    mean_ks = s * ks_ref
    n = np.exp(t)
    z = np.log10(np.maximum(loss, 1e-12))
    if levels is None:
        levels = np.linspace(z.min(), z.max(), 25)
    cs = ax.contourf(mean_ks, n, np.clip(z, levels[0], levels[-1]), levels=levels,
                     cmap="viridis")
    ax.contour(mean_ks, n, z, levels=levels[::2], colors="white", linewidths=0.4, alpha=0.5)
    ax.set_yscale("log")
    _log_ticks(ax.yaxis)
    # the truth first, so that the end (usually on top of it) stays visible: a red ring
    # around the star
    ax.plot(_ks_mean(x_true), float(x_true[_index("shininess")]), "*", color="gold",
            markersize=13, markeredgecolor="k", label="truth", zorder=3)
    if path_xs is not None and len(path_xs):
        px = [_ks_mean(x) for x in path_xs]
        py = [float(np.asarray(x)[_index("shininess")]) for x in path_xs]
        ax.plot(px, py, "-o", color="white", markersize=4, linewidth=1.5, label="optimiser path",
                zorder=4)
        ax.plot(px[0], py[0], "o", color="orange", markersize=8, label="start", zorder=5)
        ax.plot(px[-1], py[-1], "o", markerfacecolor="none", markeredgecolor="red",
                markersize=17, mew=2.2, label="end", zorder=6)
    ax.set_xlim(mean_ks[0], mean_ks[-1])
    ax.set_ylim(n[0], n[-1])
    ax.set_xlabel("ks (mean of R, G, B; colour as the truth's)")
    ax.set_ylabel("shininess n")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8.5, loc="upper left")
    return cs


def _ranges(x_true, xs):
    ks_t = _ks_mean(x_true)
    n_t = float(x_true[_index("shininess")])
    ks_all = [ks_t] + [_ks_mean(x) for x in xs]
    n_all = [n_t] + [float(np.asarray(x)[_index("shininess")]) for x in xs]
    hi = max(2.0, 1.15 * max(ks_all) / max(ks_t, 1e-9))
    lo_n = max(0.3, 0.7 * min(n_all))
    hi_n = max(4 * n_t, 1.4 * max(n_all))
    return (0.0, hi), (math.log(lo_n), math.log(hi_n))


def section_landscape(demo: Demo, assets: _Assets) -> Fragment:
    run = demo.main
    ks_range, n_range = _ranges(demo.x_true, run.xs)
    s, t, loss, _ = _landscape(demo.shader, demo.scene, demo.y, demo.x_true, ks_range, n_range,
                               LANDSCAPE_GRID)
    fig = _figure(7.2, 5.0)
    ax = fig.add_subplot()
    ks_ref = _ks_mean(demo.x_true)
    cs = _plot_landscape(ax, s, t, loss, ks_ref, run.xs, demo.x_true,
                         "log10 loss over (ks, shininess), other parameters at the truth")
    demo.notes["landscape_levels"] = cs.levels
    demo.notes["landscape_ranges"] = ((s[0], s[-1]), (t[0], t[-1]))
    fig.colorbar(cs, ax=ax, label="log10 MSE")
    src = assets.figure("landscape.png", fig)
    corr = _correlation(run.result, "ks.r", "shininess")
    i, j = np.unravel_index(np.argmin(loss), loss.shape)
    n_true = float(demo.x_true[_index("shininess")])
    demo.notes["variation_along_n"] = _variation_along_n(s, t, loss, 1.0, n_true / 2, 4 * n_true)
    text = _para(
        "The loss as a function of the specular coefficient ks and the shininess n, with the "
        f"other parameters at their true values, evaluated on a {LANDSCAPE_GRID}×"
        f"{LANDSCAPE_GRID} grid with the library's shader (vmapped); white: the optimiser's "
        "path (through all ten parameters, projected).",
        "ks sets how bright the highlight is and n how fast it falls off as the angle between "
        "the halfway vector and the normal grows, and both are read from the same highlight "
        "pixels, so they trade against each other along the valley"
        + (f" (the fitter's correlation of ks.r and n: {corr:+.2f})." if corr is not None
           else "."),
        f"The grid's lowest point is at ks ≈ {s[j] * ks_ref:.3g}, n ≈ {math.exp(t[i]):.3g}; "
        f"the truth is ks = {ks_ref:.3g}, n = {float(demo.x_true[_index('shininess')]):g}.")
    body = text + _img(src, "contour map of the loss over ks and shininess with the optimiser's "
                       "path drawn on it, from the start to the minimum near the true value",
                       "wide")
    return Fragment("landscape", "5. The loss landscape", body, [src])


def _correlation(result, a: str, b: str) -> float | None:
    names = result.correlation.get("names", [])
    if a in names and b in names:
        return float(np.asarray(result.correlation["matrix"])[names.index(a), names.index(b)])
    return None


# --------------------------------------------------------------------------- section 6: lesson


def _lesson_compute(demo: Demo) -> dict:
    """Section 6's numbers: the moved light's target, the fit from the recovered material,
    the largest specular contribution, and n's standard error if it were forced free."""
    from ._fit import View, build_problem, fit, to_vector
    from ._fit.jacobian import information
    from ._fit.uncertainty import gauss_newton
    from .render import make_shader

    scene = lesson_scene(demo.scene, demo.geometry)
    shader = make_shader(scene)
    target = _noisy_target(shader, demo.x_true, NOISE_SIGMA, SEED + 1)
    y = shader.gbuffer.select(target).T
    start = demo.main.result.material
    result = fit(target, scene, solver=LESSON_SOLVER, free=list(FREE), start=start,
                 noise_sigma=NOISE_SIGMA, seed=SEED, history=True)
    rows = result.history["iterations"]
    xs = [to_vector(start)] + [np.asarray(r["x"], float) for r in rows[1:]]
    run = FitRun(xs=xs, losses=[_loss(_values(shader, x), y) for x in xs], result=result,
                 kinds=[r["kind"] for r in rows])
    terms = _terms(shader, scene)
    j = _index("shininess")
    ks = demo.x_true[[_index("ks.r"), _index("ks.g"), _index("ks.b")]]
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
    forced[[_index(n) for n in FREE]] = True
    unc = gauss_newton(np.asarray(info.F), forced, x, rss=float(info.rss),
                       entries=int(info.entries), inv_w2=float(info.inv_w2), sigma_known=True)
    return {"scene": scene, "shader": shader, "target": target, "y": y, "run": run,
            "max_spec": max_spec, "lit": lit, "forced_se": unc.stderr}


def _variation_along_n(s, t, loss, ks_scale: float, n_lo: float, n_hi: float) -> float:
    """Range of the loss along n in [n_lo, n_hi] at the grid column nearest ``ks_scale``."""
    col = int(np.argmin(np.abs(s - ks_scale)))
    rows = (t >= math.log(n_lo)) & (t <= math.log(n_hi))
    return float(np.ptp(loss[rows, col])) if rows.any() else float("nan")


def section_identifiability(demo: Demo, assets: _Assets) -> Fragment:
    L = demo.lesson
    run, result = L["run"], L["run"].result
    ident = result.identifiable
    not_ident = [n for n in FREE if not ident[_index(n)]]
    recovered = [n for n in FREE if ident[_index(n)]]
    j = _index("shininess")
    n_true = float(demo.x_true[j])
    ks_range, n_range = demo.notes.get("landscape_ranges") or _ranges(demo.x_true, run.xs)
    n_range = (n_range[0], max(n_range[1], math.log(20 * n_true)))
    s, t, loss, _ = _landscape(L["shader"], L["scene"], L["y"], demo.x_true, ks_range, n_range,
                               LANDSCAPE_GRID)
    levels = demo.notes.get("landscape_levels")
    if levels is not None:  # the same colours as section 5, widened to this grid's values
        z = np.log10(np.maximum(loss, 1e-12))
        step = levels[1] - levels[0]
        lo_l = min(levels[0], step * math.floor(z.min() / step))
        hi_l = max(levels[-1], step * math.ceil(z.max() / step))
        levels = np.arange(lo_l, hi_l + 0.5 * step, step)
    fig = _figure(7.5, 8.4)
    a1, a2 = fig.subplots(2, 1, height_ratios=[1, 1.3])
    a1.imshow(_display(L["target"]), interpolation="nearest")
    a1.set_axis_off()
    a1.set_title("target: one spotlight, no highlight visible", fontsize=10)
    cs = _plot_landscape(a2, s, t, loss, _ks_mean(demo.x_true), run.xs, demo.x_true,
                         "log10 loss over (ks, shininess) without a highlight", levels)
    fig.colorbar(cs, ax=a2, label="log10 MSE")
    src = assets.figure("identifiability.png", fig)
    forced = float(L["forced_se"][j])
    main_se = float(demo.main.result.stderr[j])
    reasons = {n: result.reasons[n] for n in not_ident if n in result.reasons}
    lo, hi = n_true / 2, 4 * n_true
    here = _variation_along_n(s, t, loss, 1.0, lo, hi)
    before = demo.notes.get("variation_along_n")
    flags = (f"the fitter flags <b>{_esc(', '.join(not_ident))}</b> as <b>not identifiable</b>: "
             "held at the start value, with no standard error"
             if not_ident else "the fitter still reports every parameter as identifiable")
    why = ""
    if "shininess" in reasons:
        why = f" (its reason for the shininess: “{_esc(reasons['shininess'])}”)"
    elif reasons:
        name, r = next(iter(reasons.items()))
        why = f" (its reason for {_esc(name)}: “{_esc(r)}”)"
    hidden = L["max_spec"] < 0.1 * NOISE_SIGMA
    seen = (f"The brightest specular contribution anywhere in this target is {L['max_spec']:.1e} "
            f"(the noise is σ = {NOISE_SIGMA:g}; the spot lights {L['lit']:.0%} of the object)")
    flat = (f"between n = {lo:g} and {hi:g} the loss changes by {here:.1e}"
            + (f", against {before:.1e} in section 5 with the highlight" if before is not None
               else ""))
    if hidden:
        evidence = (seen + ": nothing in the image says how sharp the highlight would be, and "
                    f"the loss is flat along n: {flat}.")
    else:
        evidence = (seen + f": with this material's shininess ({n_true:g}) the highlight is "
                    "so broad that some of it still reaches the lit part of the surface, so the "
                    f"loss is not flat: {flat}. The lesson needs a sharper highlight, e.g. "
                    "gold or chrome.")
    text = _para(
        "On a smooth convex surface every directional or positional light makes a highlight "
        "somewhere (where N = H), so here the three lights are replaced by one spotlight, moved "
        "and aimed so that its cone lights only a part of the surface whose mirror direction "
        "points away from the eye; the global ambient light still shows the rest.",
        evidence,
        "The same fit (the same free parameters and noise, started from the material "
        "recovered in section 4, with the damped Levenberg-Marquardt solver) "
        + ("cannot recover the shininess: " if not_ident else "gives: ")
        + f"{flags}{why}."
        + ((f" Forced to fit n anyway, its Gauss-Newton standard error would be ±{forced:.2g}, "
            f"against ±{_fmt(main_se, 2)} with the highlight." if "shininess" in not_ident else
            f" The standard error of n grows from ±{_fmt(main_se, 2)} with the highlight to "
            f"±{_fmt(float(result.stderr[j]), 2)}.") if math.isfinite(forced) else ""),
        f"Recovered here: {_esc(', '.join(recovered)) or 'nothing'}.")
    table = _table(result, demo.x_true, FREE)
    w, h = demo.scene.image.width, demo.scene.image.height
    live = (
        '<div class="interactive" hidden><h3>Move the light off the highlight</h3>'
        "<p>The same spotlight and object, with the true material. At the slider's left end "
        "the spot is aimed at the point that mirrors it into the eye; moving right swings it "
        "towards this section's aim, where the lit part of the surface shows no highlight. "
        "The page computes the Gauss-Newton standard error of n from the information matrix "
        f"JᵀJ/σ² (σ = {NOISE_SIGMA:g}) of the ten free parameters over every visible sample, "
        "as the fitter does.</p>"
        '<p><label>spotlight aim <input type="range" id="spot-move" min="0" max="100" '
        'value="0" step="1"></label></p><div class="row"><figure><canvas id="lesson-live" '
        f'width="{w}" height="{h}" class="render"></canvas><figcaption>the true material '
        "under the moved spotlight</figcaption></figure><div><p>standard error of n here: "
        '<b id="se-now">—</b></p><p>with the highlight (slider at 0): <b id="se-highlight">'
        '—</b>, the library\'s <code>cramer_rao</code> there: <b id="se-library">'
        + _fmt(demo.notes.get("library_se_highlight"), 4)
        + '</b></p><p>growth: <b id="se-ratio">—</b></p></div></div></div>')
    body = text + _img(src, "left: the target lit by one spotlight with no visible highlight; "
                       "right: the loss over ks and shininess, flat along the shininess axis, "
                       "with the fit's start and end", "wide") + table + live
    return Fragment("identifiability", "6. Identifiability: no highlight, no shininess", body,
                    [src])


# --------------------------------------------------------------------------- section 7: Phong


def section_phong(demo: Demo, assets: _Assets) -> Fragment:
    from .render import make_shader

    phong = make_shader(demo.scene.replace(model="phong"))
    blinn = demo.shader
    j = _index("shininess")
    alpha = float(demo.x_true[j])
    renders = {}
    for k, mult in (("1", 1.0), ("4", 4.0)):
        x = demo.x_true.copy()
        x[j] = alpha * mult
        renders[("phong", k)] = _values(phong, x)
        renders[("blinn", k)] = _values(blinn, x)
    mask = blinn.gbuffer.coverage > 0

    def diff_image(a, b):
        d = np.zeros(mask.shape)
        d.reshape(-1)[blinn.gbuffer.pixel_index] = np.mean(a[:3] - b[:3], axis=0)
        return d

    diffs = {k: diff_image(renders[("phong", k)], renders[("blinn", k)]) for k in ("1", "4")}
    scale = max(float(max(np.abs(d).max() for d in diffs.values())), 1e-6)
    fig = _figure(7.5, 4.9)
    axes = fig.subplots(2, 3)
    for r, k in enumerate(("1", "4")):
        label = "α" if k == "1" else "4α"
        n = alpha * float(k)
        axes[r, 0].imshow(_display(_image(phong, renders[("phong", k)])), interpolation="nearest")
        axes[r, 0].set_title(f"Phong (R·V)^n\nn = {label} = {n:g}", fontsize=9)
        axes[r, 1].imshow(_display(_image(blinn, renders[("blinn", k)])), interpolation="nearest")
        axes[r, 1].set_title(f"Blinn-Phong (N·H)^n\nn = {label} = {n:g}", fontsize=9)
        axes[r, 2].imshow(_heat(diffs[k], scale, mask), interpolation="nearest")
        axes[r, 2].set_title(f"Phong − Blinn-Phong\n(±{scale:.2g})", fontsize=9)
    for ax in axes.flat:
        ax.set_axis_off()
    src = assets.figure("phong_vs_blinn.png", fig)

    def rms(a, b):
        return float(np.sqrt(np.mean((a[:3] - b[:3]) ** 2)))

    same = rms(renders[("phong", "1")], renders[("blinn", "1")])
    matched = rms(renders[("phong", "1")], renders[("blinn", "4")])
    text = _para(
        "Phong's specular term uses the angle between the perfect reflector R and the viewer, "
        "(R·V)^α; Blinn-Phong uses the halfway vector H between L and V, (N·H)^β, which is "
        "cheaper because R is not needed.",
        "The angle between N and H is about half the angle between R and V, so with the same "
        "exponent the Blinn-Phong highlight is wider, and β ≈ 4α gives about the same size.",
        f"Measured here: the RMS difference between Phong at α = {alpha:g} and Blinn-Phong at "
        f"the same exponent is {same:.2e}; against Blinn-Phong at 4α = {4 * alpha:g} it is "
        f"{matched:.2e}.")
    theta = demo.notes.get("theta_d_deg", 0.0)
    w, h = demo.scene.image.width, demo.scene.image.height

    def canvas(cid: str, caption: str) -> str:
        return (f'<figure class="small-f"><canvas id="{cid}" width="{w}" height="{h}" '
                f'class="render"></canvas><figcaption>{caption}</figcaption></figure>')

    live = (
        '<div class="interactive" hidden><h3>Try an exponent</h3>'
        '<p><label>Phong exponent α <input type="range" id="alpha" min="0" max="'
        f'{len(demo.notes.get("phong_alpha", [0])) - 1}" step="1" value="'
        f'{demo.notes.get("phong_start", 0)}"></label> α = <b id="alpha-value"></b>; '
        f"converted (θd = {theta:.1f}°, <code>phong_to_blinn_exponent</code>) β = "
        '<b id="beta-conv"></b>; textbook 4α = <b id="beta-4a"></b>.</p><div class="row">'
        + canvas("phong-a", "Phong, α") + canvas("blinn-conv", "Blinn-Phong, converted β")
        + canvas("blinn-4a", "Blinn-Phong, 4α") + "</div><div class=\"row\">"
        + canvas("diff-conv", 'Phong − converted, RMS <b id="rms-conv"></b>')
        + canvas("diff-4a", 'Phong − 4α, RMS <b id="rms-4a"></b>')
        + '<p class="small">difference colour scale <span id="diff-scale"></span> (mean RGB; '
        "red: Phong brighter)</p></div></div>")
    body = text + _img(src, "Phong and Blinn-Phong renders side by side at exponents α and 4α, "
                       "with their signed difference as a heat map", "wide") + live
    return Fragment("phong", "7. Phong against Blinn-Phong", body, [src])


# --------------------------------------------------------------------------- section 8: ADS


def section_ads(demo: Demo, assets: _Assets) -> Fragment:
    shader, x = demo.shader, demo.x_true
    terms = _terms(shader, demo.scene)
    m = _material(x)
    col = lambda v: np.asarray(v, float)[:3, None]  # noqa: E731
    n = terms.num_samples
    zero = np.zeros((3, n))
    emission = np.broadcast_to(col(m.emission), (3, n))
    ambient = col(m.ambient) * np.asarray(terms.ambient) if terms.ambient is not None else zero
    diffuse = col(m.diffuse) * np.asarray(terms.diffuse) if terms.diffuse is not None else zero
    spec = np.asarray(_jitted()["specular"](terms, np.float32(m.shininess))) \
        if terms.spec_weight is not None else zero
    specular = col(m.specular) * spec
    render = _values(shader, x)
    total = emission + ambient + diffuse + specular
    err = float(np.max(np.abs(total - render[:3])))
    alpha = render[3:4]
    parts = [("ambient  ka ⊙ A", emission + ambient), ("diffuse  kd ⊙ Σ max(N·L, 0) Ld", diffuse),
             ("specular  ks ⊙ Σ (N·H)^n Ls", specular), ("render = sum", render[:3])]
    fig = _figure(7.5, 6.2)
    axes = fig.subplots(2, 2).ravel()
    for ax, (title, v) in zip(axes, parts, strict=True):
        ax.imshow(_display(_image(shader, np.concatenate([v, alpha]))), interpolation="nearest")
        ax.set_title(title, fontsize=10)
        ax.set_axis_off()
    src = assets.figure("ads.png", fig)
    emits = bool(np.any(np.asarray(m.emission) != 0))
    text = _para(
        "The ADS model adds three reflections per colour channel and per light: I = I_ambient "
        "+ I_diffuse + I_specular.",
        "Ambient is light ambient × material ambient, equal everywhere; diffuse follows "
        "Lambert's cosine law, max(N·L, 0); specular is the highlight, placed where light is "
        "reflected most directly towards the eye and sized by the shininess.",
        "The three images below come straight from the renderer's shading terms and add up to "
        "the render" + (" (with the emission, here in the ambient image)" if emits else "")
        + f": the largest absolute difference of the sum from the render is <b>{err:.2e}</b> "
        "(computed).")
    body = text + _img(src, "the ambient, diffuse and specular images of the object and the "
                       "render they add up to", "wide")
    return Fragment("ads", "8. The ADS decomposition", body, [src])


# --------------------------------------------------------------------------- live data


def _b64(a: np.ndarray, dtype: str) -> str:
    """Little-endian bytes of ``a`` as ``dtype``, base64 (JavaScript typed arrays)."""
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def _lesson_live(demo: Demo) -> dict:
    """The identifiability widget: the lesson's spotlight, aimed at the point of the
    surface that mirrors it into the eye (slider 0, a highlight) or as in section 6 (slider
    1, none), and the library's Gauss-Newton standard error of n at slider 0 (a check of
    the page's own computation)."""
    from ._fit import View, cramer_rao
    from .render import make_shader
    from .scene import light_to_dict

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
    clean = _image(make_shader(lit), _values(make_shader(lit), demo.x_true))
    se = cramer_rao([View(clean, lit)], _material(demo.x_true), NOISE_SIGMA, free=list(FREE))
    return {"spot": light_to_dict(spot), "aim_highlight": aim_highlight.tolist(),
            "aim_hidden": aim_hidden.tolist(), "sigma": NOISE_SIGMA,
            "library_se_highlight": se.get("shininess")}


def _phong_table(demo: Demo) -> dict:
    """α on the page's slider and the Blinn-Phong exponent of
    :func:`~phongfit.convert.phong_to_blinn_exponent` at the scene's θd (key light, view
    towards the camera target)."""
    from .convert import half_angle_deg, phong_to_blinn_exponent
    from .scene import DirectionalLight

    cam = demo.scene.camera
    key = next((x for x in demo.scene.lights if isinstance(x, DirectionalLight)), None)
    view = np.asarray(cam.eye, float) - np.asarray(cam.target, float)
    theta = half_angle_deg(-np.asarray(key.direction, float), view) if key is not None else 0.0
    alpha = np.unique(np.concatenate([np.geomspace(1, 1000, 61),
                                      [float(demo.x_true[_index("shininess")])]]))
    beta = np.asarray(phong_to_blinn_exponent(alpha, theta), float)
    start = int(np.argmin(np.abs(alpha - demo.x_true[_index("shininess")])))
    return {"theta_d_deg": theta, "alpha": alpha.tolist(), "beta": beta.tolist(),
            "start": start}


def live_data(demo: Demo) -> dict:
    """Everything the page's scripts need (``window.PHONGFIT_DATA``)."""
    from ._fit import NAMES, to_vector
    from .scene import scene_to_dict

    gb = demo.shader.gbuffer
    rgb = np.asarray(demo.y[:3].T, float)  # (n, 3) target at the samples
    lo, hi = float(rgb.min()), float(rgb.max())
    q = np.rint((rgb - lo) / max(hi - lo, 1e-12) * 65535)
    run = demo.main
    return {
        "scene": scene_to_dict(demo.scene),
        "gbuffer": {"width": gb.width, "height": gb.height,
                    "samples_per_pixel": gb.samples_per_pixel,
                    "pixel_index": _b64(gb.pixel_index, "<u4"),
                    "position": _b64(gb.position, "<f4"), "normal": _b64(gb.normal, "<f4"),
                    "view": _b64(gb.view, "<f4")},
        "target": {"lo": lo, "hi": hi, "rgb": _b64(q, "<u2")},
        "names": list(NAMES), "free": list(FREE), "rel_floor": REL_FLOOR,
        "truth": demo.x_true.tolist(), "start": to_vector(start_material()).tolist(),
        "fitted": np.asarray(run.result.x, float).tolist(),
        "history": {"x": [x.tolist() for x in run.xs], "kind": run.kinds,
                    "loss": [r["loss"] for r in run.result.history["iterations"]]},
        "shininess_range": list(SHININESS_RANGE), "playback_ms": PLAYBACK_MS,
        "display_background": [int(v) for v in np.rint(np.asarray(BACKGROUND) * 255)],
        "lesson": demo.notes["lesson_live"], "phong": demo.notes["phong_table"],
    }


def write_live(demo: Demo, assets: _Assets) -> list[str]:
    """The scripts (shade.js, app.js), their data (data.js) and the scene and fit they show
    (scene.json, fit.json); returns the scripts in load order."""
    from .scene import scene_to_dict

    data = live_data(demo)
    p, data_js = assets.path("data.js")
    p.write_text("window.PHONGFIT_DATA = " + json.dumps(data, separators=(",", ":"))
                 + ";\n", encoding="utf-8")
    p, _ = assets.path("scene.json")
    p.write_text(json.dumps(scene_to_dict(demo.scene), indent=2) + "\n", encoding="utf-8")
    p, _ = assets.path("fit.json")
    p.write_text(json.dumps(demo.main.result.to_dict(), indent=1) + "\n", encoding="utf-8")
    scripts = [data_js]
    for name in ("shade.js", "app.js"):
        p, rel = assets.path(name)
        shutil.copyfile(WEB / name, p)
        scripts.append(rel)
    return scripts


# --------------------------------------------------------------------------- page


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;
margin:0 auto;padding:1em 1.5em;color:#222;line-height:1.5;background:#fafafa}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;border-bottom:1px solid #ccc;
padding-bottom:.2em;margin-top:2em}h3{font-size:1.05em;margin:1.2em 0 .4em}
section p{max-width:60em}
img{max-width:100%;height:auto;border:1px solid #ddd;background:#fff}
img.render,img.anim,canvas.render{image-rendering:pixelated}
img.render,canvas.render{width:100%;height:auto}.row>figure{flex:1 1 170px;max-width:400px}
.row>figure.small-f{max-width:240px}canvas.plot{max-width:100%;height:auto;border:1px solid #ddd}
img.anim{width:min(100%,960px)}figure{margin:0}figcaption{font-size:.88em;color:#555}
.row{display:flex;flex-wrap:wrap;gap:1em;align-items:center}
.controls{display:flex;flex-wrap:wrap;gap:.6em}
fieldset{border:1px solid #ccc;padding:.3em .6em;min-width:0}
fieldset label{display:block;white-space:nowrap}input[type=range]{width:11em;max-width:60vw;
vertical-align:middle}input[type=color]{width:2.2em;height:1.4em;padding:0;
vertical-align:middle}
.relerr span{display:inline-block;margin-right:1em;font-family:monospace}
table{border-collapse:collapse;margin:.8em 0;font-size:.92em;max-width:100%}
td,th{border:1px solid #ccc;padding:.25em .6em;text-align:right}
th{background:#eee}td:first-child{text-align:left;font-family:monospace}
.small{font-size:.88em;color:#555}nav a{margin-right:.8em;display:inline-block}
footer{margin-top:3em;color:#777;font-size:.85em}
@media (max-width:600px){body{padding:.5em .6em}table{font-size:.75em;width:100%;
table-layout:fixed}td,th{padding:.15em .2em;overflow-wrap:anywhere}th{font-weight:600}}
"""


def render_page(title: str, intro: str, sections: list[Fragment], footer: str,
                scripts: tuple[str, ...] = ()) -> str:
    """The whole page: a simple template with inline CSS, the ``scripts`` (relative
    links, loaded at the end of the body), no external files."""
    nav = " ".join(f'<a href="#{s.id}">{_esc(s.title)}</a>' for s in sections)
    body = "\n".join(f'<section id="{s.id}">\n<h2>{_esc(s.title)}</h2>\n{s.html}\n</section>'
                     for s in sections)
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{_esc(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
            f"<h1>{_esc(title)}</h1>\n<p>{intro}</p>\n<nav>{nav}</nav>\n{body}\n"
            f"<footer>{footer}</footer>\n"
            + "".join(f'<script src="{_esc(src)}"></script>\n' for src in scripts)
            + "</body>\n</html>\n")


# --------------------------------------------------------------------------- output folder


def _prepare_output(out_dir) -> tuple[Path, Path]:
    """Check the output folder (exit 2 before any work) and create the staging folder."""
    from .io import new_folder_mode

    out = Path(out_dir)
    parent = out.absolute().parent
    if out.exists() and not out.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    if not parent.is_dir():
        raise InputError(f"{out_dir}: output folder's parent {parent} does not exist")
    if out.exists() and not os.access(out, os.W_OK | os.X_OK):
        raise InputError(f"{out_dir}: cannot write the demo: permission denied")
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{out.absolute().name}.tmp", dir=parent))
        os.chmod(staging, new_folder_mode())  # mkdtemp's 0700 would outlive the rename
        (staging / ASSETS).mkdir()
    except OSError as e:
        raise InputError(f"{out_dir}: cannot write the demo: {e.strerror or e}") from None
    return out, staging


def _publish(staging: Path, out: Path) -> None:
    """Move the built page into place: a new folder is one rename; an existing one gets
    its ``index.html`` and ``assets/`` swapped (new assets renamed in, then the page)."""
    if not out.exists():
        os.rename(staging, out)
        return
    token = staging.name
    new_assets = out / f".{ASSETS}.new{token}"
    old_assets = out / f".{ASSETS}.old{token}"
    os.rename(staging / ASSETS, new_assets)
    had_old = (out / ASSETS).exists()
    if had_old:
        os.rename(out / ASSETS, old_assets)
    try:
        os.rename(new_assets, out / ASSETS)
    except OSError:
        if had_old:
            os.rename(old_assets, out / ASSETS)
        raise
    os.replace(staging / "index.html", out / "index.html")
    if had_old:
        shutil.rmtree(old_assets, ignore_errors=True)
    shutil.rmtree(staging, ignore_errors=True)


# --------------------------------------------------------------------------- driver


SECTIONS: tuple[tuple[str, Callable[[Demo, _Assets], Fragment]], ...] = (
    ("scene", section_scene),
    ("animation", section_animation),
    ("traces", section_traces),
    ("table", section_table),
    ("landscape", section_landscape),
    ("identifiability", section_identifiability),
    ("phong", section_phong),
    ("ads", section_ads),
)


@scoped
def run_demo(out_dir: str | os.PathLike = DEFAULT_DIR, material: str = DEFAULT_MATERIAL,
             geometry: str = "teapot", *, quiet: bool = False, size: int = DEFAULT_SIZE,
             frames: int = MAX_FRAMES) -> Path:
    """Write the demo page to ``out_dir/index.html`` (with ``out_dir/assets/``).

    ``size`` is the render height in pixels (width 4/3 of it) and ``frames`` the most
    frames of ``fit.gif`` (the fit's iterations, evenly thinned beyond); both exist to
    make tests fast.  Raises
    :class:`~phongfit.errors.InputError` (nothing written) for an unknown material or
    geometry or an unwritable folder.  Returns the page's path.
    """
    from .progress import Progress, note

    t0 = time.perf_counter()
    if int(size) != size or size < 16 or int(frames) != frames or frames < 1:
        raise InputError(f"demo: size must be a whole number >= 16 and frames >= 1, got "
                         f"{size!r}, {frames!r}")
    scene = demo_scene(geometry, material, int(size))  # validates material and geometry
    out, staging = _prepare_output(out_dir)
    try:
        steps = 5 + len(SECTIONS)  # target, fit, lesson fit, sections, live data, page
        with Progress("phongfit demo", total=steps, quiet=quiet) as progress:
            demo = _build(scene, material, geometry, quiet, frames, progress)
            assets = _Assets(staging)
            fragments = []
            for name, fn in SECTIONS:
                fragments.append(fn(demo, assets))
                progress.advance(note=name)
            _check_files(staging, fragments, assets)
            scripts = write_live(demo, assets)
            progress.advance(note="live data")
            elapsed = time.perf_counter() - t0
            page = render_page(
                f"phongfit demo: fitting a {material} {geometry}",
                "A differentiable Blinn-Phong renderer (phongfit) renders a scene, then recovers "
                "the material from the image alone. Each section shows one idea of the ADS "
                "(Phong) lighting model and of fitting it; every number on the page is computed "
                "by the library.",
                fragments,
                f"Generated by phongfit {_esc(_version())} in {elapsed:.1f} s; renders "
                f"{scene.image.width}×{scene.image.height}, {demo.main.result.pixels} fitted "
                f"pixels, solver {FIT_SOLVER}. Open this file offline (also from a USB stick): it "
                "needs no network; without JavaScript it shows the static figures.",
                tuple(scripts))
            (staging / "index.html").write_text(page, encoding="utf-8")
            progress.advance(note="page")
        _publish(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    note(f"wrote {Path(out_dir) / 'index.html'} ({len(assets.written)} images) in "
         f"{time.perf_counter() - t0:.1f} s", quiet)
    return Path(out_dir) / "index.html"


def _version() -> str:
    from ._version import __version__

    return __version__


def _build(scene, material: str, geometry: str, quiet: bool, frames: int, progress) -> Demo:
    """Render the target and run the two fits (the heavy part)."""
    from ._fit import to_vector
    from .render import make_shader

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


def _check_files(root: Path, fragments: list[Fragment], assets: _Assets) -> None:
    for f in fragments:
        for rel in f.files:
            if not (root / rel).is_file():
                raise RuntimeError(f"demo: section {f.id} lost its file {rel}")

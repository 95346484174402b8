r"""The demo's pictures: the asset writer (figures checked for legible text, PNGs, the
GIF), display helpers, the 3-D scene schematic, the fit's animation frames, the loss
landscapes and one figure function per section.  Numbers come from :mod:`.compute`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .compute import (
    Demo,
    composite,
    index_of,
    ks_mean,
    relative_errors,
    shade_values,
)
from .settings import ASSETS, BACKGROUND, MIN_TEXT_PX, NARROW_PAGE_PX, NOISE_SIGMA


@dataclass
class Assets:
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


def _to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(image, float) * 255.0), 0, 255).astype(np.uint8)


def display(image: np.ndarray, background=BACKGROUND) -> np.ndarray:
    """Linear straight RGBA (H, W, 4) → sRGB RGB in [0, 1] over ``background``."""
    from ..io import srgb_encode

    rgb = srgb_encode(np.clip(np.asarray(image[..., :3], float), 0.0, 1.0))
    a = np.clip(np.asarray(image[..., 3:4], float), 0.0, 1.0)
    return rgb * a + np.asarray(background, float) * (1.0 - a)


def heat(signed: np.ndarray, scale: float, mask: np.ndarray) -> np.ndarray:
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


def new_figure(w: float, h: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(w, h), layout="constrained")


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


def schematic(ax, scene) -> None:
    """A 3-D schematic of the scene on ``ax``: the object (in its material's diffuse +
    ambient colour), the lights (the spotlight with its cone) and the camera.

    Plot axes: (x, −z, y) of the scene, so that the scene's up (y) is up on the plot."""
    from ..io import srgb_encode

    m = scene.material
    base = np.clip(np.asarray(m.diffuse, float)[:3] + np.asarray(m.ambient, float)[:3], 0, 1)
    colour = tuple(float(v) for v in srgb_encode(base))
    edge = tuple(0.6 * c for c in colour)
    from ..scene import DirectionalLight, PointLight, Sphere, SpotLight, Teapot, TubeLight

    def P(p):
        p = np.asarray(p, float)
        return p[..., 0], -p[..., 2], p[..., 1]

    g = scene.geometry
    if isinstance(g, Teapot):
        from ..geometry.teapot import tessellate_teapot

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


def _residual_scale(demo: Demo) -> float:
    first = shade_values(demo.shader, demo.main.xs[0])
    r = np.mean(first[:3] - demo.y[:3], axis=0)
    return float(max(np.quantile(np.abs(r), 0.98), 0.02))


def _frame(demo: Demo, x, step: int, loss: float, scale: float, upscale: int) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    values = shade_values(demo.shader, x)
    est = display(composite(demo.shader, values))
    tgt = display(demo.target)
    mask = demo.shader.gbuffer.coverage > 0
    resid_samples = np.mean(values[:3] - demo.y[:3], axis=0)
    resid = np.zeros(mask.shape)
    resid.reshape(-1)[demo.shader.gbuffer.pixel_index] = resid_samples
    heat_map = heat(resid, scale, mask)
    gap = np.ones((est.shape[0], 4, 3))
    row = np.concatenate([est, gap, tgt, gap, heat_map], axis=1)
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


def shown_frames(count: int, most: int) -> list[int]:
    """Indices of the iterations shown in the GIF: all, or ``most`` evenly spaced ones
    (the first and the last always)."""
    if count <= most:
        return list(range(count))
    return sorted({int(round(v)) for v in np.linspace(0, count - 1, most)})


def plot_landscape(ax, s, t, loss, ks_ref: float, path_xs, x_true, title: str, levels=None):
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
    ax.plot(ks_mean(x_true), float(x_true[index_of("shininess")]), "*", color="gold",
            markersize=13, markeredgecolor="k", label="truth", zorder=3)
    if path_xs is not None and len(path_xs):
        px = [ks_mean(x) for x in path_xs]
        py = [float(np.asarray(x)[index_of("shininess")]) for x in path_xs]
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

# --------------------------------------------------------------------------- the sections' figures


def scene_figures(demo: Demo, assets: Assets) -> tuple[str, str]:
    """Section 1: the 3-D schematic (``scene.png``) and the target (``target.png``)."""
    scene = demo.scene
    fig = new_figure(6.0, 4.3)
    ax = fig.add_subplot(projection="3d")
    schematic(ax, scene)
    ga = scene.global_ambient
    ax.set_title(f"global ambient {ga[0]:g}, {ga[1]:g}, {ga[2]:g} (reaches everywhere)",
                 fontsize=10)
    return assets.figure("scene.png", fig), assets.rgb("target.png", display(demo.target))


def fit_animation(demo: Demo, assets: Assets) -> tuple[str, str, int, int]:
    """Section 2: ``fit.gif`` (one frame per shown iteration) and its last frame
    ``fit_final.png``; returns both names, the frames shown and the iterations recorded."""
    run = demo.main
    scale = _residual_scale(demo)
    h = demo.target.shape[0]
    upscale = 2 if h < 150 else 1
    shown = shown_frames(len(run.xs), demo.frames)
    frames = [_frame(demo, run.xs[k], k, run.losses[k], scale, upscale) for k in shown]
    durations = ([1500] + [1000] * (len(frames) - 2) + [3000]) if len(frames) > 1 else [3000]
    gif = assets.gif("fit.gif", frames, durations[:len(frames)])
    last = assets.rgb("fit_final.png", frames[-1])
    return gif, last, len(shown), len(run.xs)


def traces_figure(demo: Demo, assets: Assets) -> str:
    """Section 3: the loss, every parameter and the largest relative error against
    iteration, the true values dashed (``traces.png``)."""
    run = demo.main
    xs = np.asarray(run.xs)
    it = np.arange(len(xs))
    fig = new_figure(7.5, 7.6)
    axes = fig.subplots(3, 2)
    ax = axes[0, 0]
    ax.semilogy(it, run.losses, "o-", color="k")
    ax.axhline(NOISE_SIGMA ** 2, color="k", linestyle="--", linewidth=1)
    ax.set_title("loss (MSE); dashed: noise σ²", fontsize=10)
    groups = [("ka", "ambient ka"), ("kd", "diffuse kd"), ("ks", "specular ks")]
    for ax, (g, title) in zip([axes[0, 1], axes[1, 0], axes[1, 1]], groups, strict=True):
        for c, col in zip("rgb", ("tab:red", "tab:green", "tab:blue"), strict=True):
            j = index_of(f"{g}.{c}")
            ax.plot(it, xs[:, j], "o-", color=col, markersize=3, label=f"{g}.{c}")
            ax.axhline(demo.x_true[j], color=col, linestyle="--", linewidth=1)
        ax.set_title(title + " (R, G, B)", fontsize=10)
        ax.legend(fontsize=8.5, loc="best")
    ax = axes[2, 0]
    j = index_of("shininess")
    ax.semilogy(it, xs[:, j], "o-", color="tab:purple", markersize=3)
    _log_ticks(ax.yaxis)
    ax.axhline(demo.x_true[j], color="tab:purple", linestyle="--", linewidth=1)
    ax.set_title("shininess n (log scale)", fontsize=10)
    ax = axes[2, 1]
    rel = relative_errors(xs, demo.x_true)
    ax.semilogy(it, np.maximum(np.max(rel, axis=1), 1e-6), "o-", color="tab:gray")
    ax.set_title("largest relative error", fontsize=10)
    for ax in axes.flat:
        ax.set_xlabel("iteration", fontsize=9)
        ax.tick_params(labelsize=8.5)
        ax.grid(alpha=0.3)
    return assets.figure("traces.png", fig)


def landscape_figure(demo: Demo, assets: Assets, s, t, loss) -> tuple[str, np.ndarray]:
    """Section 5: log10 loss over (ks, shininess) with the optimiser's path
    (``landscape.png``); returns its name and the contour levels (section 6 reuses them)."""
    fig = new_figure(7.2, 5.0)
    ax = fig.add_subplot()
    ks_ref = ks_mean(demo.x_true)
    cs = plot_landscape(ax, s, t, loss, ks_ref, demo.main.xs, demo.x_true,
                        "log10 loss over (ks, shininess), other parameters at the truth")
    fig.colorbar(cs, ax=ax, label="log10 MSE")
    return assets.figure("landscape.png", fig), cs.levels


def identifiability_figure(demo: Demo, assets: Assets, s, t, loss, levels=None) -> str:
    """Section 6: the target without a highlight over its loss landscape
    (``identifiability.png``), in section 5's colours (``levels``) widened to this grid."""
    L = demo.lesson
    run = L["run"]
    if levels is not None:  # the same colours as section 5, widened to this grid's values
        z = np.log10(np.maximum(loss, 1e-12))
        step = levels[1] - levels[0]
        lo_l = min(levels[0], step * math.floor(z.min() / step))
        hi_l = max(levels[-1], step * math.ceil(z.max() / step))
        levels = np.arange(lo_l, hi_l + 0.5 * step, step)
    fig = new_figure(7.5, 8.4)
    a1, a2 = fig.subplots(2, 1, height_ratios=[1, 1.3])
    a1.imshow(display(L["target"]), interpolation="nearest")
    a1.set_axis_off()
    a1.set_title("target: one spotlight, no highlight visible", fontsize=10)
    cs = plot_landscape(a2, s, t, loss, ks_mean(demo.x_true), run.xs, demo.x_true,
                        "log10 loss over (ks, shininess) without a highlight", levels)
    fig.colorbar(cs, ax=a2, label="log10 MSE")
    return assets.figure("identifiability.png", fig)


def phong_figure(assets: Assets, phong: dict) -> str:
    """Section 7: Phong and Blinn-Phong at α and 4α and their signed difference
    (``phong_vs_blinn.png``); ``phong`` is :func:`~.compute.phong_renders`' result."""
    phong_shader, blinn = phong["phong"], phong["blinn"]
    renders, alpha = phong["renders"], phong["alpha"]
    mask = blinn.gbuffer.coverage > 0

    def diff_image(a, b):
        d = np.zeros(mask.shape)
        d.reshape(-1)[blinn.gbuffer.pixel_index] = np.mean(a[:3] - b[:3], axis=0)
        return d

    diffs = {k: diff_image(renders[("phong", k)], renders[("blinn", k)]) for k in ("1", "4")}
    scale = max(float(max(np.abs(d).max() for d in diffs.values())), 1e-6)
    fig = new_figure(7.5, 4.9)
    axes = fig.subplots(2, 3)
    for r, k in enumerate(("1", "4")):
        label = "α" if k == "1" else "4α"
        n = alpha * float(k)
        axes[r, 0].imshow(display(composite(phong_shader, renders[("phong", k)])),
                          interpolation="nearest")
        axes[r, 0].set_title(f"Phong (R·V)^n\nn = {label} = {n:g}", fontsize=9)
        axes[r, 1].imshow(display(composite(blinn, renders[("blinn", k)])),
                          interpolation="nearest")
        axes[r, 1].set_title(f"Blinn-Phong (N·H)^n\nn = {label} = {n:g}", fontsize=9)
        axes[r, 2].imshow(heat(diffs[k], scale, mask), interpolation="nearest")
        axes[r, 2].set_title(f"Phong − Blinn-Phong\n(±{scale:.2g})", fontsize=9)
    for ax in axes.flat:
        ax.set_axis_off()
    return assets.figure("phong_vs_blinn.png", fig)


ADS_TITLES = {"ambient": "ambient  ka ⊙ A", "diffuse": "diffuse  kd ⊙ Σ max(N·L, 0) Ld",
              "specular": "specular  ks ⊙ Σ (N·H)^n Ls", "render": "render = sum"}


def ads_figure(demo: Demo, assets: Assets, ads: dict) -> str:
    """Section 8: the ambient, diffuse and specular images and the render they add up to
    (``ads.png``); ``ads`` is :func:`~.compute.ads_decomposition`' result."""
    fig = new_figure(7.5, 6.2)
    axes = fig.subplots(2, 2).ravel()
    for ax, (key, title) in zip(axes, ADS_TITLES.items(), strict=True):
        image = composite(demo.shader, np.concatenate([ads[key], ads["alpha"]]))
        ax.imshow(display(image), interpolation="nearest")
        ax.set_title(title, fontsize=10)
        ax.set_axis_off()
    return assets.figure("ads.png", fig)


__all__ = ["Assets", "display", "heat", "new_figure", "schematic", "shown_frames",
           "plot_landscape", "scene_figures", "fit_animation", "traces_figure",
           "landscape_figure", "identifiability_figure", "phong_figure", "ads_figure"]

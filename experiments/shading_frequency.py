r"""Shading frequency: the bias of fitting a Gouraud image with the per-pixel model.

Fixed-function OpenGL lights the vertices and interpolates colours (``GL_SMOOTH``); a
per-pixel model fitted to such an image explains a highlight that the tessellation has
smeared and dimmed.  For table materials on UV spheres (``phongfit mesh sphere``, stacks
x 2·stacks) and the teapot at several tessellations, a clamped float Gouraud image
(``"shading": "vertex"``, one white point light, global ambient 0.2, 128²) is fitted
(varpro, float64) twice: with the per-pixel model (``"pixel"``, what phongfit could do
before) and with the right one (``"vertex"``).  Reported: the largest relative error of
ks over RGB and the relative error of the shininess n, against

    triangles across the highlight = sqrt(number of distinct triangles under the pixels
    where the per-pixel highlight b^n is at least half its peak),

a resolution-free measure of how finely the mesh samples the highlight.

Usage (from the repository root)::

    python experiments/shading_frequency.py [--quick] [--out DIR]

writes ``runs.csv``, ``bias.png`` and ``summary.md`` to DIR (default
``experiments/results/shading_frequency``).  The full run takes a few minutes on 2 CPU
cores; ``--quick`` (64², fewer tessellations and materials) well under one.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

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

bootstrap(x64=False)

import numpy as np  # noqa: E402

import phongfit as pf  # noqa: E402
from phongfit._fit import View, fit  # noqa: E402
from phongfit._fit.sampling import max_specular_base  # noqa: E402
from phongfit.geometry.teapot import tessellate_teapot  # noqa: E402
from phongfit.geometry.uvsphere import uv_sphere, write_obj  # noqa: E402
from phongfit.render import compute_gbuffer  # noqa: E402

STUDY = "shading_frequency"
MATERIALS = ("gold", "red_plastic", "jade", "silver")
SPHERE_STACKS = (8, 16, 32, 64, 128)
TEAPOT_TESS = (2, 4, 8)


def scene_for(geometry: dict, material: str, size: int) -> pf.Scene:
    teapot = geometry["type"] == "teapot"
    return pf.scene_from_dict({
        "image": {"width": size, "height": size},
        "camera": {"eye": [0.0, 1.6, 4.6] if teapot else [0.4, 0.6, 4.5],
                   "target": [0.0, 0.1, 0.0] if teapot else [0, 0, 0], "fov_y_deg": 30},
        "geometry": geometry, "clamp": True, "shading": "vertex",
        "lights": [{"type": "point", "position": [2.0, 2.5, 4.0]}],
        "material": {"name": material}})


def triangles_across(scene: pf.Scene) -> float:
    """sqrt(#distinct triangles under the per-pixel half-maximum highlight)."""
    base = max_specular_base(scene.replace(shading="pixel"))
    n = float(scene.material.shininess)
    hot = base >= 2.0 ** (-1.0 / max(n, 1e-9))
    gb = compute_gbuffer(scene)
    pixels = np.flatnonzero(hot.reshape(-1))
    sample = np.isin(gb.pixel_index, pixels)
    tri = np.unique(np.sort(gb.vertices.corners[sample], axis=1), axis=0)
    return float(np.sqrt(len(tri)))


def errors(result, truth) -> tuple[float, float]:
    ks = np.asarray(result.material.specular)[:3]
    ks0 = np.asarray(truth.specular)[:3]
    ks_err = float(np.max(np.abs(ks - ks0) / ks0))
    n_err = float(float(result.material.shininess) / float(truth.shininess) - 1.0)
    return ks_err, n_err


def run(quick: bool, out: Path) -> list[dict]:
    size = 64 if quick else 128
    materials = MATERIALS[:2] if quick else MATERIALS
    stacks = (8, 16, 32) if quick else SPHERE_STACKS
    tess = (2, 4) if quick else TEAPOT_TESS
    folder = Path(tempfile.mkdtemp(prefix="shading_frequency_"))
    geometries = []
    for s in stacks:
        path = folder / f"sphere_{s}.obj"
        write_obj(uv_sphere(s, 2 * s), path)
        geometries.append(("sphere", f"{s}x{2 * s}", 2 * s * (2 * s - 2) + 4 * s,
                           {"type": "mesh", "path": str(path)}))
    for t in tess:
        faces = tessellate_teapot(1.0, t).num_faces
        geometries.append(("teapot", f"tess {t}", faces,
                           {"type": "teapot", "tessellation": t}))
    rows = []
    for kind, label, faces, geometry in geometries:
        for material in materials:
            scene = scene_for(geometry, material, size)
            target = np.asarray(pf.render(scene, dtype="float64"))
            row = {"geometry": kind, "tessellation": label, "triangles": faces,
                   "material": material, "shininess": float(scene.material.shininess),
                   "triangles_across_highlight": round(triangles_across(scene), 2)}
            for model in ("pixel", "vertex"):
                t0 = time.perf_counter()
                result = fit(View(target, scene.replace(shading=model)), dtype="float64")
                ks_err, n_err = errors(result, scene.material)
                row.update({f"{model}_ks_err": ks_err, f"{model}_n_err": n_err,
                            f"{model}_converged": bool(result.converged),
                            f"{model}_rms": float(result.residual_rms),
                            f"{model}_s": round(time.perf_counter() - t0, 2)})
            rows.append(row)
            print(f"{kind:6s} {label:9s} {material:12s} "
                  f"across {row['triangles_across_highlight']:6.2f}  pixel ks "
                  f"{100 * row['pixel_ks_err']:+7.2f}% n {100 * row['pixel_n_err']:+7.2f}%  "
                  f"vertex ks {row['vertex_ks_err']:+.1e} n {row['vertex_n_err']:+.1e}",
                  flush=True)
    write_csv(out / "runs.csv", rows, list(rows[0]))
    return rows


FLOOR = 1e-3  # the right model's errors (~1e-14) are drawn here


def figure(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    for ax, key, title in ((axes[0], "ks", "ks (largest RGB) relative error"),
                           (axes[1], "n", "shininess relative error")):
        for kind, marker in (("sphere", "o"), ("teapot", "s")):
            sel = [r for r in rows if r["geometry"] == kind]
            x = [max(r["triangles_across_highlight"], 0.5) for r in sel]
            ax.scatter(x, [abs(r[f"pixel_{key}_err"]) for r in sel], marker=marker,
                       label=f"{kind}, fitted per pixel")
            worst = max(abs(r[f"vertex_{key}_err"]) for r in sel)
            ax.scatter(x, [FLOOR] * len(sel), marker=marker, facecolors="none",
                       edgecolors="k", label=f"{kind}, fitted per vertex (all < {worst:.0e}, "
                       "drawn at the floor)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylim(FLOOR / 1.5, 1.5)
        ax.axhline(0.02, color="grey", lw=0.8, ls="--")
        ax.set_xlabel("triangles across the highlight")
        ax.set_title(title)
    axes[0].legend(fontsize=7)
    fig.suptitle("Fitting a Gouraud (GL_SMOOTH) image: per-pixel model vs the right model")
    fig.tight_layout()
    write_figure(fig, path, dpi=110)


def summary(rows: list[dict], path: Path, quick: bool) -> None:
    lines = ["# Shading frequency: per-pixel fits of Gouraud images", "",
             f"`python experiments/shading_frequency.py{' --quick' if quick else ''}` "
             "(clamped float targets, varpro, float64).", "",
             "| geometry | tessellation | triangles | across highlight (median) | "
             "pixel model: ks err (max) | n err (max) | vertex model: ks err (max) | "
             "n err (max) |", "|---|---|---|---|---|---|---|---|"]
    keys = []
    for r in rows:
        if (r["geometry"], r["tessellation"]) not in keys:
            keys.append((r["geometry"], r["tessellation"]))
    for kind, label in keys:
        sel = [r for r in rows if (r["geometry"], r["tessellation"]) == (kind, label)]

        def worst(key, sel=sel):
            return max(abs(r[key]) for r in sel)

        lines.append(
            f"| {kind} | {label} | {sel[0]['triangles']} | "
            f"{np.median([r['triangles_across_highlight'] for r in sel]):.1f} | "
            f"{100 * worst('pixel_ks_err'):.1f} % | {100 * worst('pixel_n_err'):.1f} % | "
            f"{worst('vertex_ks_err'):.1e} | {worst('vertex_n_err'):.1e} |")
    lines += ["", f"Materials: {', '.join(sorted({r['material'] for r in rows}))}.  "
              "![bias](bias.png)"]
    write_text(path, "\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_output_options(ap, "a smaller grid (written to the quick/ scratch folder)")
    ap.add_argument("--plot-only", action="store_true", help="redraw from DIR/runs.csv")
    args = ap.parse_args(argv)
    out = output_folder(args, STUDY)
    t0 = time.perf_counter()
    if args.plot_only:
        with open(out / "runs.csv") as fh:
            rows = [{k: (v if k in ("geometry", "tessellation", "material") else
                         (v.lower() == "true" if v.lower() in ("true", "false")
                          else float(v or "nan")))
                     for k, v in r.items()} for r in csv.DictReader(fh)]
        figure(rows, out / "bias.png")
        return 0
    rows = run(args.quick, out)
    figure(rows, out / "bias.png")
    summary(rows, out / "summary.md", args.quick)
    print(f"wrote {out} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

r"""How right ``phongfit convert`` is: roughness mappings, and scenes' θd against image fits.

Part 1 — roughness.  Blinn-Phong (N·H)^n against Beckmann and GGX distributions
(``phongfit.lobes``), by the objective behind every mapping of ``phongfit convert``:
unweighted least squares over the whole lobe with the specular scale free
(``phongfit.scene_convert.image_fit``), on a specular-only unit sphere (orthographic,
non-local viewer, one directional light at 2θd from V).  Forward: the roughness α fitted
to a Blinn render of n, against the standard α = √(2/(n+2)); reverse: n fitted to a
Beckmann/GGX render of α = √(2/(n_grid+2)), against n = 2/α² − 2.  The fitted scale is
compared with the peak-matching πα² (forward) and 1/(πα²) (reverse).  Normalised
Blinn-Phong is checked too (the same lobe: n and 8π/(n+8) must come back exactly).

Part 2 — scenes.  For Phong α → Blinn-Phong on a few scenes (perspective and
orthographic, directional, point, spot and tube lights, one or several lights; 256²),
``convert``'s β (the mapping at each light's local θd at its highlight) and the old
camera-axis θd (θd against the camera's axis for the first directional light, else 0),
against the image-level least-squares β on the scene's own render.

Part 3 — objectives.  β fitted to Phong(α) on the orthographic sphere by the whole-lobe
objective and by two others (only the pixels >= 10% of the target's peak; the diffuse
term refitted with ks), against the mapping: how much "equivalent" depends on the fit.

Usage (from the repository root)::

    python experiments/convert_accuracy.py [--quick] [--out DIR]

writes ``roughness.csv``, ``scenes.csv``, ``objectives.csv`` and ``summary.md`` to DIR (default
``experiments/results/convert_accuracy``; ``--quick`` writes to its ``quick/`` scratch
folder, so committed results are never overwritten by a smoke run).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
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

bootstrap(x64=False)  # (64-bit JAX only inside run(): importers keep their own setting)

import numpy as np  # noqa: E402

from phongfit._x64 import scoped  # noqa: E402
from phongfit.convert import (  # noqa: E402
    convert_parameter,
    half_angle_deg,
    phong_to_blinn_exponent,
    roughness_from_blinn_exponent,
)
from phongfit.scene import DirectionalLight, Scene, scene_from_dict  # noqa: E402
from phongfit.scene_convert import convert_in_scene, image_fit, light_highlights  # noqa: E402

STUDY = "convert_accuracy"
BLACK = [0.0, 0.0, 0.0]


# --------------------------------------------------------------------------- part 1: roughness


def sphere_scene(theta_d: float, size: int) -> Scene:
    """Specular-only unit sphere filling the frame, orthographic, L at 2θd from V = +z."""
    t = math.radians(2.0 * theta_d)
    light = [math.sin(t), 0.0, math.cos(t)]
    return scene_from_dict({
        "image": {"width": size, "height": size},
        "camera": {"eye": [0, 0, 10], "projection": "orthographic", "ortho_height": 2.08},
        "geometry": {"type": "sphere"}, "model": "blinn-phong", "local_viewer": False,
        "global_ambient": BLACK,
        "lights": [{"type": "directional", "direction": [-x for x in light], "ambient": BLACK,
                    "diffuse": BLACK, "specular": [1, 1, 1]}],
        "material": {"ambient": BLACK, "diffuse": BLACK, "specular": [1, 1, 1]},
    })


def roughness_rows(exponents, thetas, size: int, log) -> list[dict]:
    rows = []
    for theta in thetas:
        scene = sphere_scene(theta, size)
        for n in exponents:
            alpha_map = float(roughness_from_blinn_exponent(n))
            for model in ("beckmann", "ggx"):
                f = image_fit(scene, "blinn-phong", n, model, alpha_map)
                rows.append({"direction": f"blinn->{model}", "theta_d_deg": theta, "n": n,
                             "alpha_map": alpha_map, "alpha_fit": f.value,
                             "error": alpha_map / f.value - 1.0,
                             "scale_fit": f.scale, "scale_map": math.pi * f.value ** 2,
                             "scale_ratio": f.scale / (math.pi * f.value ** 2),
                             "residual": f.residual, "at_bound": int(f.at_bound)})
                r = image_fit(scene, model, alpha_map, "blinn-phong", n)
                rows.append({"direction": f"{model}->blinn", "theta_d_deg": theta, "n": n,
                             "alpha_map": alpha_map, "n_fit": r.value,
                             "error": n / r.value - 1.0,
                             "scale_fit": r.scale, "scale_map": 1 / (math.pi * alpha_map ** 2),
                             "scale_ratio": r.scale * math.pi * alpha_map ** 2,
                             "residual": r.residual, "at_bound": int(r.at_bound)})
            f = image_fit(scene, "blinn-phong", n, "normalised-blinn-phong", n)
            rows.append({"direction": "blinn->normalised", "theta_d_deg": theta, "n": n,
                         "n_fit": f.value, "error": n / f.value - 1.0, "scale_fit": f.scale,
                         "scale_map": 8 * math.pi / (n + 8),
                         "scale_ratio": f.scale / (8 * math.pi / (n + 8)),
                         "residual": f.residual, "at_bound": int(f.at_bound)})
        log(f"  roughness θd = {theta:g}°: done")
    return rows


# --------------------------------------------------------------------------- part 2: scenes


def _light(kind: str, **kw) -> dict:
    base = {"type": kind, "ambient": BLACK, "diffuse": [0.7] * 3, "specular": [1, 1, 1]}
    base.update(kw)
    return base


def _dir_at(deg: float) -> list[float]:
    """A directional light whose L is ``deg`` from +z in the x-z plane (direction = −L)."""
    t = math.radians(deg)
    return [-math.sin(t), 0.0, -math.cos(t)]


def scene_cases(size: int) -> list[tuple[str, dict, float]]:
    """(name, scene-file object, Phong α) of the scene-level comparison."""
    persp = {"eye": [0, 0, 3], "fov_y_deg": 45}
    mat = {"ambient": BLACK, "diffuse": [0.5] * 3, "specular": [1, 1, 1]}

    def scene(camera, lights, geometry=None, local=True):
        return {"image": {"width": size, "height": size}, "camera": camera,
                "geometry": geometry or {"type": "sphere"}, "model": "phong",
                "local_viewer": local, "global_ambient": BLACK, "lights": lights,
                "material": mat}

    ortho = {"eye": [0, 0, 10], "projection": "orthographic", "ortho_height": 2.08}
    w1_lights = [_light("directional", direction=[-1, -1, -1]),
                 _light("point", position=[-2, 1, 2], attenuation=[1, 0, 0.1],
                        specular=[0.6] * 3)]
    return [
        ("W1-like: perspective, directional 79° off axis", scene(persp,
         [_light("directional", direction=_dir_at(79))]), 100.0),
        ("orthographic, directional 79° off axis", scene(ortho,
         [_light("directional", direction=_dir_at(79))], local=False), 100.0),
        ("perspective, point light only", scene(persp,
         [_light("point", position=[2.0, 1.0, 2.0], attenuation=[1, 0, 0.1])]), 100.0),
        ("perspective, spot light only", scene(persp,
         [_light("spot", position=[1.5, 1.5, 2.0], direction=[-1.5, -1.5, -2.0],
                 cutoff_deg=40, exponent=2)]), 100.0),
        ("perspective, tube light only", scene(persp,
         [_light("tube", start=[0.5, 1.0, 2.0], end=[2.0, 1.0, 1.0], samples=16)]), 100.0),
        ("perspective, point light only, α = 20", scene(persp,
         [_light("point", position=[2.0, 1.0, 2.0], attenuation=[1, 0, 0.1])]), 20.0),
        ("W1 lights (directional + point), perspective", scene(persp, w1_lights), 51.2),
    ]


def axis_theta(scene: Scene) -> float:
    """The old ``convert --scene`` θd: first directional light against the camera axis, or 0."""
    suns = [x for x in scene.lights if isinstance(x, DirectionalLight)]
    return half_angle_deg(-np.asarray(suns[0].direction), scene.camera.backward) if suns else 0.0


def fitter_beta(scene: Scene, alpha: float, start: float) -> float:
    """β that phongfit's own fitter (``phongfit.fit``, float64, ks RGB and shininess free,
    from β = ``start``) recovers from the scene's specular-only Phong render of exponent
    ``alpha`` with the Blinn-Phong model: an independent check of ``image_fit`` (another
    solver, per-channel ks)."""
    import equinox as eqx

    from phongfit._fit import fit
    from phongfit.render import render
    from phongfit.scene import Material

    black = np.array([0.0, 0.0, 0.0, 1.0])
    spec_only = scene.replace(material=eqx.tree_at(
        lambda m: (m.ambient, m.diffuse, m.emission, m.shininess), scene.material,
        (black, black, np.zeros(3), np.array(float(alpha)))))
    image = np.asarray(render(spec_only, "float64"))
    begin = Material(ambient=black, diffuse=black, specular=np.array([1.0, 1.0, 1.0, 1.0]),
                     shininess=np.array(start))
    r = fit(image, spec_only.replace(model="blinn-phong"), model="blinn-phong",
            free=["specular", "shininess"], dtype="float64", start=begin)
    d = r.to_dict()
    if not d["converged"]:
        return math.nan
    return float(d["material"]["shininess"])


def scene_rows(size: int, log, with_fitter: bool = True) -> list[dict]:
    rows = []
    for name, d, alpha in scene_cases(size):
        scene = scene_from_dict(d)
        highlights = light_highlights(scene, "phong", alpha)
        betas = [convert_parameter(alpha, "phong", "blinn-phong", h.theta_d_deg)[0]
                 for h in highlights]
        old = float(phong_to_blinn_exponent(alpha, axis_theta(scene)))
        report = convert_in_scene(scene, "phong", alpha, "blinn-phong")
        fit = report["image_fit"]
        fitter = fitter_beta(scene, alpha, report["value"]) if with_fitter else math.nan
        rows.append({
            "scene": name, "alpha": alpha, "lights": len(highlights),
            "theta_d_local": ";".join(f"{h.theta_d_deg:.2f}" for h in highlights),
            "theta_d_axis": axis_theta(scene),
            "beta_per_light": ";".join(f"{b:.1f}" for b in betas),
            "error_per_light": ";".join(f"{100 * (b / fit['value'] - 1):+.2f}%" for b in betas),
            "beta_convert": report["value"], "convert_uses": report["theta_d_source"],
            "beta_old": old, "beta_image_fit": fit["value"], "beta_fitter": fitter,
            "ks_fit": fit["ks_scale"],
            "ks_convert": report["ks_scale"],
            "error_convert": report["value"] / fit["value"] - 1.0,
            "error_old": old / fit["value"] - 1.0,
            "residual": fit["residual"], "at_bound": int(fit["at_bound"])})
        log(f"  {name}: done")
    return rows


# --------------------------------------------------------------------------- part 3: objectives


OBJECTIVES = {"whole lobe (convert's)": {}, "pixels >= 10% of peak": {"min_fraction": 0.1},
              "diffuse refitted": {"refit_diffuse": True}}


def objective_rows(alphas, thetas, size: int, log) -> list[dict]:
    """β fitted to Phong(α) on the orthographic sphere under three objectives (diffuse:
    kd = 0.5 under a light of diffuse 0.7, ks = 1), against the mapping."""
    rows = []
    for theta in thetas:
        d = sphere_scene(theta, size).to_dict()
        d["lights"][0]["diffuse"] = [0.7] * 3
        d["material"]["diffuse"] = [0.5, 0.5, 0.5, 1.0]
        scene = scene_from_dict(d)
        for alpha in alphas:
            mapped = float(phong_to_blinn_exponent(alpha, theta))
            for name, kw in OBJECTIVES.items():
                f = image_fit(scene, "phong", alpha, "blinn-phong", mapped, span=64.0, **kw)
                rows.append({"objective": name, "theta_d_deg": theta, "alpha": alpha,
                             "beta_fit": f.value, "beta_map": mapped,
                             "error": mapped / f.value - 1.0, "ks_fit": f.scale,
                             "residual": f.residual, "at_bound": int(f.at_bound)})
        log(f"  objectives θd = {theta:g}°: done")
    return rows


# --------------------------------------------------------------------------- output


def columns(rows: list[dict]) -> list[str]:
    """Every key of ``rows``, in first-seen order (the rows of one table differ in keys)."""
    return list(dict.fromkeys(k for r in rows for k in r))


def _pct(x: float) -> str:
    return "—" if x != x else f"{100 * x:+.2f}%"


def summary(rough: list[dict], scenes: list[dict], objectives: list[dict], runtime: float,
            command: str, size: int, scene_size: int) -> str:
    lines = ["# `phongfit convert`: accuracy of the roughness mappings and of the scene θd", "",
             f"Wall time {runtime:.0f} s. Reproduce: `{command}`", "",
             "Objective everywhere: unweighted least squares over every visible sample, "
             "specular scale free (`phongfit.scene_convert.image_fit`).", "",
             f"## Roughness (specular-only unit sphere, orthographic, {size}²)", "",
             "error = mapped / fitted − 1 (α for Blinn→microfacet, n for the reverse); "
             "scale ratio = fitted scale / peak-matching scale (πα², 1/(πα²), 8π/(n+8)).", "",
             "| direction | θd | n range | max abs error | median abs error | scale ratio range"
             " | max residual | fits on bound |",
             "|---|---|---|---|---|---|---|---|"]
    for direction in dict.fromkeys(r["direction"] for r in rough):
        for theta in dict.fromkeys(r["theta_d_deg"] for r in rough):
            for lo in (1.0, 10.0):
                rs = [r for r in rough if r["direction"] == direction
                      and r["theta_d_deg"] == theta and r["n"] >= lo - 1e-9]
                if not rs:
                    continue
                err = np.abs([r["error"] for r in rs])
                sr = [r["scale_ratio"] for r in rs]
                lines.append(f"| {direction} | {theta:g}° | {lo:g}–{max(r['n'] for r in rs):g}"
                             f" | {100 * err.max():.2f}% | {100 * np.median(err):.2f}% | "
                             f"{min(sr):.3f}–{max(sr):.3f} | "
                             f"{max(r['residual'] for r in rs):.3f} | "
                             f"{sum(r['at_bound'] for r in rs)} |")
    lines += ["", "Per exponent (θd = 0):", "",
              "| n | α = √(2/(n+2)) | Beckmann α fit | error | GGX α fit | error |",
              "|---|---|---|---|---|---|"]
    for n in dict.fromkeys(r["n"] for r in rough):
        b = [r for r in rough if r["n"] == n and r["theta_d_deg"] == 0
             and r["direction"] == "blinn->beckmann"]
        g = [r for r in rough if r["n"] == n and r["theta_d_deg"] == 0
             and r["direction"] == "blinn->ggx"]
        if b and g:
            lines.append(f"| {n:.4g} | {b[0]['alpha_map']:.4f} | {b[0]['alpha_fit']:.4f} | "
                         f"{_pct(b[0]['error'])} | {g[0]['alpha_fit']:.4f} | "
                         f"{_pct(g[0]['error'])} |")
    lines += ["", "## Scenes: Phong α → Blinn-Phong β, convert against the image-level fit", "",
              f"{scene_size}², every visible sample. β per light: the mapping at that "
              "light's local θd at its highlight (error against the image fit after it); "
              "β convert: what `phongfit convert --scene` answers (the one point-like "
              "light's mapping; the image fit with several lights or a tube); β old: the "
              "mapping at the camera-axis θd of the first directional light (0 without "
              "one), what `convert --scene` did before.", "",
              "β fitter: what `phongfit.fit` (float64, ks RGB and shininess free, Blinn-Phong) "
              "recovers from the scene's specular-only Phong render — an independent check "
              "of the image fit.", "",
              "| scene | α | θd local (per light) | θd axis | β per light (error) | "
              "β convert | β old | β image fit | β fitter | convert error | old error | "
              "ks convert / fit |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in scenes:
        lines.append(f"| {r['scene']} | {r['alpha']:g} | {r['theta_d_local']} | "
                     f"{r['theta_d_axis']:.2f} | {r['beta_per_light']} "
                     f"({r['error_per_light']}) | {r['beta_convert']:.1f} | "
                     f"{r['beta_old']:.1f} | {r['beta_image_fit']:.1f} | "
                     f"{r['beta_fitter']:.1f} | "
                     f"{_pct(r['error_convert'])} | {_pct(r['error_old'])} | "
                     f"{r['ks_convert']:.3f} / {r['ks_fit']:.3f} |")
    lines += ["", f"## How much the objective matters (orthographic sphere, {size}², Phong α → "
              "Blinn-Phong)", "",
              "β fitted under three objectives against the mapping β = 4α·cosθd + 2cos²θd "
              "(error = mapped / fitted − 1). The mapping is for the first one only; "
              "*italic*: optimum on the search bound (β/64 … 64β).", "",
              "| α | θd | " + " | ".join(f"β fit: {k} (error)" for k in OBJECTIVES) + " |",
              "|---|---|" + "---|" * len(OBJECTIVES)]
    for alpha in dict.fromkeys(r["alpha"] for r in objectives):
        for theta in dict.fromkeys(r["theta_d_deg"] for r in objectives):
            cells = []
            for name in OBJECTIVES:
                (r,) = [r for r in objectives if r["alpha"] == alpha
                        and r["theta_d_deg"] == theta and r["objective"] == name]
                v = f"{r['beta_fit']:.4g} ({_pct(r['error'])})"
                cells.append(f"*{v}*" if r["at_bound"] else v)
            lines.append(f"| {alpha:g} | {theta:g}° | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


@scoped  # float64: scene_convert's image fits build float64 arrays
def run(quick: bool, out: Path, log=print) -> None:
    """All three parts (the quick grid or the full one), their CSVs and summary.md."""
    t0 = time.perf_counter()
    size, scene_size = (160, 128) if quick else (400, 256)
    exponents = (1.0, 10.0, 100.0) if quick else tuple(10 ** (k / 4) for k in range(13))
    thetas = (0.0,) if quick else (0.0, 39.5)
    rough = roughness_rows(exponents, thetas, size, log)
    scenes = scene_rows(scene_size, log, with_fitter=not quick)
    objectives = objective_rows((10.0, 100.0) if quick else (10.0, 100.0, 1000.0),
                                (0.0, 60.0) if quick else (0.0, 22.5, 39.5, 60.0, 70.0),
                                size, log)
    command = ". .venv/bin/activate && python experiments/convert_accuracy.py" + (
        " --quick" if quick else "")
    for name, rows in (("roughness", rough), ("scenes", scenes), ("objectives", objectives)):
        write_csv(out / f"{name}.csv", rows, columns(rows))
    write_text(out / "summary.md", summary(rough, scenes, objectives, time.perf_counter() - t0,
                                           command, size, scene_size))
    log(f"wrote {out}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_output_options(parser, "a small grid (written to the quick/ scratch folder)")
    args = parser.parse_args(argv)
    run(args.quick, output_folder(args, STUDY))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

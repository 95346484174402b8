r"""Coverage of the reported standard errors: do the 95 % intervals contain the truth?

For each kind of target, ``SEEDS`` noisy copies of one render are fitted with
``phongfit.fit`` exactly as a user would (σ **not** given), and for every fitted
parameter we count how often :math:`|\hat x - x| \le 1.96\,\mathrm{se}` (the 95 %
normal interval of the reported standard error).  Honest error bars cover the truth
about 95 % of the time; issue 13 asks for 90-98 % per parameter.

Targets (a 32 × 32 unit sphere, camera at (0, 0, 3), a directional and a point light,
global ambient 0.2, the table's jade, Blinn-Phong; every fit float32, varpro, neutral
start):

* ``gaussian``: the float64 render plus N(0, 0.01²) per entry (RGB and alpha), kept as
  floats (σ estimated from the residual);
* ``clipped`` (on request): the same noisy floats clipped to [0, 1] and written as a
  float EXR, as an image file of floats is (its exact 0s and 1s are censored);
* ``exr`` (on request): the render plus N(0, 0.01²) on its colours only, its alpha
  exactly as rendered (1), written as a float EXR (a render a user adds noise to: kd.a
  is the alpha's exact value, not fitted);
* ``8-bit``: render + N(0, 0.004²), clipped, written as an sRGB PNG and read back (the
  quantisation width is the noise floor; the residual shows the noise above it);
* ``jpeg``: render + N(0, 0.004²), written as JPEG (quality 95, 4:2:0 chroma) and read
  back with :meth:`View.from_image`, which reads the file's codec: the codec shifts
  colours systematically (4:2:0 chroma bleeds the black background into the silhouette,
  block DCT quantisation), a bias no residual-based error bar covers, so the fit
  estimates it by re-encoding simulated replicates with the file's own quantisation
  tables and refitting them (:mod:`phongfit._fit.lossy`), and reports the corrected
  material with the replicates' standard errors.

Before the lossy correction (70 fits per kind) the JPEG coverage was 0-1.4 % for kd and
0 % for ks.r (RMS z 2.88).  The first correction (a secant along the bias step for the
slopes, one replicate seed for every fit, noise levels from a truncated normal) left the
shininess at 82 % and ka at 99 % (100 fits).  The second (an orthogonal antithetic
design for the Jacobian, effective slopes, log-normal noise levels, a last paired secant
step, replicates seeded by the target) gave 93.0-97.0 % on this case (200 fits) but
under-covered at quality 85 (jade: kd.b 75 %, ks.b 80 %, RMS z 1.35; 40 fits): it took the
pre-codec noise level τ from the plain residual, which at quality 85 does not change with
τ at all, so τ̂ ranged over 0.0012-0.033 for a truth of 0.004.  The third read τ from
the *codec residual* (target minus the codec's image of the fit) and widened each
standard error by a Student factor; it covered 80-82.5 % for the specular colours of a
silver sphere at quality 80 (a case chosen afterwards), whose codec keeps the highlight's
luminance but not its colour: a per-coordinate slope cannot describe that.  The current
one (:mod:`phongfit._fit.lossy`) computes the mean fit's Jacobian through the file's
codec (:mod:`phongfit._fit.codec_response`), checks it against the replicates' design,
steps and maps the scatter with the whole matrix, and widens by a coverage factor
simulated from the standard error's own uncertainty.  As first computed, that J projected
the codec's change with the codes' weights and ignored the censoring of codes at 0 and
255: against brute-force refits the ambient colours' response was 0.65-0.77 for a true
0.90, and the intervals 10-25 % too wide (97-98.5 % on ka and kd here); with the fit's own
weights, the censoring and the clipped highlight's codes it is within the brute force's
noise.  The 8-bit kind's τ̂ was 10-16 % low (alpha pooled with the colours), now
estimated apart.  A highlight clipped at white failed under JPEG (brass at quality 80:
ks.g 77.5 %, RMS z 1.30): the codec decodes it to codes just below 255, which the fit
took as measurements below white; those codes are now left out (``white_margin``),
which also moved this table's JPEG row (the jade sphere clips 78 entries).  The table
is ``summary.md`` (seeds 1000-1199) and the other cases are in the README.

``--quality``, ``--subsampling``, ``--noise``, ``--material``, ``--size`` and
``--first-seed`` change the JPEG quality and chroma subsampling (written with Pillow,
default 4:2:0: at quality 95 the same codes as :func:`phongfit.io.write_image`), the σ of
the noise before the 8-bit or JPEG codes (default 0.004), the table material, the image
size and the first seed (fresh seeds for checking a change); ``--scene`` fits another
scene file (or ``default``, the built-in teapot scene), with ``--shading`` and
``--samples-per-pixel``; ``--float-noise`` sets the float kinds' σ (default 0.01).
Every fitted RGB parameter
(ka, kd, ks) and n is counted; ``coverage.csv`` also records, for JPEG fits, the
uncorrected estimate, the bias, the Jacobian's diagonal ("slope"), the replicates'
spread, the last step, the coverage factor, τ̂ and the CPU seconds of the fit.

Usage (from the repository root; the table committed here was run on the 2-core machine
as two halves of 100 JPEG fits side by side, 470 s each, a median 4.0 s of CPU per
fit: 97 replicate refits and the computed Jacobian; 200 Gaussian and 200 8-bit fits
take ~13 s after compiling; the per-fit rows do not depend on how the seeds are split)::

    python experiments/error_bar_coverage.py --seeds 200 --jpeg-seeds 200 --first-seed 1000
    python experiments/error_bar_coverage.py --kinds jpeg --jpeg-seeds 40 --first-seed 9000 \\
        --quality 70 --material gold --size 40 --out DIR

writes ``coverage.csv`` (one row per fit and parameter) and ``summary.md`` (the table)
to DIR (default ``experiments/results/error_bar_coverage``).  ``--quick`` (a smoke test:
10 fits per kind, 2 JPEG fits, about a minute) writes to its ``quick/`` scratch folder;
``--kinds jpeg`` fits only the named kinds (comma-separated; ``clipped`` only when named).
"""

from __future__ import annotations

import argparse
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
    write_text,
)

bootstrap(x64=False)  # (every fit is float32; phongfit scopes float64 where it needs it)

import numpy as np  # noqa: E402

STUDY = "error_bar_coverage"
SEEDS = 200
QUICK_SEEDS, QUICK_JPEG_SEEDS = 10, 2
Z95 = 1.959964
SCENE = {
    "image": {"width": 32, "height": 32},
    "camera": {"eye": [0, 0, 3], "fov_y_deg": 45},
    "geometry": {"type": "sphere", "radius": 1},
    "global_ambient": [0.2, 0.2, 0.2],
    "lights": [{"type": "directional", "direction": [-1, -1, -1],
                "diffuse": [0.8, 0.8, 0.8], "specular": [1, 1, 1]},
               {"type": "point", "position": [-2, 1, 2], "attenuation": [1, 0, 0.1]}],
    "material": {"name": "jade"},
}
KINDS = ("gaussian", "8-bit", "jpeg", "clipped", "exr")
DEFAULT_KINDS = KINDS[:3]  # (the committed table's; "clipped" and "exr" on request)
NOISE = 0.004  # σ of the noise before the 8-bit or JPEG file's codes
FLOAT_NOISE = 0.01  # σ of the float kinds' noise (gaussian, clipped)
SUBSAMPLING = {"4:4:4": 0, "4:2:2": 1, "4:2:0": 2}  # JPEG chroma → Pillow's codes
# every parameter a fit can free (a table row only where some fit freed it): kd.a is the
# image's alpha (fitted where the target has one), ke the emission (where the nested test
# keeps it)
PARAMS = ("ka.r", "ka.g", "ka.b", "kd.r", "kd.g", "kd.b", "kd.a", "ks.r", "ks.g", "ks.b",
          "shininess", "ke.r", "ke.g", "ke.b")
QUALITY = 95


def _write_jpeg(path: Path, linear: np.ndarray, quality: int,
                subsampling: str = "4:2:0") -> None:
    """An sRGB JPEG of linear RGB(A) pixels at IJG ``quality`` and chroma ``subsampling``
    (Pillow: at quality 95, 4:2:0 the same codes as :func:`phongfit.io.write_image`,
    tests/test_lossy.py)."""
    from PIL import Image

    from phongfit.io import srgb_encode

    codes = np.rint(srgb_encode(np.clip(linear[..., :3], 0.0, 1.0)) * 255.0).astype(np.uint8)
    Image.fromarray(codes, "RGB").save(path, "JPEG", quality=int(quality),
                                       subsampling=SUBSAMPLING[subsampling])


def _target(kind: str, clean: np.ndarray, scene, rng: np.random.Generator, folder: Path,
            quality: int = QUALITY, noise: float = NOISE, subsampling: str = "4:2:0",
            float_noise: float = FLOAT_NOISE):
    """The view of one noisy target of ``kind`` (files read back as a user's would be, with
    :meth:`View.from_image`: a JPEG's view carries its codec)."""
    from phongfit._fit import View
    from phongfit.io import read_image, write_image

    if kind == "gaussian":
        return View(clean + rng.normal(0.0, float_noise, clean.shape), scene)
    if kind == "exr":  # noise on the colours only, the render's exact alpha: an EXR
        noisy = clean.copy()
        noisy[..., :3] += rng.normal(0.0, float_noise, clean[..., :3].shape)
        path = folder / "t.exr"
        write_image(path, noisy)
        return View.from_image(read_image(path), scene)
    if kind == "clipped":  # a float image file: the noise clipped to [0, 1], then written
        path = folder / "t.exr"
        write_image(path, np.clip(clean + rng.normal(0.0, float_noise, clean.shape), 0, 1))
        return View.from_image(read_image(path), scene)
    noisy = np.clip(clean + rng.normal(0.0, noise, clean.shape), 0.0, 1.0)
    path = folder / ("t.png" if kind == "8-bit" else "t.jpg")
    if kind == "8-bit":
        write_image(path, noisy)
    else:
        _write_jpeg(path, noisy, quality, subsampling)
    return View.from_image(read_image(path), scene)


def scene_dict(material: str = "jade", size: int = 32) -> dict:
    """The experiment's scene with a table material and a size² image."""
    return {**SCENE, "image": {"width": int(size), "height": int(size)},
            "material": {"name": material}}


def case_scene(scene_path: str | None = None, material: str | None = None,
               size: int | None = None, shading: str | None = None,
               samples: int | None = None):
    """The Scene of a case: the experiment's sphere (:data:`SCENE`; jade, 32²), or a scene
    file (``"default"``: phongfit's built-in teapot scene) with its own material and
    image unless ``material`` (a table name) or ``size`` (the width; the height keeps the
    file's aspect) replace them; ``shading`` ("pixel", "vertex", "flat") and ``samples``
    (per pixel) replace the scene's."""
    from dataclasses import replace

    from phongfit.material import get_material
    from phongfit.scene import default_scene, load_scene, scene_from_dict

    if scene_path is None:
        scene = scene_from_dict(scene_dict(material or "jade", size or 32))
        material = size = None
    else:
        scene = default_scene() if scene_path == "default" else load_scene(scene_path)
    if shading is not None:
        from phongfit.scene import check_shading

        scene = replace(scene, shading=check_shading(shading, scene.geometry))
    if samples is not None:
        scene = replace(scene, image=replace(scene.image, samples_per_pixel=int(samples)))
    if material is not None:
        scene = replace(scene, material=get_material(material), material_name=material)
    if size is not None:
        w, h = scene.image.width, scene.image.height
        scene = replace(scene, image=replace(scene.image, width=int(size),
                                             height=max(1, round(size * h / w))))
    return scene


def run(seeds: dict[str, int], *, quality: int = QUALITY, material: str | None = None,
        size: int | None = None, first_seed: int = 0, noise: float = NOISE,
        subsampling: str = "4:2:0", scene_path: str | None = None,
        float_noise: float = FLOAT_NOISE, shading: str | None = None,
        samples: int | None = None) -> list[dict]:
    """Every fit of every kind: one row per fit and parameter (seeds first_seed, …)."""
    from phongfit._fit import fit
    from phongfit._fit import params as P
    from phongfit._fit.api import NEUTRAL_START
    from phongfit.render import render

    scene = case_scene(scene_path, material, size, shading, samples)
    truth = dict(zip(P.NAMES, P.to_vector(scene.material), strict=True))
    clean = np.asarray(render(scene, dtype="float64"), float)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for kind in seeds:
            t0 = time.perf_counter()
            for seed in range(first_seed, first_seed + seeds[kind]):
                rng = np.random.default_rng(1000 * KINDS.index(kind) + seed)
                view = _target(kind, clean, scene, rng, Path(d), quality, noise, subsampling,
                               float_noise)
                t1 = time.process_time()
                r = fit(view, start=NEUTRAL_START)
                cpu = time.process_time() - t1
                lossy = r.extra.get("lossy", {})
                for name in PARAMS:
                    if not r.is_free(name):
                        continue
                    se = r.stderr_of(name) if r.is_free(name) else None
                    value = r.value(name)
                    err = value - float(truth[name])
                    rows.append({"kind": kind, "seed": seed, "param": name,
                                 "truth": float(truth[name]), "value": value,
                                 "stderr": se, "z": None if not se else err / se,
                                 "covered": bool(se) and abs(err) <= Z95 * se,
                                 "converged": r.converged, "model_adequate": r.model_adequate,
                                 "noise_source": r.noise_sigma_source,
                                 "correlation_area": r.extra.get("correlation_area"),
                                 "lossy_corrected": "bias" in lossy,
                                 "uncorrected": _entry(lossy, "uncorrected", name),
                                 "uncorrected_stderr": _entry(lossy, "uncorrected_stderr",
                                                              name),
                                 "slope": _entry(lossy, "slope", name),
                                 "bias": _entry(lossy, "bias", name),
                                 "replicate_spread": _entry(lossy, "replicate_spread", name),
                                 "last_step": _entry(lossy, "last_step", name),
                                 "coverage_factor": _entry(lossy, "coverage_factor",
                                                           name),
                                 "alpha": _entry(lossy, "noise_exponent", name),
                                 "tau": lossy.get("noise_sigma_before_codec"),
                                 "tau_estimate": lossy.get("noise_sigma_estimate"),
                                 "log_tau_stderr": lossy.get("noise_sigma_log_stderr"),
                                 "cpu_s": cpu})
                if (seed + 1 - first_seed) % 10 == 0:
                    print(f"  {kind}: {seed + 1 - first_seed}/{seeds[kind]} "
                          f"({time.perf_counter() - t0:.0f} s)", flush=True)
            print(f"{kind}: {seeds[kind]} fits in {time.perf_counter() - t0:.1f} s", flush=True)
    return rows


def _entry(record: dict, key: str, name: str):
    """One parameter's entry of a (16,) vector in FitResult.extra["lossy"], or None."""
    from phongfit._fit import params as P

    v = record.get(key)
    return None if v is None else float(np.asarray(v, float)[P.index_of(name)])


def summarise(rows: list[dict], seeds: dict[str, int], case: str = "32×32 jade sphere") -> str:
    """summary.md: the share of covering intervals per parameter and kind, RMS z, the
    median correlation area, model adequacy and convergence."""
    kinds = list(seeds)
    lines = ["# Coverage of the 95 % intervals (estimate ± 1.96 reported standard errors)", "",
             "noisy fits per target kind: " + ", ".join(f"{k} {seeds[k]}" for k in kinds)
             + f" ({sum(seeds.values())} in all), "
             f"{case}, float32 varpro, σ not given. "
             "Cell: share of fits whose interval contains the truth "
             "(target 90-98 %); last rows: RMS of z = error / stderr (1 when honest) "
             "and the median correlation area.", "",
             "| parameter | " + " | ".join(kinds) + " |", "|---|" + "---|" * len(kinds)]
    fitted = [n for n in PARAMS if any(r["param"] == n for r in rows)]
    for name in fitted:
        cells = []
        for kind in kinds:
            sel = [r for r in rows if r["kind"] == kind and r["param"] == name]
            cells.append(f"{100 * np.mean([r['covered'] for r in sel]):.1f} %" if sel
                         else "not fitted")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    zs = []
    for kind in kinds:
        z = [r["z"] for r in rows if r["kind"] == kind and r["z"] is not None]
        zs.append(f"{np.sqrt(np.mean(np.square(z))):.2f}")
    lines.append("| RMS z (all parameters) | " + " | ".join(zs) + " |")
    areas = [f"{np.median([r['correlation_area'] for r in rows if r['kind'] == k]):.2f}"
             for k in kinds]
    lines.append("| correlation area (median) | " + " | ".join(areas) + " |")
    adequate = [
        f"{100 * np.mean([bool(r['model_adequate']) for r in rows if r['kind'] == k]):.0f} %"
        if k not in ("gaussian", "clipped", "exr") else "n/a (σ estimated)" for k in kinds]
    lines.append("| model_adequate true | " + " | ".join(adequate) + " |")
    conv = [f"{100 * np.mean([r['converged'] for r in rows if r['kind'] == k]):.0f} %"
            for k in kinds]
    lines.append("| converged | " + " | ".join(conv) + " |")
    lines += ["", "Per parameter: mean z (bias in standard errors) / RMS z "
              "(1 when honest).", "",
              "| parameter | " + " | ".join(kinds) + " |", "|---|" + "---|" * len(kinds)]
    for name in fitted:
        cells = []
        for kind in kinds:
            z = [r["z"] for r in rows
                 if r["kind"] == kind and r["param"] == name and r["z"] is not None]
            cells.append(f"{np.mean(z):+.2f} / {np.sqrt(np.mean(np.square(z))):.2f}" if z
                         else "-")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=None,
                    help=f"fits per kind (default {SEEDS}, --quick {QUICK_SEEDS})")
    ap.add_argument("--jpeg-seeds", type=int, default=None,
                    help="fits of the JPEG kind (default --seeds, --quick "
                         f"{QUICK_JPEG_SEEDS}; each JPEG fit refits about 90 simulated "
                         "replicates, see phongfit._fit.lossy)")
    ap.add_argument("--kinds", default=",".join(DEFAULT_KINDS),
                    help=f"comma-separated target kinds to fit, of {','.join(KINDS)} "
                         f"(default {','.join(DEFAULT_KINDS)}; clipped: the float target "
                         "clipped to [0, 1] and written as an EXR; exr: the noise on the "
                         "colours only, the exact alpha, written as an EXR)")
    ap.add_argument("--quality", type=int, default=QUALITY,
                    help=f"JPEG quality of the jpeg kind, 1-100 (default {QUALITY})")
    ap.add_argument("--material", default=None,
                    help="table material (default jade, or the --scene file's)")
    ap.add_argument("--size", type=int, default=None,
                    help="image width = height (default 32); with --scene the width, the "
                         "height keeping the file's aspect (default the file's)")
    ap.add_argument("--scene", default=None,
                    help="a scene file (JSON or TOML) to fit instead of the experiment's "
                         "sphere, or 'default' for phongfit's built-in teapot scene")
    ap.add_argument("--shading", choices=("pixel", "vertex", "flat"), default=None,
                    help="the shading frequency (default the scene's)")
    ap.add_argument("--samples-per-pixel", type=int, default=None,
                    help="supersampling (default the scene's)")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seed of the first fit of each kind (default 0; fresh seeds for a "
                         "check of a change tuned on others)")
    ap.add_argument("--noise", type=float, default=NOISE,
                    help=f"σ of the noise before the 8-bit and JPEG codes (default {NOISE})")
    ap.add_argument("--float-noise", type=float, default=FLOAT_NOISE,
                    help=f"σ of the gaussian and clipped kinds' noise (default {FLOAT_NOISE})")
    ap.add_argument("--subsampling", choices=list(SUBSAMPLING), default="4:2:0",
                    help="JPEG chroma subsampling (default 4:2:0)")
    add_output_options(ap, f"{QUICK_SEEDS} fits per kind, {QUICK_JPEG_SEEDS} JPEG fits "
                           "(written to the quick/ scratch folder)")
    args = ap.parse_args(argv)
    count = args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else SEEDS)
    if count < 1 or (args.jpeg_seeds is not None and args.jpeg_seeds < 1):
        ap.error("--seeds and --jpeg-seeds must be >= 1")
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    if not kinds or any(k not in KINDS for k in kinds):
        ap.error(f"--kinds takes a comma-separated subset of {','.join(KINDS)}")
    if (not 1 <= args.quality <= 100 or not 8 <= (args.size or 32) <= 512
            or args.first_seed < 0):
        ap.error("--quality takes 1-100, --size 8-512, --first-seed >= 0")
    if not (0 < args.noise <= 0.1 and 0 < args.float_noise <= 0.1):
        ap.error("--noise and --float-noise take a σ in (0, 0.1]")
    seeds = {k: count for k in KINDS if k in kinds}
    if "jpeg" in seeds and args.jpeg_seeds is not None:
        seeds["jpeg"] = args.jpeg_seeds
    elif "jpeg" in seeds and args.quick and args.seeds is None:
        seeds["jpeg"] = QUICK_JPEG_SEEDS
    try:
        if args.samples_per_pixel is not None and not 1 <= args.samples_per_pixel <= 64:
            raise ValueError("--samples-per-pixel takes 1-64")
        scene = case_scene(args.scene, args.material, args.size, args.shading,
                           args.samples_per_pixel)
    except Exception as e:  # an unreadable scene file, an unknown material
        ap.error(str(e))
    rows = run(seeds, quality=args.quality, material=args.material, size=args.size,
               first_seed=args.first_seed, noise=args.noise, subsampling=args.subsampling,
               scene_path=args.scene, float_noise=args.float_noise, shading=args.shading,
               samples=args.samples_per_pixel)
    out = output_folder(args, STUDY)
    where = ("sphere" if args.scene is None else
             f"{type(scene.geometry).__name__.lower()} of "
             f"{'the default scene' if args.scene == 'default' else args.scene}"
             f" ({len(scene.lights)} lights, {scene.model})")
    where += (f", {scene.shading} shading" if scene.shading != "pixel" else "") + (
        f", {scene.image.samples_per_pixel} samples per pixel"
        if scene.image.samples_per_pixel > 1 else "")
    case = (f"{scene.image.width}×{scene.image.height} {scene.material_name or 'its'} {where}"
            + (f", JPEG quality {args.quality}" if "jpeg" in seeds else "")
            + (f" {args.subsampling}" if "jpeg" in seeds and args.subsampling != "4:2:0"
               else "")
            + (f", noise {args.noise:g} before the codes" if args.noise != NOISE else "")
            + (f", float noise {args.float_noise:g}" if args.float_noise != FLOAT_NOISE
               else "")
            + f", seeds {args.first_seed}-{args.first_seed + max(seeds.values()) - 1}")
    text = summarise(rows, seeds, case)
    write_csv(out / "coverage.csv", rows, list(rows[0]))
    write_text(out / "summary.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

r"""Is the material table identifiable?  Recovery, Cramér–Rao bounds and the resolution cliff.

Every row of the built-in material table (43: teapots.c's 24 and Stenseth's 19) is
rendered on a sphere and on ``glutSolidTeapot(1)`` under two lightings, in three
variants each, and fitted back with :func:`phongfit._fit.fit` (variable projection,
float32) from a **neutral start** (ka = 0.1, kd = 0.5, ks = 0.5, n = 20; never the
truth).  The free parameters are the table's own, ``ka, kd, ks, shininess`` (emission
is not a table column and stays 0).

Scenes (orthographic camera on the −z axis, non-local viewer V = +z, global ambient 0.2):

* ``teapots_c`` — teapots.c's GL_LIGHT0: one white directional light from (0, 3, 3),
  i.e. travelling along (0, −3, −3) (:func:`phongfit.plate.teapots_c_light`);
* ``rich`` — a point light (front left, attenuated, with an ambient colour, so the
  ambient term varies over the image), a spotlight from the right (30° cone) and a tube
  light above and behind, each from a different side.

Variants: ``unclamped`` (linear HDR float), ``clamped`` (the scene's ``"clamp": true``,
linear float in [0, 1]) and ``srgb8`` (the clamped render sRGB-encoded and quantised to
8 bits with :func:`phongfit.io.srgb_encode`, decoded with :func:`~phongfit.io.srgb_decode`
and fitted as a quantised view, ``quantization_step = 1/255``, ``encoding = "srgb"``).
Targets are noise-free; the recovery error is therefore the *systematic* error (solver,
clamping, quantisation).  The statistical side is the Cramér–Rao bound
(:func:`phongfit._fit.cramer_rao`) at the truth for i.i.d. Gaussian noise σ = 0.01
(linear units) on the same fitted pixels (for ``srgb8``: the decoded target as a float
view of the clamped scene, so that the bound uses σ = 0.01 and not the quantisation
noise; the quantisation-noise standard error of the fit itself is the ``stderr``
column).  The bound is computed from the library's information matrix and
identification but inverted here (:func:`cramer_rao_bound`, checked against a
finite-difference Jacobian), as a cross-check of ``phongfit._fit.cramer_rao``: a version
of ``phongfit._fit.uncertainty`` returned the shininess standard deviation divided by n²
(``cramer_rao`` and ``FitResult.stderr``).  The library's values are kept as
``crb_library`` and ``stderr_library``; where the n² discrepancy is detected the fit's
shininess ``stderr`` is corrected by n̂² (:func:`shininess_factor`).

Verdicts (per parameter, :func:`classify`):

* *not identifiable* — the fit held it (the library's identification: no influence,
  confounded, lost to clamping), or its bound exceeds 100 % of the value;
* *weakly identifiable* — relative bound > 10 %, |correlation| > 0.99 with its partner
  (ka–kd per channel, ks–shininess), a true value of exactly 0 (on the bound: the
  Gaussian bound is one-sided and a relative error undefined) or a noise-free recovery
  error > 10 %;
* *identifiable* otherwise.

The reason names the cause: no influence on the image, confounded with another
parameter, information lost to clamping (bound ≥ 2× the unclamped one, or held only when
clamped), highlight narrower than the pixels resolve (half-maximum radius < 1 pixel), a
coefficient sitting at 0, a weak signal, or not recovered by the solver.

The resolution cliff
--------------------
A grey material (ka = 0.1, kd = ks = 0.5) on a sphere of diameter D pixels (image
D + 2 pixels square, ``ortho_height = 2(D + 2)/D``), teapots.c light, unclamped, with
shininess n on a log grid 1 … 10⁴ and D on a √2 grid 8 … 256.  Measured: the smallest
D from which on (every larger D too) the fit of a target with Gaussian noise σ = 0.01
(5 fixed seeds; the median |n̂/n − 1|) recovers n within 10 %; the same for noise-free
targets and for the bound (CRB/n ≤ 10 %) are reported beside it.

Prediction.  Blinn-Phong's highlight is (N·H)^n; with a directional light and a
non-local viewer H is fixed, at γ = θd from V (half the angle between L and V:
γ = 22.5° for teapots.c's light).  Half maximum: cosⁿθ½ = ½, so
θ½ = arccos 2^(−1/n) ≈ √(2 ln 2 / n).  The half-maximum contour is the circle of
angular radius θ½ about H on the sphere; seen head-on (orthographic along −z) it is an
ellipse with semi-axes R sin θ½ (perpendicular to the plane of L and V) and
R cos γ sin θ½ (in it, foreshortened), R = D/2 pixels.  The highlight is resolved while
its narrow half-width is at least a pixel, R cos γ sin θ½ ≥ 1, i.e.

.. math:: D_{\text{pred}}(n) = \frac{2}{\cos\gamma \, \sin\theta_{1/2}}
          \approx \frac{2}{\cos\gamma}\sqrt{\frac{n}{2\ln 2}} \approx 1.84\sqrt{n}.

For comparison, the information limit if the highlight were sampled densely: near H,
b^n ≈ e^(−u) with u = nθ²/2, ∂(b^n)/∂log n = −u e^(−u), and a solid angle dΩ covers
R² cos γ dΩ pixels, so per channel
F_log n ≈ (ks/σ)² R² cos γ ∫ u² e^(−2u) 2π θ dθ = (ks/σ)² R² cos γ · π/(2n); with three
channels the bound on n/n̂ reaches 10 % at D = 2(σ/ks)·√(2n/(3π cos γ))/0.1
(:func:`information_cliff`; it ignores the correlation with ks, worth ~×1.4 at large D).

Usage::

    python experiments/identifiability.py [--quick] [--out DIR]

writes ``runs.csv``, ``cliff.csv``, ``summary.md``, ``heatmap_<geometry>_<scene>.png``,
``cliff.png``, ``worst_cases.png``, ``scenes.png`` (and ``timing.txt``, the only
non-deterministic file) to DIR (default ``experiments/results/identifiability``).
``--quick`` runs five materials on the sphere and a 3 × 3 cliff (a smoke test).

Compilation.  Every new image shape costs an XLA compilation of the fit (tens of
seconds on a loaded 2-core machine at XLA's default optimisation level); this script
asks XLA for its cheap backend optimisation (``XLA_FLAGS`` below, appended to any given)
so that the full run takes minutes.  The flags only take effect if the JAX backend has
not been started yet in the process (run the script as a program).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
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

bootstrap(fast_compile=True)

import numpy as np  # noqa: E402

import phongfit  # noqa: E402,F401
from experiments.reports.identifiability import Definitions, write_summary  # noqa: E402
from phongfit._fit import NAMES, View, build_problem, cramer_rao, fit, to_vector  # noqa: E402
from phongfit._fit.identify import identify  # noqa: E402
from phongfit._fit.jacobian import information  # noqa: E402
from phongfit._fit.params import mask_of  # noqa: E402
from phongfit.io import srgb_decode, srgb_encode  # noqa: E402
from phongfit.material import get_entry, material_table  # noqa: E402
from phongfit.metrics import relative_size  # noqa: E402
from phongfit.plate import teapots_c_light  # noqa: E402
from phongfit.render import compute_gbuffer, render  # noqa: E402
from phongfit.scene import Material, Scene, scene_from_dict  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COMMAND = "python experiments/identifiability.py"

NEUTRAL_START = Material(
    ambient=np.array([0.1, 0.1, 0.1, 1.0]), diffuse=np.array([0.5, 0.5, 0.5, 1.0]),
    specular=np.array([0.5, 0.5, 0.5, 1.0]), shininess=np.array(20.0), emission=np.zeros(3))
"""The start of every fit: neutral grey, n = 20 (not the truth)."""

CLIFF_MATERIAL = Material(
    ambient=np.array([0.1, 0.1, 0.1, 1.0]), diffuse=np.array([0.5, 0.5, 0.5, 1.0]),
    specular=np.array([0.5, 0.5, 0.5, 1.0]), shininess=np.array(1.0), emission=np.zeros(3))
"""The cliff's material (its shininess is swept)."""

FREE = ("ka", "kd", "ks", "shininess")
PARAMS = tuple(NAMES[:13])  # ka.rgba, kd.rgba, ks.rgba, shininess (the table's columns)
SIGMA = 0.01  # noise σ of the Cramér–Rao bound and of the noisy cliff fits (linear)
WEAK_BOUND = 0.10  # relative bound above which a parameter is weakly identifiable
NOT_BOUND = 1.0  # … and above which it is not identifiable
CORR_LIMIT = 0.99  # |correlation| above which it is weakly identifiable (confounded)
RECOVERY_TOL = 0.10  # noise-free relative recovery error above which it is weak
CLAMP_RATIO = 2.0  # bound ≥ this × the unclamped bound: information lost to clamping
ZERO_FLOOR = 0.01  # figure denominators: max(|truth|, ZERO_FLOOR)
CLIFF_TOL = 0.10  # the cliff: shininess recovered within 10 %
QSTEP = 1.0 / 255.0
GAMMA_TC = math.radians(22.5)  # teapots.c: H is 22.5° from V (L at 45°)
VARIANTS = ("unclamped", "clamped", "srgb8")

RICH_LIGHTS = [
    {"type": "point", "position": [-3.0, 2.0, 3.0], "attenuation": [1.0, 0.05, 0.02],
     "ambient": [0.1, 0.1, 0.1], "diffuse": [0.8, 0.8, 0.8], "specular": [0.8, 0.8, 0.8]},
    {"type": "spot", "position": [3.0, 0.5, 2.5], "direction": [-3.0, -0.5, -2.5],
     "cutoff_deg": 30.0, "exponent": 2.0, "diffuse": [0.7, 0.7, 0.7],
     "specular": [0.7, 0.7, 0.7]},
    {"type": "tube", "start": [-1.5, 3.0, -0.5], "end": [1.5, 3.0, 1.5], "samples": 8,
     "diffuse": [0.6, 0.6, 0.6], "specular": [0.6, 0.6, 0.6]},
]


# --------------------------------------------------------------------------- configuration


@dataclass(frozen=True)
class GeometrySpec:
    """A geometry and its framing: image size (pixels) and the orthographic view height."""

    name: str
    geometry: dict
    width: int
    height: int
    ortho_height: float


SPHERE = GeometrySpec("sphere", {"type": "sphere"}, 66, 66, 2.0 * 66 / 64)  # 64 px across
TEAPOT = GeometrySpec("teapot", {"type": "teapot"}, 96, 56, 2.1)


@dataclass(frozen=True)
class Config:
    """What to run."""

    materials: tuple[str, ...]
    geometries: tuple[GeometrySpec, ...]
    lightings: tuple[str, ...]
    cliff_shininess: tuple[float, ...]
    cliff_diameters: tuple[int, ...]
    cliff_seeds: int
    mode: str


def full_config() -> Config:
    return Config(
        materials=tuple(e.key for e in material_table()),
        geometries=(SPHERE, TEAPOT), lightings=("teapots_c", "rich"),
        cliff_shininess=tuple(float(v) for v in np.geomspace(1.0, 1e4, 9)),
        cliff_diameters=(8, 11, 16, 23, 32, 45, 64, 91, 128, 181, 256),
        cliff_seeds=5, mode="full")


def quick_config() -> Config:
    return Config(
        materials=("gold", "cyan_plastic", "red_rubber", "stenseth/emerald"),
        geometries=(SPHERE,), lightings=("teapots_c", "rich"),
        cliff_shininess=(10.0, 1000.0, 10000.0), cliff_diameters=(64,), cliff_seeds=2,
        mode="quick")


# --------------------------------------------------------------------------- scenes


def lights_of(lighting: str) -> list[dict]:
    """Scene-file light dictionaries of a lighting ("teapots_c" or "rich")."""
    if lighting == "teapots_c":
        light = teapots_c_light()
        return [{"type": "directional", "direction": [float(v) for v in light.direction],
                 "ambient": [float(v) for v in light.ambient],
                 "diffuse": [float(v) for v in light.diffuse],
                 "specular": [float(v) for v in light.specular]}]
    if lighting == "rich":
        return RICH_LIGHTS
    raise ValueError(f"unknown lighting {lighting!r}")


def make_scene(spec: GeometrySpec, lighting: str, clamp: bool = False) -> Scene:
    """The scene of a geometry under a lighting (orthographic, non-local viewer)."""
    return scene_from_dict({
        "image": {"width": spec.width, "height": spec.height},
        "camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "up": [0, 1, 0],
                   "projection": "orthographic", "ortho_height": spec.ortho_height},
        "geometry": spec.geometry, "local_viewer": False, "clamp": clamp,
        "global_ambient": [0.2, 0.2, 0.2], "lights": lights_of(lighting)})


def cliff_spec(diameter: int) -> GeometrySpec:
    """A unit sphere exactly ``diameter`` pixels across, with a one-pixel margin."""
    size = diameter + 2
    return GeometrySpec(f"sphere{diameter}", {"type": "sphere"}, size, size,
                        2.0 * size / diameter)


def quantise_srgb8(image: np.ndarray) -> np.ndarray:
    """An image as an 8-bit sRGB file would hold it, decoded back to linear (alpha linear)."""
    out = np.array(image, float)
    codes = np.round(np.clip(srgb_encode(np.clip(out[..., :3], 0.0, 1.0)), 0.0, 1.0) * 255)
    out[..., :3] = srgb_decode(codes / 255.0)
    out[..., 3] = np.round(np.clip(out[..., 3], 0.0, 1.0) * 255) / 255.0
    return out


@dataclass(frozen=True)
class Target:
    """A variant's target: the fitted view, the view the bound is taken on, the image."""

    fit_view: View
    crb_view: View
    image: np.ndarray
    scene: Scene


def make_target(scenes: dict[str, Scene], images: dict[str, np.ndarray], variant: str
                ) -> Target:
    """The target of ``variant`` ("unclamped", "clamped", "srgb8") from the unclamped and
    clamped renders ``images``."""
    if variant == "unclamped":
        view = View(images["unclamped"], scenes["unclamped"])
        return Target(view, view, images["unclamped"], scenes["unclamped"])
    if variant == "clamped":
        view = View(images["clamped"], scenes["clamped"])
        return Target(view, view, images["clamped"], scenes["clamped"])
    img = quantise_srgb8(images["clamped"])
    return Target(View(img, scenes["clamped"], quantization_step=QSTEP, encoding="srgb"),
                  View(img, scenes["clamped"]), img, scenes["clamped"])


def render_both(scenes: dict[str, Scene], material: Material) -> dict[str, np.ndarray]:
    """The unclamped and the clamped (``"clamp": true``) render of ``material``."""
    return {k: np.asarray(render(scenes[k], material=material), float)
            for k in ("unclamped", "clamped")}


# --------------------------------------------------------------------------- one fit


def highlight_radius_px(scene: Scene, material: Material) -> float:
    """Effective half-maximum radius (pixels) of the brightest highlight: √(A/π) with A
    the number of fitted pixels whose specular term (a render with ka = kd = 0) is ≥ ½
    its peak."""
    spec_only = Material(ambient=np.zeros(4), diffuse=np.zeros(4),
                         specular=np.asarray(material.specular), shininess=material.shininess,
                         emission=np.zeros(3))
    img = np.asarray(render(scene, material=spec_only), float)[..., :3].max(axis=2)
    img = img[compute_gbuffer(scene).mask]
    peak = float(img.max()) if img.size else 0.0
    if peak <= 0:
        return 0.0
    return math.sqrt(float(np.sum(img >= 0.5 * peak)) / math.pi)


def cramer_rao_bound(view: View, material: Material, sigma: float = SIGMA
                     ) -> dict[str, float]:
    """The Cramér–Rao bound (standard deviation) of each parameter the library would fit,
    for i.i.d. Gaussian noise ``sigma`` on the view's fitted entries, at ``material``.

    The same steps as :func:`phongfit._fit.cramer_rao` — the library's information matrix
    (:func:`phongfit._fit.jacobian.information`) and identification
    (:func:`phongfit._fit.identify.identify`) at the truth — but F is inverted here
    (Jacobi-scaled pseudo-inverse), independently of the library's inverse (which once
    returned the shininess standard deviation divided by n²).  Agrees with a
    finite-difference Jacobian of :func:`phongfit.render.render` to 1e-5."""
    problem, infos = build_problem([view], dtype="float32")
    x = to_vector(material)
    info = information(problem, x)
    F = np.asarray(info.F, float)
    ident = identify(F, x, infos, candidates=mask_of(FREE),
                     max_specular=float(np.max(np.asarray(info.max_specular))))
    idx = np.flatnonzero(ident.free)
    sub = F[np.ix_(idx, idx)] / sigma ** 2
    d = np.sqrt(np.diag(sub))
    cov = np.linalg.pinv(sub / np.outer(d, d), rcond=1e-13, hermitian=True) / np.outer(d, d)
    return {NAMES[i]: float(np.sqrt(max(cov[k, k], 0.0))) for k, i in enumerate(idx)}


def partner_of(name: str, corr: dict) -> tuple[str, float]:
    """The correlation partner of a parameter (ka.c ↔ kd.c; ks.c ↔ shininess; shininess ↔
    the ks channel of largest |ρ|) and the correlation; ("", nan) when not both fitted."""
    names = corr["names"]
    if name not in names:
        return "", float("nan")
    group, _, comp = name.partition(".")
    if group in ("ka", "kd") and comp in "rgb":
        cands = [f"{'kd' if group == 'ka' else 'ka'}.{comp}"]
    elif group == "ks" and comp in "rgb":
        cands = ["shininess"]
    elif name == "shininess":
        cands = ["ks.r", "ks.g", "ks.b"]
    else:
        return "", float("nan")
    matrix = np.asarray(corr["matrix"], float)
    i = names.index(name)
    best = ("", float("nan"))
    for other in cands:
        if other in names:
            rho = float(matrix[i, names.index(other)])
            if not math.isfinite(best[1]) or abs(rho) > abs(best[1]):
                best = (other, rho)
    return best


def fit_material(key: str, spec: GeometrySpec, lighting: str, scenes: dict[str, Scene]
                 ) -> tuple[list[dict], list[dict]]:
    """Fit one material in every variant of one scene: rows (one per variant and
    parameter) and case records (one per variant)."""
    material = get_entry(key).material()
    images = render_both(scenes, material)
    common = {"material": key, "list": get_entry(key).list, "geometry": spec.name,
              "scene": lighting,
              "peak_unclamped": float(np.max(images["unclamped"][..., :3])),
              "entries_above_1": int(np.sum(images["unclamped"][..., :3][
                  compute_gbuffer(scenes["unclamped"]).mask] > 1.0)),
              "highlight_radius_px": highlight_radius_px(scenes["unclamped"], material)}
    rows, cases = [], []
    for variant in VARIANTS:
        r, c = fit_variant(material, make_target(scenes, images, variant))
        rows += [{**common, "variant": variant, **x} for x in r]
        cases.append({**{k: common[k] for k in ("material", "geometry", "scene")},
                      "variant": variant, **c})
    return rows, cases


def fit_variant(material: Material, target: Target) -> tuple[list[dict], dict]:
    """Fit one target from the neutral start and bound it: per-parameter rows."""
    result = fit(target.fit_view, start=NEUTRAL_START, free=FREE)
    crb = cramer_rao_bound(target.crb_view, material)
    crb_lib = cramer_rao([target.crb_view], material, SIGMA, free=FREE, dtype="float32")
    truth = to_vector(material)
    factor = shininess_factor(crb, crb_lib, float(truth[NAMES.index("shininess")]))
    rows = []
    for name in PARAMS:
        j = NAMES.index(name)
        partner, rho = partner_of(name, result.correlation)
        se = result.stderr_of(name)
        rows.append({
            "parameter": name, "truth": float(truth[j]), "estimate": float(result.x[j]),
            "error": float(result.x[j] - truth[j]),
            "crb": crb.get(name, float("nan")), "crb_library": crb_lib.get(name, float("nan")),
            "stderr_library": se,
            "stderr": se * result.x[j] ** 2 if name == "shininess" and factor else se,
            "corr_partner": partner, "corr": rho,
            "free": bool(name in result.correlation["names"]),
            "library_reason": result.reasons.get(name, ""),
            "converged": bool(result.converged), "pixels": int(result.pixels),
            "saturated_entries": int(result.saturated),
        })
    return rows, {"x": np.asarray(result.x, float), "converged": bool(result.converged),
                  "iterations": int(result.iterations), "library_n2_factor": factor}


def shininess_factor(crb: dict, crb_lib: dict, n: float) -> float | None:
    """``crb/crb_library`` for the shininess when it equals n² (the library's inverse
    divides the shininess standard deviation by n²; then the fit's ``stderr`` is
    corrected by n̂²), else None (no such discrepancy: nothing is corrected)."""
    a, b = crb.get("shininess"), crb_lib.get("shininess")
    if a is None or b is None or not b > 0 or abs(n - 1.0) < 0.05:
        return None
    ratio = a / b
    return ratio if abs(math.log(ratio / n ** 2)) < 1e-3 else None


# --------------------------------------------------------------------------- verdicts


def _relative(amount: float, truth: float) -> float:
    """|amount| / |truth| (an error or a CRB as a fraction of the truth), NaN at truth 0."""
    return float(relative_size(amount, truth)) if truth != 0 else float("nan")


def _library_category(reason: str) -> str:
    if "never influences" in reason or "has no influence" in reason:
        return "no influence"
    if "confounded" in reason:
        return "confounded"
    return "held"


def classify(row: dict, ref: dict | None) -> tuple[str, str, str]:
    """(verdict, reason category, reason text) of one row; ``ref`` is the same parameter's
    unclamped row (None for the unclamped variant itself)."""
    name, truth, crb = row["parameter"], row["truth"], row["crb"]
    clamped = row["variant"] != "unclamped"
    if not row["free"]:
        text = row["library_reason"] or "held by the fit"
        if clamped and ref is not None and ref["free"]:
            return ("not identifiable", "clamping",
                    f"information lost to clamping ({row['saturated_entries']} saturated "
                    f"entries): {text}")
        return "not identifiable", _library_category(text), text
    rel_crb = _relative(crb, truth)
    rel_err = _relative(row["error"], truth)
    ratio = crb / ref["crb"] if ref is not None and ref["free"] and ref["crb"] > 0 else 1.0
    if truth == 0:
        return ("weakly identifiable", "at zero",
                f"coefficient at 0 (on the bound): bound {crb:.2g} absolute, error "
                f"{abs(row['error']):.2g}; the relative error is undefined and the Gaussian "
                "bound one-sided")
    if not math.isfinite(rel_crb) or rel_crb > NOT_BOUND:
        verdict = "not identifiable"
    elif (rel_crb > WEAK_BOUND or abs(np.nan_to_num(row["corr"])) > CORR_LIMIT
          or rel_err > RECOVERY_TOL):
        verdict = "weakly identifiable"
    else:
        return "identifiable", "", ""
    if abs(np.nan_to_num(row["corr"])) > CORR_LIMIT:
        return (verdict, "confounded",
                f"confounded with {row['corr_partner']} (correlation {row['corr']:+.3f})")
    if clamped and ratio >= CLAMP_RATIO and rel_crb > WEAK_BOUND:
        return (verdict, "clamping",
                f"information lost to clamping: bound ×{ratio:.1f} the unclamped one "
                f"({row['saturated_entries']} saturated entries)")
    if name.split(".")[0] in ("ks", "shininess") and row["highlight_radius_px"] < 1.0:
        return (verdict, "resolution",
                f"highlight narrower than the pixels resolve (half-maximum radius "
                f"{row['highlight_radius_px']:.2f} px)")
    if rel_crb > WEAK_BOUND:
        return (verdict, "weak signal",
                f"small contribution to the image: bound {100 * rel_crb:.0f}% of the value "
                f"at σ = {SIGMA}")
    return (verdict, "not recovered",
            f"noise-free recovery error {100 * rel_err:.1f}% although the bound is "
            f"{100 * rel_crb:.2g}%")


def add_verdicts(rows: list[dict]) -> None:
    """Fill ``verdict``, ``reason_category``, ``reason``, ``rel_error``, ``rel_crb`` and
    ``crb_vs_unclamped`` in place."""
    ref = {(r["material"], r["geometry"], r["scene"], r["parameter"]): r
           for r in rows if r["variant"] == "unclamped"}
    for r in rows:
        base = None if r["variant"] == "unclamped" else ref.get(
            (r["material"], r["geometry"], r["scene"], r["parameter"]))
        r["verdict"], r["reason_category"], r["reason"] = classify(r, base)
        r["rel_error"] = _relative(r["error"], r["truth"])
        r["rel_crb"] = _relative(r["crb"], r["truth"])
        r["crb_vs_unclamped"] = (r["crb"] / base["crb"] if base is not None and base["free"]
                                 and r["free"] and base["crb"] > 0 else float("nan"))


# --------------------------------------------------------------------------- the sweep


def run_table(cfg: Config, log) -> tuple[list[dict], list[dict]]:
    """Every material × geometry × lighting × variant."""
    rows, cases = [], []
    for spec in cfg.geometries:
        for lighting in cfg.lightings:
            scenes = {"unclamped": make_scene(spec, lighting, False),
                      "clamped": make_scene(spec, lighting, True)}
            t = time.perf_counter()
            for key in cfg.materials:
                r, c = fit_material(key, spec, lighting, scenes)
                rows += r
                cases += c
            log(f"  {spec.name}/{lighting}: {len(cfg.materials) * len(VARIANTS)} fits in "
                f"{time.perf_counter() - t:.1f} s")
    add_verdicts(rows)
    return rows, cases


# --------------------------------------------------------------------------- the cliff


def predicted_cliff(n: float, gamma: float = GAMMA_TC, halfwidth_px: float = 1.0) -> float:
    """Diameter (pixels) at which the highlight's narrow half-maximum half-width
    R cos γ sin θ½ equals ``halfwidth_px`` (module docstring)."""
    theta = math.acos(2.0 ** (-1.0 / n))
    return 2.0 * halfwidth_px / (math.cos(gamma) * math.sin(theta))


def information_cliff(n: float, ks: float = 0.5, sigma: float = SIGMA,
                      channels: int = 3, target: float = CLIFF_TOL) -> float:
    """Diameter (pixels) at which the bound on n reaches ``target`` (relative) if the
    highlight were sampled densely (module docstring: F = C (ks/σ)² R² cos γ π / (2n))."""
    r = (sigma / ks) * math.sqrt(2.0 * n / (channels * math.pi * math.cos(GAMMA_TC))) / target
    return 2.0 * r


def cliff_material(n: float) -> Material:
    m = CLIFF_MATERIAL
    return Material(ambient=m.ambient, diffuse=m.diffuse, specular=m.specular,
                    shininess=np.array(float(n)), emission=m.emission)


def cliff_point(scene: Scene, n: float, seeds: int) -> dict:
    """Noise-free and noisy (σ = 0.01) fits and the bound of one (diameter, n)."""
    material = cliff_material(n)
    img = np.asarray(render(scene, material=material), float)
    mask = compute_gbuffer(scene).mask
    clean = fit(View(img, scene), start=NEUTRAL_START, free=FREE)
    crb = cramer_rao_bound(View(img, scene), material)
    errors = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        noisy = img.copy()
        noisy[..., :3] += np.where(mask[..., None], rng.normal(0.0, SIGMA, img[..., :3].shape),
                                   0.0)
        res = fit(View(noisy, scene), start=NEUTRAL_START, free=FREE, noise_sigma=SIGMA)
        errors.append(abs(res.value("shininess") / n - 1.0))
    return {"clean_error": abs(clean.value("shininess") / n - 1.0),
            "clean_free": "shininess" in clean.correlation["names"],
            "clean_note": clean.reasons.get("shininess", ""),
            "noisy_median_error": float(np.median(errors)),
            "noisy_max_error": float(np.max(errors)),
            "crb_rel": crb.get("shininess", float("nan")) / n}


def run_cliff(cfg: Config, log) -> list[dict]:
    """The (diameter, shininess) grid: one row per point."""
    rows = []
    for d in cfg.cliff_diameters:
        spec = cliff_spec(d)
        scene = make_scene(spec, "teapots_c", False)
        for n in cfg.cliff_shininess:
            point = cliff_point(scene, n, cfg.cliff_seeds)
            theta = math.acos(2.0 ** (-1.0 / n))
            rows.append({"shininess": n, "diameter_px": d,
                         "halfwidth_pred_px": 0.5 * d * math.cos(GAMMA_TC) * math.sin(theta),
                         "predicted_cliff_px": predicted_cliff(n), **point})
        log(f"  cliff D = {d}: done")
    return rows


def cliff_summary(rows: list[dict], diameters: tuple[int, ...]) -> list[dict]:
    """Per shininess: the smallest diameter from which on every larger one passes."""
    out = []
    for n in sorted({r["shininess"] for r in rows}):
        by_d = {r["diameter_px"]: r for r in rows if r["shininess"] == n}
        entry = {"shininess": n, "predicted_cliff_px": predicted_cliff(n)}
        tests = {"noisy": lambda r: r["noisy_median_error"] <= CLIFF_TOL,
                 "clean": lambda r: r["clean_error"] <= CLIFF_TOL,
                 "crb": lambda r: r["crb_rel"] <= CLIFF_TOL}
        for label, ok in tests.items():
            cliff = None
            for d in sorted(diameters, reverse=True):
                if not ok(by_d[d]):
                    break
                cliff = d
            entry[f"cliff_{label}_px"] = cliff  # None: even the largest diameter fails
        out.append(entry)
    return out


# --------------------------------------------------------------------------- output


RUN_COLUMNS = ("material", "list", "geometry", "scene", "variant", "parameter", "truth",
               "estimate", "error", "rel_error", "crb", "rel_crb", "crb_vs_unclamped",
               "crb_library", "stderr", "stderr_library", "corr_partner", "corr", "free",
               "verdict", "reason_category", "reason", "library_reason", "converged", "pixels",
               "saturated_entries", "entries_above_1", "peak_unclamped", "highlight_radius_px")
CLIFF_COLUMNS = ("shininess", "diameter_px", "halfwidth_pred_px", "predicted_cliff_px",
                 "clean_error", "clean_free", "clean_note", "noisy_median_error", "noisy_max_error",
                 "crb_rel", "cliff_noisy_px", "cliff_clean_px", "cliff_crb_px")


def cliff_rows_with_summary(rows: list[dict], summary: list[dict]) -> list[dict]:
    by_n = {s["shininess"]: s for s in summary}
    return [{**r, **{k: v for k, v in by_n[r["shininess"]].items() if k.startswith("cliff")}}
            for r in rows]


# --------------------------------------------------------------------------- figures


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _matrix(rows: list[dict], materials: list[str], value) -> np.ndarray:
    index = {(r["material"], r["parameter"]): r for r in rows}
    out = np.full((len(materials), len(PARAMS)), np.nan)
    for i, m in enumerate(materials):
        for j, p in enumerate(PARAMS):
            r = index.get((m, p))
            if r is not None and r["free"]:
                out[i, j] = value(r)
    return out


def _verdict_marks(ax, rows: list[dict], materials: list[str]) -> None:
    index = {(r["material"], r["parameter"]): r for r in rows}
    for i, m in enumerate(materials):
        for j, p in enumerate(PARAMS):
            v = index[(m, p)]["verdict"]
            if v == "not identifiable":
                ax.text(j, i, "×", ha="center", va="center", fontsize=5, color="black")
            elif v == "weakly identifiable":
                ax.text(j, i, "w", ha="center", va="center", fontsize=4.5, color="black")


def heatmap(rows: list[dict], spec_name: str, lighting: str, materials: list[str],
            path: Path) -> None:
    """Per variant: relative bound at σ = 0.01 and |error|/bound (log colour scales)."""
    from matplotlib.colors import LogNorm

    plt = _plt()
    sel = [r for r in rows if r["geometry"] == spec_name and r["scene"] == lighting]
    panel_h = 0.16 * len(materials) + 1.3
    height = 2 * panel_h + 1.8
    fig, axes = plt.subplots(2, 3, figsize=(14, height), squeeze=False)
    fig.subplots_adjust(left=0.13, right=0.9, top=1 - 0.75 / height, bottom=1.0 / height,
                        hspace=1.5 / panel_h, wspace=0.06)
    panels = ((lambda r: float(relative_size(r["crb"], r["truth"], floor=ZERO_FLOOR)),
               LogNorm(1e-4, 1.0),
               "Cramér–Rao bound at σ = 0.01 / max(|truth|, 0.01)", "bound (relative)"),
              (lambda r: max(abs(r["error"]), 1e-12) / r["crb"], LogNorm(1e-4, 1e2),
               "|noise-free error| / bound", "error / bound"))
    cmap = plt.get_cmap("viridis").copy()
    cmap.set_bad("0.85")
    for row, (value, norm, label, short) in enumerate(panels):
        for col, variant in enumerate(VARIANTS):
            ax = axes[row, col]
            vr = [r for r in sel if r["variant"] == variant]
            m = np.ma.masked_invalid(_matrix(vr, materials, value))
            im = ax.imshow(m, cmap=cmap, norm=norm, aspect="auto", interpolation="nearest")
            _verdict_marks(ax, vr, materials)
            ax.set_xticks(range(len(PARAMS)), PARAMS, rotation=90, fontsize=7)
            ax.set_yticks(range(len(materials)),
                          materials if col == 0 else [""] * len(materials),
                          fontsize=6 if len(materials) > 10 else 8)
            ax.set_title(f"{variant}: {short}", fontsize=9)
            ax.set_xlabel("parameter", fontsize=8)
            if col == 0:
                ax.set_ylabel("material", fontsize=8)
        fig.colorbar(im, ax=axes[row, :].tolist(), fraction=0.025, pad=0.015, label=label)
    fig.suptitle(f"{spec_name}, {lighting} lighting — grey: held (not fitted); "
                 "×: not identifiable; w: weakly identifiable", fontsize=10)
    write_figure(fig, path, dpi=110)


def cliff_figure(rows: list[dict], summary: list[dict], path: Path) -> None:
    """Left: the cliff diameter vs shininess (measured and predicted); right: the noisy
    recovery error vs diameter per shininess."""
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(12.5, 5))
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.11, top=0.93, wspace=0.22)
    ns = np.geomspace(1.0, 1e4, 200)
    a.plot(ns, [predicted_cliff(n) for n in ns], "k-",
           label="predicted: half-max half-width R·cosγ·sinθ½ = 1 px")
    a.plot(ns, [predicted_cliff(n, halfwidth_px=0.5) for n in ns], "k:",
           label="same, = 0.5 px (FWHM 1 px)")
    a.plot(ns, [information_cliff(n) for n in ns], "k-.", lw=0.8,
           label="bound 10%, continuum (no pixel sampling)")
    dmin = min(r["diameter_px"] for r in rows)
    dmax = max(r["diameter_px"] for r in rows)
    styles = (("noisy", "o", "C0", f"measured, σ = {SIGMA} (median of seeds)"),
              ("clean", "s", "C1", "measured, noise-free"),
              ("crb", "^", "C2", f"bound ≤ 10% at σ = {SIGMA}"))
    any_fail = False
    for key, marker, colour, label in styles:
        ok = [(s["shininess"], s[f"cliff_{key}_px"]) for s in summary
              if s[f"cliff_{key}_px"] is not None]
        fails = [s["shininess"] for s in summary if s[f"cliff_{key}_px"] is None]
        if ok:
            a.plot(*zip(*ok, strict=True), marker=marker, color=colour, ls="-", label=label,
                   alpha=0.85)
        if fails:
            any_fail = True
            a.plot(fails, [dmax * 1.3] * len(fails), marker=marker, color=colour, ls="none",
                   mfc="none")
    if any_fail:
        a.text(1.1, dmax * 1.42, f"open markers: not recovered even at {dmax} px", fontsize=7)
    a.axhspan(1, dmin, color="0.9")
    a.text(1.1, dmin * 0.8, f"below the grid (< {dmin} px)", fontsize=7)
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_ylim(3, dmax * 1.7)
    a.set_xlabel("shininess n (Blinn-Phong exponent)")
    a.set_ylabel("smallest sphere diameter recovering n within 10% (pixels)")
    a.set_title("Resolution cliff (sphere, teapots.c light, unclamped)")
    a.legend(fontsize=7, loc="upper left")
    cmap = plt.get_cmap("plasma")
    nvals = sorted({r["shininess"] for r in rows})
    for k, n in enumerate(nvals):
        sel = sorted((r for r in rows if r["shininess"] == n), key=lambda r: r["diameter_px"])
        b.plot([r["diameter_px"] for r in sel],
               [max(r["noisy_median_error"], 1e-6) for r in sel], "o-",
               color=cmap(0.9 * k / max(len(nvals) - 1, 1)), label=f"n = {n:.3g}", ms=3)
    b.axhline(CLIFF_TOL, color="k", ls="--", lw=0.8, label="10%")
    b.set_xscale("log")
    b.set_yscale("log")
    b.set_xlabel("sphere diameter (pixels)")
    b.set_ylabel(f"median |n̂/n − 1| over seeds, σ = {SIGMA}")
    b.set_title("Shininess recovery error vs resolution")
    b.legend(fontsize=6, ncol=2)
    write_figure(fig, path, dpi=120)


def _display(img: np.ndarray) -> np.ndarray:
    rgb = srgb_encode(np.clip(np.asarray(img, float)[..., :3], 0.0, 1.0))
    return np.clip(rgb, 0.0, 1.0)


def _scenes_for(geometry: str, lighting: str, cfg: Config) -> dict[str, Scene]:
    spec = next(g for g in cfg.geometries if g.name == geometry)
    return {"unclamped": make_scene(spec, lighting, False),
            "clamped": make_scene(spec, lighting, True)}


def worst_cases(rows: list[dict], count: int = 4) -> list[tuple]:
    """The fits with the largest relative error of a fitted parameter (one per fit)."""
    best: dict[tuple, tuple[float, str]] = {}
    for r in rows:
        if not r["free"]:
            continue
        k = (r["material"], r["geometry"], r["scene"], r["variant"])
        e = float(relative_size(r["error"], r["truth"], floor=ZERO_FLOOR))
        if k not in best or e > best[k][0]:
            best[k] = (e, r["parameter"])
    ranked, seen = [], set()
    for k, (e, p) in sorted(best.items(), key=lambda kv: -kv[1][0]):
        name = get_entry(k[0]).name  # the two lists share rows (ruby = stenseth/ruby)
        if name not in seen:
            seen.add(name)
            ranked.append((*k, e, p))
        if len(ranked) == count:
            break
    return ranked


def worst_figure(rows: list[dict], cases: list[dict], cfg: Config, path: Path) -> list[tuple]:
    """Target, fit and |difference| of the worst cases."""
    plt = _plt()
    worst = worst_cases(rows)
    xs = {(c["material"], c["geometry"], c["scene"], c["variant"]): c["x"] for c in cases}
    fig, axes = plt.subplots(len(worst), 3, figsize=(11, 2.9 * len(worst)), squeeze=False)
    fig.subplots_adjust(left=0.06, right=0.95, bottom=0.05, top=0.95, wspace=0.35,
                        hspace=0.45)
    from phongfit._fit import to_material

    for i, (mat, geo, light, variant, err, param) in enumerate(worst):
        scenes = _scenes_for(geo, light, cfg)
        target = make_target(scenes, render_both(scenes, get_entry(mat).material()),
                             variant)
        fitted = np.asarray(render(target.scene, material=to_material(xs[(mat, geo, light,
                                                                           variant)])), float)
        mask = compute_gbuffer(target.scene).mask
        diff = np.where(mask, np.abs(fitted[..., :3] - target.image[..., :3]).max(axis=2),
                        np.nan)
        axes[i, 0].imshow(_display(target.image))
        axes[i, 0].set_title(f"target: {mat}, {geo}/{light}/{variant}", fontsize=8)
        axes[i, 1].imshow(_display(fitted))
        axes[i, 1].set_title(f"fit (worst: {param}, rel. error {err:.3g})", fontsize=8)
        im = axes[i, 2].imshow(diff, cmap="magma")
        axes[i, 2].set_title("|fit − target|, max over RGB", fontsize=8)
        fig.colorbar(im, ax=axes[i, 2], label="linear units")
        for ax in axes[i]:
            ax.set_xlabel("x (pixels)", fontsize=7)
            ax.set_ylabel("y (pixels)", fontsize=7)
            ax.tick_params(labelsize=6)
    write_figure(fig, path, dpi=120)
    return worst


def scenes_figure(cfg: Config, path: Path, key: str = "gold") -> None:
    """One material in every geometry × lighting × variant (what the fits see)."""
    plt = _plt()
    combos = [(g.name, light) for g in cfg.geometries for light in cfg.lightings]
    fig, axes = plt.subplots(len(combos), 3, figsize=(9, 2.4 * len(combos)), squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.06, top=0.9, wspace=0.3, hspace=0.6)
    for i, (geo, light) in enumerate(combos):
        scenes = _scenes_for(geo, light, cfg)
        images = render_both(scenes, get_entry(key).material())
        for j, variant in enumerate(VARIANTS):
            img = make_target(scenes, images, variant).image
            axes[i, j].imshow(_display(img))
            over = float(np.mean(img[..., :3].max(axis=2)[compute_gbuffer(
                scenes["unclamped"]).mask] > 1.0))
            axes[i, j].set_title(f"{geo}/{light}/{variant}"
                                 + (f" ({100 * over:.0f}% px > 1)" if variant == "unclamped"
                                    else ""), fontsize=7)
            axes[i, j].set_xlabel("x (pixels)", fontsize=6)
            axes[i, j].set_ylabel("y (pixels)", fontsize=6)
            axes[i, j].tick_params(labelsize=5)
    fig.suptitle(f"{key}: targets (displayed sRGB, clipped to [0, 1])", fontsize=9)
    write_figure(fig, path, dpi=120)


# --------------------------------------------------------------------------- summary

# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_output_options(parser, "a small smoke-test run")
    args = parser.parse_args(argv)
    cfg = quick_config() if args.quick else full_config()
    out = output_folder(args, "identifiability")
    out_label = "" if args.out is None else f" --out {args.out}"

    def log(msg: str) -> None:
        print(msg, flush=True)

    t0 = time.perf_counter()
    log(f"identifiability ({cfg.mode}): fits")
    rows, cases = run_table(cfg, log)
    t_table = time.perf_counter() - t0
    log("cliff")
    cliff_rows = run_cliff(cfg, log)
    summary = cliff_summary(cliff_rows, cfg.cliff_diameters)
    t_cliff = time.perf_counter() - t0 - t_table
    write_csv(out / "runs.csv", rows, RUN_COLUMNS)
    write_csv(out / "cliff.csv", cliff_rows_with_summary(cliff_rows, summary), CLIFF_COLUMNS)
    log("figures")
    materials = list(cfg.materials)
    for g in cfg.geometries:
        for light in cfg.lightings:
            heatmap(rows, g.name, light, materials, out / f"heatmap_{g.name}_{light}.png")
    cliff_figure(cliff_rows, summary, out / "cliff.png")
    worst = worst_figure(rows, cases, cfg, out / "worst_cases.png")
    scenes_figure(cfg, out / "scenes.png")
    defs = Definitions(command=COMMAND, corr_limit=CORR_LIMIT, gamma_tc=GAMMA_TC,
                       not_bound=NOT_BOUND, recovery_tol=RECOVERY_TOL, sigma=SIGMA,
                       variants=VARIANTS, weak_bound=WEAK_BOUND,
                       information_cliff=information_cliff)
    write_summary(defs, out / "summary.md", cfg, rows, cases, cliff_rows, summary, worst,
                  out_label)
    total = time.perf_counter() - t0
    write_text(
        out / "timing.txt",
        f"mode {cfg.mode}: table {t_table:.1f} s, cliff {t_cliff:.1f} s, "
        f"total {total:.1f} s (this machine; not deterministic)\n")
    log(f"done in {total:.1f} s -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

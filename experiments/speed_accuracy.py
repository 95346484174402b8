r"""Speed against accuracy of fitting, and the presets it recommends (issue 5, part 1).

Knobs, varied one at a time around a base setting (one-factor-at-a-time, OFAT), plus a
cross of the most important ones for the Pareto front:

* image resolution (32² … 1024²); the fraction of the covered pixels fitted, with the
  ``uniform`` and ``highlight`` strategies of :func:`phongfit._fit.sampling.sample_mask`;
  float32 against float64; the solver (:data:`phongfit._fit.SOLVERS`); the solver's
  tolerance (``fit(tol=)``);
* model error: the tube light's quadrature nodes (target rendered with
  :data:`TUBE_TARGET` nodes, the fit's scene with fewer) and the teapot's tessellation
  (target :data:`TESS_TARGET` cells per patch side, the fit's scene fewer);
* the noise level σ; Phong against Blinn-Phong (target and fit in the same model);
* ``sharp``: the sphere's gold with shininess :data:`SHARP` = 1000 (a highlight of a few
  pixels) at fractions 1, 0.1, 0.01, 0.003, uniform against highlight-aware sampling —
  where the strategy matters (with n = 51.2 the highlight is broad);
* the cross: resolution × (fraction, strategy) × dtype × solver (:data:`CROSS`).

Problems: ``sphere`` — W1 (``shared/benchmarks``: gold, 256², a directional and a point
light; start: W1's published start) where the presets are tuned; ``teapot`` — the default
scene's teapot and lights (a directional key, a spotlight and an 8-node tube light;
square image, 40° field of view), jade, start jade·(1 + 0.5u), u ~ U(−1, 1) from
``default_rng(0)`` (W1's recipe), where they are checked.  Base: 256², every covered
pixel, float32, varpro, the default tolerance, the exact model (teapot: 8 tube nodes and
tessellation 12 in target and fit), σ = 0.01, Blinn-Phong.  Free: ka, kd, ks, shininess.

Measured per setting (:func:`measure`), all from :func:`phongfit._fit.fit`:

* ``compile_s`` — ``FitResult.compile_s`` of the first fit, with the compiled-program
  caches emptied first (``jax.clear_caches`` and the fit's own; what a fresh process
  pays; settings that share every compiled program with an earlier one — the noise rows
  — reuse its figure);
* ``time_s`` — the median of ``repeats`` noise-free fits' ``FitResult.time_s`` (whole
  ``fit()`` after compilation), ``cpu_s`` their median process CPU time, ``sample_s``
  the median time of building the sampling mask again (0 without sampling; the
  highlight bases are cached per scene, as the fit caches a full view's shading terms):
  the preset tables use ``time_s + sample_s``, the Pareto fronts and :func:`recommend`
  ``cpu_s + sample_s`` (the same work spread 17–70 ms in wall time but 22–34 ms in CPU
  time between the settings of the run, whose load varied from 0.4 to 5);
  ``sample_uncached_s`` the mask of a new scene of the same shapes (compiled, not
  cached), ``sample_first_s`` the first mask (with the compilation of its bases);
* ``error`` — noise-free target (rendered in float64): the largest relative error
  :math:`\max_j |\hat x_j - x_j|/|x_j|` over the fitted (free and identifiable)
  parameters — the systematic error (solver, dtype, tolerance, model error);
* at noise σ (Gaussian, i.i.d. on RGB, ``seeds`` draws): ``error_noisy`` the median over
  draws of the same maximum; ``rmse_crb`` the pooled ratio
  :math:`\sqrt{\operatorname{mean}_{j,s} ((\hat x_{js} - x_j)/\mathrm{CRB}_j)^2}` over the
  ten parameters j and the draws s, with the Cramér–Rao bound
  (:func:`phongfit._fit.cramer_rao`) of the pixels the setting fits (≈ 1: the estimator is
  efficient on its data), ``rmse_crb_max`` the largest per-parameter
  :math:`\mathrm{RMSE}_j/\mathrm{CRB}_j` (with 10 draws ≈ 1.3 for an efficient
  estimator); ``rmse_crb_base`` and ``rmse_crb_base_max`` the same against the bound of
  the base view (the problem's full 256² image: the information lost by sampling, a
  lower resolution or a model error); ``n_error_noisy`` and ``n_rmse_crb_base`` the same
  two for the shininess alone (what highlight-aware sampling is for);
* ``complete`` — every one of ka, kd, ks (RGB) and shininess was fitted, in the
  noise-free fit and in every noisy one (else the setting lost a parameter and is not on
  the Pareto front).

Presets (:mod:`phongfit._fit.presets`): :func:`recommend` picks, on the sphere, the
fastest setting a preset can express (base resolution, exact model) within each
preset's target (:data:`TARGETS`: noise-free error; RMSE/CRB(base) pooled, and for the
shininess alone) — accurate: 1e-12, 1.25, 1.5; balanced: 1e-5, 1.25, 1.5; fast: 1e-4, 4,
4 — by CPU time, preferring the fewest changes from ``fit()``'s defaults among settings
within 1.6× of the fastest (:func:`recommend`), and
:func:`check_presets` measures the library's ``PRESETS`` through
:func:`~phongfit._fit.presets.apply_preset` on the sphere and on the teapot (also at
1024²), against each preset's ``promised_error``.

Usage::

    python experiments/speed_accuracy.py [--quick] [--presets-only | --report-only] [--resume]
                                         [--keep-presets] [--out DIR]

writes ``results.csv`` (one row per setting), ``presets.csv`` (the preset checks),
``pareto_sphere.png``, ``pareto_teapot.png``, ``presets.md`` and ``timing.txt`` (run
time and load) to DIR (default ``experiments/results/speed_accuracy``).
``--presets-only`` re-measures the presets and rewrites ``presets.md`` from the existing
``results.csv``, ``--report-only`` rewrites ``presets.md`` and the figures from the CSV
files; ``--resume`` continues an interrupted run from ``results.partial.csv``.
Slow settings (adam, jaxopt-lbfgs, 1024² float64) time at least 3 repeats and draw at
least 3 noise samples, then stop after ``budget_s`` (columns ``repeats``, ``seeds``).
Timings are from a shared 2-core CPU: medians, noisy to ±30 %; the ratios within one run
are the figures to trust (the ``load`` column is the 1-minute load average).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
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

bootstrap()

import jax  # noqa: E402
import numpy as np  # noqa: E402

import phongfit  # noqa: E402,F401
from experiments.reports.speed_accuracy import Definitions, write_markdown  # noqa: E402
from phongfit._fit import NAMES, SOLVERS, View, _aot, cramer_rao, fit, to_vector  # noqa: E402
from phongfit._fit.presets import PRESETS, apply_preset, get_preset  # noqa: E402
from phongfit._fit.sampling import clear_cache, sample_mask  # noqa: E402
from phongfit.benchmark.workloads import w1_scene, w1_start  # noqa: E402
from phongfit.material import get_material  # noqa: E402
from phongfit.metrics import relative_error  # noqa: E402
from phongfit.progress import Progress  # noqa: E402
from phongfit.render import render  # noqa: E402
from phongfit.scene import Material, Scene, material_from_dict, scene_from_dict  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COMMAND = "python experiments/speed_accuracy.py"

FREE = ("ka", "kd", "ks", "shininess")
REQUIRED = ("ka.r", "ka.g", "ka.b", "kd.r", "kd.g", "kd.b", "ks.r", "ks.g", "ks.b",
            "shininess")  # must be fitted for a setting to count (W1's ten)
SIGMA = 0.01  # the base noise level (linear units)
BASE_SIZE = 256
TUBE_BASE, TUBE_TARGET = 8, 64  # teapot tube light nodes: base (exact), the knob's target
TESS_BASE, TESS_TARGET = 12, 32  # teapot tessellation: base (exact), the knob's target
ERROR_FLOOR = 1e-17  # plotted errors below this (exact zeros) are drawn here
PROBLEMS = ("sphere", "teapot")
MIN_DRAWS = 3  # timed repeats and noisy draws always run at least this many (budget_s)
SHARP = 1000.0  # the "sharp" knob: the sphere's gold with this shininess (a narrow highlight)

TEAPOT_LIGHTS = [
    {"type": "directional", "direction": [-0.4, -0.6, -0.7], "diffuse": [0.8, 0.8, 0.8],
     "specular": [1, 1, 1]},
    {"type": "spot", "position": [3.0, 3.0, 2.0], "direction": [-3.0, -3.0, -2.0],
     "cutoff_deg": 30, "exponent": 4, "diffuse": [0.4, 0.4, 0.5],
     "specular": [0.5, 0.5, 0.5]},
    {"type": "tube", "start": [-2.0, 2.5, -2.0], "end": [2.0, 2.5, -2.0], "samples": 8,
     "diffuse": [0.3, 0.3, 0.3], "specular": [0.6, 0.6, 0.6]},
]
"""The lights of :func:`phongfit.scene.default_scene` (its tube: ``samples`` varies)."""

# recommendation targets: (noise-free error, RMSE / CRB of the full base image, pooled over
# the ten parameters and for the shininess alone)
TARGETS = {"accurate": (1e-12, 1.25, 1.5), "balanced": (1e-5, 1.25, 1.5),
           "fast": (1e-4, 4.0, 4.0)}
TIME_MARGIN = 1.6  # recommend: CPU times this close count as equal (the same work spread
# 22–34 ms CPU, 17–70 ms wall, between the settings of one run at load 2–5)


# --------------------------------------------------------------------------- settings


@dataclass(frozen=True)
class Setting:
    """One point of the study (the defaults are the base setting)."""

    problem: str
    size: int = BASE_SIZE
    fraction: float = 1.0
    strategy: str = "uniform"
    dtype: str = "float32"
    solver: str = "varpro"
    tol: float | None = None
    max_steps: int | None = None
    tube_fit: int = TUBE_BASE
    tube_target: int = TUBE_BASE
    tess_fit: int = TESS_BASE
    tess_target: int = TESS_BASE
    sigma: float = SIGMA
    model: str = "blinn-phong"
    shininess: float | None = None  # the truth's shininess (None: the material's)
    preset: str = ""  # measured through apply_preset(name) (fraction … max_steps ignored)

    def compile_key(self) -> tuple:
        """What decides the compiled programs (not the target, not σ)."""
        return (self.problem, self.size, self.fraction, self.dtype, self.solver, self.tol,
                self.max_steps, self.tube_fit, self.tess_fit, self.model)

    def exact(self) -> bool:
        return self.tube_fit == self.tube_target and self.tess_fit == self.tess_target

    def label(self) -> str:
        parts = [f"{self.size}²"]
        if self.preset:
            return f"preset {self.preset} {parts[0]}"
        if self.fraction < 1:
            parts.append(f"{self.fraction:g} {self.strategy[0]}")
        parts += [self.dtype.replace("float", "f"), self.solver]
        if self.tol is not None:
            parts.append(f"tol {self.tol:g}")
        if self.tube_fit != self.tube_target:
            parts.append(f"tube {self.tube_fit}/{self.tube_target}")
        if self.tess_fit != self.tess_target:
            parts.append(f"tess {self.tess_fit}/{self.tess_target}")
        if self.model != "blinn-phong":
            parts.append(self.model)
        if self.sigma != SIGMA:
            parts.append(f"σ {self.sigma:g}")
        if self.shininess is not None:
            parts.append(f"n {self.shininess:g}")
        return " ".join(parts)


@dataclass(frozen=True)
class Config:
    mode: str
    knobs: dict  # knob name → {problem: [values]}
    cross: dict  # {"size": [...], "sampling": [(fraction, strategy)], "dtype", "solver"}
    cross_problems: tuple[str, ...]
    preset_checks: tuple[tuple[str, int], ...]  # (problem, size)
    repeats: int
    seeds: int
    base_size: int = BASE_SIZE
    budget_s: float = 60.0  # noisy draws stop after this (timed repeats after half of it)


def full_config() -> Config:
    both = PROBLEMS
    fractions = [(f, s) for s in ("uniform", "highlight") for f in (0.003, 0.01, 0.03, 0.1, 0.3)]
    knobs = {
        "resolution": {p: [32, 64, 128, 512, 1024] for p in both},
        "fraction": {p: fractions for p in both},
        "dtype": {p: ["float64"] for p in both},
        "solver": {p: [s for s in SOLVERS if s not in ("varpro", "jaxopt-lm")] for p in both},
        "tolerance": {p: [1e-1, 1e-2, 1e-3, 1e-4] for p in both},
        "tube": {"teapot": [1, 2, 4, 8, 16, 32]},
        "tessellation": {"teapot": [4, 6, 8, 12, 16]},
        "noise": {p: [0.001, 0.003, 0.03, 0.1] for p in both},
        "model": {p: ["phong"] for p in both},
        "sharp": {"sphere": [(SHARP, f, st) for f, st in ((1.0, "uniform"), (0.1, "uniform"),
                                                            (0.1, "highlight"),
                                                            (0.01, "uniform"),
                                                            (0.01, "highlight"),
                                                            (0.003, "uniform"),
                                                            (0.003, "highlight"))]},
    }
    cross = {"size": [256, 1024], "sampling": [(1.0, "uniform"), (0.1, "highlight"),
                                                   (0.01, "highlight")],
             "dtype": ["float32", "float64"], "solver": ["varpro", "lm"]}
    return Config("full", knobs, cross, both,
                  (("sphere", 256), ("sphere", 1024), ("teapot", 256), ("teapot", 1024)),
                  repeats=5, seeds=10)


def quick_config() -> Config:
    knobs = {"fraction": {"sphere": [(0.1, "highlight")]}, "tube": {"teapot": [2]}}
    return Config("quick", knobs, {}, (), (("sphere", 64), ("teapot", 64)), repeats=3,
                  seeds=3, base_size=64)


def _with(base: Setting, knob: str, value) -> Setting:
    if knob == "resolution":
        return dataclasses.replace(base, size=int(value))
    if knob == "fraction":
        return dataclasses.replace(base, fraction=float(value[0]), strategy=value[1])
    if knob == "dtype":
        return dataclasses.replace(base, dtype=value)
    if knob == "solver":
        return dataclasses.replace(base, solver=value)
    if knob == "tolerance":
        return dataclasses.replace(base, tol=float(value))
    if knob == "tube":
        return dataclasses.replace(base, tube_fit=int(value), tube_target=TUBE_TARGET)
    if knob == "tessellation":
        return dataclasses.replace(base, tess_fit=int(value), tess_target=TESS_TARGET)
    if knob == "noise":
        return dataclasses.replace(base, sigma=float(value))
    if knob == "model":
        return dataclasses.replace(base, model=value)
    if knob == "sharp":
        shininess, fraction, strategy = value
        return dataclasses.replace(base, shininess=float(shininess), fraction=float(fraction),
                                   strategy=strategy)
    raise ValueError(f"unknown knob {knob!r}")


def settings_of(cfg: Config) -> list[tuple[Setting, tuple[str, ...]]]:
    """The unique settings with the knobs they belong to ("base", a knob, "cross")."""
    tags: dict[Setting, list[str]] = {}

    def add(s: Setting, tag: str) -> None:
        tags.setdefault(s, [])
        if tag not in tags[s]:
            tags[s].append(tag)

    for p in PROBLEMS:
        base = Setting(p, size=cfg.base_size)
        add(base, "base")
        for knob, per in cfg.knobs.items():
            for value in per.get(p, []):
                add(_with(base, knob, value), knob)
        if p in cfg.cross_problems:
            c = cfg.cross
            for size in c["size"]:
                for frac, strat in c["sampling"]:
                    for dt in c["dtype"]:
                        for solver in c["solver"]:
                            add(Setting(p, size=size, fraction=frac, strategy=strat, dtype=dt,
                                        solver=solver), "cross")
    return [(s, tuple(t)) for s, t in tags.items()]


# --------------------------------------------------------------------------- problems


def teapot_scene(size: int, tessellation: int = TESS_BASE, tube_samples: int = TUBE_BASE,
                 model: str = "blinn-phong") -> Scene:
    """The default scene's teapot and lights, square, 40° field of view, jade."""
    lights = json.loads(json.dumps(TEAPOT_LIGHTS))
    lights[2]["samples"] = int(tube_samples)
    return scene_from_dict({
        "image": {"width": size, "height": size},
        "camera": {"eye": [0.0, 1.6, 4.6], "target": [0.0, 0.1, 0.0], "fov_y_deg": 40},
        "geometry": {"type": "teapot", "size": 1.0, "tessellation": int(tessellation)},
        "global_ambient": [0.2, 0.2, 0.2], "lights": lights, "model": model,
        "material": {"name": "jade"}})


def perturbed_start(truth: Material, seed: int = 0) -> Material:
    """truth·(1 + 0.5u), u ~ U(−1, 1) on ka, kd, ks (RGB) and shininess (W1's recipe)."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.0, 1.0, 10)
    d = {"ambient": [*(np.asarray(truth.ambient[:3]) * (1 + 0.5 * u[0:3])), 1.0],
         "diffuse": [*(np.asarray(truth.diffuse[:3]) * (1 + 0.5 * u[3:6])), 1.0],
         "specular": [*(np.asarray(truth.specular[:3]) * (1 + 0.5 * u[6:9])), 1.0],
         "shininess": float(truth.shininess) * (1 + 0.5 * u[9])}
    return material_from_dict({k: (np.asarray(v, float).tolist() if k != "shininess" else v)
                               for k, v in d.items()})[0]


def effective(s: Setting) -> Setting:
    """The setting a preset stands for (its fraction, sampling, dtype, solver, tol and
    max_steps); other settings as they are."""
    if not s.preset:
        return s
    p = get_preset(s.preset)
    return dataclasses.replace(s, fraction=p.pixel_fraction, strategy=p.sampling,
                               dtype=p.dtype, solver=p.solver, tol=p.tol,
                               max_steps=p.max_steps)


def scenes_of(s: Setting) -> tuple[Scene, Scene, Material, Material]:
    """(target scene, fit scene, truth, start) of a setting."""
    if s.problem == "sphere":
        scene = w1_scene(s.size)
        if s.model != scene.model:
            scene = scene.replace(model=s.model)
        target, fitted, truth, start = scene, scene, scene.material, w1_start()
    elif s.problem == "teapot":
        target = teapot_scene(s.size, s.tess_target, s.tube_target, s.model)
        fitted = teapot_scene(s.size, s.tess_fit, s.tube_fit, s.model)
        truth = get_material("jade")
        start = perturbed_start(truth)
    else:
        raise ValueError(f"unknown problem {s.problem!r}")
    if s.shininess is not None:
        truth = dataclasses.replace(truth, shininess=np.asarray(s.shininess, float))
    return target, fitted, truth, start


def noisy(target: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """target + N(0, σ²) on RGB (alpha kept), seed ``seed``."""
    out = np.array(target, float)
    rng = np.random.default_rng(1000 + seed)
    out[..., :3] += sigma * rng.standard_normal(out[..., :3].shape)
    return out


# --------------------------------------------------------------------------- measurement


def fitted_names(result) -> tuple[str, ...]:
    """The parameters the fit estimated (free and identifiable)."""
    return tuple(result.correlation["names"])


def max_relative_error(x: np.ndarray, truth: np.ndarray, names: Iterable[str]) -> float:
    """max_j |x_j − t_j| / |t_j| (:func:`phongfit.metrics.relative_error`) over ``names``
    with t_j ≠ 0."""
    idx = [NAMES.index(n) for n in names if truth[NAMES.index(n)] != 0]
    if not idx:
        return float("nan")
    return float(np.max(relative_error(x[idx], truth[idx])))


def _median(values: Sequence[float]) -> float:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.median(vals)) if vals else float("nan")


class Measurer:
    """Runs settings; remembers base bounds and compile times across them."""

    def __init__(self, cfg: Config, fresh_compile: bool = True):
        self.cfg = cfg
        self.fresh_compile = fresh_compile
        self.compile_memo: dict[tuple, float] = {}
        self.base_crb: dict[str, dict[str, float]] = {}

    def base_bound(self, problem: str, shininess: float | None = None) -> dict[str, float]:
        """The Cramér–Rao bound at σ = 1 of the problem's base view (full image, exact
        model, float64; the truth's shininess overridden by ``shininess``)."""
        key = (problem, shininess)
        if key not in self.base_crb:
            target_scene, fit_scene, truth, _ = scenes_of(Setting(
                problem, size=self.cfg.base_size, shininess=shininess))
            view = View(np.asarray(render(target_scene, "float64", material=truth)), fit_scene)
            self.base_crb[key] = cramer_rao([view], truth, 1.0, free=FREE, dtype="float64")
        return self.base_crb[key]

    def views(self, s: Setting, target: np.ndarray, fit_scene: Scene
              ) -> tuple[list[View], dict, float]:
        """The views fitted and the fit kwargs: through apply_preset for a preset, else the
        setting's mask; plus the time the mask took."""
        t = time.perf_counter()
        if s.preset:
            views, kw = apply_preset(View(target, fit_scene), s.preset)
        else:
            mask = (sample_mask(fit_scene, s.fraction, s.strategy, seed=0)
                    if s.fraction < 1 else None)
            views = [View(target, fit_scene, mask=mask)]
            kw = {"solver": s.solver, "dtype": s.dtype, "tol": s.tol,
                  "max_steps": s.max_steps}
        return views, kw, time.perf_counter() - t

    def measure(self, s: Setting) -> dict:
        """One row of ``results.csv`` (see the module docstring)."""
        cfg = self.cfg
        eff = effective(s)
        target_scene, fit_scene, truth, start = scenes_of(s)
        clean = np.asarray(render(target_scene, "float64", material=truth), float)
        tvec = to_vector(truth)
        key = eff.compile_key()
        if self.fresh_compile and key not in self.compile_memo:
            # the first fit then compiles what a fresh process would (JAX also memoises
            # identical programs: jax.clear_caches)
            _aot._CACHE.clear()
            jax.clear_caches()
        views, kw, sample_first = self.views(s, clean, fit_scene)
        sample_times, sample_uncached = [0.0], 0.0
        if eff.fraction < 1:
            sample_times = [self.views(s, clean, fit_scene)[2] for _ in range(3)]
            clear_cache()  # as for a new scene of the same shapes: compiled, not cached
            sample_uncached = self.views(s, clean, fit_scene)[2]

        def run(vs, **extra):
            c = time.process_time()
            r = fit(vs, start=start, free=FREE, **kw, **extra)
            return r, time.process_time() - c

        first, _ = run(views)
        compile_s = self.compile_memo.get(key, first.compile_s)
        self.compile_memo.setdefault(key, first.compile_s)
        times, cpus = [], []
        result = first
        t_start = time.perf_counter()
        for i in range(cfg.repeats):  # at least MIN_DRAWS, then within the time budget
            if i >= MIN_DRAWS and time.perf_counter() - t_start > cfg.budget_s / 2:
                break
            result, cpu = run(views)
            times.append(result.time_s)
            cpus.append(cpu)
        names = fitted_names(result)
        complete = set(REQUIRED) <= set(names)

        # noisy draws on the same pixels
        mask = views[0].mask
        est, errs, ntimes = [], [], []
        t_start = time.perf_counter()
        for seed in range(cfg.seeds):
            if seed >= MIN_DRAWS and time.perf_counter() - t_start > cfg.budget_s:
                break
            r, _ = run([View(noisy(clean, s.sigma, seed), fit_scene, mask=mask)],
                       noise_sigma=s.sigma)
            complete &= set(REQUIRED) <= set(fitted_names(r))
            est.append(r.x)
            errs.append(max_relative_error(r.x, tvec, fitted_names(r)))
            ntimes.append(r.time_s)
        own = cramer_rao([View(clean, fit_scene, mask=mask)], truth, 1.0, free=FREE,
                         dtype=kw["dtype"])
        base = self.base_bound(s.problem, s.shininess)

        def ratios(bound: dict[str, float]) -> tuple[float, float]:
            """(pooled, max over the parameters) of the RMSE over the draws / the bound."""
            if not est:
                return float("nan"), float("nan")
            names = [n for n, b in bound.items() if n in REQUIRED and b > 0]
            idx = [NAMES.index(n) for n in names]
            z = (np.asarray(est)[:, idx] - tvec[idx]) / (s.sigma * np.array(
                [bound[n] for n in names]))
            return (float(np.sqrt(np.mean(z ** 2))),
                    float(np.max(np.sqrt(np.mean(z ** 2, axis=0)))))

        own_pooled, own_max = ratios(own)
        base_pooled, base_max = ratios(base)
        j = NAMES.index("shininess")
        n_err = [abs(x[j] - tvec[j]) / tvec[j] for x in est]
        n_ratio = float("nan")
        if est and base.get("shininess", 0) > 0:
            n_rmse = float(np.sqrt(np.mean([(x[j] - tvec[j]) ** 2 for x in est])))
            n_ratio = n_rmse / (s.sigma * base["shininess"])
        return {
            "problem": s.problem, "label": s.label(), "preset": s.preset,
            "size": s.size, "pixels": result.pixels,
            "fraction": eff.fraction, "strategy": eff.strategy,
            "dtype": kw["dtype"], "solver": kw["solver"],
            "tol": "" if kw["tol"] is None else kw["tol"],
            "max_steps": "" if kw["max_steps"] is None else kw["max_steps"],
            "tube_fit": s.tube_fit, "tube_target": s.tube_target,
            "tess_fit": s.tess_fit, "tess_target": s.tess_target,
            "model": s.model, "sigma": s.sigma, "exact": s.exact(),
            "shininess": float(truth.shininess),
            "compile_s": compile_s, "first_call_s": first.time_s + first.compile_s,
            "time_s": _median(times), "min_s": float(np.min(times)) if times else float("nan"),
            "cpu_s": _median(cpus), "sample_s": _median(sample_times),
            "sample_first_s": sample_first, "sample_uncached_s": sample_uncached,
            "time_noisy_s": _median(ntimes),
            "error": max_relative_error(result.x, tvec, names),
            "error_noisy": _median(errs), "rmse_crb": own_pooled, "rmse_crb_max": own_max,
            "rmse_crb_base": base_pooled, "rmse_crb_base_max": base_max,
            "n_error_noisy": _median(n_err), "n_rmse_crb_base": n_ratio,
            "complete": bool(complete), "repeats": len(times), "seeds": len(est),
            "converged": bool(result.converged), "iterations": result.iterations,
            "evaluations": result.evaluations, "fitted": " ".join(names),
            "load": os.getloadavg()[0],
        }


COLUMNS = ("problem", "knobs", "label", "preset", "size", "pixels", "fraction", "strategy",
           "dtype", "solver", "tol", "max_steps", "tube_fit", "tube_target", "tess_fit",
           "tess_target", "model", "sigma", "exact", "shininess", "compile_s", "first_call_s",
           "time_s", "min_s", "cpu_s", "sample_s", "sample_first_s", "sample_uncached_s",
           "time_noisy_s", "error",
           "error_noisy", "rmse_crb", "rmse_crb_max", "rmse_crb_base", "rmse_crb_base_max",
           "n_error_noisy", "n_rmse_crb_base", "complete", "repeats", "seeds", "converged",
           "iterations", "evaluations", "fitted", "load", "time_interleaved_s", "status")


def run_settings(meas: Measurer, settings: list[tuple[Setting, tuple[str, ...]]],
                 log: Callable[[str], None], quiet: bool = False,
                 partial: Path | None = None, done: Sequence[dict] = ()) -> list[dict]:
    """Measure every setting (rows of ``done`` — an earlier partial run — are reused);
    the rows so far are rewritten to ``partial`` after each one."""
    rows = []
    previous = {(r["problem"], r["label"]): r for r in done if _ok(r)}
    with Progress("speed/accuracy", total=len(settings), quiet=quiet) as p:
        for s, tags in settings:
            old = previous.get((s.problem, s.label()))
            try:
                if old is not None:
                    row = dict(old)
                    meas.compile_memo.setdefault(effective(s).compile_key(),
                                                 float(old["compile_s"]))
                else:
                    row = {**meas.measure(s), "status": "ok"}
            except Exception as e:  # a failed setting is a result too
                row = {"problem": s.problem, "label": s.label(), "status":
                       f"error: {type(e).__name__}: {' '.join(str(e).split())[:200]}"}
            row["knobs"] = "+".join(tags)
            rows.append(row)
            if old is None:
                log(_row_line(row))
            if partial is not None:
                write_csv(partial, rows, COLUMNS)
            p.advance(note=f"{s.problem} {s.label()}")
    return rows


def _row_line(r: dict) -> str:
    if r.get("status") != "ok":
        return f"  {r['problem']:6s} {r['label']:34s} {r.get('status')}"
    r = {k: (float(v) if k.startswith(("compile", "time", "error", "rmse")) else v)
         for k, v in r.items()}
    return (f"  {r['problem']:6s} {r['label']:34s} compile {r['compile_s']:5.1f} s  "
            f"time {1e3 * r['time_s']:8.1f} ms  err {r['error']:.1e}  "
            f"noisy {r['error_noisy']:.1e}  rmse/crb {r['rmse_crb']:.2f} "
            f"(max {r['rmse_crb_max']:.2f}; base {r['rmse_crb_base']:.2f}, max "
            f"{r['rmse_crb_base_max']:.2f}){'' if r['complete'] else '  INCOMPLETE'}")


# --------------------------------------------------------------------------- analysis


def _ok(r: dict) -> bool:
    return r.get("status") == "ok"


def total_time(r: dict) -> float:
    """What a fit of the setting costs after compilation: the fit and its mask."""
    return float(r["time_s"]) + float(r["sample_s"] or 0.0)


def pareto_front(points: Sequence[tuple[float, float]]) -> list[int]:
    """Indices of the non-dominated points (lower time and lower error are better),
    sorted by time."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def pareto_rows(rows: list[dict], problem: str, err_key: str) -> tuple[list[dict], list[int]]:
    """The σ = 0.01 settings of a problem that fitted every parameter, and their front."""
    sel = [r for r in rows if _ok(r) and r["problem"] == problem and not r.get("preset")
           and float(r["sigma"]) == SIGMA and _true(r["complete"]) and _own_truth(r)
           and math.isfinite(float(r[err_key]))]
    pts = [(cpu_time(r), max(float(r[err_key]), ERROR_FLOOR)) for r in sel]
    return sel, pareto_front(pts)


def _own_truth(r: dict) -> bool:
    """The problem's own material (not the "sharp" knob's shininess override)."""
    return "sharp" not in str(r.get("knobs", "")).split("+")


def _true(v) -> bool:
    return v is True or str(v).lower() == "true"


def recommend(rows: list[dict], problem: str = "sphere", base_size: int = BASE_SIZE
              ) -> dict[str, dict | None]:
    """Per preset, the simplest of the fastest expressible settings (base resolution,
    exact model, Blinn-Phong, σ = 0.01, complete) within its :data:`TARGETS` (noise-free
    error, RMSE/CRB(base) pooled, the same for the shininess): among those within
    :data:`TIME_MARGIN` of the fastest CPU time (:func:`cpu_time`; timings are noisy), the
    one with the fewest changes from the defaults (:func:`changes`), then the fastest."""
    pool = [r for r in rows if _ok(r) and r["problem"] == problem and not r.get("preset")
            and int(r["size"]) == base_size and _true(r["exact"])
            and r["model"] == "blinn-phong" and float(r["sigma"]) == SIGMA
            and _true(r["complete"]) and _own_truth(r)]
    out = {}
    for name, (err, pooled, shininess) in TARGETS.items():
        ok = [r for r in pool if float(r["error"]) <= err
              and float(r["rmse_crb_base"]) <= pooled
              and float(r["n_rmse_crb_base"]) <= shininess]
        if not ok:
            out[name] = None
            continue
        fastest = min(cpu_time(r) for r in ok)
        near = [r for r in ok if cpu_time(r) <= TIME_MARGIN * fastest]
        out[name] = min(near, key=lambda r: (changes(r), cpu_time(r)))
    return out


def cpu_time(r: dict) -> float:
    """The fit's median process CPU time plus its mask (the steadier figure under load)."""
    return float(r["cpu_s"]) + float(r["sample_s"] or 0.0)


def changes(r: dict) -> int:
    """How many of fraction, dtype, solver, tol and max_steps differ from fit()'s
    defaults."""
    return sum((float(r["fraction"]) < 1, r["dtype"] != "float32", r["solver"] != "varpro",
                str(r["tol"]) != "", str(r["max_steps"]) != ""))


# --------------------------------------------------------------------------- outputs


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


KNOB_STYLE = {"base": ("k", "*"), "resolution": ("tab:blue", "o"),
              "fraction": ("tab:orange", "s"), "dtype": ("tab:purple", "D"),
              "solver": ("tab:red", "^"), "tolerance": ("tab:brown", "v"),
              "tube": ("tab:cyan", "P"), "tessellation": ("tab:olive", "X"),
              "model": ("tab:pink", "h"), "cross": ("0.55", ".")}


def _style(r: dict) -> tuple[str, str, str]:
    tags = str(r.get("knobs", "")).split("+")
    for t in tags:
        if t in KNOB_STYLE and t != "cross":
            return (t, *KNOB_STYLE[t])
    return ("cross", *KNOB_STYLE["cross"])


def pareto_figure(rows: list[dict], problem: str, path: Path) -> None:
    """CPU time (fit + mask, after compilation: steadier than wall time on the shared
    machine) against the noise-free error (left) and the σ = 0.01 error (right), log
    axes; the front joined and labelled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 5.6))
    panels = (("error", "noise-free: max relative error (systematic)"),
              ("error_noisy", f"σ = {SIGMA}: median max relative error"))
    for ax, (key, title) in zip(axes, panels, strict=True):
        sel, front = pareto_rows(rows, problem, key)
        seen = set()
        for r in sel:
            knob, colour, marker = _style(r)
            ax.scatter(cpu_time(r) * 1e3, max(float(r[key]), ERROR_FLOOR), c=colour,
                       marker=marker, s=60 if knob == "base" else 28,
                       label=None if knob in seen else knob, alpha=0.85, zorder=3)
            seen.add(knob)
        fx = [cpu_time(sel[i]) * 1e3 for i in front]
        fy = [max(float(sel[i][key]), ERROR_FLOOR) for i in front]
        ax.step(fx, fy, where="post", c="crimson", lw=1.2, zorder=2, label="Pareto front")
        ax.scatter(fx, fy, facecolors="none", edgecolors="crimson", s=110, zorder=4)
        for i in front:
            ax.annotate(sel[i]["label"], (cpu_time(sel[i]) * 1e3,
                                          max(float(sel[i][key]), ERROR_FLOOR)),
                        fontsize=6.5, xytext=(4, 3), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("CPU time of the fit after compilation, incl. the mask (ms, median)")
        ax.set_ylabel("max relative parameter error")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"{problem}: speed against accuracy (every setting that fitted all ten "
                 "parameters; σ-knob and n-override rows omitted)", fontsize=11)
    fig.tight_layout()
    write_figure(fig, path)


def _ms(v) -> str:
    v = float(v)
    return f"{v * 1e3:.0f} ms" if v >= 0.1 else f"{v * 1e3:.1f} ms"


REPORT = Definitions(command=COMMAND, problems=PROBLEMS, sigma=SIGMA, targets=TARGETS,
                     time_margin=TIME_MARGIN, ms=_ms, ok=_ok, true=_true, cpu_time=cpu_time,
                     pareto_rows=pareto_rows, recommend=recommend, total_time=total_time)
"""What presets.md quotes and uses of this script (experiments/reports/speed_accuracy.py)."""


# --------------------------------------------------------------------------- main


def interleaved_times(problem: str, size: int, names: Sequence[str], repeats: int
                      ) -> dict[str, float]:
    """Median wall time of ``apply_preset`` + ``fit`` per preset, the presets timed in
    turn (round-robin, after a warm-up call each), so that they share the machine's load:
    their ratios are the steadiest timing figures of the study."""
    target_scene, fit_scene, truth, start = scenes_of(Setting(problem, size=size))
    clean = np.asarray(render(target_scene, "float64", material=truth), float)

    def once(name: str) -> float:
        t = time.perf_counter()
        views, kw = apply_preset(View(clean, fit_scene), name)
        r = fit(views, start=start, free=FREE, **kw)
        return time.perf_counter() - t - r.compile_s

    for name in names:
        once(name)
    times: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(repeats):
        for name in names:
            times[name].append(once(name))
    return {n: _median(v) for n, v in times.items()}


def check_presets(meas: Measurer, cfg: Config, log: Callable[[str], None],
                  quiet: bool = False) -> list[dict]:
    """Every preset on every (problem, size) of ``cfg.preset_checks``: a :func:`measure`
    row each, plus ``time_interleaved_s`` (:func:`interleaved_times`)."""
    settings = [(Setting(p, size=size, preset=name), ("preset",))
                for p, size in cfg.preset_checks for name in PRESETS]
    rows = run_settings(meas, settings, log, quiet)
    for p, size in cfg.preset_checks:
        reps = max(MIN_DRAWS, cfg.repeats * 3 if size <= BASE_SIZE else cfg.repeats)
        inter = interleaved_times(p, size, list(PRESETS), reps)
        for r in rows:
            if r["problem"] == p and r.get("size") == size and _ok(r):
                r["time_interleaved_s"] = inter[r["preset"]]
        log(f"  interleaved {p} {size}²: " + ", ".join(f"{n} {_ms(t)}"
                                                     for n, t in inter.items()))
    return rows


def _timing_text(out: Path) -> str:
    """The run times recorded in ``timing.txt`` (the settings) and ``timing_presets.txt``
    (a later presets-only run), for the report."""
    parts = [(out / n).read_text().strip() for n in ("timing.txt", "timing_presets.txt")
             if (out / n).is_file()]
    return "; ".join(parts) or "run time not recorded"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_output_options(parser, "a small run (~2-3 minutes)")
    parser.add_argument("--presets-only", action="store_true",
                        help="re-measure the presets; reuse results.csv")
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite presets.md and the figures from the CSV files")
    parser.add_argument("--keep-presets", action="store_true",
                        help="do not re-measure the presets (reuse presets.csv)")
    parser.add_argument("--resume", action="store_true",
                        help="reuse the rows of an interrupted run (results.partial.csv)")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    args = parser.parse_args(argv)
    cfg = quick_config() if args.quick else full_config()
    out = output_folder(args, "speed_accuracy")
    out_label = "" if args.out is None else f" --out {args.out}"

    def log(msg: str) -> None:
        print(msg, flush=True)

    t0 = time.perf_counter()
    load0 = os.getloadavg()[0]
    meas = Measurer(cfg)
    done: list[dict] = []
    if args.report_only:
        rows, checks = read_csv(out / "results.csv"), read_csv(out / "presets.csv")
        for p in PROBLEMS:
            pareto_figure(rows, p, out / f"pareto_{p}.png")
        write_markdown(REPORT, out / "presets.md", cfg, rows, checks, _timing_text(out), out_label)
        return 0
    if args.presets_only:
        rows = read_csv(out / "results.csv")
    else:
        settings = settings_of(cfg)
        log(f"speed/accuracy ({cfg.mode}): {len(settings)} settings")
        partial = out / "results.partial.csv"
        done = read_csv(partial) if args.resume and partial.is_file() else []
        rows = run_settings(meas, settings, log, args.quiet, partial, done)
        write_csv(out / "results.csv", rows, COLUMNS)
        partial.unlink()
    t_rows = time.perf_counter() - t0
    if args.keep_presets:
        checks = read_csv(out / "presets.csv")
    else:
        log("presets")
        checks = check_presets(meas, cfg, log, args.quiet)
        write_csv(out / "presets.csv", checks, COLUMNS)
    for p in PROBLEMS:
        pareto_figure(rows, p, out / f"pareto_{p}.png")
    total = time.perf_counter() - t0
    part = "presets only" if args.presets_only else f"settings {t_rows / 60:.1f} min"
    if not args.presets_only and done:
        part += f"; {len(done)} settings reused from the interrupted run (results.partial.csv)"
    runtime = (f"run time {total / 60:.1f} min ({part}, load {load0:.1f} → "
               f"{os.getloadavg()[0]:.1f})")
    write_text(out / ("timing.txt" if not args.presets_only else "timing_presets.txt"),
               f"mode {cfg.mode}: {runtime} (this machine; not deterministic)\n")
    write_markdown(REPORT, out / "presets.md", cfg, rows, checks, _timing_text(out), out_label)
    log(f"done in {total:.1f} s -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

r"""The benchmark suite: W1, W2 and W3, their baselines, the goals and one table.

What is measured (wall time, ``time.perf_counter``; medians of ``repeats`` calls after
one warm-up call; every JAX call ends in ``block_until_ready``):

* **visibility** — the G-buffer (ray casting / rasterisation), computed uncached;
* **compile** — the first call of the jit-compiled forward, forward + gradient and
  Jacobian programs, and ``FitResult.compile_s`` of the first fit (all in seconds);
* **forward** — shading every covered pixel for W1's ten parameters θ = (ka, kd, ks, n);
* **forward + gradient** — ``jax.value_and_grad`` of ½‖r‖², r = m(θ) − y over the covered
  pixels' RGB (reverse mode through the whole shading);
* **Jacobian** — ``jax.jacfwd`` of r, a (3n × 10) matrix;
* **whole fit** — ``phongfit.fit`` (variable projection) after compilation, from W1's
  start, including building the problem and the uncertainty analysis;
* **evaluations** — the fit's residual/model evaluations; **largest relative error** —
  max |θ̂ − θ|/|θ| over the ten parameters (absolute where θ = 0);
* **peak memory** — the rise of the process's peak resident set size over a row's
  section: on Linux the peak (VmHWM) is reset before each section through
  ``/proc/self/clear_refs`` and read from ``/proc/self/status``; elsewhere the rise of
  ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (a lifetime peak, so it reads 0 once an
  earlier section went higher).  With a GPU, jax's ``memory_stats()["peak_bytes_in_use"]``
  is recorded too.  (``tracemalloc`` is not used: it sees neither XLA's buffers nor the
  un-hooked allocations, and it slows every Python allocation during the timings.)

Baselines in the same run (:mod:`.baseline`): the NumPy float64 reference forward, SciPy
``least_squares`` LM with the analytic Jacobian (straightforward and with precomputed light
terms), and PyTorch L-BFGS when ``torch`` is importable.  Dr.Jit's figures are quoted from
``shared/benchmarks/README.md`` (it is not run here) and labelled so.

Scaling (:func:`scaling_sweeps`): forward time against covered pixels (W1's sphere,
64²…1024²), point lights (W2's teapot G-buffer, 1…16) and batch size (vmapped renders of
different materials on W3's 64² sphere, 1…256); each curve's exponent k of t ≈ c·xᵏ is the
least-squares slope in log–log (:func:`fitted_exponent`), over all points and over the
largest three (the asymptotic regime, where fixed per-call overhead no longer dominates).
The goals use the medians' exponent; the minima's is reported beside it, since on a loaded
machine long calls are pre-empted more often than short ones, which biases the medians'
slope upwards.

Nothing here asserts a time: the goals are reported as met / not met with their ratios.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from . import baseline as B
from .workloads import (
    W1_START_VECTOR,
    WORKLOADS,
    material_from_vector,
    max_relative_error,
    relative_errors,
    w1_scene_dict,
    w1_start,
    w2_scene_dict,
    w3_scene_dicts,
    without_material,
)

#: Figures quoted from ``shared/benchmarks/README.md`` (not measured here).
QUOTED = {
    "drjit": {"implementation": "Dr.Jit 1.5 LLVM + SciPy L-BFGS-B", "dtype": "float32",
              "forward_s": 0.38e-3, "value_and_grad_s": 3.0e-3, "fit_s": 0.42,
              "max_rel_error": 9e-7},
    "torch": {"implementation": "PyTorch 2.13 CPU + torch.optim.LBFGS", "dtype": "float32",
              "forward_s": 6.9e-3, "value_and_grad_s": 7.8e-3, "fit_s": 0.31,
              "max_rel_error": 2.7e-7},
    "scipy": {"implementation": "NumPy + SciPy least_squares LM (analytic Jacobian)",
              "dtype": "float64", "forward_s": 22.6e-3, "jacobian_s": 53e-3, "fit_s": 0.61,
              "max_rel_error": 1e-16},
}
QUOTED_SOURCE = "shared/benchmarks/README.md (quoted, not measured in this run)"

#: Tail exponent up to which a curve counts as linear (sub-linear is fine).
LINEAR_EXPONENT_LIMIT = 1.15


@dataclass(frozen=True)
class SuiteConfig:
    """What to run and how often.  :func:`quick_config` is the ``--quick`` preset."""

    workloads: tuple[str, ...] = WORKLOADS
    dtype: str = "float32"
    repeats: int = 50          # timed calls of forward / gradient / Jacobian
    fit_repeats: int = 7       # timed whole fits (W3: timed passes over the table)
    baseline_repeats: int = 5  # timed calls / fits of the NumPy, SciPy, PyTorch baselines
    visibility_repeats: int = 3
    quick: bool = False
    scaling: bool = True
    w1_size: int = 256
    w2_size: int = 512
    w3_size: int = 64
    w3_limit: int | None = None
    scaling_pixels: tuple[int, ...] = (64, 128, 256, 512, 1024)
    scaling_lights: tuple[int, ...] = (1, 2, 4, 8, 16)
    scaling_batch: tuple[int, ...] = (1, 4, 16, 64, 256)
    scaling_repeats: int = 20
    torch: bool = True         # run the PyTorch baseline when torch is importable
    scipy: bool = True
    w2_fit: bool = True        # False: W2 without its fit (saves a compilation, for tests)
    w2_vertex: bool = True     # also W2 with "shading": "vertex" (Gouraud), same run
    w3_batched: bool = True    # False: W3 without fit_batch (saves a compilation, for tests)


def quick_config(**overrides: Any) -> SuiteConfig:
    """The ``--quick`` preset: fewer repeats and a smaller scaling sweep (~1–2 min on 2
    cores, most of it XLA compiling)."""
    base = dict(repeats=10, fit_repeats=3, baseline_repeats=2, visibility_repeats=1,
                quick=True, scaling_pixels=(64, 128, 256), scaling_lights=(1, 4, 16),
                scaling_batch=(1, 8, 64), scaling_repeats=5)
    base.update(overrides)
    return SuiteConfig(**base)


def parse_workloads(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"W1,W3"`` → ``("W1", "W3")`` (case-insensitive, in W1–W3 order); ``InputError``
    naming the bad entry otherwise."""
    items = text.split(",") if isinstance(text, str) else list(text)
    names = [s.strip().upper() for s in items if s.strip()]
    bad = [s for s in names if s not in WORKLOADS]
    if bad or not names:
        what = ", ".join(repr(s) for s in bad) if bad else "nothing"
        raise InputError(f"--workloads: unknown workload {what} (expected a comma-separated "
                         f"subset of {','.join(WORKLOADS)})")
    return tuple(w for w in WORKLOADS if w in names)


# --------------------------------------------------------------------------- timing


def time_call(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median / min / max / mean wall time (s) of ``fn`` over ``repeats`` calls after
    ``warmup`` untimed calls; ``fn`` must block until its result is ready."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(max(1, int(repeats))):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median": statistics.median(times), "min": min(times), "max": max(times),
            "mean": statistics.fmean(times), "repeats": len(times)}


def _first_call(fn: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def fitted_exponent(x: Sequence[float], t: Sequence[float]) -> float:
    """k of t ≈ c·xᵏ: the least-squares slope of log t against log x (nan for < 2 points)."""
    x, t = np.asarray(x, float), np.asarray(t, float)
    ok = (x > 0) & (t > 0) & np.isfinite(x) & np.isfinite(t)
    if ok.sum() < 2 or np.ptp(np.log(x[ok])) == 0:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(t[ok]), 1)[0])


def tail_exponent(x: Sequence[float], t: Sequence[float], points: int = 3) -> float:
    """:func:`fitted_exponent` over the ``points`` largest x."""
    order = np.argsort(np.asarray(x, float))[-points:]
    return fitted_exponent(np.asarray(x, float)[order], np.asarray(t, float)[order])


# --------------------------------------------------------------------------- memory


def _read_status_kib(key: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return _read_status_kib("VmHWM") is not None
    except OSError:
        return False


def _ru_maxrss_kib() -> int | None:
    try:
        import resource
    except ImportError:
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak // 1024 if sys.platform == "darwin" else peak  # macOS reports bytes


def _device_peak_bytes() -> int | None:
    try:
        import jax

        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001 — backends without memory stats
        return None
    return None if not stats else int(stats.get("peak_bytes_in_use", 0)) or None


class PeakMemory:
    """``with PeakMemory() as m: ...`` then ``m.result()``: the rise of the process's peak
    RSS over the block (MiB), how it was measured, and the device's peak bytes if any."""

    def __enter__(self) -> PeakMemory:
        self.reset = _reset_peak_rss()
        self.start_kib = _read_status_kib("VmRSS") if self.reset else _ru_maxrss_kib()
        self.device_start = _device_peak_bytes()
        return self

    def __exit__(self, *exc: object) -> None:
        self.peak_kib = _read_status_kib("VmHWM") if self.reset else _ru_maxrss_kib()
        self.device_end = _device_peak_bytes()

    @property
    def method(self) -> str:
        if self.reset:
            return "peak RSS (VmHWM, reset per section via /proc/self/clear_refs) minus RSS " \
                   "at the section's start"
        return "rise of getrusage ru_maxrss (lifetime peak; 0 when an earlier section " \
               "went higher)"

    def result(self) -> dict[str, Any]:
        delta = None
        if self.start_kib is not None and self.peak_kib is not None:
            delta = max(0, self.peak_kib - self.start_kib) / 1024
        out: dict[str, Any] = {"peak_rss_delta_mib": delta,
                               "peak_rss_mib": None if self.peak_kib is None
                               else self.peak_kib / 1024, "method": self.method}
        if self.device_end is not None:
            out["device_peak_bytes"] = self.device_end
        return out


# --------------------------------------------------------------------------- machine


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def load_average() -> list[float] | None:
    """The 1, 5 and 15-minute load averages, or None where the OS has none."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except (OSError, AttributeError):
        return None


def machine_info() -> dict[str, Any]:
    """Platform, CPU model, cores, library versions and the JAX backend and devices."""
    import jax
    import numpy

    from .._version import __version__

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    versions = {"python": platform.python_version(), "numpy": numpy.__version__,
                "jax": jax.__version__, "phongfit": __version__}
    for name in ("jaxlib", "scipy", "torch"):
        try:
            versions[name] = __import__(name).__version__
        except ImportError:
            versions[name] = None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "usable_cpus": usable,
        "versions": versions,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "openblas_env": {k: os.environ[k] for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")
                         if k in os.environ},
    }


# --------------------------------------------------------------------------- rows


def _row(workload: str, implementation: str, dtype: str, **fields: Any) -> dict[str, Any]:
    row = {"workload": workload, "implementation": implementation, "dtype": dtype,
           "measured": True, "pixels": None, "visibility_s": None, "compile_s": None,
           "forward_s": None, "value_and_grad_s": None, "jacobian_s": None, "fit_s": None,
           "evaluations": None, "max_rel_error": None, "memory": None, "note": ""}
    row.update(fields)
    return row


def _quoted_row(workload: str, key: str) -> dict[str, Any]:
    q = dict(QUOTED[key])
    impl = q.pop("implementation")
    med = {k: ({"median": v} if k.endswith("_s") else v) for k, v in q.items() if k != "dtype"}
    return _row(workload, f"{impl} (quoted)", q["dtype"], measured=False, source=QUOTED_SOURCE,
                **med)


def _stats(values: Sequence[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values),
            "mean": statistics.fmean(values), "repeats": len(values)}


def time_visibility(scene, repeats: int) -> dict[str, Any]:
    """The G-buffer computed uncached: the first (cold) call and the median of
    ``repeats`` more.  Returns the stats and the G-buffer."""
    from ..render import compute_gbuffer

    def compute():
        return compute_gbuffer(scene, cache=False)  # the real work, not the cache

    t0 = time.perf_counter()
    gb = compute()
    cold = time.perf_counter() - t0
    times = [cold]
    for _ in range(max(0, repeats)):
        t0 = time.perf_counter()
        compute()
        times.append(time.perf_counter() - t0)
    out = _stats(times)
    out["cold"] = cold
    return {"stats": out, "gbuffer": gb}


def shading_timings(scene, dtype: str, repeats: int, gbuffer=None) -> dict[str, Any]:
    """Compile and median times of the forward, forward + gradient and Jacobian of W1's ten
    parameters on ``scene``'s G-buffer (see the module docstring).  The target y is the
    scene's own material; θ is W1's start."""
    import jax
    import jax.numpy as jnp

    from ..render import as_dtype, make_shader

    shader = make_shader(scene, dtype, gbuffer)
    dt = shader.dtype
    base = as_dtype(scene.material, dt)
    target = jax.block_until_ready(shader(base))[:3]
    start = jnp.asarray(W1_START_VECTOR, dt)
    n = shader.gbuffer.num_samples

    def forward(theta):
        return shader(material_from_vector(base, theta))

    def residuals(theta):
        return (forward(theta)[:3] - target).reshape(-1)

    def loss(theta):
        r = residuals(theta)
        return 0.5 * jnp.sum(r * r)

    fwd = jax.jit(forward)
    vg = jax.jit(jax.value_and_grad(loss))
    jac = jax.jit(jax.jacfwd(residuals))
    compile_s = {
        "forward": _first_call(lambda: jax.block_until_ready(fwd(start))),
        "value_and_grad": _first_call(lambda: jax.block_until_ready(vg(start))),
        "jacobian": _first_call(lambda: jax.block_until_ready(jac(start))),
    }
    shape = jac(start).shape
    if shape != (3 * n, 10):
        raise RuntimeError(f"unexpected Jacobian shape {shape}")
    return {
        "shader": shader, "pixels": n, "compile_s": compile_s,
        "forward_s": time_call(lambda: jax.block_until_ready(fwd(start)), repeats),
        "value_and_grad_s": time_call(lambda: jax.block_until_ready(vg(start)), repeats),
        "jacobian_s": time_call(lambda: jax.block_until_ready(jac(start)), repeats),
    }


def time_fit(target, scene, truth, *, dtype: str, repeats: int, start=None,
             solver: str = "varpro", **options: Any) -> dict[str, Any]:
    """``phongfit.fit`` on one view: the first call (compile) and the median wall time of
    ``repeats`` more (and their process CPU time), with evaluations, convergence and the
    largest relative error of the ten W1 parameters.  ``options`` go to ``fit``."""
    from .._fit import fit

    def once():
        return fit(target, scene, solver=solver, dtype=dtype, start=start, **options)

    t0 = time.perf_counter()
    first = once()
    first_wall = time.perf_counter() - t0
    times, cpu, reported = [], [], []
    result = first
    for _ in range(max(1, repeats)):
        c0, t0 = time.process_time(), time.perf_counter()
        result = once()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        reported.append(result.time_s)
    return {"compile_s": first.compile_s, "first_call_s": first_wall, "fit_s": _stats(times),
            "cpu_s": _stats(cpu), "fit_time_s_reported": _stats(reported),
            "evaluations": result.evaluations, "iterations": result.iterations,
            "converged": result.converged, "solver": result.solver,
            "max_rel_error": max_relative_error(result, truth)}


def _numpy_agreement(shader64, scene_dict: dict, scene) -> dict[str, float]:
    """max |NumPy reference − phongfit| of the f64 RGBA on the same G-buffer."""
    from ..render import as_dtype
    from .numpy_reference import reference_shade

    gb = shader64.gbuffer
    ours = np.asarray(shader64(as_dtype(scene.material, shader64.dtype))).T
    ref = reference_shade(gb.position, gb.normal, gb.view, scene_dict)
    diff = float(np.abs(ref - ours).max())
    return {"max_abs_diff": diff, "max_rel_diff": diff / float(np.abs(ref).max())}


# --------------------------------------------------------------------------- workloads


def run_w1(cfg: SuiteConfig, log: Callable[[str], None]) -> dict[str, Any]:
    """W1: phongfit (forward, gradient, Jacobian, fit) and the baselines."""
    from ..render import make_shader
    from ..scene import scene_from_dict
    from .workloads import w1_target

    d, source = w1_scene_dict(cfg.w1_size)
    scene = scene_from_dict(d)
    rows, extra = [], {"scene_source": source}
    log(f"W1: {cfg.w1_size}² sphere ({source}); compiling and timing the shading")
    with PeakMemory() as mem:
        vis = time_visibility(scene, cfg.visibility_repeats)
        sh = shading_timings(scene, cfg.dtype, cfg.repeats, vis["gbuffer"])
        log("W1: fit (first call compiles)")
        target = w1_target(scene)
        fr = time_fit(target, scene, scene.material, dtype=cfg.dtype, repeats=cfg.fit_repeats,
                      start=w1_start())
    rows.append(_row(
        "W1", f"phongfit ({fr['solver']})", cfg.dtype, pixels=sh["pixels"],
        visibility_s=vis["stats"], compile_s={**sh["compile_s"], "fit": fr["compile_s"]},
        forward_s=sh["forward_s"], value_and_grad_s=sh["value_and_grad_s"],
        jacobian_s=sh["jacobian_s"], fit_s=fr["fit_s"], evaluations=fr["evaluations"],
        max_rel_error=fr["max_rel_error"], memory=mem.result(), converged=fr["converged"],
        iterations=fr["iterations"], fit_first_call_s=fr["first_call_s"],
        fit_cpu_s=fr["cpu_s"], fit_time_s_reported=fr["fit_time_s_reported"]))
    gb = sh["shader"].gbuffer
    extra["numpy_agreement_f64"] = _numpy_agreement(make_shader(scene, "float64"), d, scene)

    log("W1: NumPy / SciPy baselines")
    with PeakMemory() as mem:
        problem = B.NumpyW1(gb.position, gb.normal, gb.view, d)
        np_fwd = time_call(problem.forward, cfg.baseline_repeats)
        np_jac = time_call(lambda: problem.jacobian(W1_START_VECTOR), cfg.baseline_repeats)
        np_both = time_call(lambda: (problem.residual(W1_START_VECTOR),
                                     problem.jacobian(W1_START_VECTOR)), cfg.baseline_repeats)
        lm = _repeat_fit(lambda: B.scipy_lm_fit(problem), cfg.baseline_repeats) \
            if cfg.scipy and B.scipy_available() else None
    if lm is None:
        rows.append(_row("W1", "NumPy reference_shade (forward only)", "float64",
                         pixels=sh["pixels"], forward_s=np_fwd, jacobian_s=np_jac,
                         memory=mem.result(), note="SciPy not importable: LM fit skipped"))
        rows.append(_quoted_row("W1", "scipy"))
    else:
        rows.append(_row("W1", "NumPy reference + SciPy LM (analytic Jacobian)", "float64",
                         pixels=sh["pixels"], forward_s=np_fwd, value_and_grad_s=np_both,
                         jacobian_s=np_jac, fit_s=lm["fit_s"], evaluations=lm["evaluations"],
                         max_rel_error=lm["max_rel_error"], memory=mem.result(),
                         converged=lm["converged"],
                         note="straightforward: full reference_shade per residual; "
                              "fwd + grad column = residual + Jacobian"))
        with PeakMemory() as mem:
            pre_fwd = time_call(lambda: B.model_rgb(problem.terms, W1_START_VECTOR),
                                cfg.baseline_repeats)
            pre_jac = time_call(lambda: problem.jacobian_pre(W1_START_VECTOR),
                                cfg.baseline_repeats)
            lm_pre = _repeat_fit(lambda: B.scipy_lm_fit(problem, precomputed=True),
                                 cfg.baseline_repeats)
        rows.append(_row("W1", "NumPy + SciPy LM, light terms precomputed", "float64",
                         pixels=sh["pixels"], forward_s=pre_fwd, jacobian_s=pre_jac,
                         fit_s=lm_pre["fit_s"], evaluations=lm_pre["evaluations"],
                         max_rel_error=lm_pre["max_rel_error"], memory=mem.result(),
                         converged=lm_pre["converged"],
                         note="A, D, W, b computed once, as phongfit's fitter does"))

    if cfg.torch and B.torch_available():
        log("W1: PyTorch L-BFGS baseline")
        with PeakMemory() as mem:
            tw = B.TorchW1(gb.position, gb.normal, gb.view, d, problem.target, cfg.dtype)
            th0 = tw.theta0()
            t_fwd = time_call(lambda: tw.forward(th0), cfg.baseline_repeats)
            t_vg = time_call(lambda: tw.value_and_grad(th0), cfg.baseline_repeats)
            tf = _repeat_fit(tw.fit, cfg.baseline_repeats)
        tf["max_rel_error"] = float(relative_errors(tf["x"], problem.truth).max())
        import torch

        rows.append(_row("W1", f"PyTorch {torch.__version__} + LBFGS (strong Wolfe)",
                         cfg.dtype, pixels=sh["pixels"], forward_s=t_fwd,
                         value_and_grad_s=t_vg, fit_s=tf["fit_s"],
                         evaluations=tf["evaluations"], max_rel_error=tf["max_rel_error"],
                         memory=mem.result(), note=f"eager, {torch.get_num_threads()} threads"))
    else:
        extra["torch"] = "not importable: PyTorch baseline skipped, quoted figures shown"
        rows.append(_quoted_row("W1", "torch"))
    rows.append(_quoted_row("W1", "drjit"))
    return {"rows": rows, "extra": extra}


def _repeat_fit(fn: Callable[[], dict[str, Any]], repeats: int) -> dict[str, Any]:
    """A baseline fit once untimed (warm-up) then ``repeats`` times; the last result with
    the wall-time stats as ``fit_s``."""
    fn()
    results = [fn() for _ in range(max(1, repeats))]
    out = dict(results[-1])
    out["fit_s"] = _stats([r["time_s"] for r in results])
    return out


def run_w2(cfg: SuiteConfig, log: Callable[[str], None]) -> dict[str, Any]:
    """W2: the teapot under every light type — visibility, shading, a fit, NumPy forward."""
    from ..render import make_shader
    from ..scene import scene_from_dict
    from .workloads import w1_target

    d = w2_scene_dict(cfg.w2_size)
    scene = scene_from_dict(d)
    log(f"W2: {cfg.w2_size}² teapot, 5 light types; visibility and shading")
    with PeakMemory() as mem:
        vis = time_visibility(scene, cfg.visibility_repeats)
        sh = shading_timings(scene, cfg.dtype, cfg.repeats, vis["gbuffer"])
        fr: dict[str, Any] = {"solver": "varpro", "compile_s": None, "fit_s": None,
                              "evaluations": None, "max_rel_error": None, "converged": None,
                              "iterations": None}
        if cfg.w2_fit:
            log("W2: fit (first call compiles)")
            target = w1_target(scene)
            fr = time_fit(target, without_material(scene), scene.material, dtype=cfg.dtype,
                          repeats=cfg.fit_repeats, start=w1_start())
    nodes = sum(getattr(light, "samples", 1) for light in scene.lights)
    note = f"{nodes} light nodes (tube = {nodes - 3} samples)"
    rows = [_row("W2", f"phongfit ({fr['solver']})", cfg.dtype, pixels=sh["pixels"],
                 visibility_s=vis["stats"], compile_s={**sh["compile_s"], "fit": fr["compile_s"]},
                 forward_s=sh["forward_s"], value_and_grad_s=sh["value_and_grad_s"],
                 jacobian_s=sh["jacobian_s"], fit_s=fr["fit_s"], evaluations=fr["evaluations"],
                 max_rel_error=fr["max_rel_error"], memory=mem.result(),
                 converged=fr["converged"], iterations=fr["iterations"], light_nodes=nodes,
                 note=note if cfg.w2_fit else note + "; fit skipped (w2_fit=False)")]
    if cfg.w2_vertex:
        rows.append(_w2_vertex_row(cfg, scene, vis, log))
    gb = sh["shader"].gbuffer
    extra = {"numpy_agreement_f64": _numpy_agreement(make_shader(scene, "float64"), d, scene),
             "light_nodes": nodes}
    log("W2: NumPy forward baseline")
    from .numpy_reference import reference_shade

    with PeakMemory() as mem:
        np_fwd = time_call(lambda: reference_shade(gb.position, gb.normal, gb.view, d),
                           cfg.baseline_repeats)
    rows.append(_row("W2", "NumPy reference_shade", "float64", pixels=sh["pixels"],
                     forward_s=np_fwd, memory=mem.result()))
    return {"rows": rows, "extra": extra}


def _w2_vertex_row(cfg: SuiteConfig, scene, vis: dict[str, Any],
                   log: Callable[[str], None]) -> dict[str, Any]:
    """W2 with ``"shading": "vertex"``: the lighting equation at the teapot's vertices,
    interpolated to the pixels (same G-buffer, so visibility is W2's)."""
    from .workloads import w1_target

    log("W2: vertex (Gouraud) shading")
    vscene = scene.replace(shading="vertex")
    with PeakMemory() as mem:
        sh = shading_timings(vscene, cfg.dtype, cfg.repeats, vis["gbuffer"])
        fr: dict[str, Any] = {"compile_s": None, "fit_s": None, "evaluations": None,
                              "max_rel_error": None, "converged": None, "iterations": None}
        if cfg.w2_fit:
            fr = time_fit(w1_target(vscene), without_material(vscene), vscene.material,
                          dtype=cfg.dtype, repeats=cfg.fit_repeats, start=w1_start())
    vertices = vis["gbuffer"].vertices.num_vertices
    return _row("W2", "phongfit vertex shading (varpro)", cfg.dtype, pixels=sh["pixels"],
                visibility_s=vis["stats"], compile_s={**sh["compile_s"], "fit": fr["compile_s"]},
                forward_s=sh["forward_s"], value_and_grad_s=sh["value_and_grad_s"],
                jacobian_s=sh["jacobian_s"], fit_s=fr["fit_s"], evaluations=fr["evaluations"],
                max_rel_error=fr["max_rel_error"], memory=mem.result(),
                converged=fr["converged"], iterations=fr["iterations"],
                note=f'"shading": "vertex": lit at {vertices} visible vertices, interpolated')


def _w3_error(results, truths) -> float:
    """The largest relative error over every fitted parameter of every successful fit."""
    errs = [max_relative_error(r, t, fitted_only=True)
            for r, t in zip(results, truths, strict=True) if hasattr(r, "x")]
    return max(errs) if errs else float("nan")


def run_w3(cfg: SuiteConfig, log: Callable[[str], None]) -> dict[str, Any]:
    """W3: every table material, sequential ``fit`` against batched ``fit_batch``."""
    from .. import _fit as F
    from .._fit import _aot
    from ..scene import scene_from_dict
    from .workloads import w1_target

    dicts = w3_scene_dicts(cfg.w3_size, cfg.w3_limit)
    scenes = [scene_from_dict(d) for d in dicts]
    truths = [s.material for s in scenes]
    views = [F.View(w1_target(s), without_material(s)) for s in scenes]
    count = len(views)
    log(f"W3: {count} materials on a {cfg.w3_size}² sphere; sequential fits (warm-up pass)")
    rows = []
    with PeakMemory() as mem:
        t0 = time.perf_counter()
        compile_before = _aot.COMPILE_SECONDS[0]
        warm = [F.fit(v, dtype=cfg.dtype) for v in views]
        warm_wall = time.perf_counter() - t0
        compile_s = _aot.COMPILE_SECONDS[0] - compile_before
        passes = []
        for _ in range(max(1, cfg.fit_repeats if not cfg.quick else 1)):
            t0 = time.perf_counter()
            results = [F.fit(v, dtype=cfg.dtype) for v in views]
            passes.append(time.perf_counter() - t0)
    seq = _stats(passes)
    evaluations = sum(r.evaluations for r in results)
    rows.append(_row("W3", "phongfit sequential [fit(v) for v in views]", cfg.dtype,
                     pixels=warm[0].pixels, compile_s={"fit": compile_s}, fit_s=seq,
                     evaluations=evaluations, max_rel_error=_w3_error(results, truths),
                     memory=mem.result(), fits=count, first_pass_s=warm_wall,
                     converged=all(r.converged for r in results),
                     note=f"{count} fits per pass; {1e3 * seq['median'] / count:.1f} ms/fit, "
                          f"{count / seq['median']:.1f} fits/s"))
    extra: dict[str, Any] = {"materials": count}
    try:
        from .._fit.batch import fit_batch
    except ImportError as e:
        fit_batch = None
        extra["batched"] = f"not available: phongfit._fit.batch could not be imported ({e})"
    if not cfg.w3_batched:
        fit_batch = None
        extra["batched"] = "skipped (w3_batched=False)"
    if fit_batch is not None:
        log("W3: batched fit_batch (warm-up call compiles)")
        with PeakMemory() as mem:
            t0 = time.perf_counter()
            compile_before = _aot.COMPILE_SECONDS[0]
            fit_batch(views, dtype=cfg.dtype)
            first = time.perf_counter() - t0
            bcompile = _aot.COMPILE_SECONDS[0] - compile_before
            times = []
            for _ in range(max(1, cfg.fit_repeats)):
                t0 = time.perf_counter()
                batched = fit_batch(views, dtype=cfg.dtype)
                times.append(time.perf_counter() - t0)
        bstats = _stats(times)
        failed = [r for r in batched if not hasattr(r, "x")]
        if failed:
            extra["batched_errors"] = [str(r) for r in failed]
        rows.append(_row("W3", "phongfit batched fit_batch(views)", cfg.dtype,
                         pixels=warm[0].pixels, compile_s={"fit": bcompile}, fit_s=bstats,
                         evaluations=sum(getattr(r, "evaluations", 0) for r in batched),
                         max_rel_error=_w3_error(batched, truths), memory=mem.result(),
                         fits=count, first_call_s=first,
                         converged=not failed and all(r.converged for r in batched),
                         note=f"{count / bstats['median']:.1f} fits/s; throughput "
                              f"{seq['median'] / bstats['median']:.1f}× sequential"))
        extra["throughput_ratio"] = seq["median"] / bstats["median"]
    else:
        rows.append(_row("W3", "phongfit batched fit_batch(views)", cfg.dtype, measured=False,
                         note=extra["batched"]))
    return {"rows": rows, "extra": extra}


# --------------------------------------------------------------------------- scaling


def _ring_lights(count: int) -> list[dict[str, Any]]:
    """``count`` point lights on a ring in front of the scene (all of them lighting it)."""
    lights = []
    for k in range(count):
        a = 2 * math.pi * (k + 0.5) / count
        lights.append({"type": "point", "position": [3 * math.cos(a), 2.5, 3 * math.sin(a) + 2],
                       "attenuation": [1, 0, 0.05], "diffuse": [0.6 / count] * 3,
                       "specular": [0.6 / count] * 3})
    return lights


def _forward_time(scene, dtype: str, repeats: int) -> tuple[int, dict[str, float]]:
    import jax

    from ..render import as_dtype, make_shader

    shader = make_shader(scene, dtype)
    mat = as_dtype(scene.material, shader.dtype)
    fn = jax.jit(lambda m: shader(m))
    return shader.gbuffer.num_samples, time_call(lambda: jax.block_until_ready(fn(mat)),
                                                 repeats)


def scaling_sweeps(cfg: SuiteConfig, log: Callable[[str], None]) -> dict[str, Any]:
    """Forward time against pixels, lights and batch size, with fitted exponents."""
    import jax
    import jax.numpy as jnp

    from ..material import material_table
    from ..render import as_dtype, make_shader
    from ..scene import scene_from_dict

    out: dict[str, Any] = {}
    log(f"scaling: pixels {cfg.scaling_pixels}")
    pts = []
    for size in cfg.scaling_pixels:
        n, t = _forward_time(scene_from_dict(w1_scene_dict(size)[0]), cfg.dtype,
                             cfg.scaling_repeats)
        pts.append({"size": size, "x": n, "forward_s": t["median"], "min_s": t["min"]})
    out["pixels"] = {"x_label": "covered pixels (W1 sphere)", "points": pts}

    light_size = cfg.w2_size
    log(f"scaling: point lights {cfg.scaling_lights} on the {light_size}² W2 teapot")
    pts = []
    for count in cfg.scaling_lights:
        d = w2_scene_dict(light_size)
        d["lights"] = _ring_lights(count)
        n, t = _forward_time(scene_from_dict(d), cfg.dtype, cfg.scaling_repeats)
        pts.append({"lights": count, "x": count, "pixels": n, "forward_s": t["median"],
                    "min_s": t["min"]})
    out["lights"] = {"x_label": f"point lights (W2 teapot {light_size}², Phong)",
                     "points": pts}

    log(f"scaling: batch {cfg.scaling_batch} of vmapped renders")
    scene = scene_from_dict(w1_scene_dict(cfg.w3_size)[0])
    shader = make_shader(scene, cfg.dtype)
    table = material_table()
    pts = []
    for size in cfg.scaling_batch:
        mats = [table[k % len(table)].material() for k in range(size)]
        mats = [as_dtype(m, shader.dtype) for m in mats]
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *mats)
        fn = jax.jit(jax.vmap(lambda m: shader(m)))
        t = time_call(lambda fn=fn, stacked=stacked: jax.block_until_ready(fn(stacked)),
                      cfg.scaling_repeats)
        pts.append({"batch": size, "x": size, "forward_s": t["median"], "min_s": t["min"],
                    "per_render_s": t["median"] / size})
    out["batch"] = {"x_label": f"batch size (vmapped renders, W3 {cfg.w3_size}² sphere)",
                    "points": pts}
    for curve in out.values():
        x = [p["x"] for p in curve["points"]]
        t = [p["forward_s"] for p in curve["points"]]
        tmin = [p["min_s"] for p in curve["points"]]
        curve["exponent"] = fitted_exponent(x, t)
        curve["tail_exponent"] = tail_exponent(x, t)
        curve["min_exponent"] = fitted_exponent(x, tmin)
        curve["min_tail_exponent"] = tail_exponent(x, tmin)
    b = out["batch"]["points"]
    if len(b) >= 2:
        out["batch"]["throughput_ratio_largest_vs_1"] = (b[0]["forward_s"] / b[0]["x"]) / (
            b[-1]["forward_s"] / b[-1]["x"])
    return out


def plot_scaling(scaling: dict[str, Any]) -> bytes:
    """Log–log plots of the three sweeps (PNG bytes), the fitted exponents in the legends."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    for ax, (key, title) in zip(axes, (("pixels", "pixels"), ("lights", "lights"),
                                        ("batch", "batch size")), strict=True):
        curve = scaling[key]
        x = np.array([p["x"] for p in curve["points"]], float)
        t = np.array([p["forward_s"] for p in curve["points"]], float)
        k, kt = curve["exponent"], curve["tail_exponent"]
        tmin = np.array([p["min_s"] for p in curve["points"]], float)
        ax.loglog(x, 1e3 * t, "o-", label=f"median: k = {k:.2f} (largest 3: {kt:.2f})")
        ax.loglog(x, 1e3 * tmin, "s-", alpha=0.6, markersize=4,
                  label=f"minimum: k = {curve['min_exponent']:.2f} "
                        f"(largest 3: {curve['min_tail_exponent']:.2f})")
        if len(x) >= 2 and np.isfinite(k):
            c = np.exp(np.mean(np.log(t) - k * np.log(x)))
            ax.loglog(x, 1e3 * c * x ** k, "--", color="grey", label=f"fit c·x^{k:.2f}")
            ax.loglog(x, 1e3 * t[-1] * x / x[-1], ":", color="black", alpha=0.5,
                      label="linear (k = 1)")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(curve["x_label"])
        ax.set_ylabel("forward time (ms)")
        ax.set_title(f"time against {title}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


# --------------------------------------------------------------------------- goals


def _median(row: dict[str, Any] | None, key: str) -> float | None:
    if row is None or row.get(key) is None:
        return None
    v = row[key]
    return v["median"] if isinstance(v, dict) else v


def _find(rows: list[dict[str, Any]], workload: str, prefix: str) -> dict[str, Any] | None:
    for r in rows:
        if r["workload"] == workload and r["implementation"].startswith(prefix):
            return r
    return None


def goals(rows: list[dict[str, Any]], scaling: dict[str, Any] | None,
          extras: dict[str, Any]) -> list[dict[str, Any]]:
    """Issue 5's goals with the ratio measured in this run (or against a quoted figure)."""
    out = []

    def add(goal: str, ratio: float | None, target: str, met: bool | None, basis: str,
            value: str = "") -> None:
        out.append({"goal": goal, "ratio": ratio, "target": target, "met": met,
                    "basis": basis, "value": value})

    ours = _find(rows, "W1", "phongfit")
    fit_s = _median(ours, "fit_s")
    if ours is not None:
        torch_row = _find(rows, "W1", "PyTorch")
        tt = _median(torch_row, "fit_s")
        if tt is not None and fit_s:
            r = tt / fit_s
            basis = "measured, same run" if torch_row["measured"] else "vs quoted 0.31 s"
            also = f"; vs quoted 0.31 s: {QUOTED['torch']['fit_s'] / fit_s:.1f}×" \
                if torch_row["measured"] else ""
            add("W1 whole fit ≥ 10× faster than PyTorch L-BFGS", r, "≥ 10×", r >= 10, basis,
                f"{_fmt_time(fit_s)} vs {_fmt_time(tt)}{also}")
        lm = _find(rows, "W1", "NumPy reference + SciPy") or _find(rows, "W1", "NumPy + SciPy")
        lt = _median(lm, "fit_s")
        if lt is not None and fit_s:
            r = lt / fit_s
            pre = _median(_find(rows, "W1", "NumPy + SciPy LM, light"), "fit_s")
            extra = f"; vs precomputed-terms LM {pre / fit_s:.1f}×" if pre else ""
            if lm["measured"]:
                extra += f"; vs quoted 0.61 s: {QUOTED['scipy']['fit_s'] / fit_s:.1f}×"
            basis = "measured, same run" if lm["measured"] else "vs quoted 0.61 s"
            add("W1 whole fit ≥ 20× faster than SciPy LM", r, "≥ 20×", r >= 20, basis,
                f"{_fmt_time(fit_s)} vs {_fmt_time(lt)}{extra}")
        fwd = _median(ours, "forward_s")
        if fwd:
            r = QUOTED["drjit"]["forward_s"] / fwd
            add("W1 forward no slower than Dr.Jit LLVM", r, "≥ 1× (0.38 ms)", r >= 1,
                "vs quoted 0.38 ms (Dr.Jit not run here)", _fmt_time(fwd))
        np_row = _find(rows, "W1", "NumPy")
        npf = _median(np_row, "forward_s")
        if npf and fwd:
            add("W1 forward vs NumPy f64 (information)", npf / fwd, "–", None,
                "measured, same run", f"{_fmt_time(fwd)} vs {_fmt_time(npf)}")
    w2 = _find(rows, "W2", "phongfit")
    if w2 is not None:
        v = _median(w2, "visibility_s")
        add("W2 visibility (G-buffer) under 1 s", 1.0 / v if v else None, "< 1 s",
            v is not None and v < 1.0, "measured (median, uncached)",
            f"{_fmt_time(v)} (cold {_fmt_time(w2['visibility_s']['cold'])})")
    if scaling is not None:
        for key, goal in (("lights", "W2 shading cost linear in lights"),
                          ("pixels", "forward cost linear in pixels")):
            k = scaling[key]["tail_exponent"]
            c = scaling[key]
            add(goal, None, f"exponent ≤ {LINEAR_EXPONENT_LIMIT}", bool(
                np.isfinite(k) and k <= LINEAR_EXPONENT_LIMIT),
                "exponent of the medians, largest 3 points",
                f"k = {k:.2f} (all points {c['exponent']:.2f}; of the minima: largest 3 "
                f"{c['min_tail_exponent']:.2f}, all {c['min_exponent']:.2f})")
    else:
        add("W2 shading cost linear in lights", None, f"exponent ≤ {LINEAR_EXPONENT_LIMIT}",
            None, "not measured (--no-scaling)")
    w3 = extras.get("W3")
    if w3 is not None:
        r = w3.get("throughput_ratio")
        seq = _median(_find(rows, "W3", "phongfit sequential"), "fit_s")
        bat = _median(_find(rows, "W3", "phongfit batched"), "fit_s")
        value = f"{w3['materials']} fits: {_fmt_time(seq)} sequential" + (
            f" vs {_fmt_time(bat)} batched" if bat is not None else "")
        add("W3 batched throughput ≥ 5× sequential", r, "≥ 5×",
            None if r is None else r >= 5,
            "measured, same run" if r is not None else w3.get("batched", "not available"),
            value)
    return out


# --------------------------------------------------------------------------- report


def _fmt_time(v: float | None) -> str:
    if v is None:
        return "–"
    if v < 1e-3:
        return f"{1e3 * v:.3f} ms"
    if v < 1.0:
        return f"{1e3 * v:.3g} ms"
    return f"{v:.3g} s"


def _fmt_compile(c: dict[str, float] | None) -> str:
    if not c:
        return "–"
    parts = [f"{c[k]:.2g}" if c.get(k) is not None else "–" for k in ("forward", "value_and_grad",
                                                         "jacobian", "fit")]
    return "/".join(parts) + " s"


def _fmt_mem(m: dict[str, Any] | None) -> str:
    if not m or m.get("peak_rss_delta_mib") is None:
        return "–"
    return f"{m['peak_rss_delta_mib']:.0f} MiB"


def _fmt_err(v: float | None) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.1e}"


TABLE_HEADER = ("workload", "implementation", "dtype", "pixels", "visibility",
                "compile fwd/grad/jac/fit", "forward", "fwd + grad", "Jacobian", "whole fit",
                "evaluations", "max rel. error", "peak RSS Δ")


def format_table(rows: list[dict[str, Any]]) -> str:
    """One markdown table of every row (medians)."""
    lines = ["| " + " | ".join(TABLE_HEADER) + " |",
             "|" + "|".join("---" for _ in TABLE_HEADER) + "|"]
    for r in rows:
        cells = [r["workload"], r["implementation"], r["dtype"],
                 "–" if r.get("pixels") is None else f"{r['pixels']:,}",
                 _fmt_time(_median(r, "visibility_s")), _fmt_compile(r.get("compile_s")),
                 _fmt_time(_median(r, "forward_s")), _fmt_time(_median(r, "value_and_grad_s")),
                 _fmt_time(_median(r, "jacobian_s")), _fmt_time(_median(r, "fit_s")),
                 "–" if r.get("evaluations") is None else str(r["evaluations"]),
                 _fmt_err(r.get("max_rel_error")), _fmt_mem(r.get("memory"))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_goals(gs: list[dict[str, Any]]) -> str:
    lines = ["| goal | measured | ratio | target | met | basis |", "|---|---|---|---|---|---|"]
    for g in gs:
        met = "–" if g["met"] is None else ("met" if g["met"] else "**not met**")
        ratio = "–" if g["ratio"] is None else f"{g['ratio']:.1f}×"
        lines.append(f"| {g['goal']} | {g['value']} | {ratio} | {g['target']} | {met} | "
                     f"{g['basis']} |")
    return "\n".join(lines)


def format_report(result: dict[str, Any]) -> str:
    """table.md: the table, the goals, the scaling exponents, notes and the machine."""
    m = result["machine"]
    cfg = result["config"]
    head = (f"# phongfit benchmark ({'quick' if cfg['quick'] else 'full'})\n\n"
            f"{m['cpu_model']}, {m['usable_cpus']} usable of {m['cpu_count']} CPUs, "
            f"JAX {m['versions']['jax']} ({m['jax_backend']}), {m['platform']}; "
            f"load average {result['load_average_start']} at start, "
            f"{result['load_average_end']} at end. Medians; repeats {cfg['repeats']} "
            f"(fits {cfg['fit_repeats']}, baselines {cfg['baseline_repeats']}). "
            f"Compile = first call (s). Peak RSS Δ: {result['memory_method']}.\n")
    loads = [x["load"][0] for x in result.get("load_average_samples", []) if x.get("load")]
    cpus = m.get("usable_cpus") or m.get("cpu_count") or 1
    if loads and max(loads) > cpus:
        head += (f"\n**The machine was loaded** (1-minute load up to {max(loads):.1f} on {cpus} "
                 "CPUs, from other work): every time is inflated, long calls more than short "
                 "ones, and PyTorch's OpenMP threads suffer most from oversubscription.\n")
    parts = [head, format_table(result["rows"]), "", "## Goals (issue 5)", "",
             format_goals(result["goals"])]
    sc = result.get("scaling")
    if sc:
        parts += ["", "## Scaling (forward, medians)", ""]
        for curve in sc.values():
            pts = ", ".join(f"{p['x']:,}: {_fmt_time(p['forward_s'])}" for p in curve["points"])
            parts.append(f"* {curve['x_label']}: exponent {curve['exponent']:.2f} "
                         f"(largest 3: {curve['tail_exponent']:.2f}; of the minima "
                         f"{curve['min_exponent']:.2f}, largest 3 "
                         f"{curve['min_tail_exponent']:.2f}) — {pts}")
        parts.append("\n![scaling](scaling.png)")
    notes = []
    for row in result["rows"]:
        if row.get("note"):
            notes.append(f"* {row['workload']} {row['implementation']}: {row['note']}")
    for w, ex in result["extras"].items():
        agree = ex.get("numpy_agreement_f64")
        if agree:
            notes.append(f"* {w}: NumPy reference vs phongfit, float64 RGBA on the same "
                         f"G-buffer: max |Δ| {agree['max_abs_diff']:.1e} "
                         f"(relative {agree['max_rel_diff']:.1e})")
        for key in ("torch", "batched_errors", "scene_source"):
            if key in ex:
                notes.append(f"* {w} {key}: {ex[key]}")
    if notes:
        parts += ["", "## Notes", ""] + notes
    return "\n".join(parts) + "\n"


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_results(result: dict[str, Any], out: Path, png: bytes | None) -> list[Path]:
    """results.json, table.md and scaling.png (each written atomically) in ``out``."""
    from ..io import atomic_write_bytes, atomic_write_text

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{out}: cannot create the output folder: {e.strerror}") from e
    result = public(result)
    written = [out / "results.json", out / "table.md"]
    atomic_write_text(written[0], json.dumps(result, indent=2) + "\n")
    atomic_write_text(written[1], format_report(result))
    if png is not None:
        atomic_write_bytes(out / "scaling.png", png)  # (InputError when it cannot)
        written.append(out / "scaling.png")
    return written


# --------------------------------------------------------------------------- the suite


RUNNERS = {"W1": run_w1, "W2": run_w2, "W3": run_w3}


def run_suite(cfg: SuiteConfig, log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the configured workloads (and scaling sweeps); return everything as one dict
    (``rows``, ``goals``, ``scaling``, ``machine``, load averages, ``config``) and the PNG
    of the sweeps under the key ``"_png"`` (not JSON; :func:`write_results` takes it)."""
    if cfg.dtype not in ("float32", "float64"):
        raise InputError(f"--dtype: expected float32 or float64, got {cfg.dtype!r}")
    parse_workloads(cfg.workloads)
    t_start = time.perf_counter()
    log = log or (lambda msg: None)

    def stamped(msg: str) -> None:
        log(f"[{time.perf_counter() - t_start:6.1f} s] {msg}")

    load_start = load_average()
    loads = [{"stage": "start", "load": load_start}]
    rows: list[dict[str, Any]] = []
    extras: dict[str, Any] = {}
    for w in cfg.workloads:
        out = RUNNERS[w](cfg, stamped)
        rows += out["rows"]
        extras[w] = out["extra"]
        loads.append({"stage": f"after {w}", "load": load_average()})
    scaling = None
    png = None
    if cfg.scaling:
        scaling = scaling_sweeps(cfg, stamped)
        png = plot_scaling(scaling)
        loads.append({"stage": "after scaling", "load": load_average()})
    with PeakMemory() as probe:
        pass
    result = {
        "suite": "phongfit benchmark (W1–W3, shared/benchmarks/README.md)",
        "config": dataclasses.asdict(cfg),
        "machine": machine_info(),
        "load_average_start": load_start,
        "load_average_end": load_average(),
        "load_average_samples": loads,
        "memory_method": probe.method,
        "wall_s": time.perf_counter() - t_start,
        "rows": rows,
        "extras": extras,
        "scaling": scaling,
    }
    result["goals"] = goals(rows, scaling, extras)
    result["_png"] = png
    stamped("done")
    return result


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The JSON-able part of :func:`run_suite`'s result."""
    return _jsonable({k: v for k, v in result.items() if not k.startswith("_")})


__all__ = ["SuiteConfig", "quick_config", "parse_workloads", "run_suite", "write_results",
           "format_table", "format_report", "fitted_exponent", "tail_exponent", "time_call",
           "time_fit", "shading_timings", "time_visibility", "PeakMemory", "machine_info",
           "goals", "public"]

"""W1 (the 256² gold sphere): phongfit's forward, gradient, Jacobian and fit against the
NumPy / SciPy LM baselines (straightforward and with precomputed light terms), PyTorch
L-BFGS when importable, and the quoted Dr.Jit figures."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..metrics import relative_error
from . import baseline as B
from .config import SuiteConfig
from .measurements import numpy_agreement, shading_timings, time_fit, time_visibility
from .memory import PeakMemory
from .rows import new_row, quoted_row
from .timing import time_call, time_stats
from .workloads import W1_START_VECTOR, w1_scene_dict, w1_start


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
    rows.append(new_row(
        "W1", f"phongfit ({fr['solver']})", cfg.dtype, pixels=sh["pixels"],
        visibility_s=vis["stats"], compile_s={**sh["compile_s"], "fit": fr["compile_s"]},
        forward_s=sh["forward_s"], value_and_grad_s=sh["value_and_grad_s"],
        jacobian_s=sh["jacobian_s"], fit_s=fr["fit_s"], evaluations=fr["evaluations"],
        max_rel_error=fr["max_rel_error"], memory=mem.result(), converged=fr["converged"],
        iterations=fr["iterations"], fit_first_call_s=fr["first_call_s"],
        fit_cpu_s=fr["cpu_s"], fit_time_s_reported=fr["fit_time_s_reported"]))
    gb = sh["shader"].gbuffer
    extra["numpy_agreement_f64"] = numpy_agreement(make_shader(scene, "float64"), d, scene)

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
        rows.append(new_row("W1", "NumPy reference_shade (forward only)", "float64",
                         pixels=sh["pixels"], forward_s=np_fwd, jacobian_s=np_jac,
                         memory=mem.result(), note="SciPy not importable: LM fit skipped"))
        rows.append(quoted_row("W1", "scipy"))
    else:
        rows.append(new_row("W1", "NumPy reference + SciPy LM (analytic Jacobian)", "float64",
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
        rows.append(new_row("W1", "NumPy + SciPy LM, light terms precomputed", "float64",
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
        tf["max_rel_error"] = float(relative_error(tf["x"], problem.truth).max())
        import torch

        rows.append(new_row("W1", f"PyTorch {torch.__version__} + LBFGS (strong Wolfe)",
                         cfg.dtype, pixels=sh["pixels"], forward_s=t_fwd,
                         value_and_grad_s=t_vg, fit_s=tf["fit_s"],
                         evaluations=tf["evaluations"], max_rel_error=tf["max_rel_error"],
                         memory=mem.result(), note=f"eager, {torch.get_num_threads()} threads"))
    else:
        extra["torch"] = "not importable: PyTorch baseline skipped, quoted figures shown"
        rows.append(quoted_row("W1", "torch"))
    rows.append(quoted_row("W1", "drjit"))
    return {"rows": rows, "extra": extra}


def _repeat_fit(fn: Callable[[], dict[str, Any]], repeats: int) -> dict[str, Any]:
    """A baseline fit once untimed (warm-up) then ``repeats`` times; the last result with
    the wall-time stats as ``fit_s``."""
    fn()
    results = [fn() for _ in range(max(1, repeats))]
    out = dict(results[-1])
    out["fit_s"] = time_stats([r["time_s"] for r in results])
    return out


__all__ = ["run_w1"]

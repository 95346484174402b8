"""W3 (every table material on a 64² sphere): sequential ``fit`` against batched
``fit_batch``, their throughput ratio and largest relative error."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from .config import SuiteConfig
from .memory import PeakMemory
from .rows import new_row
from .timing import time_stats
from .workloads import max_relative_error, w3_scene_dicts, without_material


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
    seq = time_stats(passes)
    evaluations = sum(r.evaluations for r in results)
    rows.append(new_row("W3", "phongfit sequential [fit(v) for v in views]", cfg.dtype,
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
        bstats = time_stats(times)
        failed = [r for r in batched if not hasattr(r, "x")]
        if failed:
            extra["batched_errors"] = [str(r) for r in failed]
        rows.append(new_row("W3", "phongfit batched fit_batch(views)", cfg.dtype,
                         pixels=warm[0].pixels, compile_s={"fit": bcompile}, fit_s=bstats,
                         evaluations=sum(getattr(r, "evaluations", 0) for r in batched),
                         max_rel_error=_w3_error(batched, truths), memory=mem.result(),
                         fits=count, first_call_s=first,
                         converged=not failed and all(r.converged for r in batched),
                         note=f"{count / bstats['median']:.1f} fits/s; throughput "
                              f"{seq['median'] / bstats['median']:.1f}× sequential"))
        extra["throughput_ratio"] = seq["median"] / bstats["median"]
    else:
        rows.append(new_row("W3", "phongfit batched fit_batch(views)", cfg.dtype, measured=False,
                         note=extra["batched"]))
    return {"rows": rows, "extra": extra}


__all__ = ["run_w3"]

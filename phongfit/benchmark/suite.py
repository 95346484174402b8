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
  section (:mod:`.memory` says how it is read).

Baselines in the same run (:mod:`.baseline`): the NumPy float64 reference forward, SciPy
``least_squares`` LM with the analytic Jacobian (straightforward and with precomputed light
terms), and PyTorch L-BFGS when ``torch`` is importable.  Dr.Jit's figures are quoted from
``shared/benchmarks/README.md`` (it is not run here) and labelled so.

Scaling (:mod:`.scaling`): forward time against covered pixels, point lights and batch
size, with the fitted exponent of each curve.

The modules: :mod:`.config` (what to run), :mod:`.timing` and :mod:`.memory` (the clocks),
:mod:`.measurements` (phongfit's timed calls), :mod:`.w1`, :mod:`.w2`, :mod:`.w3` (the
workloads), :mod:`.scaling`, :mod:`.goals`, :mod:`.rows` (the result records),
:mod:`.machine` and :mod:`.report` (the files written).  Nothing here asserts a time:
the goals are reported as met / not met with their ratios.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

from ..errors import InputError
from .config import SuiteConfig, parse_workloads
from .goals import goals
from .machine import load_average, machine_info
from .memory import PeakMemory
from .report import plot_scaling
from .scaling import scaling_sweeps
from .w1 import run_w1
from .w2 import run_w2
from .w3 import run_w3

RUNNERS = {"W1": run_w1, "W2": run_w2, "W3": run_w3}


def run_suite(cfg: SuiteConfig, log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the configured workloads (and scaling sweeps); return everything as one dict
    (``rows``, ``goals``, ``scaling``, ``machine``, load averages, ``config``) and the PNG
    of the sweeps under the key ``"_png"`` (not JSON; :func:`.report.write_results` takes it)."""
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


__all__ = ["RUNNERS", "run_suite"]

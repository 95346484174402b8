"""W1 benchmark of the solvers: ``python -m phongfit.benchmark.solvers [--dtype float32]
[--solvers varpro,lm] [--repeat 5] [--size 256]``.

Prints, per solver, the whole ``fit()`` time after compilation (median of ``--repeat``),
the compilation time of the first call, the largest relative error of the ten W1
parameters (ka, kd, ks RGB and shininess), iterations and evaluations
(``benchmarks/README.md``, W1: target rendered in float64 with gold, the published start).

The per-solver view of :mod:`phongfit.benchmark` (the whole suite is ``phongfit bench``):
the W1 scene, start and error live in :mod:`.workloads`, the fit timing in
:func:`.measurements.time_fit`.
"""

from __future__ import annotations

import argparse
import json

from .._x64 import scoped
from .workloads import w1_scene, w1_start, w1_target


@scoped
def run(solvers, dtype: str = "float32", repeat: int = 5, size: int = 256, polish=True):
    """One row per solver: median wall / min / CPU time (ms) of the whole fit after
    compilation, compile time, first-call time, max rel. error, iterations, evaluations."""
    from .measurements import time_fit

    scene = w1_scene(size)
    target = w1_target(scene)
    start = w1_start()
    rows = []
    for name in solvers:
        r = time_fit(target, scene, scene.material, dtype=dtype, repeats=repeat, start=start,
                     solver=name, polish=polish)
        rows.append({"solver": name, "dtype": dtype,
                     "time_ms": 1e3 * r["fit_s"]["median"], "min_ms": 1e3 * r["fit_s"]["min"],
                     "cpu_ms": 1e3 * r["cpu_s"]["median"], "compile_s": r["compile_s"],
                     "first_call_s": r["first_call_s"], "max_rel_error": r["max_rel_error"],
                     "iterations": r["iterations"], "evaluations": r["evaluations"],
                     "converged": r["converged"]})
    return rows


def main(argv=None) -> None:
    from .._fit.solvers import SOLVERS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--solvers", default=",".join(SOLVERS))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--no-polish", action="store_true",
                    help="generic solvers: report the raw result, without the final "
                         "bounded linear solve")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    rows = run(args.solvers.split(","), args.dtype, args.repeat, args.size,
               polish=not args.no_polish)
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"W1 {args.size}x{args.size} {args.dtype}: time after compile (median of "
          f"{args.repeat}; process CPU time), compile, max rel. error, iterations, "
          "evaluations")
    for r in rows:
        print(f"  {r['solver']:13s} {r['time_ms']:9.1f} ms  (min {r['min_ms']:8.1f}, "
              f"CPU {r['cpu_ms']:8.1f})  "
              f"compile {r['compile_s']:5.1f} s  err {r['max_rel_error']:.1e}  "
              f"it {r['iterations']:4d}  ev {r['evaluations']:5d}  "
              f"{'converged' if r['converged'] else 'NOT converged'}")


if __name__ == "__main__":
    main()

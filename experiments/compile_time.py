"""Compile time of a W1 fit, before and after (issue 11, "small compiled programs").

    python experiments/compile_time.py [--base REV] [--rounds 3] [--hot 9]

Extracts phongfit at ``REV`` (default be55d51) with ``git archive`` and, round by round
in one run (old and new interleaved), on W1 (256² gold sphere rendered to an EXR):

* ``phongfit fit w1.exr --no-cache --no-server`` with every XLA backend compilation timed
  (:data:`TIMED`: wall and process CPU seconds per program, as ``JAX_LOG_COMPILES``
  reports them), and the whole process's wall time (cold: nothing cached);
* the same command a second time with a fresh persistent cache folder shared by two
  processes: the second one is "warm";
* the in-process hot fit: ``phongfit.fit`` on W1 after a first (compiling) call, median
  wall time of ``--hot`` calls, in a process of its own.

Prints a Markdown table of medians over the rounds (docs/benchmarks.md, "Compile time of
a W1 fit").  Timings on a shared machine are noisy: compare the columns of one run.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__":  # as a script: the checkout's `experiments` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments._common import ROOT, extract_revision  # noqa: E402

PY = sys.executable

HOT = """
import statistics, time, numpy as np
from phongfit._fit.api import fit
from phongfit.benchmark.workloads import w1_scene, w1_target, w1_start
scene = w1_scene(256); target = w1_target(scene); start = w1_start()
fit(target, scene, start=start)
ts = []
for _ in range({hot}):
    t = time.perf_counter(); r = fit(target, scene, start=start); ts.append(time.perf_counter() - t)
print(statistics.median(ts), r.converged)
"""

#: ``python -c TIMED fit ...``: the CLI with every XLA backend compilation timed (wall and
#: process CPU seconds, one stderr line each); the CPU time is the steadier figure on a
#: shared machine
TIMED = """
import sys, time
import jax._src.compiler as C
orig = C.backend_compile_and_load
def timed(backend, module, *args, **kw):
    c, t = time.process_time(), time.perf_counter()
    try:
        return orig(backend, module, *args, **kw)
    finally:
        name = str(module.operation.attributes["sym_name"]).strip('"')
        print(f"COMPILED {name} {time.perf_counter() - t:.4f} {time.process_time() - c:.4f}",
              file=sys.stderr)
C.backend_compile_and_load = timed
from phongfit.cli import main
sys.argv[0] = "phongfit"
sys.exit(main())
"""
LOG = re.compile(r"COMPILED (\S+) ([0-9.]+) ([0-9.]+)")
BIG = ("jit_run", "jit_information_matrix", "jit_fn")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="be55d51")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--hot", type=int, default=9)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="compile-time-"))
    base = extract_revision(args.base, work)
    srcs = {"before": base, "after": ROOT}

    def env(src: Path, **extra) -> dict:
        e = {k: v for k, v in os.environ.items() if k not in ("PHONGFIT_CACHE_DIR", "XLA_FLAGS")}
        e.update(PYTHONPATH=str(src), XDG_RUNTIME_DIR=str(work / "run"), **extra)
        return e

    def run(cmd: list[str], e: dict) -> tuple[float, str]:
        t = time.perf_counter()
        r = subprocess.run(cmd, cwd=work, env=e, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr[-600:]}")
        return time.perf_counter() - t, r.stdout + r.stderr

    (work / "run").mkdir(mode=0o700)
    pf = [PY, "-m", "phongfit"]
    scene = work / "w1.json"
    run([PY, "-c", "import json; from phongfit.benchmark.workloads import w1_scene_dict; "
         f"json.dump(w1_scene_dict()[0], open({str(scene)!r}, 'w'))"], env(ROOT))
    run(pf + ["render", str(scene), "-o", "w1.exr", "--quiet", "--no-cache"], env(ROOT))
    fit = pf + ["fit", "w1.exr", "-o", "fit.json", "--quiet", "--no-server"]

    programs = {k: collections.defaultdict(list) for k in srcs}
    rows = {k: collections.defaultdict(list) for k in srcs}
    for rnd in range(args.rounds):
        for name, src in srcs.items():
            wall, out = run([PY, "-c", TIMED] + fit[3:] + ["--no-cache"], env(src))
            per = collections.defaultdict(lambda: [0.0, 0.0])
            count = 0
            for prog, sec, cpu in LOG.findall(out):
                key = prog if prog in BIG else "eager operations"
                per[key][0] += float(sec)
                per[key][1] += float(cpu)
                count += 1
            for prog in BIG + ("eager operations",):
                programs[name][prog].append(per[prog] if prog in per else [0.0, 0.0])
            rows[name]["programs compiled"].append(count)
            rows[name]["total compile, wall (s)"].append(sum(v[0] for v in per.values()))
            rows[name]["total compile, CPU (s)"].append(sum(v[1] for v in per.values()))
            rows[name]["whole process, cold (s)"].append(wall)
            cache = work / f"cache-{name}-{rnd}"
            run(fit, env(src, PHONGFIT_CACHE_DIR=str(cache)))
            rows[name]["whole process, warm (s)"].append(
                run(fit, env(src, PHONGFIT_CACHE_DIR=str(cache)))[0])
            _, hot = run([PY, "-c", HOT.format(hot=args.hot)], env(src, PHONGFIT_CACHE_DIR=""))
            median_s, converged = hot.split()[-2:]
            if converged != "True":
                raise SystemExit(f"{name}: the hot W1 fit did not converge")
            rows[name]["in-process hot W1 fit (ms)"].append(1e3 * float(median_s))
        print(f"round {rnd + 1}/{args.rounds} done", file=sys.stderr)

    def med(xs):
        return statistics.median(xs) if xs else 0.0

    print("| XLA program: backend compile, wall (CPU) s | before | after |\n|---|---|---|")
    for prog in BIG + ("eager operations",):
        b = [med([v[i] for v in programs["before"][prog]]) for i in (0, 1)]
        a = [med([v[i] for v in programs["after"][prog]]) for i in (0, 1)]
        print(f"| `{prog}` | {b[0]:.2f} ({b[1]:.2f}) | {a[0]:.2f} ({a[1]:.2f}) |")
    for key in rows["before"]:
        b, a = med(rows["before"][key]), med(rows["after"][key])
        fmt = ".0f" if key == "programs compiled" else ".2f" if "(s)" in key else ".1f"
        print(f"| {key} | {b:{fmt}} | {a:{fmt}} |")
    print(f"\n(medians of {args.rounds} rounds; {os.cpu_count()} CPUs; load average at the end "
          f"{os.getloadavg()[0]:.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Whole-process timings before and after issue 11 ("instant start"), interleaved.

    python experiments/instant_start.py [--base REV] [--rounds 5]

Extracts phongfit at ``REV`` (default 7bd53d6, the commit before the work) with
``git archive`` into a temporary folder and times, round by round in one run, on W1
(256² gold sphere rendered to an EXR): the old ``phongfit fit`` (it had no cache), the new
one cold (empty cache, no server), warm (cache, no server) and served (``phongfit server``
running), the whole-process NumPy + SciPy script (``phongfit.benchmark.scipy_script``),
``import jax``, ``import phongfit`` and ``phongfit --help`` old and new.  Prints medians
and ratios to the SciPy script as a Markdown table (the README's "Instant start").
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="7bd53d6")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="instant-start-"))
    base = extract_revision(args.base, work)

    def env(src: Path, cache: Path, run: Path) -> dict:
        run.mkdir(parents=True, exist_ok=True, mode=0o700)
        e = {k: v for k, v in os.environ.items() if k != "PHONGFIT_CACHE_DIR"}
        e.update(PYTHONPATH=str(src), XDG_CACHE_HOME=str(cache), XDG_RUNTIME_DIR=str(run))
        return e

    def run(cmd: list[str], e: dict) -> float:
        t = time.perf_counter()
        r = subprocess.run(cmd, cwd=work, env=e, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)}: exit {r.returncode}: {r.stderr[-400:]}")
        return time.perf_counter() - t

    pf = [PY, "-m", "phongfit"]
    scene = ROOT.parent / "shared" / "benchmarks" / "standard_sphere.json"
    from phongfit.benchmark.workloads import w1_scene_dict

    (work / "w1.json").write_text(json.dumps(w1_scene_dict()[0]) if not scene.is_file()
                                  else scene.read_text())
    none = work / "run-none"
    run(pf + ["render", "w1.json", "-o", "w1.exr", "--quiet", "--no-cache"],
        env(ROOT, work / "setup", none))
    fit = pf + ["fit", "w1.exr", "--quiet", "-o"]
    warm, served = env(ROOT, work / "warm", none), env(ROOT, work / "warm", work / "run-srv")
    run(fit + ["setup.json"], warm)
    run(pf + ["server", "start", "--quiet"], served)
    rows: dict[str, list[float]] = {}
    try:
        run(fit + ["setup.json"], served)
        for i in range(args.rounds):
            old = env(base, work / f"old-{i}", none)
            cmds = {
                "before: `phongfit fit W1.exr` (no cache existed)": (fit + ["b.json"], old),
                "after: cold (empty cache, no server)":
                    (fit + ["c.json"], env(ROOT, work / f"cold-{i}", none)),
                "after: warm (cache, no server)": (fit + ["w.json"], warm),
                "after: served (`phongfit server` running)": (fit + ["v.json"], served),
                "NumPy + SciPy script": ([PY, "-m", "phongfit.benchmark.scipy_script",
                                          "w1.exr", "-o", "s.json"], warm),
                "`import jax`": ([PY, "-c", "import jax"], warm),
                "before: `import phongfit`": ([PY, "-c", "import phongfit"], old),
                "after: `import phongfit`": ([PY, "-c", "import phongfit"], warm),
                "before: `phongfit --help`": (pf + ["--help"], old),
                "after: `phongfit --help`": (pf + ["--help"], warm),
            }
            for name, (cmd, e) in cmds.items():
                rows.setdefault(name, []).append(run(cmd, e))
            print(f"round {i + 1}/{args.rounds} done", file=sys.stderr, flush=True)
    finally:
        subprocess.run(pf + ["server", "stop", "--quiet"], cwd=work, env=served)
    med = {k: statistics.median(v) for k, v in rows.items()}
    ref = med["NumPy + SciPy script"]
    print(f"| whole process, W1 (median of {args.rounds} interleaved rounds) | wall | "
          "ratio to the SciPy script |\n|---|---|---|")
    for k, v in med.items():
        print(f"| {k} | {v:.2f} s | {v / ref:.2f}× |")
    from phongfit.benchmark.processes import _vector, scene_material
    from phongfit.metrics import relative_error

    truth = _vector(scene_material(work))
    for name, label in zip("bcwv", ("before", "cold", "warm", "served"), strict=True):
        d = json.loads((work / f"{name}.json").read_text())
        err = float(relative_error(_vector(d["material"]), truth).max())
        print(f"{label}: largest relative error of W1's ten parameters {err:.1e}, "
              f"converged {d['converged']}")
    print(f"SciPy script: {json.loads((work / 's.json').read_text())['max_rel_error']:.1e}")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

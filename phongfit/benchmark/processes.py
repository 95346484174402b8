"""Whole-process timings (``phongfit bench --processes``): what a user waits for.

One W1 fit as a whole command — start Python, import, read the EXR, G-buffer, fit, write
the JSON — in four set-ups, against the whole-process NumPy + SciPy script of the same
fit (:mod:`.scipy_script`), interleaved round by round in one run so that the machine's
load affects all alike; plus ``import jax`` and ``import phongfit`` alone:

* **cold** — ``phongfit fit W1.exr``, an empty compilation cache (a fresh
  ``XDG_CACHE_HOME`` each round, ``PHONGFIT_CACHE_DIR`` unset) and no server;
* **warm** — the same with the cache filled by an earlier (untimed) run, no server;
* **served** — the same command while ``phongfit server`` runs (started and given one
  untimed request first: its programs compiled);
* **scipy** — ``python -m phongfit.benchmark.scipy_script W1.exr``.

Reports the median wall time of each, its ratio to the SciPy script, and the largest
relative error of W1's ten parameters in every fit's JSON (the target is a float32 EXR).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..metrics import relative_error
from .workloads import w1_scene_dict

ROWS = ("cold", "warm", "served", "scipy", "import jax", "import phongfit")


def _phongfit_cmd() -> list[str]:
    return [sys.executable, "-m", "phongfit"]


def _vector(material: dict) -> np.ndarray:
    return np.array(material["ambient"][:3] + material["diffuse"][:3]
                    + material["specular"][:3] + [material["shininess"]], float)


def measure(rounds: int = 5, quiet: bool = False) -> dict:
    """Time the rows of :data:`ROWS` ``rounds`` times, interleaved; medians and ratios."""
    work = Path(tempfile.mkdtemp(prefix="phongfit-processes-"))
    src = str(Path(__file__).resolve().parents[2])
    base = {k: v for k, v in os.environ.items() if k != "PHONGFIT_CACHE_DIR"}
    base["PYTHONPATH"] = src + (os.pathsep + base["PYTHONPATH"] if base.get("PYTHONPATH")
                                else "")
    scene, _ = w1_scene_dict()
    (work / "w1.json").write_text(json.dumps(scene))

    def env(cache: Path, runtime: Path) -> dict:
        runtime.mkdir(parents=True, exist_ok=True, mode=0o700)
        return {**base, "XDG_CACHE_HOME": str(cache), "XDG_RUNTIME_DIR": str(runtime)}

    def run(cmd, e, check=True) -> float:
        t = time.perf_counter()
        r = subprocess.run(cmd, cwd=work, env=e, capture_output=True, text=True)
        dt = time.perf_counter() - t
        if check and r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} exited {r.returncode}: {r.stderr.strip()[-500:]}")
        return dt

    pf = _phongfit_cmd()
    nocache = env(work / "setup-cache", work / "run-none")
    run(pf + ["render", "w1.json", "-o", "w1.exr", "--quiet", "--no-cache"], nocache)
    fit = ["fit", "w1.exr", "--quiet", "-o"]
    warm_env = env(work / "warm-cache", work / "run-none")
    served_env = env(work / "warm-cache", work / "run-server")
    run(pf + fit + ["setup.json"], warm_env)  # fills the warm cache
    run(pf + ["server", "start", "--quiet"], served_env)
    try:
        run(pf + fit + ["setup.json"], served_env)  # the server compiles (from the cache)
        times: dict[str, list[float]] = {k: [] for k in ROWS}
        errors: dict[str, list[float]] = {k: [] for k in ("cold", "warm", "served", "scipy")}
        for i in range(rounds):
            cold_env = env(work / f"cold-cache-{i}", work / "run-none")
            cmds = {
                "cold": (pf + fit + [f"cold-{i}.json"], cold_env),
                "warm": (pf + fit + [f"warm-{i}.json"], warm_env),
                "served": (pf + fit + [f"served-{i}.json"], served_env),
                "scipy": ([sys.executable, "-m", "phongfit.benchmark.scipy_script", "w1.exr",
                           "-o", f"scipy-{i}.json"], warm_env),
                "import jax": ([sys.executable, "-c", "import jax"], warm_env),
                "import phongfit": ([sys.executable, "-c", "import phongfit"], warm_env),
            }
            for name in ROWS:
                cmd, e = cmds[name]
                times[name].append(run(cmd, e))
            truth = _vector(scene_material(work))
            for name in errors:
                d = json.loads((work / f"{name}-{i}.json").read_text())
                errors[name].append(float(d["max_rel_error"]) if name == "scipy" else
                                    float(relative_error(_vector(d["material"]), truth).max()))
            if not quiet:
                print(f"round {i + 1}/{rounds}: " + ", ".join(
                    f"{k} {v[-1]:.2f} s" for k, v in times.items()), file=sys.stderr)
    finally:
        run(pf + ["server", "stop", "--quiet"], served_env, check=False)
        shutil.rmtree(work, ignore_errors=True)
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"rounds": rounds, "median_s": med, "times_s": times,
            "ratio_to_scipy": {k: med[k] / med["scipy"] for k in ROWS},
            "max_rel_error": {k: max(v) for k, v in errors.items()}}


def scene_material(work: Path) -> dict:
    """W1's true material (the table's gold, as the render recorded it)."""
    from ..io import read_metadata

    return read_metadata(work / "w1.exr")["scene"]["material"]


def table(result: dict) -> str:
    """The result as a Markdown table."""
    lines = [f"Whole processes, W1 (256² gold sphere), median of {result['rounds']} "
             "interleaved rounds:", "",
             "| process | wall, median | ratio to the SciPy script | largest rel. error |",
             "|---|---|---|---|"]
    labels = {"cold": "`phongfit fit W1.exr` cold (empty cache, no server)",
              "warm": "`phongfit fit W1.exr` warm (cache, no server)",
              "served": "`phongfit fit W1.exr` served (`phongfit server` running)",
              "scipy": "NumPy + SciPy script (`python -m phongfit.benchmark.scipy_script`)",
              "import jax": "`python -c 'import jax'`",
              "import phongfit": "`python -c 'import phongfit'`"}
    for k in ROWS:
        err = result["max_rel_error"].get(k)
        lines.append(f"| {labels[k]} | {result['median_s'][k]:.2f} s | "
                     f"{result['ratio_to_scipy'][k]:.2f}× | "
                     + (f"{err:.1e} |" if err is not None else "– |"))
    return "\n".join(lines) + "\n"

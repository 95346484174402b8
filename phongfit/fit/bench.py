"""W1 benchmark of the solvers: ``python -m phongfit.fit.bench [--dtype float32]
[--solvers varpro,lm] [--repeat 5] [--size 256]``.

Prints, per solver, the whole ``fit()`` time after compilation (median of ``--repeat``),
the compilation time of the first call, the largest relative error of the ten W1
parameters (ka, kd, ks RGB and shininess), iterations and evaluations
(``benchmarks/README.md``, W1: target rendered in float64 with gold, the published start).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

W1_START = {
    "ambient": [0.281114, 0.153572, 0.040303, 1.0],
    "diffuse": [0.388243, 0.796472, 0.319961, 1.0],
    "specular": [0.695278, 0.683357, 0.382035, 1.0],
    "shininess": 73.475708,
}
W1_SCENE = {
    "image": {"width": 256, "height": 256, "background": [0, 0, 0, 0]},
    "camera": {"eye": [0, 0, 3], "target": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 45},
    "geometry": {"type": "sphere", "center": [0, 0, 0], "radius": 1},
    "model": "blinn-phong",
    "global_ambient": [0.2, 0.2, 0.2],
    "lights": [
        {"type": "directional", "direction": [-1, -1, -1], "ambient": [0, 0, 0],
         "diffuse": [0.8, 0.8, 0.8], "specular": [0.8, 0.8, 0.8]},
        {"type": "point", "position": [-2, 1, 2], "attenuation": [1, 0, 0.1],
         "ambient": [0, 0, 0], "diffuse": [0.6, 0.6, 0.6], "specular": [0.6, 0.6, 0.6]},
    ],
    "material": {"name": "gold"},
}
W1_PARAMS = ("ka.r", "ka.g", "ka.b", "kd.r", "kd.g", "kd.b", "ks.r", "ks.g", "ks.b",
             "shininess")


def w1_scene(size: int = 256):
    """W1's scene (``shared/benchmarks/standard_sphere.json`` when found, else the same
    scene inline), optionally at another image size."""
    from ..scene import load_scene, scene_from_dict

    for base in (Path(__file__).resolve().parents[3], Path.cwd().parent, Path.cwd()):
        path = base / "shared" / "benchmarks" / "standard_sphere.json"
        if path.is_file():
            scene = load_scene(path)
            break
    else:
        scene = scene_from_dict(json.loads(json.dumps(W1_SCENE)))
    if size != scene.image.width:
        from dataclasses import replace

        scene = scene.replace(image=replace(scene.image, width=size, height=size))
    return scene


def w1_start():
    from ..scene import material_from_dict

    return material_from_dict(W1_START)[0]


def w1_target(scene):
    from ..render import render

    return np.asarray(render(scene, "float64"))


def max_relative_error(result, truth) -> float:
    from . import params as P

    t = P.to_vector(truth)
    idx = [P.INDEX[n] for n in W1_PARAMS]
    return float(np.max(np.abs(result.x[idx] - t[idx]) / np.abs(t[idx])))


def run(solvers, dtype: str = "float32", repeat: int = 5, size: int = 256, polish=True):
    from .api import fit

    scene = w1_scene(size)
    target = w1_target(scene)
    start = w1_start()
    rows = []
    for name in solvers:
        t = time.perf_counter()
        first = fit(target, scene, solver=name, dtype=dtype, start=start, polish=polish)
        first_wall = time.perf_counter() - t
        times, cpu = [], []
        for _ in range(repeat):
            c = time.process_time()
            r = fit(target, scene, solver=name, dtype=dtype, start=start, polish=polish)
            cpu.append(time.process_time() - c)
            times.append(r.time_s)
        rows.append({"solver": name, "dtype": dtype, "time_ms": 1e3 * float(np.median(times)),
                     "min_ms": 1e3 * float(np.min(times)), "cpu_ms": 1e3 * float(np.median(cpu)),
                     "compile_s": first.compile_s,
                     "first_call_s": first_wall, "max_rel_error": max_relative_error(
                         r, scene.material), "iterations": r.iterations,
                     "evaluations": r.evaluations, "converged": r.converged})
    return rows


def main(argv=None) -> None:
    from .solvers import SOLVERS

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

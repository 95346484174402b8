"""W1 of ``shared/benchmarks/README.md``: one sphere, two lights, ten parameters.

Usage::

    python experiments/benchmark.py [--repeats N] [--dtype float32|float64] [--json OUT]
                                    [--shared DIR]

Measures, on the standard sphere scene (37,492 covered pixels):

* compile — wall time of the first call of the jit-compiled forward shader;
* forward — shading the G-buffer (the (4, n) RGBA of every covered pixel), median;
* forward + gradient — ``jax.value_and_grad`` of the squared-error loss w.r.t. the ten
  W1 parameters (ka, kd, ks RGB and shininess), median;
* Jacobian — ``jax.jacfwd`` of the 37,492×3 residuals w.r.t. the ten parameters, median;
* the NumPy float64 baseline ``experiments.numpy_reference.reference_shade`` on the same
  G-buffer in the same run, and the ratio NumPy / JAX forward.

The G-buffer (visibility) is computed once outside the timings, as in the design.  The
fit timing is left to :func:`bench_w1`'s ``fit`` hook.  Nothing here asserts timings.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import phongfit  # noqa: E402
from experiments.numpy_reference import reference_shade  # noqa: E402
from phongfit.render import as_dtype, make_shader  # noqa: E402
from phongfit.scene import Material, load_scene  # noqa: E402

DEFAULT_SHARED = ROOT.parent / "shared"

#: W1's start (gold·(1 + 0.5u), u ~ U(−1, 1) from default_rng(0)): ka, kd, ks RGB, shininess.
W1_START = np.array([0.281114, 0.153572, 0.040303, 0.388243, 0.796472, 0.319961,
                     0.695278, 0.683357, 0.382035, 73.475708])
PARAMETER_NAMES = ["ka.r", "ka.g", "ka.b", "kd.r", "kd.g", "kd.b", "ks.r", "ks.g", "ks.b",
                   "shininess"]


def material_from_vector(base: Material, theta) -> Material:
    """``base`` with ka, kd, ks RGB and shininess replaced by the 10-vector ``theta``."""
    return eqx.tree_at(
        lambda m: (m.ambient, m.diffuse, m.specular, m.shininess), base,
        (base.ambient.at[:3].set(theta[0:3]), base.diffuse.at[:3].set(theta[3:6]),
         base.specular.at[:3].set(theta[6:9]), theta[9]))


def material_vector(material: Material) -> np.ndarray:
    """The ten W1 parameters of ``material``."""
    return np.concatenate([np.asarray(material.ambient)[:3], np.asarray(material.diffuse)[:3],
                           np.asarray(material.specular)[:3],
                           [float(material.shininess)]])


def time_call(fn: Callable[[], Any], repeats: int) -> dict[str, float]:
    """Median / min / max wall time (seconds) of ``fn`` over ``repeats`` calls (after one
    warm-up call); ``fn`` must block until its result is ready."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median": statistics.median(times), "min": min(times), "max": max(times),
            "repeats": repeats}


def bench_w1(shared: Path = DEFAULT_SHARED, repeats: int = 50, dtype: str = "float32",
             numpy_repeats: int | None = None,
             fit: Callable[[dict[str, Any]], dict[str, Any]] | None = None) -> dict[str, Any]:
    """Run W1 and return its numbers (seconds) as a dict.

    ``fit`` is the hook for the fitting engineer: it is called with a context dict
    (``scene``, ``shader``, ``target`` (3, n), ``start`` (10,), ``residuals``,
    ``loss``, ``dtype``, ``parameter_names``, ``truth`` (10,)) and its returned dict
    (e.g. ``{"time_s": ..., "evaluations": ..., "max_rel_error": ...}``) is stored
    under ``"fit"``.
    """
    scene_path = Path(shared) / "benchmarks" / "standard_sphere.json"
    scene = load_scene(scene_path)
    t0 = time.perf_counter()
    shader = make_shader(scene, dtype)
    gbuffer_s = time.perf_counter() - t0
    dt = shader.dtype
    n = shader.gbuffer.num_samples
    base = as_dtype(scene.material, dt)
    truth = material_vector(scene.material)
    full = jax.block_until_ready(shader(base))  # (4, n) RGBA of the true material
    target = full[:3]
    start = jnp.asarray(W1_START, dt)

    def forward(theta):
        return shader(material_from_vector(base, theta))

    def residuals(theta):
        return (forward(theta)[:3] - target).reshape(-1)

    def loss(theta):
        r = residuals(theta)
        return 0.5 * jnp.sum(r * r)

    forward_jit = jax.jit(forward)
    t0 = time.perf_counter()
    jax.block_until_ready(forward_jit(start))
    compile_forward_s = time.perf_counter() - t0

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    t0 = time.perf_counter()
    jax.block_until_ready(value_and_grad(start))
    compile_grad_s = time.perf_counter() - t0

    jacobian = jax.jit(jax.jacfwd(residuals))
    t0 = time.perf_counter()
    jac = jax.block_until_ready(jacobian(start))
    compile_jac_s = time.perf_counter() - t0
    if jac.shape != (3 * n, 10):
        raise RuntimeError(f"unexpected Jacobian shape {jac.shape}")

    fwd = time_call(lambda: jax.block_until_ready(forward_jit(start)), repeats)
    vg = time_call(lambda: jax.block_until_ready(value_and_grad(start)), repeats)
    jc = time_call(lambda: jax.block_until_ready(jacobian(start)), repeats)

    scene_dict = json.loads(scene_path.read_text())
    gb = shader.gbuffer
    ref = reference_shade(gb.position, gb.normal, gb.view, scene_dict)
    max_diff = float(np.abs(ref.T - np.asarray(full, float)).max())
    np_times = time_call(lambda: reference_shade(gb.position, gb.normal, gb.view, scene_dict),
                         numpy_repeats or max(5, repeats // 5))

    result: dict[str, Any] = {
        "workload": "W1 standard_sphere",
        "dtype": dtype,
        "pixels": n,
        "jax": jax.__version__,
        "phongfit": phongfit.__version__,
        "backend": jax.default_backend(),
        "machine": platform.processor() or platform.machine(),
        "gbuffer_s": gbuffer_s,
        "compile_forward_s": compile_forward_s,
        "compile_value_and_grad_s": compile_grad_s,
        "compile_jacfwd_s": compile_jac_s,
        "forward": fwd,
        "value_and_grad": vg,
        "jacfwd": jc,
        "numpy_forward_f64": np_times,
        "numpy_over_jax_forward": np_times["median"] / fwd["median"],
        "max_abs_diff_vs_numpy": max_diff,
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "cpu_count": os.cpu_count(),
    }
    if fit is not None:
        result["fit"] = fit({
            "scene": scene, "shader": shader, "target": target, "start": start,
            "residuals": residuals, "loss": loss, "dtype": dt,
            "parameter_names": PARAMETER_NAMES, "truth": truth})
    return result


def format_table(r: dict[str, Any]) -> str:
    """A plain-text table of :func:`bench_w1`'s result."""
    def ms(x: float) -> str:
        return f"{1e3 * x:10.3f} ms"

    rows = [
        ("G-buffer (once, not timed in loop)", ms(r["gbuffer_s"]), ""),
        ("compile forward (first call)", ms(r["compile_forward_s"]), ""),
        ("compile value_and_grad (first call)", ms(r["compile_value_and_grad_s"]), ""),
        ("compile jacfwd (first call)", ms(r["compile_jacfwd_s"]), ""),
        ("forward (shade 4×n)", ms(r["forward"]["median"]),
         f"min {1e3 * r['forward']['min']:.3f} ms, n={r['forward']['repeats']}"),
        ("forward + gradient (value_and_grad)", ms(r["value_and_grad"]["median"]),
         f"min {1e3 * r['value_and_grad']['min']:.3f} ms"),
        (f"Jacobian {3 * r['pixels']}×10 (jacfwd)", ms(r["jacfwd"]["median"]),
         f"min {1e3 * r['jacfwd']['min']:.3f} ms"),
        ("NumPy f64 reference_shade", ms(r["numpy_forward_f64"]["median"]),
         f"n={r['numpy_forward_f64']['repeats']}"),
        ("NumPy / JAX forward", f"{r['numpy_over_jax_forward']:10.1f} ×", ""),
        ("max |JAX − NumPy| (RGBA)", f"{r['max_abs_diff_vs_numpy']:13.2e}", ""),
    ]
    if "fit" in r:
        for key, value in r["fit"].items():
            rows.append((f"fit: {key}", f"{value}", ""))
    load = r.get("load_average_1min")
    load_text = "n/a" if load is None else f"{load:.1f}"
    head = (f"W1 standard sphere — {r['pixels']} pixels, {r['dtype']}, JAX {r['jax']} "
            f"({r['backend']}), medians; load {load_text} on "
            f"{r['cpu_count']} CPUs")
    width = max(len(a) for a, _, _ in rows)
    lines = [head, "-" * len(head)]
    lines += [f"{a:<{width}}  {b}  {c}".rstrip() for a, b, c in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50, help="timed calls per measurement")
    parser.add_argument("--numpy-repeats", type=int, default=None,
                        help="timed calls of the NumPy baseline (default repeats/5, >= 5)")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--shared", type=Path, default=DEFAULT_SHARED,
                        help="the shared/ folder holding benchmarks/standard_sphere.json")
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args(argv)
    result = bench_w1(args.shared, args.repeats, args.dtype, args.numpy_repeats)
    print(format_table(result))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

r"""Scaling sweeps: forward time against covered pixels (W1's sphere, 64²…1024²), point
lights (W2's teapot G-buffer, 1…16) and batch size (vmapped renders of different
materials on W3's 64² sphere, 1…256).

Each curve's exponent k of t ≈ c·xᵏ is the least-squares slope in log–log
(:func:`fitted_exponent`), over all points and over the largest three
(:func:`tail_exponent`: the asymptotic regime, where fixed per-call overhead no longer
dominates).  The goals use the medians' exponent; the minima's is reported beside it,
since on a loaded machine long calls are pre-empted more often than short ones, which
biases the medians' slope upwards.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .config import SuiteConfig
from .timing import time_call
from .workloads import w1_scene_dict, w2_scene_dict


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


__all__ = ["fitted_exponent", "tail_exponent", "scaling_sweeps"]

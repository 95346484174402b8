"""phongfit's measured calls, shared by the workloads: the G-buffer (visibility), the
forward / forward + gradient / Jacobian of W1's ten parameters, a whole ``fit``, and the
float64 agreement of the independent NumPy renderer with phongfit's shading."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .timing import first_call, time_call, time_stats
from .workloads import W1_START_VECTOR, material_from_vector, max_relative_error


def time_visibility(scene, repeats: int) -> dict[str, Any]:
    """The G-buffer computed uncached: the first (cold) call and the median of
    ``repeats`` more.  Returns the stats and the G-buffer."""
    from ..render import compute_gbuffer

    def compute():
        return compute_gbuffer(scene, cache=False)  # the real work, not the cache

    t0 = time.perf_counter()
    gb = compute()
    cold = time.perf_counter() - t0
    times = [cold]
    for _ in range(max(0, repeats)):
        t0 = time.perf_counter()
        compute()
        times.append(time.perf_counter() - t0)
    out = time_stats(times)
    out["cold"] = cold
    return {"stats": out, "gbuffer": gb}


def shading_timings(scene, dtype: str, repeats: int, gbuffer=None) -> dict[str, Any]:
    """Compile and median times of the forward, forward + gradient and Jacobian of W1's ten
    parameters on ``scene``'s G-buffer (see the module docstring).  The target y is the
    scene's own material; θ is W1's start."""
    import jax
    import jax.numpy as jnp

    from ..render import as_dtype, make_shader

    shader = make_shader(scene, dtype, gbuffer)
    dt = shader.dtype
    base = as_dtype(scene.material, dt)
    target = jax.block_until_ready(shader(base))[:3]
    start = jnp.asarray(W1_START_VECTOR, dt)
    n = shader.gbuffer.num_samples

    def forward(theta):
        return shader(material_from_vector(base, theta))

    def residuals(theta):
        return (forward(theta)[:3] - target).reshape(-1)

    def loss(theta):
        r = residuals(theta)
        return 0.5 * jnp.sum(r * r)

    fwd = jax.jit(forward)
    vg = jax.jit(jax.value_and_grad(loss))
    jac = jax.jit(jax.jacfwd(residuals))
    compile_s = {
        "forward": first_call(lambda: jax.block_until_ready(fwd(start))),
        "value_and_grad": first_call(lambda: jax.block_until_ready(vg(start))),
        "jacobian": first_call(lambda: jax.block_until_ready(jac(start))),
    }
    shape = jac(start).shape
    if shape != (3 * n, 10):
        raise RuntimeError(f"unexpected Jacobian shape {shape}")
    return {
        "shader": shader, "pixels": n, "compile_s": compile_s,
        "forward_s": time_call(lambda: jax.block_until_ready(fwd(start)), repeats),
        "value_and_grad_s": time_call(lambda: jax.block_until_ready(vg(start)), repeats),
        "jacobian_s": time_call(lambda: jax.block_until_ready(jac(start)), repeats),
    }


def time_fit(target, scene, truth, *, dtype: str, repeats: int, start=None,
             solver: str = "varpro", **options: Any) -> dict[str, Any]:
    """``phongfit.fit`` on one view: the first call (compile) and the median wall time of
    ``repeats`` more (and their process CPU time), with evaluations, convergence and the
    largest relative error of the ten W1 parameters.  ``options`` go to ``fit``."""
    from .._fit import fit

    def once():
        return fit(target, scene, solver=solver, dtype=dtype, start=start, **options)

    t0 = time.perf_counter()
    first = once()
    first_wall = time.perf_counter() - t0
    times, cpu, reported = [], [], []
    result = first
    for _ in range(max(1, repeats)):
        c0, t0 = time.process_time(), time.perf_counter()
        result = once()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        reported.append(result.time_s)
    return {"compile_s": first.compile_s, "first_call_s": first_wall, "fit_s": time_stats(times),
            "cpu_s": time_stats(cpu), "fit_time_s_reported": time_stats(reported),
            "evaluations": result.evaluations, "iterations": result.iterations,
            "converged": result.converged, "solver": result.solver,
            "max_rel_error": max_relative_error(result, truth)}


def numpy_agreement(shader64, scene_dict: dict, scene) -> dict[str, float]:
    """max |NumPy reference − phongfit| of the f64 RGBA on the same G-buffer."""
    from ..render import as_dtype
    from .numpy_reference import reference_shade

    gb = shader64.gbuffer
    ours = np.asarray(shader64(as_dtype(scene.material, shader64.dtype))).T
    ref = reference_shade(gb.position, gb.normal, gb.view, scene_dict)
    diff = float(np.abs(ref - ours).max())
    return {"max_abs_diff": diff, "max_rel_diff": diff / float(np.abs(ref).max())}


__all__ = ["time_visibility", "shading_timings", "time_fit", "numpy_agreement"]

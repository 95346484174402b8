"""W2 (the 512² teapot under every light type): visibility, shading and a fit, per-pixel
and with ``"shading": "vertex"``, against the NumPy reference forward."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .config import SuiteConfig
from .measurements import numpy_agreement, shading_timings, time_fit, time_visibility
from .memory import PeakMemory
from .rows import new_row
from .timing import time_call
from .workloads import w1_start, w2_scene_dict, without_material


def run_w2(cfg: SuiteConfig, log: Callable[[str], None]) -> dict[str, Any]:
    """W2: the teapot under every light type — visibility, shading, a fit, NumPy forward."""
    from ..render import make_shader
    from ..scene import scene_from_dict
    from .workloads import w1_target

    d = w2_scene_dict(cfg.w2_size)
    scene = scene_from_dict(d)
    log(f"W2: {cfg.w2_size}² teapot, 5 light types; visibility and shading")
    with PeakMemory() as mem:
        vis = time_visibility(scene, cfg.visibility_repeats)
        sh = shading_timings(scene, cfg.dtype, cfg.repeats, vis["gbuffer"])
        fr: dict[str, Any] = {"solver": "varpro", "compile_s": None, "fit_s": None,
                              "evaluations": None, "max_rel_error": None, "converged": None,
                              "iterations": None}
        if cfg.w2_fit:
            log("W2: fit (first call compiles)")
            target = w1_target(scene)
            fr = time_fit(target, without_material(scene), scene.material, dtype=cfg.dtype,
                          repeats=cfg.fit_repeats, start=w1_start())
    nodes = sum(getattr(light, "samples", 1) for light in scene.lights)
    note = f"{nodes} light nodes (tube = {nodes - 3} samples)"
    rows = [new_row("W2", f"phongfit ({fr['solver']})", cfg.dtype, pixels=sh["pixels"],
                 visibility_s=vis["stats"], compile_s={**sh["compile_s"], "fit": fr["compile_s"]},
                 forward_s=sh["forward_s"], value_and_grad_s=sh["value_and_grad_s"],
                 jacobian_s=sh["jacobian_s"], fit_s=fr["fit_s"], evaluations=fr["evaluations"],
                 max_rel_error=fr["max_rel_error"], memory=mem.result(),
                 converged=fr["converged"], iterations=fr["iterations"], light_nodes=nodes,
                 note=note if cfg.w2_fit else note + "; fit skipped (w2_fit=False)")]
    if cfg.w2_vertex:
        rows.append(_w2_vertex_row(cfg, scene, vis, log))
    gb = sh["shader"].gbuffer
    extra = {"numpy_agreement_f64": numpy_agreement(make_shader(scene, "float64"), d, scene),
             "light_nodes": nodes}
    log("W2: NumPy forward baseline")
    from .numpy_reference import reference_shade

    with PeakMemory() as mem:
        np_fwd = time_call(lambda: reference_shade(gb.position, gb.normal, gb.view, d),
                           cfg.baseline_repeats)
    rows.append(new_row("W2", "NumPy reference_shade", "float64", pixels=sh["pixels"],
                     forward_s=np_fwd, memory=mem.result()))
    return {"rows": rows, "extra": extra}


def _w2_vertex_row(cfg: SuiteConfig, scene, vis: dict[str, Any],
                   log: Callable[[str], None]) -> dict[str, Any]:
    """W2 with ``"shading": "vertex"``: the lighting equation at the teapot's vertices,
    interpolated to the pixels (same G-buffer, so visibility is W2's)."""
    from .workloads import w1_target

    log("W2: vertex (Gouraud) shading")
    vscene = scene.replace(shading="vertex")
    with PeakMemory() as mem:
        sh = shading_timings(vscene, cfg.dtype, cfg.repeats, vis["gbuffer"])
        fr: dict[str, Any] = {"compile_s": None, "fit_s": None, "evaluations": None,
                              "max_rel_error": None, "converged": None, "iterations": None}
        if cfg.w2_fit:
            fr = time_fit(w1_target(vscene), without_material(vscene), vscene.material,
                          dtype=cfg.dtype, repeats=cfg.fit_repeats, start=w1_start())
    vertices = vis["gbuffer"].vertices.num_vertices
    return new_row("W2", "phongfit vertex shading (varpro)", cfg.dtype, pixels=sh["pixels"],
                visibility_s=vis["stats"], compile_s={**sh["compile_s"], "fit": fr["compile_s"]},
                forward_s=sh["forward_s"], value_and_grad_s=sh["value_and_grad_s"],
                jacobian_s=sh["jacobian_s"], fit_s=fr["fit_s"], evaluations=fr["evaluations"],
                max_rel_error=fr["max_rel_error"], memory=mem.result(),
                converged=fr["converged"], iterations=fr["iterations"],
                note=f'"shading": "vertex": lit at {vertices} visible vertices, interpolated')


__all__ = ["run_w2"]

"""``render(scene)``: G-buffer (once, cached) → jit-compiled shading → image.

The compiled shader is specialised to the scene's :class:`~phongfit.shading.ShadingPlan`
(light types, which colour terms exist, model, clamping) and takes the material,
the lights and the global ambient as differentiable pytree arguments.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .errors import InputError
from .geometry.gbuffer import GBuffer, view_vectors
from .scene import Material, Mesh, Scene, Sphere, Teapot
from .shading import ShadingPlan, make_plan, shade

DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


def check_dtype(dtype) -> None:
    """InputError unless ``dtype`` is one the renderer computes in (float32, float64)."""
    try:
        ok = jnp.dtype(dtype) in (jnp.float32, jnp.float64)
    except TypeError:
        ok = False
    if not ok:
        raise InputError(f"dtype: expected 'float32' or 'float64', got {dtype!r}")


def as_dtype(tree, dtype):
    """Cast every floating leaf of a pytree (material, lights, arrays) to ``dtype``."""
    dtype = DTYPES.get(dtype, dtype) if isinstance(dtype, str) else dtype
    return jax.tree.map(lambda x: jnp.asarray(x, dtype), tree)


# --------------------------------------------------------------------------- visibility


def _surface_hits(geometry, camera, width: int, height: int, spp: int):
    """(pixel_index, points, normals) of the visible samples of one geometry."""
    transform = None if geometry.transform is None else np.array(geometry.transform, float)
    if isinstance(geometry, Sphere):
        from .geometry.sphere import intersect_sphere

        origins, directions, pixel_index = camera.rays(width, height, spp)
        hit, points, normals = intersect_sphere(origins, directions, geometry.center,
                                                geometry.radius, transform)
        return pixel_index[hit], points, normals
    from .geometry.mesh import load_mesh, rasterize_mesh

    if isinstance(geometry, Teapot):
        from .geometry.teapot import teapot_normal_fn, tessellate_teapot

        mesh = tessellate_teapot(geometry.size, geometry.tessellation)
        if transform is not None:
            mesh = mesh.transformed(transform)
        normal_fn = teapot_normal_fn(mesh)  # exact Bézier normals at every hit
    elif isinstance(geometry, Mesh):
        mesh, normal_fn = load_mesh(geometry.path, transform), None
    else:
        raise TypeError(f"unknown geometry {type(geometry).__name__}")
    return rasterize_mesh(mesh, camera, width, height, spp, normal_fn=normal_fn)


@functools.lru_cache(maxsize=32)
def _cached_gbuffer(geometry, camera, width, height, spp, local_viewer) -> GBuffer:
    pixel_index, points, normals = _surface_hits(geometry, camera, width, height, spp)
    return GBuffer(width=width, height=height, pixel_index=np.asarray(pixel_index),
                   position=points, normal=normals,
                   view=view_vectors(points, camera, local_viewer), samples_per_pixel=spp)


def compute_gbuffer(scene: Scene) -> GBuffer:
    """The scene's G-buffer (cached per geometry, camera, image size and viewer mode).

    The memory it and its shading need is checked first (:mod:`phongfit.limits`)."""
    from .limits import check_scene

    if not isinstance(scene, Scene):
        raise TypeError(f"scene: expected a phongfit Scene, got {type(scene).__name__}")
    check_scene(scene)
    im = scene.image
    return _cached_gbuffer(scene.geometry, scene.camera, im.width, im.height,
                           im.samples_per_pixel, scene.local_viewer)


# --------------------------------------------------------------------------- shading


def scene_plan(scene: Scene, prune: bool = True) -> ShadingPlan:
    return make_plan(scene.model, scene.global_ambient, scene.lights, scene.clamp, prune)


@dataclass(frozen=True)
class Shader:
    """A shader compiled for one view: ``shader(material, lights, global_ambient)`` → (4, n)
    component-major RGBA of the G-buffer's samples.

    Holds the G-buffer arrays (already on the device, in ``dtype``) and the plan.
    """

    gbuffer: GBuffer
    plan: ShadingPlan
    dtype: object
    fn: Callable

    def __call__(self, material: Material, lights=None, global_ambient=None):
        return self.fn(material, lights, global_ambient)


@functools.lru_cache(maxsize=64)
def _compiled(plan: ShadingPlan):
    def fn(normal, view, points, material, lights, global_ambient):
        return shade(plan, normal, view, points, lights, global_ambient, material)

    return jax.jit(fn)


def _check_plan(plan: ShadingPlan, lights, global_ambient) -> None:
    """Lights given to a pruned shader must not light a term it was compiled without
    (checked when the colours are concrete; under a trace the caller owns the plan)."""
    if len(lights) != len(plan.lights):
        raise InputError(f"shader: compiled for {len(plan.lights)} light(s), given "
                         f"{len(lights)}")
    try:
        given = make_plan(plan.model, global_ambient, lights, plan.clamp, prune=True)
    except jax.errors.JAXTypeError:  # traced values: nothing to check here
        return
    if given.global_ambient and not plan.global_ambient:
        raise InputError("shader: the global ambient is non-zero but the shader was compiled "
                         "without it (make_shader(..., prune=False) keeps every term)")
    for k, (new, old) in enumerate(zip(given.lights, plan.lights, strict=True)):
        for term, n, o in zip(("ambient", "diffuse", "specular"), new, old, strict=True):
            if n and not o:
                raise InputError(f"shader: light {k}'s {term} colour is non-zero but the "
                                 "shader was compiled without that term (its scene colour is "
                                 "0); make_shader(..., prune=False) keeps every term")


def make_shader(scene: Scene, dtype="float32", gbuffer: GBuffer | None = None,
                prune: bool = True) -> Shader:
    """Compile the shading of ``scene`` for its G-buffer; lights default to the scene's.

    With ``prune`` (the default) terms whose colour is zero in the scene are not traced;
    calling the shader with lights that light such a term raises ``InputError`` (use
    ``prune=False`` to vary them)."""
    check_dtype(dtype)
    gb = compute_gbuffer(scene) if gbuffer is None else gbuffer
    dt = DTYPES[dtype] if isinstance(dtype, str) else dtype
    plan = scene_plan(scene, prune)
    normal, view, points = (jnp.asarray(a.T, dt) for a in (gb.normal, gb.view, gb.position))
    default_lights = as_dtype(scene.lights, dt)
    default_ambient = jnp.asarray(scene.global_ambient, dt)
    compiled = _compiled(plan)

    def fn(material, lights=None, global_ambient=None):
        if lights is not None or global_ambient is not None:
            _check_plan(plan, lights if lights is not None else scene.lights,
                        global_ambient if global_ambient is not None else scene.global_ambient)
        lights = default_lights if lights is None else lights
        ga = default_ambient if global_ambient is None else global_ambient
        return compiled(normal, view, points, material, lights, ga)

    return Shader(gbuffer=gb, plan=plan, dtype=dt, fn=fn)


def render(scene: Scene, dtype="float32", material: Material | None = None,
           gbuffer: GBuffer | None = None) -> jnp.ndarray:
    """Render ``scene`` to a linear, straight-alpha RGBA image of shape (height, width, 4).

    Raises:
        TypeError: ``scene`` is not a Scene, ``material`` not a Material.
        InputError: ``dtype`` is not "float32"/"float64"; the scene needs more memory than
            the budget (:mod:`phongfit.limits`).
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene: expected a phongfit Scene, got {type(scene).__name__}")
    if material is not None and not isinstance(material, Material):
        raise TypeError(f"material: expected a phongfit Material, got {type(material).__name__}")
    check_dtype(dtype)
    shader = make_shader(scene, dtype, gbuffer)
    mat = as_dtype(scene.material if material is None else material, shader.dtype)
    values = shader(mat)
    return shader.gbuffer.composite(values.T, scene.image.background)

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

from ._x64 import scoped
from .errors import InputError
from .geometry.gbuffer import GBuffer, view_vectors
from .scene import SPHERE_SHADING_HINT, Material, Mesh, Scene, Sphere, Teapot, check_shading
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


def _surface_hits(geometry, camera, width: int, height: int, spp: int, local_viewer: bool):
    """(pixel_index, points, normals, a function giving the vertex data, or None) of the
    visible samples."""
    transform = None if geometry.transform is None else np.array(geometry.transform, float)
    if isinstance(geometry, Sphere):
        from .geometry.sphere import intersect_sphere

        origins, directions, pixel_index = camera.rays(width, height, spp)
        hit, points, normals = intersect_sphere(origins, directions, geometry.center,
                                                geometry.radius, transform)
        return pixel_index[hit], points, normals, None
    from .geometry.gbuffer import vertex_data
    from .geometry.mesh import load_mesh, rasterize_mesh_hits

    if isinstance(geometry, Teapot):
        from .geometry.teapot import teapot_normal_fn, tessellate_teapot

        mesh = tessellate_teapot(geometry.size, geometry.tessellation)
        if transform is not None:
            mesh = mesh.transformed(transform)
        normal_fn = teapot_normal_fn(mesh)  # exact Bézier normals at every hit
    elif isinstance(geometry, Mesh):
        mesh, normal_fn = load_mesh(geometry.path, transform, geometry.crease_deg), None
    else:
        raise TypeError(f"unknown geometry {type(geometry).__name__}")
    hits = rasterize_mesh_hits(mesh, camera, width, height, spp, normal_fn=normal_fn)

    def vertex_source():  # only vertex / flat shading needs it (GBuffer.vertices)
        return vertex_data(mesh.vertices, mesh.normals, mesh.faces, hits.face, hits.bary,
                           camera, local_viewer)

    return hits.pixel_index, hits.points, hits.normals, vertex_source


@functools.lru_cache(maxsize=32)
def _cached_gbuffer(geometry, camera, width, height, spp, local_viewer) -> GBuffer:
    pixel_index, points, normals, source = _surface_hits(geometry, camera, width, height,
                                                         spp, local_viewer)
    return GBuffer(width=width, height=height, pixel_index=np.asarray(pixel_index),
                   position=points, normal=normals,
                   view=view_vectors(points, camera, local_viewer), samples_per_pixel=spp,
                   vertex_source=source)


def compute_gbuffer(scene: Scene, *, cache: bool = True) -> GBuffer:
    """The scene's G-buffer, cached per geometry, camera, image size and viewer mode
    (``cache=False`` computes it afresh, e.g. to time visibility).

    The memory it and its shading need is checked first (:mod:`phongfit.limits`)."""
    from .limits import check_scene

    if not isinstance(scene, Scene):
        raise TypeError(f"scene: expected a phongfit Scene, got {type(scene).__name__}")
    check_scene(scene)
    im = scene.image
    compute = _cached_gbuffer if cache else _cached_gbuffer.__wrapped__
    return compute(scene.geometry, scene.camera, im.width, im.height, im.samples_per_pixel,
                   scene.local_viewer)


# --------------------------------------------------------------------------- shading


def shading_inputs(scene: Scene, gb: GBuffer):
    """Where the lighting equation is evaluated for the scene's shading frequency:
    ``(fields, interpolation)`` with ``fields`` the (V or n, 3) normals, view vectors and
    points and ``interpolation`` None (per sample: ``"pixel"``) or the ``(index, weight)``
    of :meth:`VertexData.interpolation` that maps vertex values to the samples."""
    if scene.shading == "pixel":
        return (gb.normal, gb.view, gb.position), None
    check_shading(scene.shading, scene.geometry)
    vd = gb.vertices
    if vd is None:
        raise InputError(f"shading: {scene.shading!r} needs mesh vertices: {SPHERE_SHADING_HINT}")
    return (vd.normal, vd.view, vd.position), vd.interpolation(scene.shading)


def interpolate(values, index, weight):
    r"""Vertex values (c, V) at the samples, (c, n): :math:`\sum_i w_{si} v[:, i_{si}]`
    (``index``/``weight`` (n, m), e.g. barycentrics; differentiable in ``values``)."""
    out = None
    for i in range(index.shape[1]):
        term = values[:, index[:, i]] * weight[:, i]
        out = term if out is None else out + term
    return out


def scene_plan(scene: Scene, prune: bool = True) -> ShadingPlan:
    return make_plan(scene.model, scene.global_ambient, scene.lights, scene.clamp, prune)


@dataclass(frozen=True)
class Shader:
    """A shader compiled for one view: ``shader(material, lights, global_ambient)`` → (4, n)
    component-major RGBA of the G-buffer's samples.

    Holds the G-buffer arrays (already on the device, in ``dtype``) and the plan.  With
    ``"vertex"`` or ``"flat"`` shading the lighting equation (the same :func:`shade`) runs
    at the mesh's vertices, is clamped there when the plan clamps (as OpenGL clamps vertex
    colours), and is interpolated to the samples (:func:`interpolate`).
    """

    gbuffer: GBuffer
    plan: ShadingPlan
    dtype: object
    fn: Callable

    def __call__(self, material: Material, lights=None, global_ambient=None):
        return self.fn(material, lights, global_ambient)


@functools.lru_cache(maxsize=64)
def _compiled(plan: ShadingPlan, interpolated: bool = False):
    def fn(normal, view, points, material, lights, global_ambient, index=None, weight=None):
        values = shade(plan, normal, view, points, lights, global_ambient, material)
        return interpolate(values, index, weight) if interpolated else values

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


@scoped
def make_shader(scene: Scene, dtype: str = "float32", gbuffer: GBuffer | None = None,
                prune: bool = True) -> Shader:
    """Compile the shading of ``scene`` for its G-buffer; lights default to the scene's.

    With ``prune`` (the default) terms whose colour is zero in the scene are not traced;
    calling the shader with lights that light such a term raises ``InputError`` (use
    ``prune=False`` to vary them)."""
    check_dtype(dtype)
    gb = compute_gbuffer(scene) if gbuffer is None else gbuffer
    dt = DTYPES[dtype] if isinstance(dtype, str) else dtype
    plan = scene_plan(scene, prune)
    fields, interp = shading_inputs(scene, gb)
    normal, view, points = (jnp.asarray(a.T, dt) for a in fields)
    default_lights = as_dtype(scene.lights, dt)
    default_ambient = jnp.asarray(scene.global_ambient, dt)
    compiled = _compiled(plan, interp is not None)
    extra = () if interp is None else (jnp.asarray(interp[0]), jnp.asarray(interp[1], dt))

    def fn(material, lights=None, global_ambient=None):
        if lights is not None or global_ambient is not None:
            _check_plan(plan, lights if lights is not None else scene.lights,
                        global_ambient if global_ambient is not None else scene.global_ambient)
        lights = default_lights if lights is None else lights
        ga = default_ambient if global_ambient is None else global_ambient
        return compiled(normal, view, points, material, lights, ga, *extra)

    return Shader(gbuffer=gb, plan=plan, dtype=dt, fn=fn)


def _check_material_values(material: Material) -> None:
    """InputError unless the material's (concrete) values are finite and non-negative: a
    shininess of -1 or NaN rendered an image (NaN pixels for NaN) without a word.
    Traced values (render under jax.jit / grad) are not checked.  A None field (a
    Material rebuilt from leaves, e.g. by jax.tree.map, which skips its validation) is a
    TypeError naming it; the shader failed with "'NoneType' object is not subscriptable"."""
    for name in ("ambient", "diffuse", "specular", "shininess", "emission"):
        value = getattr(material, name)
        if value is None:
            raise TypeError(f"material.{name}: expected numbers, got None")
        if isinstance(value, jax.core.Tracer):
            continue
        try:
            v = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"material.{name}: expected numbers") from None
        if not np.all(np.isfinite(v)) or np.any(v < 0):
            raise InputError(f"material.{name}: values must be finite and non-negative, got "
                             f"{np.round(v, 6).tolist()}")


@scoped
def render(scene: Scene, dtype: str = "float32", material: Material | None = None,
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
    _check_material_values(scene.material if material is None else material)
    check_dtype(dtype)
    shader = make_shader(scene, dtype, gbuffer)
    mat = as_dtype(scene.material if material is None else material, shader.dtype)
    values = shader(mat)
    return shader.gbuffer.composite(values.T, scene.image.background)

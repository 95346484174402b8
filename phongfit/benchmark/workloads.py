"""The standard workloads of ``shared/benchmarks/README.md`` as scenes and views.

* **W1** — one unit sphere, 256², a directional and a point light, Blinn-Phong, gold;
  ten free parameters (ka, kd, ks RGB and shininess) from a published start.  Read from
  ``shared/benchmarks/standard_sphere.json`` when that file is found (beside a source
  checkout or the working directory), else the identical scene inline
  (:data:`W1_SCENE`), so it also works after a plain ``pip install``.
* **W2** — the Utah teapot (size 1) at 512² under global ambient + directional + point +
  spot + tube light, Phong model: the scale case for visibility and per-light shading.
* **W3** — every row of the material table on a 64² sphere under W1's lights: many small
  fits (the batch case).

Scenes are built from scene-file objects (dicts), so the independent NumPy reference
(:mod:`.numpy_reference`) shades exactly the same scene.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..metrics import relative_error

if TYPE_CHECKING:
    from ..scene import Material, Scene

# (phongfit.scene, and with it JAX, is imported inside the functions that build scenes:
# the whole-process SciPy script of phongfit.benchmark.scipy_script imports no JAX)

#: W1's start: gold·(1 + 0.5u), u ~ U(−1, 1) from NumPy's ``default_rng(0)``.
W1_START: dict[str, Any] = {
    "ambient": [0.281114, 0.153572, 0.040303, 1.0],
    "diffuse": [0.388243, 0.796472, 0.319961, 1.0],
    "specular": [0.695278, 0.683357, 0.382035, 1.0],
    "shininess": 73.475708,
}
#: The same start as W1's ten-vector (ka, kd, ks RGB, shininess).
W1_START_VECTOR = np.array(W1_START["ambient"][:3] + W1_START["diffuse"][:3]
                           + W1_START["specular"][:3] + [W1_START["shininess"]])
#: W1 (``shared/benchmarks/standard_sphere.json``) inline.
W1_SCENE: dict[str, Any] = {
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
#: The ten W1 parameters, in :func:`material_vector`'s order.
W1_PARAMS = ("ka.r", "ka.g", "ka.b", "kd.r", "kd.g", "kd.b", "ks.r", "ks.g", "ks.b",
             "shininess")

#: W2: the teapot under every light type (camera of the built-in default scene).
W2_SCENE: dict[str, Any] = {
    "image": {"width": 512, "height": 512, "background": [0, 0, 0, 0]},
    "camera": {"eye": [0.0, 1.6, 4.6], "target": [0.0, 0.1, 0.0], "up": [0, 1, 0],
               "fov_y_deg": 35},
    "geometry": {"type": "teapot", "size": 1.0},
    "model": "phong",
    "global_ambient": [0.2, 0.2, 0.2],
    "lights": [
        {"type": "directional", "direction": [-0.4, -0.6, -0.7], "ambient": [0.05, 0.05, 0.05],
         "diffuse": [0.6, 0.6, 0.6], "specular": [0.8, 0.8, 0.8]},
        {"type": "point", "position": [-2.5, 1.5, 2.5], "attenuation": [1, 0, 0.05],
         "diffuse": [0.5, 0.5, 0.5], "specular": [0.5, 0.5, 0.5]},
        {"type": "spot", "position": [3.0, 3.0, 2.0], "direction": [-3.0, -3.0, -2.0],
         "cutoff_deg": 30, "exponent": 4, "attenuation": [1, 0.02, 0],
         "diffuse": [0.4, 0.4, 0.5], "specular": [0.5, 0.5, 0.5]},
        {"type": "tube", "start": [-2.0, 2.5, -2.0], "end": [2.0, 2.5, -2.0], "samples": 16,
         "diffuse": [0.3, 0.3, 0.3], "specular": [0.6, 0.6, 0.6]},
    ],
    "material": {"name": "gold"},
}

WORKLOADS = ("W1", "W2", "W3")


def find_shared_file(relative: str) -> Path | None:
    """``shared/<relative>`` beside the source checkout or the working directory, if any."""
    here = Path(__file__).resolve()
    bases = [here.parents[3], here.parents[2], Path.cwd().parent, Path.cwd()]
    for base in bases:
        path = base / "shared" / relative
        if path.is_file():
            return path
    return None


def _resized(d: dict[str, Any], size: int | None) -> dict[str, Any]:
    d = copy.deepcopy(d)
    if size is not None:
        d.setdefault("image", {}).update(width=int(size), height=int(size))
    return d


def w1_scene_dict(size: int | None = None) -> tuple[dict[str, Any], str]:
    """W1's scene-file object (optionally at ``size``²) and where it came from (a path or
    ``"inline"``)."""
    path = find_shared_file("benchmarks/standard_sphere.json")
    if path is not None:
        return _resized(json.loads(path.read_text()), size), str(path)
    return _resized(W1_SCENE, size), "inline"


def w1_scene(size: int = 256) -> Scene:
    """W1's scene (``shared/benchmarks/standard_sphere.json`` when found, else the same
    scene inline), optionally at another image size."""
    from ..scene import load_scene, scene_from_dict

    path = find_shared_file("benchmarks/standard_sphere.json")
    if path is not None and size == 256:
        return load_scene(path)
    return scene_from_dict(w1_scene_dict(size)[0])


def w1_start() -> Material:
    """W1's published start as a :class:`Material` (alphas 1)."""
    from ..scene import material_from_dict

    return material_from_dict(W1_START)[0]


def w1_target(scene: Scene) -> np.ndarray:
    """The (H, W, 4) target image of ``scene``: its own material rendered in float64."""
    from ..render import render

    return np.asarray(render(scene, "float64"))


def w2_scene_dict(size: int | None = None) -> dict[str, Any]:
    """W2's scene-file object, optionally at ``size``²."""
    return _resized(W2_SCENE, size)


def w3_scene_dicts(size: int = 64, limit: int | None = None) -> list[dict[str, Any]]:
    """W3: one scene-file object per row of the material table (first ``limit`` rows),
    W1's sphere and lights at ``size``²."""
    from ..material import material_table

    base, _ = w1_scene_dict(size)
    rows = material_table()[:limit] if limit is not None else material_table()
    out = []
    for entry in rows:
        d = copy.deepcopy(base)
        d["material"] = {"name": entry.key}
        out.append(d)
    return out


def without_material(scene: Scene) -> Scene:
    """``scene`` with OpenGL's default material and no name, so that a fit of it does not
    start from the answer (``fit`` then starts from its neutral material)."""
    from ..scene import Material

    return scene.replace(material=Material(), material_name=None)


def material_vector(material: Material) -> np.ndarray:
    """The ten W1 parameters (ka, kd, ks RGB, shininess) of ``material``."""
    return np.concatenate([np.asarray(material.ambient)[:3], np.asarray(material.diffuse)[:3],
                           np.asarray(material.specular)[:3],
                           [float(material.shininess)]]).astype(float)


def material_from_vector(base: Material, theta) -> Material:
    """``base`` with ka, kd, ks RGB and shininess replaced by the 10-vector ``theta``
    (traceable: ``theta`` may be a JAX array)."""
    import dataclasses

    import jax.numpy as jnp

    def put(field, values):
        return jnp.asarray(field).at[:3].set(values)

    return dataclasses.replace(
        base, ambient=put(base.ambient, theta[0:3]), diffuse=put(base.diffuse, theta[3:6]),
        specular=put(base.specular, theta[6:9]), shininess=theta[9])


def max_relative_error(result, truth: Material, fitted_only: bool = False) -> float:
    """The largest relative error of the ten W1 parameters of a ``FitResult``
    (absolute where the truth is 0); ``fitted_only`` skips parameters the fit held."""
    from .._fit import params as P

    idx = P.indices(W1_PARAMS)
    err = relative_error(np.asarray(result.x)[idx], P.to_vector(truth)[idx])
    if fitted_only:
        err = err[np.asarray(result.free)[idx]]
    return float(np.max(err)) if err.size else float("nan")

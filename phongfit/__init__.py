"""phongfit: differentiable Blinn-Phong / Phong rendering and material fitting in JAX.

Importing phongfit enables JAX's 64-bit mode so that ``dtype="float64"`` works on
request; every phongfit computation casts explicitly, float32 by default.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from .camera import Camera  # noqa: E402
from .convert import (  # noqa: E402
    blinn_to_phong_exponent,
    convert_material,
    phong_to_blinn_exponent,
)
from .errors import InputError, PhongfitError  # noqa: E402
from .geometry.gbuffer import GBuffer  # noqa: E402
from .materials import get_material, material_table  # noqa: E402
from .render import compute_gbuffer, make_shader, render  # noqa: E402
from .scene import (  # noqa: E402
    DirectionalLight,
    ImageSpec,
    Material,
    Mesh,
    PointLight,
    Scene,
    Sphere,
    SpotLight,
    Teapot,
    TubeLight,
    default_scene,
    load_scene,
    save_scene,
    scene_from_dict,
    scene_to_dict,
)
from .shading import (  # noqa: E402
    blinn_phong_specular,
    phong_specular,
    shade,
    spot_factor,
)

__all__ = [
    "Camera",
    "DirectionalLight",
    "GBuffer",
    "ImageSpec",
    "InputError",
    "Material",
    "Mesh",
    "PhongfitError",
    "PointLight",
    "Scene",
    "Sphere",
    "SpotLight",
    "Teapot",
    "TubeLight",
    "blinn_phong_specular",
    "blinn_to_phong_exponent",
    "compute_gbuffer",
    "convert_material",
    "default_scene",
    "get_material",
    "load_scene",
    "make_shader",
    "material_table",
    "phong_specular",
    "phong_to_blinn_exponent",
    "render",
    "save_scene",
    "scene_from_dict",
    "scene_to_dict",
    "shade",
    "spot_factor",
]


def __getattr__(name: str):
    # phongfit.fit_batch without importing the fitter on `import phongfit`
    if name == "fit_batch":
        from .fit.batch import fit_batch

        return fit_batch
    raise AttributeError(f"module 'phongfit' has no attribute {name!r}")

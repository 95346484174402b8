"""phongfit: differentiable Blinn-Phong / Phong rendering and material fitting in JAX.

``import phongfit`` is cheap: the names below are loaded on first use (PEP 562 module
``__getattr__``), so a script that only renders never imports the fitter, and nothing
imports plotting or mesh libraries it does not use.  Importing phongfit changes no JAX
setting: ``dtype="float64"`` works on request inside phongfit's own calls (see
:mod:`phongfit._x64`), and every phongfit computation casts explicitly, float32 by default.
"""

from __future__ import annotations

import importlib
import sys
import types

from ._version import __version__

# public name -> the submodule that defines it
_LAZY = {
    "Camera": "camera",
    "blinn_to_phong_exponent": "convert",
    "convert_material": "convert",
    "phong_to_blinn_exponent": "convert",
    "InputError": "errors",
    "PhongfitError": "errors",
    "GBuffer": "geometry.gbuffer",
    "Material": "material",
    "get_material": "material",
    "material_table": "material",
    "compute_gbuffer": "render",
    "make_shader": "render",
    "render": "render",
    **{name: "scene" for name in (
        "DirectionalLight", "ImageSpec", "Mesh", "PointLight", "Scene", "Sphere",
        "SpotLight", "Teapot", "TubeLight", "default_scene", "load_scene", "save_scene",
        "scene_from_dict", "scene_to_dict")},
    **{name: "shading" for name in (
        "blinn_phong_specular", "phong_specular", "shade", "spot_factor")},
    "fit": "_fit.api",
    "fit_batch": "_fit.batch",
    "BatchError": "_fit.batch",
    "View": "_fit.objective",
    "load_view": "_fit.manifest",
    "FitResult": "_fit.result",
    "NEUTRAL_START": "_fit.settings",
    "SOLVERS": "_fit.solvers",
    "DEFAULT_SOLVER": "_fit.solvers",
    "PRESETS": "_fit.presets",
    "apply_preset": "_fit.presets",
    "read_image": "io",
    "write_image": "io",
    "enable_cache": "_cache",
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'phongfit' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later look-ups skip this hook
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))



_FUNCTIONS_OVER_MODULES = frozenset({"render"})


class _Package(types.ModuleType):
    """``phongfit.render`` is the function: importing the submodule of that name (which
    sets the package attribute) must not replace it; the submodule stays importable by
    name and in ``sys.modules``.  (The fitter's modules live in the private package
    ``phongfit._fit``, so the public name ``fit`` is only the function.)"""

    def __setattr__(self, name: str, value) -> None:
        if name in _FUNCTIONS_OVER_MODULES and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package

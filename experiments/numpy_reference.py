"""Shim: the independent NumPy reference renderer now lives in the package, as
:mod:`phongfit.benchmark.numpy_reference` (so ``phongfit bench`` has its baseline after a
plain ``pip install``).  Everything is re-exported here for the tests and scripts that
import ``experiments.numpy_reference``."""

from phongfit.benchmark.numpy_reference import (  # noqa: F401
    MIN_DISTANCE,
    camera_rays,
    intersect_sphere,
    light_contribution,
    light_nodes,
    look_at_matrix,
    material_values,
    ortho_matrix,
    perspective_matrix,
    reference_gbuffer,
    reference_render,
    reference_shade,
)

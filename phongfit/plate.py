"""Plate 17 of the OpenGL Programming Guide: the 24 ``teapots.c`` materials.

teapots.c draws ``glutSolidTeapot(1.0)`` at x ∈ {2, 6, 10, 14} (columns: gems,
metals, plastics, rubbers) and y ∈ {17, 14, 11, 8, 5, 2}, in an orthographic view
of [0, 16] × [0, 16·h/w], lit by one white directional light from (0, 3, 3) with
global ambient 0.2 and a non-local viewer (shared/data/README.md).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ._x64 import scoped
from .material import material_table
from .render import compute_gbuffer, render
from .scene import Camera, DirectionalLight, ImageSpec, Scene, Teapot

COLUMNS_X = (2.0, 6.0, 10.0, 14.0)
ROWS_Y = (17.0, 14.0, 11.0, 8.0, 5.0, 2.0)


def teapots_c_light() -> DirectionalLight:
    """GL_LIGHT0 of teapots.c: position (0, 3, 3, 0), i.e. light travelling along −(0, 3, 3)."""
    return DirectionalLight(direction=np.array([0.0, -3.0, -3.0]), ambient=np.zeros(3),
                            diffuse=np.ones(3), specular=np.ones(3))


def plate_scenes(width: int = 500, tessellation: int = 8) -> list[tuple[str, Scene]]:
    """One scene per teapot, in teapots.c order (column by column, top to bottom)."""
    height = int(round(1.2 * width))
    world_h = 16.0 * height / width
    camera = Camera(eye=(8.0, world_h / 2, 10.0), target=(8.0, world_h / 2, 0.0),
                    projection="orthographic", ortho_height=world_h)
    entries = [e for e in material_table() if e.list == "teapots.c"]
    scenes = []
    for i, entry in enumerate(entries):
        x, y = COLUMNS_X[i // 6], ROWS_Y[i % 6]
        translate = ((1.0, 0.0, 0.0, x), (0.0, 1.0, 0.0, y), (0.0, 0.0, 1.0, 0.0),
                     (0.0, 0.0, 0.0, 1.0))
        scenes.append((entry.key, Scene(
            geometry=Teapot(size=1.0, tessellation=tessellation, transform=translate),
            lights=(teapots_c_light(),), material=entry.material(), camera=camera,
            image=ImageSpec(width=width, height=height, background=(0.0, 0.0, 0.0, 1.0)),
            local_viewer=False, global_ambient=(0.2, 0.2, 0.2), material_name=entry.key)))
    return scenes


@scoped
def render_plate(width: int = 500, tessellation: int = 8,
                 on_teapot: Callable[[str], None] | None = None) -> np.ndarray:
    """The plate as one linear RGBA image (1.2·width × width): each teapot's covered
    pixels over a black background (the teapots do not overlap)."""
    plate = None
    for name, scene in plate_scenes(width, tessellation):
        image = np.asarray(render(scene))
        covered = compute_gbuffer(scene).coverage > 0
        plate = image if plate is None else np.where(covered[..., None], image, plate)
        if on_teapot is not None:
            on_teapot(name)
    return plate

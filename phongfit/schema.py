"""The scene file's JSON Schema (draft 2020-12), built from the library's own constants.

``phongfit schema`` prints it; ``docs/scene-format.md`` explains every field.  The schema
is generated rather than stored so that it cannot drift from the loader: the light and
geometry types, models and material names come from the same tables
:func:`phongfit.scene.scene_from_dict` checks against.  The loader stays the authority
on what the schema cannot say (a non-singular ``transform``, a non-zero direction, a
perfect-square ``samples_per_pixel``, a mesh file that exists, ``shading`` other than
"pixel" only on geometry with vertices); ``tests/test_schema.py``
checks that both accept every scene in the repository and agree on invalid ones.
"""

from __future__ import annotations

from typing import Any

SCHEMA_ID = "https://phongfit.invalid/scene.schema.json"


def _num(minimum: float | None = None, exclusive_minimum: float | None = None,
         **extra: Any) -> dict:
    out: dict[str, Any] = {"type": "number", **extra}
    if minimum is not None:
        out["minimum"] = minimum
    if exclusive_minimum is not None:
        out["exclusiveMinimum"] = exclusive_minimum
    return out


def _vec(sizes: tuple[int, ...], description: str, nonnegative: bool = False,
         default: list | None = None) -> dict:
    item = _num(0.0) if nonnegative else {"type": "number"}
    out: dict[str, Any] = {"type": "array", "items": item, "minItems": min(sizes),
                           "maxItems": max(sizes), "description": description}
    if default is not None:
        out["default"] = default
    return out


def _obj(properties: dict, required: tuple[str, ...] = (), description: str = "") -> dict:
    out: dict[str, Any] = {"type": "object", "properties": properties,
                           "additionalProperties": False}
    if required:
        out["required"] = list(required)
    if description:
        out["description"] = description
    return out


def _colours() -> dict:
    return {
        "ambient": _vec((3, 4), "RGB ambient colour (alpha ignored)", True, [0, 0, 0]),
        "diffuse": _vec((3, 4), "RGB diffuse colour (alpha ignored)", True, [1, 1, 1]),
        "specular": _vec((3, 4), "RGB specular colour (alpha ignored)", True, [1, 1, 1]),
    }


def _attenuation() -> dict:
    return _vec((3,), "[kc, kl, kq]: factor 1 / (kc + kl·d + kq·d²); not all zero", True,
                [1, 0, 0])


def scene_schema() -> dict:
    """The JSON Schema of a scene file (a JSON object; TOML files hold the same object)."""
    from .material import material_names
    from .scene import GEOMETRY_TYPES, LIGHT_TYPES, MODELS, SHADING_MODES

    def light(kind: str, props: dict, required: tuple[str, ...], description: str) -> dict:
        return _obj({"type": {"const": kind}, **props, **_colours()}, ("type", *required),
                    description)

    lights = {
        "directional": light("directional", {
            "direction": _vec((3,), "where the light travels: L = −direction/|direction|"),
        }, ("direction",), "a light at infinity"),
        "point": light("point", {
            "position": _vec((3,), "world position"),
            "attenuation": _attenuation(),
        }, ("position",), "the lecture's positional light"),
        "spot": light("spot", {
            "position": _vec((3,), "world position"),
            "direction": _vec((3,), "the cone's axis (non-zero)"),
            "cutoff_deg": {"type": "number", "default": 180, "description":
                           "cone half-angle in [0, 90], or 180 for no cone",
                           "anyOf": [{"minimum": 0, "maximum": 90}, {"const": 180}]},
            "exponent": _num(0.0, default=0, description="spot exponent e: factor c^e"),
            "attenuation": _attenuation(),
        }, ("position", "direction"), "a positional light restricted to a cone"),
        "tube": light("tube", {
            "start": _vec((3,), "one end of the segment"),
            "end": _vec((3,), "the other end"),
            "samples": {"type": "integer", "minimum": 1, "default": 16,
                        "description": "midpoint-rule quadrature nodes along the tube"},
            "attenuation": _attenuation(),
        }, ("start", "end"), "a distributed light: positional lights along a segment, "
                             "colours are the totals"),
    }
    assert set(lights) == set(LIGHT_TYPES), "schema and loader disagree on light types"

    transform = {"type": "array", "minItems": 4, "maxItems": 4, "description":
                 "4×4 affine matrix, row-major, applied to the geometry (3×3 part non-singular)",
                 "items": {"type": "array", "items": {"type": "number"},
                           "minItems": 4, "maxItems": 4}}
    geometries = {
        "sphere": _obj({"type": {"const": "sphere"},
                        "center": _vec((3,), "centre", default=[0, 0, 0]),
                        "radius": _num(exclusive_minimum=0.0, default=1),
                        "transform": transform}, ("type",), "an analytic sphere (exact normals)"),
        "teapot": _obj({"type": {"const": "teapot"},
                        "size": _num(exclusive_minimum=0.0, default=1,
                                     description="glutSolidTeapot(size)"),
                        "tessellation": {"type": "integer", "minimum": 1, "default": 10,
                                         "description": "grid steps per Bézier patch side"},
                        "transform": transform}, ("type",), "Newell's Utah teapot"),
        "mesh": _obj({"type": {"const": "mesh"},
                      "path": {"type": "string", "minLength": 1, "description":
                               "a file trimesh loads (OBJ, PLY, GLB, STL); relative to the "
                               "scene file's folder"},
                      "crease_deg": {"type": "number", "minimum": 0, "maximum": 180,
                                     "default": 30, "description":
                                     "files without normals: vertex normals are averaged "
                                     "only across edges flatter than this angle"},
                      "transform": transform}, ("type", "path"), "a triangle mesh"),
    }
    assert set(geometries) == set(GEOMETRY_TYPES), "schema and loader disagree on geometries"

    rgba = (3, 4)
    material = _obj({
        "name": {"type": "string", "examples": material_names(),
                 "description": "a built-in table entry (`phongfit materials`; case is "
                                "ignored); explicit fields override it"},
        "ambient": _vec(rgba, "RGBA ka (alpha default 1)", True, [0.2, 0.2, 0.2, 1]),
        "diffuse": _vec(rgba, "RGBA kd; the output alpha is kd's alpha", True,
                        [0.8, 0.8, 0.8, 1]),
        "specular": _vec(rgba, "RGBA ks", True, [0, 0, 0, 1]),
        "shininess": _num(0.0, default=0, description="the exponent n"),
        "emission": _vec(rgba, "RGB ke (alpha ignored)", True, [0, 0, 0]),
    }, description="glMaterial; omitted fields take OpenGL's defaults (for fit: the start)")

    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "phongfit scene",
        "description": "One view: camera, geometry, lights, material and lighting switches "
                       "(OpenGL fixed-function semantics; see docs/scene-format.md).",
        "type": "object",
        "additionalProperties": False,
        "required": ["geometry", "lights"],
        "properties": {
            "image": _obj({
                "width": {"type": "integer", "minimum": 1, "default": 256},
                "height": {"type": "integer", "minimum": 1, "default": 256},
                "background": _vec((3, 4), "RGBA of uncovered pixels (alpha default 1 when "
                                   "3 numbers are given)", default=[0, 0, 0, 0]),
                "samples_per_pixel": {"type": "integer", "minimum": 1, "default": 1,
                                      "description": "a perfect square: k×k samples a pixel"},
            }),
            "camera": _obj({
                "eye": _vec((3,), "camera position", default=[0, 0, 5]),
                "target": _vec((3,), "look-at point (≠ eye)", default=[0, 0, 0]),
                "up": _vec((3,), "up hint (not parallel to the view)", default=[0, 1, 0]),
                "fov_y_deg": _num(exclusive_minimum=0.0, exclusiveMaximum=180, default=30,
                                  description="vertical field of view, in (0, 180)"),
                "projection": {"enum": ["perspective", "orthographic"],
                               "default": "perspective"},
                "ortho_height": _num(exclusive_minimum=0.0, default=2.5,
                                     description="full view height (orthographic)"),
            }, description="gluLookAt + gluPerspective (or an orthographic view)"),
            "geometry": {"oneOf": list(geometries.values())},
            "model": {"enum": list(MODELS), "default": "blinn-phong"},
            "shading": {"enum": list(SHADING_MODES), "default": "pixel", "description":
                        "where the lighting equation is evaluated: per pixel, per vertex "
                        "and interpolated (GL_SMOOTH), or per triangle at its last vertex "
                        "(GL_FLAT); vertex and flat need a mesh or the teapot"},
            "local_viewer": {"type": "boolean", "default": True,
                             "description": "V towards the eye per point (GL_LIGHT_MODEL_"
                                            "LOCAL_VIEWER); false: the camera's backward axis"},
            "clamp": {"type": "boolean", "default": False,
                      "description": "clamp covered pixels' RGBA to [0, 1] as OpenGL does"},
            "global_ambient": _vec((3, 4), "A_global, RGB", True, [0.2, 0.2, 0.2]),
            "lights": {"type": "array", "items": {"oneOf": list(lights.values())}},
            "material": material,
        },
    }

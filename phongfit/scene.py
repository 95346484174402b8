"""Scene description: material, lights, camera, geometry; scene files (JSON / TOML).

Materials and lights are immutable pytrees (``equinox.Module``) whose array
leaves are what shading differentiates; everything structural (light types,
tube sample counts, spot cutoffs, image size, flags) is static.  The semantics
are OpenGL's fixed-function lighting as written in DESIGN.md.

Scene files are validated strictly: an unknown field, a wrong vector length, a
negative radius or a NaN raise :class:`~phongfit.errors.InputError` with the
field's path, e.g. ``lights[1].attenuation: expected 3 numbers, got 2``.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ._pytree import Module, static_field
from .camera import Camera
from .errors import InputError
from .material import RGB, Material, Scalar, Vec3, get_material
from .validate import number, short

MODELS = ("blinn-phong", "phong")
SHADING_MODES = ("pixel", "vertex", "flat")
SPHERE_SHADING_HINT = ("the analytic sphere has no vertices; make a mesh with "
                       "'phongfit mesh sphere --stacks T --slices S -o s.obj' and use "
                       '{"type": "mesh", "path": "s.obj"}')


# --------------------------------------------------------------------------- lights


class DirectionalLight(Module):
    """A light at infinity; ``direction`` is where its light travels: L = −direction/|direction|."""

    direction: Vec3
    ambient: RGB
    diffuse: RGB
    specular: RGB


class PointLight(Module):
    """A positional light with attenuation 1 / (kc + kl·d + kq·d²)."""

    position: Vec3
    attenuation: Vec3  # (kc, kl, kq)
    ambient: RGB
    diffuse: RGB
    specular: RGB


class SpotLight(Module):
    """A positional light restricted to a cone about ``direction``.

    ``cutoff_deg`` is static: it is a hard threshold (its derivative is zero almost
    everywhere), and 180 means "no cone" so the spot code is not traced at all.
    """

    position: Vec3
    direction: Vec3
    exponent: Scalar
    attenuation: Vec3  # (kc, kl, kq)
    ambient: RGB
    diffuse: RGB
    specular: RGB
    cutoff_deg: float = static_field(default=180.0)


class TubeLight(Module):
    """A distributed light: positional lights spread uniformly along segment a→b.

    Its colours are the totals over the tube.  Quadrature is the midpoint rule with
    ``samples`` nodes at a + (k + ½)/samples·(b − a), each carrying 1/samples of the
    colours; its error falls as O(samples⁻²) (measured in ``tests/test_render.py``).
    """

    start: Vec3
    end: Vec3
    attenuation: Vec3  # (kc, kl, kq)
    ambient: RGB
    diffuse: RGB
    specular: RGB
    samples: int = static_field(default=16)


Light = DirectionalLight | PointLight | SpotLight | TubeLight
LIGHT_TYPES = {
    "directional": DirectionalLight,
    "point": PointLight,
    "spot": SpotLight,
    "tube": TubeLight,
}
_LIGHT_NAMES = {cls: name for name, cls in LIGHT_TYPES.items()}


# --------------------------------------------------------------------------- geometry & image


@dataclass(frozen=True)
class Sphere:
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 1.0
    transform: tuple | None = None


@dataclass(frozen=True)
class Teapot:
    """Newell's teapot placed as ``glutSolidTeapot(size)``; ``tessellation`` per patch side."""

    size: float = 1.0
    tessellation: int = 10
    transform: tuple | None = None


@dataclass(frozen=True)
class Mesh:
    """Any triangle mesh trimesh loads (OBJ, PLY, GLB, STL), with the file's normals, or
    (files without normals) vertex normals split at edges sharper than ``crease_deg``."""

    path: str = ""
    transform: tuple | None = None
    crease_deg: float = 30.0


Geometry = Sphere | Teapot | Mesh
GEOMETRY_TYPES = {"sphere": Sphere, "teapot": Teapot, "mesh": Mesh}


@dataclass(frozen=True)
class ImageSpec:
    width: int = 256
    height: int = 256
    background: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    samples_per_pixel: int = 1


@dataclass(frozen=True)
class Scene:
    """Everything needed to render one view."""

    geometry: Geometry
    lights: tuple[Light, ...]
    material: Material = field(default_factory=Material)
    camera: Camera = field(default_factory=Camera)
    image: ImageSpec = field(default_factory=ImageSpec)
    model: str = "blinn-phong"
    local_viewer: bool = True
    clamp: bool = False
    global_ambient: tuple[float, float, float] = (0.2, 0.2, 0.2)
    material_name: str | None = None
    shading: str = "pixel"  # "pixel" (per fragment), "vertex" (GL_SMOOTH) or "flat" (GL_FLAT)

    def replace(self, **changes) -> Scene:
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return scene_to_dict(self)


# --------------------------------------------------------------------------- validation helpers


def _tolist(x) -> list[float]:
    return [float(v) for v in np.asarray(x).reshape(-1)]


MAX_MAGNITUDE = 1e12  # no scene quantity is larger: beyond it products overflow (1e308²)


def _number(value, path: str, *, minimum: float | None = None, integer: bool = False) -> float:
    """A scene number: finite, |x| <= MAX_MAGNITUDE, at least ``minimum`` (:func:`number`)."""
    return number(value, path, lo=minimum, integer=integer, max_magnitude=MAX_MAGNITUDE)


def _vector(value, path: str, sizes: tuple[int, ...], *, nonnegative: bool = False) -> np.ndarray:
    if not isinstance(value, (list, tuple)):
        raise InputError(f"{path}: expected a list of {' or '.join(map(str, sizes))} numbers")
    if len(value) not in sizes:
        want = " or ".join(map(str, sizes))
        raise InputError(f"{path}: expected {want} numbers, got {len(value)}")
    out = np.array([_number(v, f"{path}[{i}]") for i, v in enumerate(value)], float)
    if nonnegative and np.any(out < 0):
        raise InputError(f"{path}: values must be non-negative, got {list(value)}")
    return out


def _floats(v) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


def _rgba(value, path: str, default_alpha: float = 1.0) -> np.ndarray:
    v = _vector(value, path, (3, 4), nonnegative=True)
    return np.append(v, default_alpha) if v.size == 3 else v


def _check_fields(d: dict, allowed: set[str], path: str) -> None:
    if not isinstance(d, dict):
        raise InputError(f"{path or 'scene'}: expected an object, got {type(d).__name__}")
    for key in d:
        if key not in allowed:
            where = f"{path}.{key}" if path else key
            raise InputError(f"{where}: unknown field (allowed: {', '.join(sorted(allowed))})")


def _transform(value, path: str) -> tuple | None:
    if value is None:
        return None
    try:
        m = np.asarray(value, dtype=object)
    except (ValueError, TypeError, RecursionError):
        m = np.empty(0)
    if m.shape != (4, 4) or not all(isinstance(r, (list, tuple)) for r in value):
        raise InputError(f"{path}: expected a 4x4 matrix (row-major list of 4 rows)")
    rows = tuple(tuple(_number(x, f"{path}[{i}][{j}]") for j, x in enumerate(r))
                 for i, r in enumerate(value))
    if rows[3] != (0, 0, 0, 1):
        raise InputError(f"{path}: must be affine: the last row must be [0, 0, 0, 1], got "
                         f"{list(rows[3])}")
    # singular relative to its size: a uniform scale by 1e-5 (det 1e-15) is a transform
    lin = np.array(rows)[:3, :3]
    if abs(np.linalg.det(lin)) <= 1e-12 * float(np.max(np.abs(lin))) ** 3:
        raise InputError(f"{path}: the 3x3 part is singular")
    return rows


# --------------------------------------------------------------------------- parsing


def material_from_dict(d: dict | None, path: str = "material") -> tuple[Material, str | None]:
    """A material from ``{"name": ...}`` and/or explicit fields; returns (material, name)."""
    d = {} if d is None else d
    _check_fields(d, {"name", "ambient", "diffuse", "specular", "shininess", "emission"}, path)
    name = d.get("name")
    if name is not None:
        if not isinstance(name, str):
            raise InputError(f"{path}.name: expected a string")
        try:
            base = get_material(name)
        except InputError as e:
            raise InputError(f"{path}.name: {e}") from None
    else:
        base = Material()
    kw = {}
    for key in ("ambient", "diffuse", "specular"):
        if key in d:
            kw[key] = _rgba(d[key], f"{path}.{key}")
    if "shininess" in d:
        kw["shininess"] = np.array(_number(d["shininess"], f"{path}.shininess", minimum=0.0))
    if "emission" in d:
        kw["emission"] = _vector(d["emission"], f"{path}.emission", (3, 4), nonnegative=True)[:3]
    return replace(base, **kw), name


def _attenuation(d: dict, path: str) -> np.ndarray:
    att = _vector(d.get("attenuation", [1.0, 0.0, 0.0]), f"{path}.attenuation", (3,),
                  nonnegative=True)
    if att.sum() <= 0:
        raise InputError(f"{path}.attenuation: at least one of kc, kl, kq must be positive")
    return att


def _direction(value, path: str) -> np.ndarray:
    v = _vector(value, path, (3,))
    if np.linalg.norm(v) == 0:
        raise InputError(f"{path}: must be a non-zero vector")
    return v


def light_from_dict(d: dict, path: str) -> Light:
    """One light from its scene-file object."""
    if not isinstance(d, dict):
        raise InputError(f"{path}: expected an object")
    kind = d.get("type")
    if not isinstance(kind, str) or kind not in LIGHT_TYPES:
        raise InputError(f"{path}.type: expected one of {', '.join(LIGHT_TYPES)}, got "
                         f"{short(kind)}")
    colours = {"ambient": [0.0, 0.0, 0.0], "diffuse": [1.0, 1.0, 1.0], "specular": [1.0, 1.0, 1.0]}
    common = {"type", "ambient", "diffuse", "specular"}
    extra = {
        "directional": {"direction"},
        "point": {"position", "attenuation"},
        "spot": {"position", "direction", "cutoff_deg", "exponent", "attenuation"},
        "tube": {"start", "end", "samples", "attenuation"},
    }[kind]
    _check_fields(d, common | extra, path)
    for key in extra - {"attenuation", "cutoff_deg", "exponent", "samples"}:
        if key not in d:
            raise InputError(f"{path}.{key}: required for a {kind} light")
    cols = {k: _vector(d.get(k, v), f"{path}.{k}", (3, 4), nonnegative=True)[:3]
            for k, v in colours.items()}
    if kind == "directional":
        return DirectionalLight(direction=_direction(d["direction"], f"{path}.direction"), **cols)
    if kind == "point":
        return PointLight(position=_vector(d["position"], f"{path}.position", (3,)),
                          attenuation=_attenuation(d, path), **cols)
    if kind == "spot":
        cutoff = _number(d.get("cutoff_deg", 180.0), f"{path}.cutoff_deg")
        if not (0.0 <= cutoff <= 90.0 or cutoff == 180.0):
            raise InputError(f"{path}.cutoff_deg: must be in [0, 90] or exactly 180, got {cutoff}")
        return SpotLight(
            position=_vector(d["position"], f"{path}.position", (3,)),
            direction=_direction(d["direction"], f"{path}.direction"),
            exponent=np.array(_number(d.get("exponent", 0.0), f"{path}.exponent", minimum=0.0)),
            attenuation=_attenuation(d, path), cutoff_deg=cutoff, **cols)
    return TubeLight(
        start=_vector(d["start"], f"{path}.start", (3,)),
        end=_vector(d["end"], f"{path}.end", (3,)),
        attenuation=_attenuation(d, path),
        samples=_number(d.get("samples", 16), f"{path}.samples", minimum=1, integer=True),
        **cols)


def geometry_from_dict(d: dict, base_dir: Path | None = None) -> Geometry:
    path = "geometry"
    if not isinstance(d, dict):
        raise InputError(f"{path}: expected an object")
    kind = d.get("type")
    if not isinstance(kind, str) or kind not in GEOMETRY_TYPES:
        raise InputError(f"{path}.type: expected one of {', '.join(GEOMETRY_TYPES)}, got "
                         f"{short(kind)}")
    allowed = {"sphere": {"center", "radius"}, "teapot": {"size", "tessellation"},
               "mesh": {"path", "crease_deg"}}[kind] | {"type", "transform"}
    _check_fields(d, allowed, path)
    transform = _transform(d.get("transform"), f"{path}.transform")
    if kind == "sphere":
        radius = _number(d.get("radius", 1.0), f"{path}.radius")
        if radius <= 0:
            raise InputError(f"{path}.radius: must be positive, got {radius}")
        center = _floats(_vector(d.get("center", [0, 0, 0]), f"{path}.center", (3,)))
        return Sphere(center=center, radius=radius, transform=transform)
    if kind == "teapot":
        size = _number(d.get("size", 1.0), f"{path}.size")
        if size <= 0:
            raise InputError(f"{path}.size: must be positive, got {size}")
        tess = _number(d.get("tessellation", 10), f"{path}.tessellation", minimum=1, integer=True)
        return Teapot(size=size, tessellation=tess, transform=transform)
    mesh_path = d.get("path")
    if not isinstance(mesh_path, str) or not mesh_path:
        raise InputError(f"{path}.path: required for a mesh (a file trimesh can load)")
    if "\0" in mesh_path:  # names no file (and a raw NUL does not belong in a message)
        raise InputError(f"{path}.path: the mesh path contains a NUL byte: "
                         f"{mesh_path.replace(chr(0), chr(92) + '0')}")
    p = Path(mesh_path)
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    if not p.is_file():
        raise InputError(f"{path}.path: mesh file not found: {mesh_path}")
    crease = _number(d.get("crease_deg", 30.0), f"{path}.crease_deg", minimum=0.0)
    if crease > 180.0:
        raise InputError(f"{path}.crease_deg: must be in [0, 180], got {crease}")
    return Mesh(path=str(p), transform=transform, crease_deg=crease)


def camera_from_dict(d: dict) -> Camera:
    path = "camera"
    _check_fields(d, {"eye", "target", "up", "fov_y_deg", "projection", "ortho_height"}, path)
    proj = d.get("projection", "perspective")
    if proj not in ("perspective", "orthographic"):
        raise InputError(f"{path}.projection: expected 'perspective' or 'orthographic', "
                         f"got {proj!r}")
    fov = _number(d.get("fov_y_deg", 30.0), f"{path}.fov_y_deg")
    if not 0 < fov < 180:
        raise InputError(f"{path}.fov_y_deg: must be in (0, 180), got {fov}")
    height = _number(d.get("ortho_height", 2.5), f"{path}.ortho_height")
    if height <= 0:
        raise InputError(f"{path}.ortho_height: must be positive, got {height}")
    try:
        return Camera(
            eye=_floats(_vector(d.get("eye", [0, 0, 5]), f"{path}.eye", (3,))),
            target=_floats(_vector(d.get("target", [0, 0, 0]), f"{path}.target", (3,))),
            up=_floats(_vector(d.get("up", [0, 1, 0]), f"{path}.up", (3,))),
            fov_y_deg=fov, projection=proj, ortho_height=height)
    except ValueError as e:
        if isinstance(e, InputError):
            raise
        raise InputError(str(e)) from None


def image_from_dict(d: dict) -> ImageSpec:
    path = "image"
    _check_fields(d, {"width", "height", "background", "samples_per_pixel"}, path)
    w = _number(d.get("width", 256), f"{path}.width", minimum=1, integer=True)
    h = _number(d.get("height", 256), f"{path}.height", minimum=1, integer=True)
    bg = _vector(d.get("background", [0, 0, 0, 0]), f"{path}.background", (3, 4))
    bg = np.append(bg, 1.0) if bg.size == 3 else bg
    spp = _number(d.get("samples_per_pixel", 1), f"{path}.samples_per_pixel", minimum=1,
                  integer=True)
    if int(round(math.sqrt(spp))) ** 2 != spp:
        raise InputError(f"{path}.samples_per_pixel: must be a perfect square, got {spp}")
    return ImageSpec(width=w, height=h, background=_floats(bg), samples_per_pixel=spp)


_TOP_LEVEL = {"image", "camera", "geometry", "model", "local_viewer", "clamp", "global_ambient",
              "lights", "material", "shading"}


def check_shading(shading, geometry: Geometry) -> str:
    """``shading`` validated against ``geometry`` (vertex/flat need a mesh's vertices)."""
    if shading not in SHADING_MODES:
        raise InputError(f"shading: expected one of {', '.join(SHADING_MODES)}, got {shading!r}")
    if shading != "pixel" and isinstance(geometry, Sphere):
        raise InputError(f"shading: {shading!r} needs a mesh: {SPHERE_SHADING_HINT}")
    return shading


def scene_from_dict(d: dict, base_dir: str | os.PathLike | None = None) -> Scene:
    """Validate a scene-file object (DESIGN.md) and build a :class:`Scene`."""
    _check_fields(d, _TOP_LEVEL, "")
    if "geometry" not in d:
        raise InputError("geometry: required")
    if "lights" not in d:
        raise InputError("lights: required (a list, possibly empty)")
    if not isinstance(d["lights"], list):
        raise InputError("lights: expected a list")
    model = d.get("model", "blinn-phong")
    if not isinstance(model, str) or model not in MODELS:
        raise InputError(f"model: expected 'blinn-phong' or 'phong', got {short(model)}")
    for key in ("local_viewer", "clamp"):
        if key in d and not isinstance(d[key], bool):
            raise InputError(f"{key}: expected true or false, got {d[key]!r}")
    ga = _vector(d.get("global_ambient", [0.2, 0.2, 0.2]), "global_ambient", (3, 4),
                 nonnegative=True)[:3]
    material, name = material_from_dict(d.get("material"))
    geometry = geometry_from_dict(d["geometry"], Path(base_dir) if base_dir else None)
    return Scene(
        geometry=geometry,
        lights=tuple(light_from_dict(x, f"lights[{i}]") for i, x in enumerate(d["lights"])),
        material=material,
        camera=camera_from_dict(d.get("camera", {})),
        image=image_from_dict(d.get("image", {})),
        model=model,
        local_viewer=d.get("local_viewer", True),
        clamp=d.get("clamp", False),
        global_ambient=tuple(float(x) for x in ga),
        material_name=name,
        shading=check_shading(d.get("shading", "pixel"), geometry),
    )


def load_scene(path: str | os.PathLike) -> Scene:
    """Read a JSON or TOML scene file (by extension; ``.toml`` is TOML, anything else JSON)."""
    from .limits import read_regular_text

    p = Path(path)
    text = read_regular_text(p, "scene file")
    try:
        data = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        raise InputError(f"{path}: malformed scene file: {' '.join(str(e).split())}") from None
    except RecursionError:
        raise InputError(f"{path}: malformed scene file: nested too deeply") from None
    except ValueError as e:  # e.g. an integer beyond the digit limit
        raise InputError(f"{path}: malformed scene file: {' '.join(str(e).split())}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: a scene file holds one object")
    return scene_from_dict(unwrap_render_record(data), base_dir=p.parent)


RECORD_FIELDS = frozenset({"phongfit_version", "scene", "material_name"})
"""The keys of the record ``phongfit render`` stores with an image (header or sidecar)."""


def unwrap_render_record(data: dict) -> dict:
    """The scene of a render's record (``{"phongfit_version", "scene", ...}``), else ``data``.

    So that a render's sidecar ``out.png.json`` is usable as a scene file as it is.  A
    dict is taken as a record only when it has ``phongfit_version`` and ``scene`` and
    nothing but record keys; anything else is validated as a scene (and an unknown
    field is still an error).
    """
    if "phongfit_version" in data and isinstance(data.get("scene"), dict) \
            and set(data) <= RECORD_FIELDS:
        return data["scene"]
    return data


# --------------------------------------------------------------------------- serialising


def light_to_dict(light: Light) -> dict:
    out: dict[str, Any] = {"type": _LIGHT_NAMES[type(light)]}
    for name in ("direction", "position", "start", "end"):
        if hasattr(light, name):
            out[name] = _tolist(getattr(light, name))
    if isinstance(light, SpotLight):
        out["cutoff_deg"] = float(light.cutoff_deg)
        out["exponent"] = float(light.exponent)
    if isinstance(light, TubeLight):
        out["samples"] = int(light.samples)
    if hasattr(light, "attenuation"):
        out["attenuation"] = _tolist(light.attenuation)
    for name in ("ambient", "diffuse", "specular"):
        out[name] = _tolist(getattr(light, name))
    return out


def geometry_to_dict(g: Geometry) -> dict:
    if isinstance(g, Sphere):
        out = {"type": "sphere", "center": list(g.center), "radius": g.radius}
    elif isinstance(g, Teapot):
        out = {"type": "teapot", "size": g.size, "tessellation": g.tessellation}
    else:
        out = {"type": "mesh", "path": g.path}
        if g.crease_deg != 30.0:
            out["crease_deg"] = g.crease_deg
    if g.transform is not None:
        out["transform"] = [list(r) for r in g.transform]
    return out


def scene_to_dict(scene: Scene) -> dict:
    """The scene-file object of ``scene`` (round-trips through :func:`scene_from_dict`)."""
    cam = scene.camera
    return {
        "image": {"width": scene.image.width, "height": scene.image.height,
                  "background": list(scene.image.background),
                  "samples_per_pixel": scene.image.samples_per_pixel},
        "camera": {"eye": list(cam.eye), "target": list(cam.target), "up": list(cam.up),
                   "fov_y_deg": cam.fov_y_deg, "projection": cam.projection,
                   "ortho_height": cam.ortho_height},
        "geometry": geometry_to_dict(scene.geometry),
        "model": scene.model,
        "local_viewer": scene.local_viewer,
        "clamp": scene.clamp,
        "shading": scene.shading,
        "global_ambient": list(scene.global_ambient),
        "lights": [light_to_dict(x) for x in scene.lights],
        "material": scene.material.to_dict(),
    }


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float, np.integer, np.floating)):
        return repr(v.item() if isinstance(v, np.generic) else v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(d: dict) -> str:
    """Minimal TOML writer for scene objects (tables, arrays of tables, scalars, arrays)."""
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items()
             if not isinstance(v, dict) and not (isinstance(v, list) and v and
                                                 isinstance(v[0], dict))]
    for k, v in d.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{k}]]"] + [f"{kk} = {_toml_value(vv)}"
                                             for kk, vv in item.items()]
    return "\n".join(lines) + "\n"


def save_scene(scene: Scene, path: str | os.PathLike) -> None:
    """Write ``scene`` as JSON, or TOML when the path ends in ``.toml`` (atomically)."""
    from .io import atomic_write_text

    d = scene_to_dict(scene)
    text = to_toml(d) if str(path).lower().endswith(".toml") else json.dumps(d, indent=2) + "\n"
    atomic_write_text(path, text)


def default_scene() -> Scene:
    """The built-in default scene: a gold Utah teapot under a key, a fill spot and a rim tube."""
    return scene_from_dict({
        "image": {"width": 384, "height": 288},
        "camera": {"eye": [0.0, 1.6, 4.6], "target": [0.0, 0.1, 0.0], "fov_y_deg": 35},
        "geometry": {"type": "teapot", "size": 1.0, "tessellation": 12},
        "global_ambient": [0.2, 0.2, 0.2],
        "lights": [
            {"type": "directional", "direction": [-0.4, -0.6, -0.7],
             "diffuse": [0.8, 0.8, 0.8], "specular": [1, 1, 1]},
            {"type": "spot", "position": [3.0, 3.0, 2.0], "direction": [-3.0, -3.0, -2.0],
             "cutoff_deg": 30, "exponent": 4, "diffuse": [0.4, 0.4, 0.5],
             "specular": [0.5, 0.5, 0.5]},
            {"type": "tube", "start": [-2.0, 2.5, -2.0], "end": [2.0, 2.5, -2.0], "samples": 8,
             "diffuse": [0.3, 0.3, 0.3], "specular": [0.6, 0.6, 0.6]},
        ],
        "material": {"name": "gold"},
    })

"""An independent NumPy float64 reference of DESIGN.md's lighting equation.

Written from the text of ``shared/DESIGN.md`` (the lighting-equation and camera
sections), not from :mod:`phongfit.shading`, so the two can check each other.
Only the built-in material table is borrowed from phongfit (``{"name": ...}``).

It lives in the package (``phongfit.benchmark``) so that ``phongfit bench`` has its
NumPy baseline after a plain ``pip install``.  Its scope is what it checks: one
untransformed sphere, one sample per pixel (any light type, both models, both
projections); other scenes are refused with a ``ValueError``.

Entry points:

* :func:`reference_render` — a whole image of a sphere scene: its own camera
  (explicit ``gluLookAt`` and ``gluPerspective`` / ``glOrtho`` matrices, pixel
  centres unprojected through their inverse; row 0 at the top), its own
  ray–sphere intersection, then :func:`reference_shade`.
* :func:`reference_shade` — the lighting equation for surface samples
  ``P, N, V`` given as ``(n, 3)`` arrays, vectorised over samples.  It is the
  NumPy forward baseline of ``phongfit bench``.
* :func:`light_nodes` — the same light sources as point-like nodes (weight
  att·spot, N·L, specular base, colours), from which the SciPy baseline
  (:mod:`phongfit.benchmark.baseline`) builds its analytic Jacobian.

The equation (DESIGN.md)::

    rgb   = ke + ka ⊙ A_global
            + Σ_i att_i · spot_i · (ka ⊙ La_i + max(N·L_i, 0) kd ⊙ Ld_i + f_i s_i ks ⊙ Ls_i)
    alpha = kd.alpha

with att = 1/(kc + kl d + kq d²) (d ≥ 1e-6), the OpenGL spot rule, f = [N·L > 0],
Blinn-Phong s = max(N·H, 0)^n or Phong s = max(R·V, 0)^n, and tube lights as
``samples`` point lights at a + (k + ½)/N (b − a), each with 1/N of the colours.
Powers use NumPy's own semantics (``0.0 ** 0.0 == 1``, ``0.0 ** n == 0`` for n > 0).
Where L = −V exactly the half vector is undefined; H = N is used there.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

MIN_DISTANCE = 1e-6  # DESIGN.md: d is clamped below at 1e-6

# ----------------------------------------------------------------------------- scene defaults


def _rgba(values: Any, default: float) -> np.ndarray:
    """An RGBA colour from 3 or 4 numbers (alpha 1 when omitted) or a grey default."""
    if values is None:
        return np.array([default, default, default, 1.0])
    v = np.asarray(values, dtype=float)
    return np.append(v, 1.0) if v.size == 3 else v.copy()


def material_values(scene: dict) -> dict[str, np.ndarray]:
    """The material as plain arrays: ambient, diffuse, specular (RGBA), shininess, emission.

    ``{"name": ...}`` is looked up in phongfit's material table; explicit fields
    override it; omitted fields take glMaterial's defaults (ambient 0.2, diffuse 0.8,
    specular 0, emission 0, shininess 0).
    """
    spec = dict(scene.get("material") or {})
    out = {
        "ambient": _rgba(None, 0.2),
        "diffuse": _rgba(None, 0.8),
        "specular": _rgba(None, 0.0),
        "shininess": 0.0,
        "emission": np.zeros(3),
    }
    if "name" in spec:
        from phongfit.material import get_entry

        entry = get_entry(spec["name"])
        out["ambient"] = np.array(entry.ambient, float)
        out["diffuse"] = np.array(entry.diffuse, float)
        out["specular"] = np.array(entry.specular, float)
        out["shininess"] = float(entry.shininess)
    for key in ("ambient", "diffuse", "specular"):
        if key in spec:
            out[key] = _rgba(spec[key], 0.0)
    if "shininess" in spec:
        out["shininess"] = float(spec["shininess"])
    if "emission" in spec:
        out["emission"] = np.asarray(spec["emission"], float)[:3]
    return out


def _light_colours(light: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ambient, diffuse, specular) RGB of a light; defaults black, white, white."""
    ambient = np.asarray(light.get("ambient", [0.0, 0.0, 0.0]), float)[:3]
    diffuse = np.asarray(light.get("diffuse", [1.0, 1.0, 1.0]), float)[:3]
    specular = np.asarray(light.get("specular", [1.0, 1.0, 1.0]), float)[:3]
    return ambient, diffuse, specular


def _unit(v: Any) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _cos_deg(angle_deg: float) -> float:
    """cos of an angle in degrees, exact at 0 and 90 (the spot rule compares with it)."""
    if angle_deg == 90.0:
        return 0.0
    if angle_deg == 0.0:
        return 1.0
    return math.cos(math.radians(angle_deg))


# ----------------------------------------------------------------------------- one light


def _positional_terms(P: np.ndarray, position: np.ndarray,
                      attenuation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors L (n, 3) from the points towards ``position`` and att (n,) (DESIGN.md:
    d ≥ 1e-6 in the attenuation)."""
    to_light = position[None, :] - P
    d = np.linalg.norm(to_light, axis=1)
    # L is the unit vector for any d > 0 (0 when the light sits on the point); only the
    # attenuation sees d clamped at MIN_DISTANCE
    L = np.divide(to_light, d[:, None], out=np.zeros_like(to_light), where=d[:, None] > 1e-12)
    d = np.maximum(d, MIN_DISTANCE)
    kc, kl, kq = attenuation
    att = 1.0 / (kc + kl * d + kq * d * d)
    return L, att


def _spot_factor(L: np.ndarray, light: dict) -> np.ndarray:
    """OpenGL: c = max(−L·D, 0); c^e if c ≥ cos(cutoff) else 0; cutoff 180 → 1."""
    cutoff = float(light.get("cutoff_deg", 180.0))
    if cutoff == 180.0:
        return np.ones(L.shape[0])
    exponent = float(light.get("exponent", 0.0))
    D = _unit(light["direction"])
    c = np.maximum(-(L @ D), 0.0)
    return np.where(c >= _cos_deg(cutoff), c**exponent, 0.0)


def _specular_base(N: np.ndarray, L: np.ndarray, V: np.ndarray, model: str) -> np.ndarray:
    """max(N·H, 0) (Blinn-Phong) or max(R·V, 0) (Phong) per sample."""
    NdotL = np.sum(N * L, axis=1)
    if model == "phong":
        R = 2.0 * NdotL[:, None] * N - L
        return np.maximum(np.sum(R * V, axis=1), 0.0)
    half = L + V
    length = np.linalg.norm(half, axis=1)
    degenerate = length < 1e-12  # L = −V: H is undefined, take H = N
    H = np.where(degenerate[:, None], N, half / np.where(degenerate, 1.0, length)[:, None])
    return np.maximum(np.sum(N * H, axis=1), 0.0)


def _one_source(N: np.ndarray, V: np.ndarray, L: np.ndarray, weight: np.ndarray,
                colours: tuple[np.ndarray, np.ndarray, np.ndarray], mat: dict,
                model: str) -> np.ndarray:
    """weight · (ka⊙La + max(N·L,0) kd⊙Ld + f s ks⊙Ls) for one point-like source, (n, 3)."""
    La, Ld, Ls = colours
    NdotL = np.sum(N * L, axis=1)
    lambert = np.maximum(NdotL, 0.0)
    f = (NdotL > 0.0).astype(float)
    s = _specular_base(N, L, V, model) ** mat["shininess"]
    rgb = (mat["ambient"][:3] * La)[None, :] \
        + lambert[:, None] * (mat["diffuse"][:3] * Ld)[None, :] \
        + (f * s)[:, None] * (mat["specular"][:3] * Ls)[None, :]
    return weight[:, None] * rgb


def light_contribution(P: np.ndarray, N: np.ndarray, V: np.ndarray, light: dict,
                       mat: dict, model: str) -> np.ndarray:
    """The RGB contribution (n, 3) of one scene-file light at the samples."""
    kind = light["type"]
    colours = _light_colours(light)
    attenuation = np.asarray(light.get("attenuation", [1.0, 0.0, 0.0]), float)
    n = P.shape[0]
    if kind == "directional":
        L = np.broadcast_to(-_unit(light["direction"]), (n, 3))
        return _one_source(N, V, L, np.ones(n), colours, mat, model)
    if kind == "point":
        L, att = _positional_terms(P, np.asarray(light["position"], float), attenuation)
        return _one_source(N, V, L, att, colours, mat, model)
    if kind == "spot":
        L, att = _positional_terms(P, np.asarray(light["position"], float), attenuation)
        return _one_source(N, V, L, att * _spot_factor(L, light), colours, mat, model)
    if kind == "tube":
        a = np.asarray(light["start"], float)
        b = np.asarray(light["end"], float)
        count = int(light.get("samples", 16))
        share = tuple(c / count for c in colours)
        total = np.zeros((n, 3))
        for k in range(count):
            node = a + (k + 0.5) / count * (b - a)
            L, att = _positional_terms(P, node, attenuation)
            total += _one_source(N, V, L, att, share, mat, model)
        return total
    raise ValueError(f"unknown light type {kind!r}")


def light_nodes(P: np.ndarray, N: np.ndarray, V: np.ndarray, light: dict,
                model: str) -> list[tuple[np.ndarray, np.ndarray, np.ndarray,
                                         tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """One scene-file light as point-like nodes ``(weight, N·L, base, (La, Ld, Ls))``.

    ``weight`` (n,) is att·spot, ``N·L`` (n,) the unclamped cosine, ``base`` (n,) the
    specular base max(N·H, 0) or max(R·V, 0); a tube gives its ``samples`` nodes, each
    with 1/N of the colours.  :func:`light_contribution` is, per node,
    ``weight·(ka⊙La + max(N·L, 0) kd⊙Ld + [N·L > 0] base^n ks⊙Ls)``.
    """
    kind = light["type"]
    colours = _light_colours(light)
    attenuation = np.asarray(light.get("attenuation", [1.0, 0.0, 0.0]), float)
    n = P.shape[0]
    if kind == "directional":
        sources = [(np.broadcast_to(-_unit(light["direction"]), (n, 3)), np.ones(n), colours)]
    elif kind in ("point", "spot"):
        L, att = _positional_terms(P, np.asarray(light["position"], float), attenuation)
        if kind == "spot":
            att = att * _spot_factor(L, light)
        sources = [(L, att, colours)]
    elif kind == "tube":
        a = np.asarray(light["start"], float)
        b = np.asarray(light["end"], float)
        count = int(light.get("samples", 16))
        share = tuple(c / count for c in colours)
        sources = []
        for k in range(count):
            L, att = _positional_terms(P, a + (k + 0.5) / count * (b - a), attenuation)
            sources.append((L, att, share))
    else:
        raise ValueError(f"unknown light type {kind!r}")
    return [(weight, np.sum(N * L, axis=1), _specular_base(N, L, V, model), cols)
            for L, weight, cols in sources]


# ----------------------------------------------------------------------------- shading


def reference_shade(P: np.ndarray, N: np.ndarray, V: np.ndarray, scene: dict) -> np.ndarray:
    """RGBA (n, 4) of surface samples: points P, unit normals N, unit view vectors V (n, 3).

    Implements DESIGN.md's lighting equation for the scene-file object ``scene``
    (its ``lights``, ``material``, ``model``, ``global_ambient`` and ``clamp``).
    """
    P = np.asarray(P, float)
    N = np.asarray(N, float)
    V = np.asarray(V, float)
    mat = material_values(scene)
    model = scene.get("model", "blinn-phong")
    global_ambient = np.asarray(scene.get("global_ambient", [0.2, 0.2, 0.2]), float)[:3]
    rgb = np.broadcast_to(mat["emission"] + mat["ambient"][:3] * global_ambient,
                          (P.shape[0], 3)).copy()
    for light in scene["lights"]:
        rgb += light_contribution(P, N, V, light, mat, model)
    alpha = np.full((P.shape[0], 1), mat["diffuse"][3])
    out = np.concatenate([rgb, alpha], axis=1)
    if scene.get("clamp", False):
        out = np.clip(out, 0.0, 1.0)
    return out


# ----------------------------------------------------------------------------- camera


def look_at_matrix(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """gluLookAt's 4×4 view matrix."""
    f = _unit(target - eye)
    s = _unit(np.cross(f, _unit(up)))
    u = np.cross(s, f)
    rotation = np.eye(4)
    rotation[0, :3], rotation[1, :3], rotation[2, :3] = s, u, -f
    translation = np.eye(4)
    translation[:3, 3] = -eye
    return rotation @ translation


def perspective_matrix(fov_y_deg: float, aspect: float, near: float, far: float) -> np.ndarray:
    """gluPerspective's 4×4 projection matrix."""
    f = 1.0 / math.tan(math.radians(fov_y_deg) / 2.0)
    m = np.zeros((4, 4))
    m[0, 0] = f / aspect
    m[1, 1] = f
    m[2, 2] = (far + near) / (near - far)
    m[2, 3] = 2.0 * far * near / (near - far)
    m[3, 2] = -1.0
    return m


def ortho_matrix(height: float, aspect: float, near: float, far: float) -> np.ndarray:
    """glOrtho(−w/2, w/2, −h/2, h/2, near, far) with w = aspect·h."""
    right, top = 0.5 * height * aspect, 0.5 * height
    m = np.eye(4)
    m[0, 0] = 1.0 / right
    m[1, 1] = 1.0 / top
    m[2, 2] = -2.0 / (far - near)
    m[2, 3] = -(far + near) / (far - near)
    return m


def camera_rays(scene: dict) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Ray origins and unit directions (H·W, 3) through the pixel centres, row-major from
    the top row, and the image size (H, W).

    Each pixel centre (col + ½, row + ½) becomes normalised device coordinates
    (x right, y up) and is unprojected at the near and far planes through the inverse
    of projection · view.  Perspective rays start at the eye; orthographic rays start
    in the plane of the eye.
    """
    image = scene.get("image", {})
    width, height = int(image.get("width", 256)), int(image.get("height", 256))
    if int(image.get("samples_per_pixel", 1)) != 1:
        raise ValueError("reference_render: outside its scope: samples_per_pixel must be 1")
    cam = scene.get("camera", {})
    eye = np.asarray(cam.get("eye", [0, 0, 5]), float)
    target = np.asarray(cam.get("target", [0, 0, 0]), float)
    up = np.asarray(cam.get("up", [0, 1, 0]), float)
    aspect = width / height
    distance = float(np.linalg.norm(target - eye))
    near, far = 0.01 * distance, 100.0 * distance
    orthographic = cam.get("projection", "perspective") == "orthographic"
    if orthographic:
        projection = ortho_matrix(float(cam.get("ortho_height", 2.5)), aspect, 0.0, far)
    else:
        projection = perspective_matrix(float(cam.get("fov_y_deg", 30.0)), aspect, near, far)
    inverse = np.linalg.inv(projection @ look_at_matrix(eye, target, up))

    rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    x_ndc = 2.0 * (cols.ravel() + 0.5) / width - 1.0
    y_ndc = 1.0 - 2.0 * (rows.ravel() + 0.5) / height

    def unproject(z_ndc: float) -> np.ndarray:
        clip = np.stack([x_ndc, y_ndc, np.full_like(x_ndc, z_ndc), np.ones_like(x_ndc)])
        world = inverse @ clip
        return (world[:3] / world[3]).T

    near_points, far_points = unproject(-1.0), unproject(1.0)
    if orthographic:
        directions = far_points - near_points  # near = 0: the near plane holds the eye
        origins = near_points
    else:
        directions = far_points - eye
        origins = np.broadcast_to(eye, directions.shape).copy()
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return origins, directions, (height, width)


def intersect_sphere(origins: np.ndarray, directions: np.ndarray, center: np.ndarray,
                     radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest positive hit of unit-direction rays with a sphere: (hit mask, t)."""
    oc = origins - center
    half_b = np.sum(oc * directions, axis=1)
    c = np.sum(oc * oc, axis=1) - radius * radius
    disc = half_b * half_b - c
    hit = disc >= 0.0
    root = np.sqrt(np.where(hit, disc, 0.0))
    # Numerically stable pair of roots: q = −(b/2 + sign(b/2)·√disc), t = q and c/q.
    q = -(half_b + np.where(half_b >= 0.0, root, -root))
    safe_q = np.where(q == 0.0, 1.0, q)
    t1 = np.where(q == 0.0, 0.0, q)
    t2 = np.where(q == 0.0, 0.0, c / safe_q)
    t_small, t_large = np.minimum(t1, t2), np.maximum(t1, t2)
    t = np.where(t_small > 0.0, t_small, t_large)
    hit &= t > 0.0
    return hit, t


def reference_gbuffer(scene: dict) -> dict[str, Any]:
    """Visible samples of a sphere scene: mask (H, W), P, N, V (n, 3) in row-major order."""
    geometry = scene["geometry"]
    if geometry.get("type") != "sphere" or "transform" in geometry:
        raise ValueError("reference_render: outside its scope: untransformed spheres only")
    center = np.asarray(geometry.get("center", [0, 0, 0]), float)
    radius = float(geometry.get("radius", 1.0))
    origins, directions, (height, width) = camera_rays(scene)
    hit, t = intersect_sphere(origins, directions, center, radius)
    P = origins[hit] + t[hit, None] * directions[hit]
    N = (P - center) / radius
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    cam = scene.get("camera", {})
    eye = np.asarray(cam.get("eye", [0, 0, 5]), float)
    if scene.get("local_viewer", True):
        V = eye - P
        V /= np.linalg.norm(V, axis=1, keepdims=True)
    else:
        backward = _unit(eye - np.asarray(cam.get("target", [0, 0, 0]), float))
        V = np.broadcast_to(backward, P.shape).copy()
    return {"mask": hit.reshape(height, width), "P": P, "N": N, "V": V}


def reference_render(scene: dict) -> np.ndarray:
    """The (H, W, 4) linear RGBA image of a sphere scene-file object, in float64.

    Background pixels take ``image.background`` (default transparent black; three
    numbers get alpha 1) and are never clamped.
    """
    gb = reference_gbuffer(scene)
    mask = gb["mask"]
    background = np.asarray(scene.get("image", {}).get("background", [0, 0, 0, 0]), float)
    if background.size == 3:
        background = np.append(background, 1.0)
    image = np.broadcast_to(background, mask.shape + (4,)).copy()
    image[mask] = reference_shade(gb["P"], gb["N"], gb["V"], scene)
    return image

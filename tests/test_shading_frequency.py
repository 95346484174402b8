"""Shading frequency: per-vertex (GL_SMOOTH, Gouraud) and flat (GL_FLAT) shading.

Reference values are computed here independently of phongfit's rasterizer: vertices are
projected with gluPerspective's formula, barycentrics are screen-space area ratios made
perspective-correct with OpenGL's rule b_i = (λ_i / w_i) / Σ_j (λ_j / w_j), and vertex
colours are the lecture's lighting equation evaluated by hand.
"""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest

import phongfit as pf
from phongfit._fit import View, fit
from phongfit.errors import InputError
from phongfit.geometry.mesh import load_mesh
from phongfit.geometry.uvsphere import uv_sphere, write_obj
from phongfit.metrics import relative_error
from phongfit.render import as_dtype, make_shader

jax.config.update("jax_enable_x64", True)

TRI_V = np.array([[-1.0, -1.0, 0.0], [1.2, -0.8, -2.0], [0.1, 1.1, 1.0]])
TRI_N = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 2.0]])
TRI_N = TRI_N / np.linalg.norm(TRI_N, axis=1, keepdims=True)
EYE = np.array([0.0, 0.0, 5.0])
LIGHT = np.array([1.5, 2.0, 3.0])
KD = np.array([0.9, 0.6, 0.3])
KS = np.array([0.5, 0.4, 0.3])
SHININESS = 12.0
W = H = 40


def _write_triangle(path, order=(0, 1, 2)):
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in TRI_V]
    lines += [f"vn {x:.17g} {y:.17g} {z:.17g}" for x, y, z in TRI_N]
    a, b, c = (i + 1 for i in order)
    lines.append(f"f {a}//{a} {b}//{b} {c}//{c}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _triangle_scene(path, shading):
    return pf.scene_from_dict({
        "image": {"width": W, "height": H},
        "camera": {"eye": list(EYE), "target": [0, 0, 0], "up": [0, 1, 0], "fov_y_deg": 40},
        "geometry": {"type": "mesh", "path": str(path)},
        "global_ambient": [0, 0, 0],
        "shading": shading,
        "lights": [{"type": "point", "position": list(LIGHT), "diffuse": [1, 1, 1],
                    "specular": [1, 1, 1]}],
        "material": {"ambient": [0, 0, 0, 1], "diffuse": [*KD, 0.5], "specular": [*KS, 1],
                     "shininess": SHININESS},
    })


def _vertex_colours(kd=KD):
    """Blinn-Phong at each vertex by hand: kd max(N·L, 0) + ks [N·L > 0] max(N·H, 0)^n,
    L and V towards the light and the eye from the vertex."""
    out = []
    for p, n in zip(TRI_V, TRI_N, strict=True):
        L = (LIGHT - p) / np.linalg.norm(LIGHT - p)
        V = (EYE - p) / np.linalg.norm(EYE - p)
        Hv = (L + V) / np.linalg.norm(L + V)
        ndl = float(n @ L)
        spec = max(float(n @ Hv), 0.0) ** SHININESS if ndl > 0 else 0.0
        out.append(kd * max(ndl, 0.0) + KS * spec)
    return np.array(out)


def _perspective_barycentrics(col, row):
    """gluLookAt + gluPerspective(40°, 1) projection of the triangle, then the
    perspective-correct barycentrics of the pixel centre (None outside)."""
    t = math.tan(math.radians(20.0))
    rel = TRI_V - EYE
    w = -rel[:, 2]  # view depth (the camera looks down -z)
    x = (rel[:, 0] / (w * t) + 1.0) * 0.5 * W
    y = (1.0 - rel[:, 1] / (w * t)) * 0.5 * H
    px, py = col + 0.5, row + 0.5

    def area(ax, ay, bx, by, cx, cy):
        return (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)

    total = area(x[0], y[0], x[1], y[1], x[2], y[2])
    lam = np.array([area(px, py, x[1], y[1], x[2], y[2]),
                    area(x[0], y[0], px, py, x[2], y[2]),
                    area(x[0], y[0], x[1], y[1], px, py)]) / total
    if np.any(lam < 1e-6):
        return None
    b = lam / w
    return b / b.sum()


def test_vertex_shading_matches_hand_interpolated_pixels(tmp_path):
    scene = _triangle_scene(_write_triangle(tmp_path / "tri.obj"), "vertex")
    image = np.asarray(pf.render(scene, dtype="float64"))
    colours = _vertex_colours()
    checked = 0
    for row in range(H):
        for col in range(W):
            b = _perspective_barycentrics(col, row)
            if b is None:
                continue
            expect = b @ colours
            np.testing.assert_allclose(image[row, col, :3], expect, atol=1e-9)
            assert image[row, col, 3] == pytest.approx(0.5, abs=1e-12)  # alpha interpolated
            checked += 1
    assert checked > 200


def test_perspective_correction_is_not_screen_linear():
    """The depth range of the triangle makes screen-linear and perspective-correct
    barycentrics differ by > 1e-2 somewhere (so the test above can tell them apart)."""
    rel = TRI_V - EYE
    w = -rel[:, 2]
    gaps = []
    for row in range(H):
        for col in range(W):
            b = _perspective_barycentrics(col, row)
            if b is None:
                continue
            lam = b * w / np.sum(b * w)  # back to screen space
            gaps.append(np.abs(lam - b).max())
    assert max(gaps) > 1e-2


def test_flat_takes_the_last_vertex(tmp_path):
    colours = _vertex_colours()
    for order in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        path = _write_triangle(tmp_path / f"tri{order[2]}.obj", order)
        image = np.asarray(pf.render(_triangle_scene(path, "flat"), dtype="float64"))
        inside = [(r, c) for r in range(H) for c in range(W)
                  if _perspective_barycentrics(c, r) is not None]
        values = np.array([image[r, c, :3] for r, c in inside])
        np.testing.assert_allclose(values, np.broadcast_to(colours[order[2]], values.shape),
                                   atol=1e-12)


def test_flat_keeps_the_provoking_vertex_under_a_mirror(tmp_path):
    """A mirroring transform reverses the winding but keeps each face's last vertex."""
    path = _write_triangle(tmp_path / "tri.obj")
    mesh = load_mesh(path, np.diag([-1.0, 1.0, 1.0, 1.0]))
    assert mesh.faces.tolist() == [[1, 0, 2]]


def test_clamp_is_per_vertex(tmp_path):
    """With clamping on, vertex colours are clamped before interpolation (OpenGL)."""
    path = _write_triangle(tmp_path / "tri.obj")
    scene = _triangle_scene(path, "vertex")
    bright = scene.material.__class__(
        ambient=np.array([0, 0, 0, 1.0]), diffuse=np.array([*(3 * KD), 1.0]),
        specular=np.array([*KS, 1.0]), shininess=np.array(SHININESS), emission=np.zeros(3))
    scene = scene.replace(material=bright, clamp=True)
    image = np.asarray(pf.render(scene, dtype="float64"))
    colours = _vertex_colours(3 * KD)
    assert np.any(colours > 1) and np.any(colours < 1)
    clamped = np.clip(colours, 0, 1)
    checked = 0
    for r in range(H):
        for col in range(W):
            b = _perspective_barycentrics(col, r)
            if b is not None:
                np.testing.assert_allclose(image[r, col, :3], b @ clamped, atol=1e-9)
                checked += 1
    assert checked > 200


# --------------------------------------------------------------------------- gradients


def _sphere_scene(tmp_path, shading, stacks=6, slices=10, size=20, **extra):
    path = tmp_path / f"s{stacks}x{slices}.obj"
    if not path.exists():
        write_obj(uv_sphere(stacks, slices), path)
    d = {"image": {"width": size, "height": size},
         "camera": {"eye": [0.3, 0.5, 4.0], "fov_y_deg": 35},
         "geometry": {"type": "mesh", "path": str(path)}, "shading": shading,
         "lights": [
             {"type": "directional", "direction": [-0.3, -0.5, -1.0], "ambient": [0.1, 0.1, 0.1],
              "diffuse": [0.6, 0.5, 0.4], "specular": [0.7, 0.7, 0.6]},
             {"type": "point", "position": [2.0, 1.5, 3.0], "attenuation": [1.0, 0.1, 0.02],
              "ambient": [0.05, 0.05, 0.05], "diffuse": [0.5, 0.6, 0.7],
              "specular": [0.4, 0.5, 0.6]},
             {"type": "spot", "position": [-2.0, 2.0, 3.0], "direction": [2.0, -2.0, -3.0],
              "cutoff_deg": 60, "exponent": 2.0, "attenuation": [1.0, 0.05, 0.0],
              "ambient": [0.02, 0.03, 0.04], "diffuse": [0.3, 0.3, 0.2],
              "specular": [0.5, 0.4, 0.3]},
             {"type": "tube", "start": [-1.5, 2.5, 1.0], "end": [1.5, 2.5, 1.5], "samples": 4,
              "attenuation": [1.0, 0.0, 0.05], "ambient": [0.01, 0.02, 0.03],
              "diffuse": [0.2, 0.3, 0.2], "specular": [0.3, 0.3, 0.4]},
         ],
         "material": {"ambient": [0.2, 0.15, 0.1, 1.0], "diffuse": [0.6, 0.5, 0.4, 0.8],
                      "specular": [0.5, 0.6, 0.7, 1.0], "shininess": 15.0,
                      "emission": [0.01, 0.02, 0.03]}}
    d.update(extra)
    return pf.scene_from_dict(d)


@pytest.mark.parametrize("shading", ["vertex", "flat"])
def test_gradients_match_finite_differences(tmp_path, shading):
    scene = _sphere_scene(tmp_path, shading)
    shader = make_shader(scene, "float64", prune=False)
    n = shader(as_dtype(scene.material, "float64")).shape[1]
    weights = np.random.default_rng(0).uniform(0.5, 1.5, (4, n))

    @jax.jit
    def loss(material, lights):
        return (shader(material, lights) * weights).sum()

    mat = as_dtype(scene.material, "float64")
    lights = as_dtype(scene.lights, "float64")
    # forward mode: one compile serves every direction (reverse mode compiles 4x slower)
    derivative = jax.jit(lambda p, d: jax.jvp(lambda q: loss(*q), (p,), (d,))[1])
    leaves, tree = jax.tree.flatten((mat, lights))
    rng = np.random.default_rng(1)

    def along(k, direction):
        d = [np.zeros(np.shape(x)) for x in leaves]
        d[k] = direction
        return jax.tree.unflatten(tree, d)

    def at(k, direction, step):
        new = list(leaves)
        new[k] = np.asarray(leaves[k], float) + step * direction
        return float(loss(*jax.tree.unflatten(tree, new)))

    checked = 0
    for k, leaf in enumerate(leaves):
        # every parameter array of the material and of each light, along a random direction
        # (the material's arrays also one element at a time)
        shape = np.shape(leaf)
        directions = [rng.normal(size=shape)]
        if k < 5:
            directions += [np.eye(int(np.prod(shape)))[i].reshape(shape)
                           for i in range(int(np.prod(shape)))]
        for d in directions:
            h = 1e-6 * max(1.0, float(np.max(np.abs(leaf))))
            fd = (at(k, d, h) - at(k, d, -h)) / (2 * h)
            analytic = float(derivative((mat, lights), along(k, d)))
            assert analytic == pytest.approx(fd, rel=1e-5, abs=1e-6), (k, d)
            checked += 1
    assert checked > 40  # every material and light parameter


# --------------------------------------------------------------------------- limits, errors


def test_vertex_shading_of_a_fine_mesh_tends_to_pixel_shading(tmp_path):
    """Gouraud → per-pixel as the mesh is refined, at second order (error ∝ h²)."""
    errors = []
    for stacks in (32, 96):
        img = {}
        for shading in ("pixel", "vertex"):
            scene = _sphere_scene(tmp_path, shading, stacks, 2 * stacks, size=24)
            img[shading] = np.asarray(pf.render(scene, dtype="float64"))
        errors.append(np.abs(img["vertex"] - img["pixel"]).max())
    assert errors[1] < 1e-2
    assert errors[0] / errors[1] > 6.0, errors  # h² predicts 9 for 3x finer


def test_sphere_with_vertex_shading_says_how_to_make_a_mesh():
    with pytest.raises(InputError, match="phongfit mesh sphere"):
        pf.scene_from_dict({"geometry": {"type": "sphere"}, "lights": [],
                            "shading": "vertex"})
    with pytest.raises(InputError, match="shading: expected one of"):
        pf.scene_from_dict({"geometry": {"type": "sphere"}, "lights": [],
                            "shading": "gouraud"})
    scene = pf.scene_from_dict({"geometry": {"type": "sphere"}, "lights": []})
    with pytest.raises(InputError, match="phongfit mesh sphere"):
        pf.render(scene.replace(shading="flat"))


def test_scene_files_round_trip_shading_and_crease(tmp_path):
    path = tmp_path / "s.obj"
    write_obj(uv_sphere(4, 6), path)
    d = {"geometry": {"type": "mesh", "path": str(path), "crease_deg": 45.0},
         "lights": [], "shading": "flat"}
    scene = pf.scene_from_dict(d)
    assert scene.shading == "flat" and scene.geometry.crease_deg == 45.0
    back = pf.scene_from_dict(json.loads(json.dumps(scene.to_dict())))
    assert back.shading == "flat" and back.geometry.crease_deg == 45.0
    assert pf.scene_from_dict({**d, "shading": "pixel"}).shading == "pixel"
    with pytest.raises(InputError, match="crease_deg"):
        pf.scene_from_dict({**d, "geometry": {**d["geometry"], "crease_deg": 200}})


def test_uv_sphere_layout():
    m = uv_sphere(5, 7, radius=2.0)
    assert m.num_vertices == 2 + 4 * 7 and m.num_faces == 2 * 7 + 2 * 7 * 3
    np.testing.assert_allclose(np.linalg.norm(m.vertices, axis=1), 2.0)
    np.testing.assert_allclose(m.normals, m.vertices / 2.0, atol=1e-15)
    assert m.vertices[0].tolist() == [0.0, 2.0, 0.0] and m.vertices[-1].tolist() == [0, -2, 0]
    centres = m.vertices[m.faces].mean(axis=1)
    assert np.all(np.sum(m.face_normals * centres, axis=1) > 0)  # CCW seen from outside


def test_obj_without_normals_keeps_a_cube_a_cube(tmp_path):
    import trimesh

    box = trimesh.creation.box()
    path = tmp_path / "cube.obj"
    path.write_text(trimesh.exchange.obj.export_obj(box, include_normals=False))
    cube = load_mesh(path)
    assert cube.num_vertices == 24  # 8 corners x 3 faces each
    axes = np.round(cube.normals, 12)
    assert np.all(np.sum(np.abs(axes) == 1.0, axis=1) == 1)  # every normal is a face axis
    centres = cube.vertices[cube.faces].mean(axis=1)
    for f, corner in enumerate(cube.faces):  # the corner normals are the face's own
        outward = np.sign(centres[f]) * (np.abs(centres[f]) > 0.4)
        for v in corner:
            np.testing.assert_allclose(cube.normals[v], outward, atol=1e-12)
    smooth = load_mesh(path, crease_deg=180.0)
    assert smooth.num_vertices == 8
    np.testing.assert_allclose(np.abs(smooth.normals), 1 / np.sqrt(3), atol=1e-12)


def test_teapot_supports_every_shading(tmp_path):
    scene = pf.scene_from_dict({"image": {"width": 24, "height": 18},
                                "camera": {"eye": [0, 1.6, 4.6], "target": [0, 0.1, 0]},
                                "geometry": {"type": "teapot", "tessellation": 3},
                                "lights": [{"type": "point", "position": [2, 3, 3]}],
                                "material": {"name": "gold"}})
    images = {s: np.asarray(pf.render(scene.replace(shading=s), dtype="float64"))
              for s in ("pixel", "vertex", "flat")}
    cover = images["pixel"][..., 3] > 0
    assert cover.sum() > 50
    for s in ("vertex", "flat"):
        assert np.array_equal(images[s][..., 3] > 0, cover)
        assert np.all(np.isfinite(images[s]))
        assert np.abs(images[s] - images["pixel"]).max() > 1e-3


# --------------------------------------------------------------------------- fitting


def _rel_errors(material, truth):
    out = {}
    for key in ("ambient", "diffuse", "specular"):
        a, b = np.asarray(getattr(material, key))[:3], np.asarray(getattr(truth, key))[:3]
        out[key] = float(np.max(relative_error(a, b, floor=1e-3)))  # b >= 0
    out["shininess"] = float(relative_error(float(material.shininess), float(truth.shininess)))
    return out


@pytest.mark.parametrize("shading, spp", [("vertex", 4), ("flat", 1)])
def test_fit_recovers_the_material(tmp_path, shading, spp):
    """Exact recovery (supersampled: each sample interpolates its own barycentrics)."""
    scene = _sphere_scene(tmp_path, shading, 10, 20, size=32,
                          image={"width": 32, "height": 32, "samples_per_pixel": spp},
                          material={"name": "red_plastic"})
    target = np.asarray(pf.render(scene, dtype="float64"))
    result = fit(View(target, scene), dtype="float64", start="gold")
    assert result.converged
    assert max(_rel_errors(result.material, scene.material).values()) < 1e-6


def test_fit_of_clamped_gouraud_images(tmp_path):
    """Clamped vertex colours: pixels next to a vertex at the clip are left out, so a float
    image is fitted exactly and an 8-bit one within its error bars."""
    scene = _sphere_scene(tmp_path, "vertex", 12, 24, size=48, clamp=True,
                          material={"name": "gold"},
                          lights=[{"type": "point", "position": [2.0, 2.0, 3.0],
                                   "diffuse": [1.3, 1.3, 1.3], "specular": [1, 1, 1]}])
    image = np.asarray(pf.render(scene, dtype="float64"))
    assert np.any(image[..., 0] >= 1.0)  # some vertices are clamped
    exact = fit(View(image, scene), dtype="float64")
    assert exact.converged and exact.saturated > 0
    assert max(_rel_errors(exact.material, scene.material).values()) < 1e-6
    quantised = np.round(image * 255) / 255
    view = View(quantised, scene, quantization_step=1 / 255, encoding="linear")
    result = fit(view, dtype="float64")
    errors = _rel_errors(result.material, scene.material)
    assert result.converged
    assert errors["diffuse"] < 0.01 and errors["shininess"] < 0.02, errors
    truth = np.asarray(scene.material.specular)[:3]
    ks, se = np.asarray(result.material.specular)[:3], result.field("specular", of="stderr")[:3]
    assert np.all(np.abs(ks - truth) < np.maximum(0.02 * truth, 4 * se)), (ks, truth, se)


@pytest.mark.slow  # (suite time: a heavy run; `pytest -m slow` runs it)
def test_fit_batch_with_vertex_and_flat_shading(tmp_path):
    """fit_batch fits Gouraud (clamped: censored per item) and flat views like fit()."""
    from phongfit._fit import fit_batch

    views, truths = [], []
    for shading, material, clamp in (("vertex", "gold", True), ("flat", "red_plastic", False)):
        scene = _sphere_scene(tmp_path, shading, 8, 16, size=20, clamp=clamp,
                              material={"name": material},
                              lights=[{"type": "point", "position": [2.0, 2.0, 3.0],
                                       "diffuse": [1.3, 1.3, 1.3]}])
        views.append(View(np.asarray(pf.render(scene, dtype="float64")), scene))
        truths.append(scene.material)
    results = fit_batch(views, dtype="float64")
    assert results[0].saturated > 0  # the clamped-vertex entries were left out
    for result, truth in zip(results, truths, strict=True):
        assert result.converged
        assert max(_rel_errors(result.material, truth).values()) < 1e-6


# --------------------------------------------------------------------------- command line


def test_cli_mesh_sphere_render_and_fit_with_shading(tmp_path, capsys):
    from phongfit.cli import main
    from phongfit.io import read_image

    obj = tmp_path / "s.obj"
    assert main(["mesh", "sphere", "--stacks", "6", "--slices", "12", "-o", str(obj),
                 "--quiet"]) == 0
    mesh = load_mesh(obj)
    assert mesh.num_faces == 2 * 12 + 2 * 12 * 4
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({
        "image": {"width": 24, "height": 24}, "geometry": {"type": "mesh", "path": "s.obj"},
        "lights": [{"type": "point", "position": [2, 2, 3]}], "material": {"name": "jade"}}))
    out = tmp_path / "g.exr"
    assert main(["render", str(scene), "--shading", "vertex", "-o", str(out), "--quiet"]) == 0
    expect = pf.render(pf.load_scene(scene).replace(shading="vertex"))
    np.testing.assert_allclose(read_image(out).pixels, np.asarray(expect), atol=1e-6)
    res = tmp_path / "fit.json"
    code = main(["fit", str(out), "--scene", str(scene), "--shading", "vertex", "-o", str(res),
                 "--quiet"])
    assert code == 0
    fitted = json.loads(res.read_text())["material"]
    jade = pf.load_scene(scene).material
    np.testing.assert_allclose(fitted["diffuse"][:3], np.asarray(jade.diffuse)[:3], rtol=1e-3)
    # the analytic sphere with vertex shading: one line, exit 2, says what to do
    sphere = tmp_path / "sphere.json"
    sphere.write_text(json.dumps({"geometry": {"type": "sphere"}, "lights": []}))
    capsys.readouterr()
    assert main(["render", str(sphere), "--shading", "flat", "-o",
                 str(tmp_path / "x.exr")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "phongfit mesh sphere" in err[0]
    assert not (tmp_path / "x.exr").exists()

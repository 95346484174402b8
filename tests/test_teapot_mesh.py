"""Teapot patches, triangle meshes and the mesh rasterizer.

Timing (not asserted): the teapot G-buffer, ``tessellate_teapot(1.0, 10)`` (6320
triangles) seen by ``Camera(eye=(0, 2, 5))`` at 512x512, spp 1, measured with
``time.perf_counter`` around ``rasterize_mesh`` on the 2-core development VM
(about 50 % CPU steal at the time): 0.12 s with interpolated vertex normals,
0.18 s with the exact Bézier normals (``normal_fn=teapot_normal_fn(mesh)``);
``camera.rays`` alone took 0.03 s there.  Under heavier load from parallel jobs
(load average 3-4) the same runs took 0.3-1.0 s, with ``camera.rays`` at 0.1-0.2 s:
compare against ``camera.rays`` on the same machine (ratio about 3.5x interpolated,
5x exact normals).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from phongfit.camera import Camera
from phongfit.errors import InputError
from phongfit.geometry.mesh import TriangleMesh, load_mesh, rasterize_mesh
from phongfit.geometry.sphere import intersect_sphere
from phongfit.geometry.teapot import (
    PARTS,
    RX270,
    bernstein,
    evaluate_patches,
    export_teapot,
    load_patches,
    patch_normals,
    patch_orientation,
    teapot_normal_fn,
    teapot_normals,
    teapot_placement,
    tessellate_teapot,
)


@pytest.fixture(scope="module")
def patches() -> np.ndarray:
    return load_patches()


@pytest.fixture(scope="module")
def teapot() -> TriangleMesh:
    return tessellate_teapot(1.0, 10)


@pytest.fixture(scope="module")
def teapot_caster(teapot):
    """trimesh's ray caster on the same triangles (the independent reference)."""
    return trimesh.Trimesh(teapot.vertices, teapot.faces, process=False).ray


@pytest.fixture(scope="module")
def coarse_teapot() -> tuple[TriangleMesh, object]:
    mesh = tessellate_teapot(1.0, 6)
    return mesh, trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).ray


@pytest.fixture(scope="module")
def icosphere() -> TriangleMesh:
    ico = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    return TriangleMesh(ico.vertices, ico.faces, ico.vertex_normals)


def _dense_grid(n: int = 41) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    g = np.linspace(0.0, 1.0, n)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    pid = np.repeat(np.arange(32), n * n)
    return pid, np.tile(uu.ravel(), 32), np.tile(vv.ravel(), 32)


# ------------------------------------------------------------------------ patches


def test_load_patches(patches):
    assert patches.shape == (32, 4, 4, 3)
    assert patches[..., 2].min() == 0.0 and patches[..., 2].max() == 3.15
    # the degenerate rows of lid and bottom
    np.testing.assert_array_equal(patches[20:24, 0], np.broadcast_to([0, 0, 3.15], (4, 4, 3)))
    np.testing.assert_array_equal(patches[28:32, 0], np.zeros((4, 4, 3)))
    # spout to +x, handle to -x
    assert patches[list(PARTS["spout"])][..., 0].max() > 3.0
    assert patches[list(PARTS["handle"])][..., 0].min() < -2.9


def test_load_patches_errors(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        load_patches(tmp_path / "missing.bpt")
    bad = tmp_path / "bad.bpt"
    bad.write_text("1\n3 3\n0 0 0\n")
    with pytest.raises(InputError, match="malformed"):
        load_patches(bad)


def _de_casteljau(points: np.ndarray, t: float) -> np.ndarray:
    pts = np.array(points, float)
    while len(pts) > 1:
        pts = (1 - t) * pts[:-1] + t * pts[1:]
    return pts[0]


def test_bezier_matches_de_casteljau_and_explicit_sum(patches):
    rng = np.random.default_rng(0)
    pid = rng.integers(0, 32, 200)
    u, v = rng.random(200), rng.random(200)
    u[:4], v[:4] = [0, 1, 0, 1], [0, 0, 1, 1]
    s, su, sv, suv = evaluate_patches(patches, pid, u, v)
    for n in range(len(pid)):
        net = patches[pid[n]]
        rows = np.array([_de_casteljau(net[i], v[n]) for i in range(4)])
        np.testing.assert_allclose(s[n], _de_casteljau(rows, u[n]), atol=1e-12)
        explicit = sum(
            math.comb(3, i) * u[n] ** i * (1 - u[n]) ** (3 - i)
            * math.comb(3, j) * v[n] ** j * (1 - v[n]) ** (3 - j) * net[i, j]
            for i in range(4) for j in range(4)
        )  # fmt: skip
        np.testing.assert_allclose(s[n], explicit, atol=1e-12)
    # derivatives against central differences (away from the edges)
    h = 1e-6
    inner = (u > 0.01) & (u < 0.99) & (v > 0.01) & (v < 0.99)
    pid, u, v = pid[inner], u[inner], v[inner]
    su, sv, suv = su[inner], sv[inner], suv[inner]
    (pu_p,), (pu_m,) = (evaluate_patches(patches, pid, u + d, v, "p") for d in (h, -h))
    (pv_p,), (pv_m,) = (evaluate_patches(patches, pid, u, v + d, "p") for d in (h, -h))
    np.testing.assert_allclose(su, (pu_p - pu_m) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(sv, (pv_p - pv_m) / (2 * h), atol=1e-6)
    (a,), (b,) = (evaluate_patches(patches, pid, u + d, v, "v") for d in (h, -h))
    np.testing.assert_allclose(suv, (a - b) / (2 * h), atol=1e-5)


def test_bernstein_identities():
    t = np.linspace(0, 1, 11)
    np.testing.assert_allclose(bernstein(t).sum(-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(bernstein(t, 1).sum(-1), 0.0, atol=1e-14)
    np.testing.assert_allclose(bernstein(t, 2).sum(-1), 0.0, atol=1e-13)
    h = 1e-6
    np.testing.assert_allclose(
        bernstein(t, 1)[1:-1], (bernstein(t + h) - bernstein(t - h))[1:-1] / (2 * h), atol=1e-8
    )


def test_normals_unit_and_finite_everywhere(patches):
    pid, u, v = _dense_grid(33)
    n = patch_normals(patches, pid, u, v)
    assert np.all(np.isfinite(n))
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    world = teapot_normals(pid, u, v)
    assert np.all(np.isfinite(world))
    np.testing.assert_allclose(np.linalg.norm(world, axis=1), 1.0, atol=1e-12)


def test_limit_normals_at_the_cusps(patches):
    v = np.linspace(0, 1, 9)
    for part, expected in (("lid", [0, 1, 0]), ("bottom", [0, -1, 0])):
        for p in list(PARTS[part])[:4] if part == "lid" else PARTS[part]:
            pid = np.full(v.shape, p)
            for u0 in (0.0, 1e-7):
                n = teapot_normals(pid, np.full(v.shape, u0), v)
                np.testing.assert_allclose(n, np.broadcast_to(expected, n.shape), atol=1e-5)
    # continuous: the limit agrees with the normal just inside the patch
    pid = np.full(v.shape, 20)
    a = patch_normals(patches, pid, np.zeros_like(v), v)
    b = patch_normals(patches, pid, np.full_like(v, 1e-5), v)
    np.testing.assert_allclose(a, b, atol=1e-4)


# -------------------------------------------------------------------- orientation


def test_orientation_vote_is_clear():
    signs, conf = patch_orientation(return_confidence=True)
    assert signs.shape == (32,) and set(np.unique(signs)) <= {-1, 1}
    assert conf.min() > 0.75, conf
    # deterministic and cached
    np.testing.assert_array_equal(signs, patch_orientation())


def test_outward_on_body_and_bottom(patches):
    pid, u, v = _dense_grid(21)
    (p,) = evaluate_patches(patches, pid, u, v, "p")
    n = teapot_normals(pid, u, v) @ RX270  # back to z-up patch space
    body = np.isin(pid, list(PARTS["body"]))
    radial = p[body] * [1, 1, 0]
    assert np.all(np.einsum("ij,ij->i", n[body], radial) > 0)
    assert np.all(n[np.isin(pid, list(PARTS["bottom"]))][:, 2] < 1e-12)
    lid = np.isin(pid, list(PARTS["lid"])[4:])  # the lid without its knob
    up, out = n[lid][:, 2], np.einsum("ij,ij->i", n[lid], p[lid] * [1, 1, 0])
    assert np.all(up > -1e-9) and np.all(out > -1e-9) and np.all(up + out > 0)


@pytest.mark.parametrize("pair", [(12, 13), (14, 15), (16, 17)])
def test_outward_on_handle_and_spout_tubes(patches, pair):
    """Away from the tube's core: the two half patches at the same u form one cross
    section; its centroid is the local tube centre.  (The spout's mouth, 18/19,
    flares into a lip and is covered by the ray-cast test instead.)"""
    g = np.linspace(0.0, 1.0, 21)
    inner = g[1:-1]
    for u0 in inner:
        pts, nrm = [], []
        for p in pair:
            pid = np.full(g.shape, p)
            u = np.full(g.shape, u0)
            pts.append(evaluate_patches(patches, pid, u, g, "p")[0])
            nrm.append(teapot_normals(pid, u, g) @ RX270)
        pts, nrm = np.concatenate(pts), np.concatenate(nrm)
        centre = pts.mean(axis=0)
        assert np.all(np.einsum("ij,ij->i", nrm, pts - centre) > 0)


def test_teapot_faces_ccw_from_outside(teapot):
    agree = np.einsum("ij,ij->i", teapot.face_normals, teapot.normals[teapot.faces].sum(axis=1))
    assert np.mean(agree > 0) > 0.999
    assert teapot.num_faces == 32 * 200 - 8 * 10  # collapsed triangles dropped


def test_teapot_placement(teapot, patches):
    m = teapot_placement(2.0)
    np.testing.assert_allclose(m[:3, :3] @ [0, 1, 0], [0, 0, -1.0])  # Rx(270°): y -> -z
    np.testing.assert_allclose(m @ [0, 0, 1.5, 1], [0, 0, 0, 1])
    np.testing.assert_allclose(m @ [0, 0, 3.15, 1], [0, 1.65, 0, 1])
    lo, hi = teapot.vertices.min(axis=0), teapot.vertices.max(axis=0)
    np.testing.assert_allclose([lo[1], hi[1]], [-0.75, 0.825], atol=1e-12)
    assert hi[0] > 1.6 and lo[0] < -1.45  # spout +x, handle -x
    np.testing.assert_allclose(np.linalg.norm(teapot.normals, axis=1), 1.0, atol=1e-12)


def test_outward_sphere_through_trimesh(tmp_path):
    ico = trimesh.creation.icosphere(subdivisions=3)
    ico.export(tmp_path / "ball.stl")
    inverted = ico.copy()
    inverted.invert()
    inverted.export(tmp_path / "inside_out.stl")
    for name in ("ball.stl", "inside_out.stl"):
        mesh = load_mesh(tmp_path / name)
        assert mesh.num_vertices == len(ico.vertices)  # merged: smooth normals
        np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-12)
        radial = np.einsum("ij,ij->i", mesh.normals, mesh.vertices)
        assert radial.min() > 0.99
        assert np.einsum("ij,ij->i", mesh.face_normals, mesh.vertices[mesh.faces[:, 0]]).min() > 0


def test_load_mesh_keeps_file_normals_and_applies_transform(tmp_path):
    ico = trimesh.creation.icosphere(subdivisions=1)
    normals = -ico.vertex_normals  # deliberately inward: the file's normals win
    trimesh.Trimesh(ico.vertices, ico.faces, vertex_normals=normals, process=False).export(
        tmp_path / "n.obj", include_normals=True
    )
    mesh = load_mesh(tmp_path / "n.obj")
    np.testing.assert_allclose(mesh.normals, normals, atol=1e-6)
    ico.export(tmp_path / "ball.glb")
    move = np.diag([2.0, 2.0, -2.0, 1.0])  # mirrors z: winding must flip
    moved = load_mesh(tmp_path / "ball.glb", transform=move)
    assert moved.num_faces == len(ico.faces)
    np.testing.assert_allclose(np.linalg.norm(moved.vertices, axis=1), 2.0, atol=1e-6)
    assert np.einsum("ij,ij->i", moved.normals, moved.vertices).min() > 0
    assert np.einsum("ij,ij->i", moved.face_normals, moved.vertices[moved.faces[:, 0]]).min() > 0


def test_load_mesh_errors(tmp_path):
    with pytest.raises(InputError, match=r"^geometry\.path: cannot read mesh '.*x\.obj': "):
        load_mesh(tmp_path / "x.obj")
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"\x00\x01 not a mesh")
    with pytest.raises(InputError, match="geometry.path: cannot read mesh"):
        load_mesh(junk)
    with pytest.raises(InputError, match="geometry.path"):
        load_mesh(tmp_path)


# --------------------------------------------------------------------- rasterizer


def _coverage(pix: np.ndarray, w: int, h: int, spp: int = 1) -> np.ndarray:
    return np.bincount(pix, minlength=w * h).reshape(h, w) / spp


@pytest.mark.parametrize(
    "camera, spp",
    [
        (Camera(eye=(0.3, 0.2, 4.0)), 1),
        (Camera(eye=(0.3, 0.2, 4.0)), 4),
        (Camera(eye=(2.0, 3.0, 1.0), projection="orthographic", ortho_height=2.6), 1),
        (Camera(eye=(0.0, 0.0, 0.4), target=(1.0, 0.5, 0.4)), 1),  # inside: clipping
    ],
)
def test_rasterizer_matches_sphere(icosphere, camera, spp):
    w = h = 96
    pix, points, normals = rasterize_mesh(icosphere, camera, w, h, spp)
    origins, dirs, pixel_index = camera.rays(w, h, spp)
    hit, sphere_p, sphere_n = intersect_sphere(origins, dirs, (0, 0, 0), 1.0)
    cov_mesh = _coverage(pix, w, h, spp)
    cov_sphere = _coverage(pixel_index[hit], w, h, spp)
    # The icosphere is inscribed in the sphere (subdivision 4: a face lies within
    # 3 degrees of its vertices), so coverage differs only for rays grazing it.
    sag = 1.0 - np.cos(np.radians(3.0))
    closest = np.linalg.norm(np.cross(origins, dirs), axis=1)  # distance ray - centre
    for r, c in np.argwhere(cov_mesh != cov_sphere):
        rays = np.flatnonzero(pixel_index == r * w + c)
        missing = (cov_sphere[r, c] - cov_mesh[r, c]) * spp
        assert 0 < missing <= np.sum(hit[rays] & (closest[rays] > 1.0 - sag))
    assert np.sum(cov_mesh != cov_sphere) <= 0.05 * np.sum(cov_sphere > 0)
    assert np.all(np.isfinite(points)) and np.all(np.isfinite(normals))
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    radius = np.linalg.norm(points, axis=1)
    assert radius.max() <= 1.0 + 1e-9 and radius.min() > 1.0 - sag
    # ray by ray, in pixels that both cover fully (there the samples are all present)
    full = ((cov_mesh == 1) & (cov_sphere == 1)).reshape(-1)
    mine = full[pix]
    rays = np.flatnonzero(full[pixel_index])
    exact_p = np.zeros((len(origins), 3))
    exact_n = np.zeros((len(origins), 3))
    exact_p[hit], exact_n[hit] = sphere_p, sphere_n
    err = np.linalg.norm(points[mine] - exact_p[rays], axis=1)
    assert np.median(err) < 1.5e-3 and np.quantile(err, 0.99) < 0.02
    cosang = np.einsum("ij,ij->i", normals[mine], exact_n[rays])
    assert np.quantile(cosang, 0.01) > np.cos(np.radians(1.0))


def test_samples_come_back_in_ray_order(icosphere):
    cam = Camera(eye=(0, 0, 1.2))  # the sphere fills the view: every ray hits
    pix, points, _ = rasterize_mesh(icosphere, cam, 24, 16, samples_per_pixel=9)
    origins, dirs, pixel_index = cam.rays(24, 16, 9)
    np.testing.assert_array_equal(pix, pixel_index)
    along = np.cross(points - origins, dirs)
    assert np.abs(along).max() < 1e-9  # each point is on its own ray


def test_mesh_behind_the_camera_is_invisible(icosphere):
    cam = Camera(eye=(0, 0, -3), target=(0, 0, -6))
    pix, _, _ = rasterize_mesh(icosphere, cam, 32, 32)
    assert pix.size == 0
    ortho = Camera(eye=(0, 0, -3), target=(0, 0, -6), projection="orthographic")
    assert rasterize_mesh(icosphere, ortho, 32, 32)[0].size == 0


@pytest.mark.parametrize(
    "camera",
    [
        Camera(eye=(0, 0, 0), target=(0, 0, -1)),  # horizon in view
        Camera(eye=(0, 0, 0), target=(0, -1, -1), fov_y_deg=120),
        Camera(eye=(0, 0, 0), target=(0, -1, -0.3), projection="orthographic"),
    ],
)
def test_ground_plane_crossing_the_near_plane(camera):
    """Two huge triangles reaching behind the camera: clipped, never lost or wrapped."""
    quad = np.array([[-100, -1, -100], [100, -1, -100], [100, -1, 100], [-100, -1, 100.0]])
    plane = TriangleMesh(quad, [[0, 1, 2], [0, 2, 3]], np.tile([0.0, 1.0, 0.0], (4, 1)))
    w, h = 64, 48
    for spp in (1, 4):
        pix, points, normals = rasterize_mesh(plane, camera, w, h, spp)
        origins, dirs, pixel_index = camera.rays(w, h, spp)
        down = dirs[:, 1] < 0
        t = np.where(down, -(1 + origins[:, 1]) / np.where(down, dirs[:, 1], -1.0), np.inf)
        q = origins + t[:, None] * dirs
        hit = down & (np.abs(q[:, 0]) <= 100) & (np.abs(q[:, 2]) <= 100)
        np.testing.assert_array_equal(pix, pixel_index[hit])
        np.testing.assert_allclose(points, q[hit], atol=1e-9 * 100)
        np.testing.assert_array_equal(normals, np.tile([0.0, 1.0, 0.0], (len(pix), 1)))


def test_empty_and_degenerate_meshes():
    cam = Camera()
    empty = TriangleMesh(np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros((0, 3)))
    assert rasterize_mesh(empty, cam, 16, 16)[0].size == 0
    line = TriangleMesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], [[0, 0, 1.0]] * 3)
    assert rasterize_mesh(line, cam, 16, 16)[0].size == 0
    with pytest.raises(ValueError):
        TriangleMesh(np.zeros((3, 3)), [[0, 1, 3]], np.zeros((3, 3)))


VIEWS = [
    (Camera(eye=(0, 2, 5)), 0.97),
    (Camera(eye=(0, 6, 1)), 0.85),  # from above: the lid's gap shows the inside
    (Camera(eye=(-5, 0.5, 0.1)), 0.97),  # the handle
    (Camera(eye=(4, -2, 3)), 0.97),  # from below
    (Camera(eye=(0, 3, 3), projection="orthographic", ortho_height=3.0), 0.97),  # teapots.c
]


@pytest.mark.parametrize("camera, min_facing", VIEWS)
def test_teapot_gbuffer_complete_and_outward(teapot, teapot_caster, camera, min_facing):
    w = h = 128
    normal_fn = teapot_normal_fn(teapot)
    pix, points, normals = rasterize_mesh(teapot, camera, w, h, normal_fn=normal_fn)
    assert np.all(np.isfinite(points)) and np.all(np.isfinite(normals))
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    assert len(np.unique(pix)) == len(pix)
    mask = _coverage(pix, w, h).astype(bool)
    assert mask.sum() > 1500
    # No holes: every uncovered pixel enclosed by the silhouette (e.g. inside the
    # handle's loop) must really see no surface - checked by trimesh's ray caster.
    holes = np.flatnonzero(ndimage.binary_fill_holes(mask) & ~mask)
    if holes.size:
        origins, dirs, _ = camera.rays(w, h)
        assert not np.any(teapot_caster.intersects_any(origins[holes], dirs[holes]))
    if camera.projection == "perspective":
        view = np.asarray(camera.eye, float) - points
    else:
        view = np.broadcast_to(camera.backward, points.shape)
    facing = np.einsum("ij,ij->i", normals, view) > 0
    assert facing.mean() > min_facing


def test_teapot_gbuffer_matches_trimesh_ray_casting(coarse_teapot):
    mesh, caster = coarse_teapot
    cam = Camera(eye=(1.0, 2.0, 5.0))
    w = h = 32
    origins, dirs, _ = cam.rays(w, h)
    loc, ray_idx, _ = caster.intersects_location(origins, dirs, multiple_hits=True)
    t = np.einsum("ij,ij->i", loc - origins[ray_idx], dirs[ray_idx])
    nearest = np.full(len(origins), np.inf)
    np.minimum.at(nearest, ray_idx, t)
    pix, points, _ = rasterize_mesh(mesh, cam, w, h)
    hit = np.isfinite(nearest)
    np.testing.assert_array_equal(np.sort(pix), np.flatnonzero(hit))
    np.testing.assert_allclose(
        np.linalg.norm(points - origins[pix], axis=1), nearest[pix], atol=1e-9
    )


def test_analytic_normals_agree_with_the_mesh(teapot):
    normal_fn = teapot_normal_fn(teapot)
    f = np.arange(teapot.num_faces)
    for corner in range(3):
        bary = np.zeros((len(f), 3))
        bary[:, corner] = 1.0
        np.testing.assert_allclose(normal_fn(f, bary), teapot.normals[teapot.faces[:, corner]],
                                   atol=1e-12)  # fmt: skip
    mid = normal_fn(f, np.full((len(f), 3), 1 / 3))
    blend = teapot.normals[teapot.faces].mean(axis=1)
    blend /= np.linalg.norm(blend, axis=1, keepdims=True)
    assert np.median(np.einsum("ij,ij->i", mid, blend)) > np.cos(np.radians(0.5))
    moved = teapot.transformed(np.diag([1.0, 1.0, -1.0, 1.0]))
    moved_fn = teapot_normal_fn(moved)
    np.testing.assert_allclose(moved_fn(f, np.full((len(f), 3), 1 / 3)), mid * [1, 1, -1],
                               atol=1e-12)  # fmt: skip


def test_teapot_supersampling(coarse_teapot):
    mesh, caster = coarse_teapot
    cam = Camera(eye=(0.5, 2.0, 5.0))
    w = h = 24
    pix4, points, normals = rasterize_mesh(
        mesh, cam, w, h, samples_per_pixel=4, normal_fn=teapot_normal_fn(mesh)
    )
    assert np.all(np.isfinite(points)) and np.all(np.isfinite(normals))
    cov4 = _coverage(pix4, w, h, 4)
    assert np.any((cov4 > 0) & (cov4 < 1))
    origins, dirs, pixel_index = cam.rays(w, h, 4)
    hits = caster.intersects_any(origins, dirs)
    np.testing.assert_array_equal(cov4, _coverage(pixel_index[hits], w, h, 4))
    pix1, _, _ = rasterize_mesh(mesh, cam, w, h)
    assert abs(cov4.sum() - len(pix1)) < 0.06 * len(pix1)


# ------------------------------------------------------------------------- export


def test_export_round_trips_through_trimesh(tmp_path):
    path = export_teapot(tmp_path / "teapot.obj", size=1.0, tessellation=4)
    assert os.listdir(tmp_path) == ["teapot.obj"]  # atomic: no temporary left behind
    reference = tessellate_teapot(1.0, 4)
    loaded = trimesh.load(path, process=False)
    assert isinstance(loaded, trimesh.Trimesh)
    np.testing.assert_allclose(loaded.vertices, reference.vertices, atol=1e-7)
    np.testing.assert_array_equal(loaded.faces, reference.faces)
    np.testing.assert_allclose(loaded.vertex_normals, reference.normals, atol=1e-6)
    again = load_mesh(path)  # merged vertices, file normals
    assert again.num_faces == reference.num_faces
    assert np.einsum("ij,ij->i", again.normals, again.vertices * [1, 0, 1]).mean() > 0
    export_teapot(path, tessellation=2)  # overwrite in place
    assert len(trimesh.load(path, process=False).faces) == tessellate_teapot(1.0, 2).num_faces
    with pytest.raises(InputError, match="cannot write"):
        export_teapot(tmp_path / "missing" / "t.obj")


def test_bad_teapot_parameters():
    with pytest.raises(InputError, match="geometry.size"):
        tessellate_teapot(size=0.0)
    with pytest.raises(InputError, match="geometry.tessellation"):
        tessellate_teapot(tessellation=0)

"""Issue 13 item 9: a flat-shaded cube fitted in float32 must not report a float32
rounding floor as the answer, nor a point short of the minimum.  Its few face colours make
the problem ill-conditioned (jade: κ ≈ 2e3, beyond what float32's normal equations
resolve, so the fit refines in float64); on gold the corner highlights are so weak
(N·H ≈ 0.78, n = 51) that ks and n are almost exchangeable, and φ'(t) must be computed
without the rounding of β (else the Newton refinement stalls at n ≈ 50.86, ks 8 % low)."""

from __future__ import annotations

import numpy as np
import pytest


def _cube_scene(tmp_path, material: str):
    import trimesh

    from phongfit.scene import scene_from_dict

    box = trimesh.creation.box()
    box.apply_transform(trimesh.transformations.rotation_matrix(0.6, [1, 1, 0]))
    path = tmp_path / "cube.obj"
    path.write_text(trimesh.exchange.obj.export_obj(box, include_normals=False))
    return scene_from_dict({
        "image": {"width": 48, "height": 48}, "camera": {"eye": [0, 0, 3.5], "fov_y_deg": 45},
        "geometry": {"type": "mesh", "path": str(path)}, "shading": "flat",
        "global_ambient": [0.2, 0.2, 0.2],
        "lights": [{"type": "point", "position": [1.5, 2, 3], "attenuation": [1, 0, 0]},
                   {"type": "point", "position": [-2, 0.5, 2.5]}],
        "material": {"name": material}})


def test_flat_shaded_cube_float32_recovers_the_specular(tmp_path):
    from phongfit._fit import fit
    from phongfit.render import render

    scene = _cube_scene(tmp_path, "jade")
    image = np.asarray(render(scene, dtype="float64"))
    r = fit(image, scene, start="emerald", dtype="float32")
    assert r.converged
    assert r.field("specular", of="identifiable")[:3].all()
    # the table's jade: ks = 0.316228, n = 0.1 · 128 (hand-copied from the OpenGL table)
    np.testing.assert_allclose(r.material.specular[:3], 0.316228, rtol=1e-3)
    assert abs(float(r.material.shininess) - 12.8) < 1e-2
    assert "float64" in (r.extra.get("refined") or "")


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_flat_shaded_gold_cube_reaches_the_minimum(tmp_path, dtype):
    """Noise-free target: the fit must reach the truth, and its error bars cover it."""
    from phongfit import fit, render

    scene = _cube_scene(tmp_path, "gold")
    image = np.asarray(render(scene, dtype="float64"))
    r = fit(image, scene, start="emerald", dtype=dtype)
    assert r.converged
    # the table's gold: ks = (0.628281, 0.555802, 0.366065), n = 0.4 · 128
    truth = np.array([0.628281, 0.555802, 0.366065])
    np.testing.assert_allclose(r.material.specular[:3], truth, rtol=1e-4)
    assert abs(float(r.material.shininess) - 51.2) < 1e-3
    se = r.field("specular", of="stderr")[:3]
    assert np.all(np.abs(np.asarray(r.material.specular[:3]) - truth) <= 3 * se)


def test_envelope_derivative_matches_a_difference_of_phi(tmp_path):
    """φ'(t) of the variable-projection functional against a central difference of φ
    itself (each φ an exact bounded linear solve), where the specular column is nearly
    in the span of the others (the gold cube near its minimum)."""
    import jax
    import jax.numpy as jnp

    from phongfit._fit import params as P
    from phongfit._fit import varpro as V
    from phongfit._fit.objective import View, build_problem
    from phongfit._x64 import scoped
    from phongfit.render import render

    scene = _cube_scene(tmp_path, "gold")
    image = np.asarray(render(scene, dtype="float64"))

    @scoped
    def phi_and_derivative(*ts):
        """(φ, φ') at each t; the solve is one compiled program of t (op by op it compiled
        some 170 small programs)."""
        problem, _ = build_problem([View(image, scene)], dtype="float64")
        free = np.zeros(P.NUM_PARAMS, bool)
        free[[*P.KA, *P.KD, *P.KS]] = True
        x0 = jnp.asarray(P.to_vector(scene.material), jnp.float64)
        columns = V.Columns.of(free)
        x_lin = x0[jnp.asarray(P.LINEAR_INDEX)]

        @jax.jit
        def solve(t):
            views, gram = V._prepare(problem, x_lin, columns)
            lin = V._solve_linear(views, gram, jnp.exp(t), x_lin, columns)
            return lin.phi, lin.dphi

        return [tuple(np.asarray(a) for a in solve(jnp.asarray(t, jnp.float64))) for t in ts]

    t = np.log(np.array([50.86, 51.5]))  # either side of the minimum at log 51.2
    h = 1e-3
    (phi_hi, _), (phi_lo, _), (_, dphi) = phi_and_derivative(t + h, t - h, t)
    difference = (phi_hi - phi_lo) / (2 * h)
    assert np.sign(dphi[0]) == -1 and np.sign(dphi[1]) == 1
    np.testing.assert_allclose(dphi, difference, rtol=0.05)

"""Issue 13 item 9: a flat-shaded cube fitted in float32 must not report a float32
rounding floor as the answer.  Its few face colours make the problem ill-conditioned
(κ ≈ 2e3), beyond what float32's normal equations resolve; the fit refines in float64."""

from __future__ import annotations

import numpy as np


def test_flat_shaded_cube_float32_recovers_the_specular(tmp_path):
    import trimesh

    from phongfit._fit import fit
    from phongfit.render import render
    from phongfit.scene import scene_from_dict

    box = trimesh.creation.box()
    box.apply_transform(trimesh.transformations.rotation_matrix(0.6, [1, 1, 0]))
    path = tmp_path / "cube.obj"
    path.write_text(trimesh.exchange.obj.export_obj(box, include_normals=False))
    scene = scene_from_dict({
        "image": {"width": 48, "height": 48}, "camera": {"eye": [0, 0, 3.5], "fov_y_deg": 45},
        "geometry": {"type": "mesh", "path": str(path)}, "shading": "flat",
        "global_ambient": [0.2, 0.2, 0.2],
        "lights": [{"type": "point", "position": [1.5, 2, 3], "attenuation": [1, 0, 0]},
                   {"type": "point", "position": [-2, 0.5, 2.5]}],
        "material": {"name": "jade"}})
    image = np.asarray(render(scene, dtype="float64"))
    r = fit(image, scene, start="emerald", dtype="float32")
    assert r.converged
    assert r.field("specular", of="identifiable")[:3].all()
    # the table's jade: ks = 0.316228, n = 0.1 · 128 (hand-copied from the OpenGL table)
    np.testing.assert_allclose(r.material.specular[:3], 0.316228, rtol=1e-3)
    assert abs(float(r.material.shininess) - 12.8) < 1e-2
    assert "float64" in (r.extra.get("refined") or "")

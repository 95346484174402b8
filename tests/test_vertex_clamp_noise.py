"""The excess noise of a quantised target is estimated over the entries the fit used: a
clamped Gouraud ("vertex") view's censored entries (pixels next to a vertex colour at
the clip, which are not the linear model) do not count as noise."""

import numpy as np

import phongfit as pf
from phongfit._fit import View, fit
from phongfit.geometry.uvsphere import uv_sphere, write_obj


def test_residual_noise_of_a_clamped_vertex_view_excludes_the_censored_entries(tmp_path):
    obj = tmp_path / "sphere.obj"
    write_obj(uv_sphere(12, 24), obj)
    scene = pf.scene_from_dict({
        "image": {"width": 48, "height": 48}, "camera": {"eye": [0.3, 0.5, 4.0],
                                                         "fov_y_deg": 35},
        "geometry": {"type": "mesh", "path": str(obj)}, "shading": "vertex", "clamp": True,
        "material": {"name": "gold"},
        "lights": [{"type": "point", "position": [2.0, 2.0, 3.0],
                    "diffuse": [1.3, 1.3, 1.3], "specular": [1, 1, 1]}]})
    image = np.asarray(pf.render(scene, dtype="float64"))
    assert np.any(image[..., :3] >= 1.0)  # some vertex colours are at the clip
    tau = 0.004  # the sensor noise before 8-bit quantisation
    noisy = image.copy()
    noisy[..., :3] += np.random.default_rng(0).normal(0.0, tau, noisy[..., :3].shape)
    target = np.round(np.clip(noisy, 0.0, 1.0) * 255) / 255
    result = fit(View(target, scene, quantization_step=1 / 255, encoding="linear"),
                 dtype="float64")
    assert result.saturated > 0  # entries were censored
    # counted, the censored entries' model error made this 0.024-0.030 (6-7x the truth)
    assert 0.5 * tau < result.extra["noise_excess_sigma"] < 1.5 * tau

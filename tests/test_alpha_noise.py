"""The excess noise of a quantised RGBA target is estimated for the colours apart from
alpha: an opaque pixel's alpha is 1 (exact, or noisy and clipped at 1), so pooled with
the colours its entries pulled τ̂ low and the colours' standard errors short (8-bit
coverage 91.5 % on ka.r, RMS z 1.11, before the split)."""

import numpy as np
import pytest
from scenes import one_light_sphere

import phongfit as pf
from phongfit._fit import View, fit
from phongfit._fit.api import NEUTRAL_START


@pytest.mark.parametrize("alpha_noise", [False, True], ids=["exact-alpha", "noisy-alpha"])
def test_colour_noise_of_an_rgba_target_is_not_diluted_by_alpha(tmp_path, alpha_noise):
    from phongfit.io import read_image, write_image

    scene = pf.scene_from_dict(one_light_sphere("jade", 48))
    clean = np.asarray(pf.render(scene, dtype="float64"), float)
    assert np.all(clean[..., 3][clean[..., 3] > 0] == 1.0)  # opaque: alpha 1 on the object
    tau = 0.004  # linear noise before the 8-bit sRGB quantisation
    noise = np.random.default_rng(5).normal(0.0, tau, clean.shape)
    if not alpha_noise:
        noise[..., 3] = 0.0
    write_image(tmp_path / "t.png", np.clip(clean + noise, 0.0, 1.0))
    result = fit(View.from_image(read_image(tmp_path / "t.png"), scene),
                 start=NEUTRAL_START)
    got = result.extra["noise_excess_sigma"]
    # ~1500 colour entries know τ to ~2 %; pooled with the alpha entries, τ̂ was 16 %
    # (exact alpha) or 10 % (noisy alpha, clipped at 1) low
    assert abs(got / tau - 1.0) < 0.05, got
    assert result.noise_sigma_source == "estimated"

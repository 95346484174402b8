"""Float64 on request, scoped to phongfit's own calls (phongfit._x64), also for the
in-scene exponent conversion called directly (it computes in float64 throughout)."""

import subprocess
import sys
import textwrap


def test_convert_in_scene_is_float64_without_switching_the_process():
    code = textwrap.dedent("""
        import warnings
        warnings.simplefilter("error")  # JAX warns when float64 is asked for but off
        import jax, jax.numpy as jnp
        from phongfit.scene import default_scene
        from phongfit.scene_convert import convert_in_scene, image_fit
        scene = default_scene()
        r = convert_in_scene(scene, "phong", 20.0, "blinn-phong", light=0)
        f = image_fit(scene, "phong", 20.0, "blinn-phong", start=80.0)
        assert not jax.config.jax_enable_x64
        assert jnp.asarray(0.5).dtype == jnp.float32
        print(r["value"], f.value)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    beta, beta_image = map(float, out.stdout.split())
    # β ≈ 4α at a moderate θd (the classic rule; docs in phongfit.convert)
    assert 40.0 < beta < 90.0 and 40.0 < beta_image < 100.0

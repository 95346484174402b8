"""phongfit: differentiable Blinn-Phong / Phong rendering and material fitting in JAX.

Importing phongfit enables JAX's 64-bit mode so that ``dtype="float64"`` works on
request; every phongfit computation casts explicitly, float32 by default.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

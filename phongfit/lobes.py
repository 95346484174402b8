r"""Specular lobes of the models ``phongfit convert`` maps between, as functions of their base.

Every lobe is a function of one base :math:`b \in [0, 1]` — :math:`R\cdot V` for Phong,
:math:`\cos\theta_h = N\cdot H` for the others — and one parameter p:

* ``phong``, exponent α: :math:`(R\cdot V)^\alpha` (OpenGL-style, peak 1);
* ``blinn-phong``, exponent n: :math:`(N\cdot H)^n` (OpenGL's, peak 1);
* ``normalised-blinn-phong``, exponent n: :math:`\frac{n+8}{8\pi}(N\cdot H)^n` (the
  energy-normalised Blinn-Phong of real-time engines);
* ``beckmann``, roughness α: :math:`D_B = \exp(-\tan^2\theta_h/\alpha^2)/
  (\pi\alpha^2\cos^4\theta_h)`;
* ``ggx`` (Trowbridge-Reitz), roughness α: :math:`D_G = \alpha^2/
  (\pi(\cos^2\theta_h(\alpha^2 - 1) + 1)^2)`.

The microfacet lobes are the normal distribution functions alone (normalised:
:math:`\int D\cos\theta_h\,d\omega = 1`, peak :math:`1/(\pi\alpha^2)`); Fresnel, shadowing and
the :math:`1/(4\,N\cdot L\,N\cdot V)` factor of a full microfacet BRDF are not part of the
mapping, nor is the N·L cosine some engines multiply their specular term by (at a
highlight's centre it is cos θd: divide the converted ks by it for such an engine).  A
material's specular colour multiplies the lobe in every model, so converting changes it
by a scale (``phongfit.convert``).  This module is the only implementation of
these formulas; the image of a lobe is :meth:`phongfit.shading.ShadingTerms.specular_lobe`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

from .shading import safe_pow

#: Below this cos θh the microfacet lobes are set to 0 (their limit; avoids 0/0 in float32).
MIN_COS = 1e-4


def normalised_blinn_phong_factor(n):
    r""":math:`(n+8)/(8\pi)`: the normalisation of the real-time Blinn-Phong lobe."""
    return (n + 8.0) / (8.0 * math.pi)


def beckmann_ndf(cos_h, alpha):
    r"""Beckmann's distribution :math:`\exp(-\tan^2\theta_h/\alpha^2)/(\pi\alpha^2\cos^4\theta_h)`
    (0 where cos θh < ``MIN_COS``); finite for α > 0."""
    c = jnp.clip(cos_h, 0.0, 1.0)
    ok = c > MIN_COS
    cs = jnp.where(ok, c, 1.0)
    c2 = cs * cs
    a2 = alpha * alpha
    # one exp of a log-sum: the quotient form overflows its float32 gradient (1/den²) where
    # the value is 0 anyway (small α, grazing c)
    log_value = -(1.0 - c2) / (c2 * a2) - jnp.log(math.pi * a2) - 2.0 * jnp.log(c2)
    return jnp.where(ok, jnp.exp(log_value), 0.0)


def ggx_ndf(cos_h, alpha):
    r"""GGX / Trowbridge-Reitz :math:`\alpha^2/(\pi(\cos^2\theta_h(\alpha^2-1)+1)^2)` (0 where
    cos θh < ``MIN_COS``, like :func:`beckmann_ndf`); finite for α > 0."""
    c = jnp.clip(cos_h, 0.0, 1.0)
    a2 = alpha * alpha
    denom = c * c * (a2 - 1.0) + 1.0
    return jnp.where(c > MIN_COS, a2 / (math.pi * denom * denom), 0.0)


class Lobe(NamedTuple):
    """A model's lobe: which base it is a function of and ``fn(base, parameter)``."""

    base: str  # "phong" (R·V) or "blinn-phong" (N·H): the shading model giving the base
    parameter: str  # "shininess" or "roughness"
    fn: Callable


LOBES: dict[str, Lobe] = {
    "phong": Lobe("phong", "shininess", safe_pow),
    "blinn-phong": Lobe("blinn-phong", "shininess", safe_pow),
    "normalised-blinn-phong": Lobe(
        "blinn-phong", "shininess", lambda b, n: normalised_blinn_phong_factor(n) * safe_pow(b, n)),
    "beckmann": Lobe("blinn-phong", "roughness", beckmann_ndf),
    "ggx": Lobe("blinn-phong", "roughness", ggx_ndf),
}
#: Every model ``phongfit convert`` knows, in the order its help lists them.
CONVERT_MODELS = tuple(LOBES)

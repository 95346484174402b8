r"""The OpenGL lighting equation (DESIGN.md), one function per term.

Per visible sample with point P, unit normal N and unit view vector V:

.. math::

    \mathrm{rgb} = k_e + k_a \odot A_g + \sum_i \mathrm{att}_i\,\mathrm{spot}_i
        \bigl(k_a \odot L_{a,i} + \max(N\cdot L_i, 0)\,k_d \odot L_{d,i}
        + f_i\,s_i\,k_s \odot L_{s,i}\bigr), \qquad \alpha = k_{d,\alpha}

with :math:`s_i = \max(N\cdot H_i, 0)^n` (Blinn-Phong, :math:`H = \widehat{L+V}`)
or :math:`\max(R_i\cdot V, 0)^n` (Phong, :math:`R = 2(N\cdot L)N - L`) and
:math:`f_i = [N\cdot L_i > 0]`.

The image is linear in the material's colours, so shading is split in two:

* :func:`shading_terms` — everything that does not depend on the material:
  :math:`A = A_g + \sum w_i L_{a,i}`, :math:`D = \sum w_i \max(N\cdot L_i,0) L_{d,i}`
  and, for every light node *j*, the specular weight :math:`w_j f_j` and base
  :math:`b_j` (``N·H`` or ``R·V``, in [0, 1]);
* :func:`combine` — :math:`k_e + k_a A + k_d D + k_s \sum_j w_j f_j b_j^n L_{s,j}`.

:func:`shade` is their composition.  The fitter evaluates :func:`shading_terms`
once and only :func:`combine` in its loop (and variable projection solves the
linear part in closed form).  A :class:`ShadingPlan` says statically which terms a
scene has, so a term that is zero by construction is never traced.

Numerics: every value and gradient is finite for shininess in [0, ∞), at
N·L = 0, for L = −V (H falls back to N there) and at d → 0 (the attenuation's d ≥ 1e-6;
L stays a unit vector, and is 0 where the light is on the point).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ._pytree import Module, static_field
from .scene import DirectionalLight, Light, Material, PointLight, SpotLight, TubeLight

MIN_DISTANCE = 1e-6  # d is clamped below so kc = 0 with the light on the surface stays finite
POW_FLOOR = 1e-20  # bases below this are taken as this: 0**0 = 1 and finite gradients


# --------------------------------------------------------------------------- safe primitives
#
# Layout: vectors are stored component-major, shape (3, ...): x, y, z are contiguous
# arrays.  Dot products are then three fused multiply-adds instead of a reduction
# over a minor axis of length 3, which XLA's CPU backend runs many times slower.


def dot(a, b):
    """Dot product over the leading (component) axis: a[0]b[0] + a[1]b[1] + a[2]b[2]."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def sum_leading(x):
    """Sum over the leading axis, unrolled (XLA CPU reductions are slow for short axes)."""
    if x.shape[0] > 64:
        return jnp.sum(x, axis=0)
    total = x[0]
    for i in range(1, x.shape[0]):
        total = total + x[i]
    return total


def _col(v):
    """A (3,) colour or direction as (3, 1) so it broadcasts against (3, n) fields."""
    return v[:, None]


def safe_normalize(v, fallback):
    """``v / |v|`` over the component axis, or ``fallback`` where ``|v|`` is (numerically)
    zero; finite gradients."""
    sq = dot(v, v)
    ok = sq > 1e-24
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)
    return jnp.where(ok, v * inv, fallback)


def safe_pow(base, exponent):
    r"""``base ** exponent`` for ``base`` in [0, 1] and ``exponent`` >= 0, with OpenGL's
    :math:`0^0 = 1` and :math:`0^n = 0` for n > 0.

    Positive bases are evaluated as :math:`\exp(n \log \max(b, \epsilon))` with
    :math:`\epsilon` = ``POW_FLOOR``; ``exp`` of a non-positive number never overflows, so
    exponents of 10⁶ and beyond are safe in float32.  The gradient in *n* is
    :math:`b^n \log b` (0 at b = 0) and in *b* at most :math:`n\,\epsilon^{n-1}`: finite
    everywhere (the double ``where`` keeps the unused branch's gradient out).
    """
    b = jnp.clip(base, 0.0, 1.0)
    positive = b > 0.0
    return power_of_log(jnp.log(jnp.where(positive, jnp.maximum(b, POW_FLOOR), 1.0)),
                        positive, exponent)


def power_of_log(log_base, positive, exponent):
    r""":math:`b^n` from :math:`\ell = \log b`: :math:`e^{n\ell}` where the base is
    positive, OpenGL's :math:`0^n` (1 at n = 0, else 0) where it is 0.  ``log_base`` must
    be finite everywhere (any value where ``positive`` is False), so neither branch nor
    its gradient is NaN.  :func:`safe_pow` is this on ``log max(b, POW_FLOOR)``; the
    fitter keeps ℓ per pixel and varies n (:class:`phongfit._fit.objective.Design`)."""
    power = jnp.exp(exponent * log_base)
    zero_power = jnp.where(exponent == 0, 1.0, 0.0).astype(power.dtype)
    return jnp.where(positive, power, zero_power)


# --------------------------------------------------------------------------- one function per term
#
# Shapes: surface fields are (3, n); a light seen as k nodes gives L of shape (3, k, n)
# (or (3, 1, 1) for a directional light) and scalar fields of shape (k, n).


def attenuation_factor(distance, attenuation):
    """OpenGL's 1 / (kc + kl·d + kq·d²) with d clamped below at ``MIN_DISTANCE``."""
    d = jnp.maximum(distance, MIN_DISTANCE)
    return 1.0 / (attenuation[0] + attenuation[1] * d + attenuation[2] * d * d)


def spot_factor(to_light: ArrayLike, axis: ArrayLike, cutoff_deg: float,
                exponent: ArrayLike) -> jax.Array:
    """OpenGL's spotlight factor: c = max(−L·D, 0); c**e inside the cone (c >= cos θc), else 0.

    ``axis`` is the unit spot direction D (3,).  ``cutoff_deg`` is static; 180 means
    no cone and the factor is 1, so nothing is traced (``None`` is returned).
    """
    if cutoff_deg == 180.0:
        return None
    c = jnp.maximum(-dot(to_light, axis[:, None, None]), 0.0)
    # cos 90° must be exactly 0 (OpenGL admits the half-space behind a 90° spot with 0**e)
    cos_cut = 0.0 if cutoff_deg == 90.0 else math.cos(math.radians(cutoff_deg))
    return jnp.where(c >= cos_cut, safe_pow(c, exponent), 0.0)


def lambert(normal, to_light):
    """Lambert's cosine law: max(N·L, 0)."""
    return jnp.maximum(dot(normal, to_light), 0.0)


def blinn_phong_base(normal, to_light, view):
    """N·H with H = normalize(L + V) (H = N where L = −V), clamped to [0, 1]."""
    half = safe_normalize(to_light + view, normal)
    return jnp.clip(dot(normal, half), 0.0, 1.0)


def phong_base(normal, to_light, view):
    """R·V with R = 2(N·L)N − L, clamped to [0, 1]."""
    r = 2.0 * dot(normal, to_light) * normal - to_light
    return jnp.clip(dot(r, view), 0.0, 1.0)


def blinn_phong_specular(normal: ArrayLike, to_light: ArrayLike, view: ArrayLike,
                         shininess: ArrayLike) -> jax.Array:
    """max(N·H, 0)**n: the Blinn-Phong highlight (without the N·L > 0 gate)."""
    return safe_pow(blinn_phong_base(normal, to_light, view), shininess)


def phong_specular(normal: ArrayLike, to_light: ArrayLike, view: ArrayLike,
                   shininess: ArrayLike) -> jax.Array:
    """max(R·V, 0)**n: the Phong highlight (without the N·L > 0 gate)."""
    return safe_pow(phong_base(normal, to_light, view), shininess)


SPECULAR_BASES = {"blinn-phong": blinn_phong_base, "phong": phong_base}


# --------------------------------------------------------------------------- lights → nodes


class LightNodes(NamedTuple):
    """A light as k point-like nodes seen from n samples.

    ``to_light`` (3, k, n) unit L (directional: (3, 1, 1)); ``weight`` (k, n) att·spot,
    or None when it is 1; ``colour_scale`` the fraction of the colours each node carries.
    """

    to_light: jnp.ndarray
    weight: jnp.ndarray | None
    colour_scale: float


def _positional(positions, attenuation, points) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(L, att) for light positions (3, k) seen from points (3, n).

    L is the unit vector towards the light also for d < ``MIN_DISTANCE`` (only the
    attenuation sees d clamped); where the light sits on the point itself (|Δ| ≤ 1e-12)
    L is 0: no diffuse or specular term, only the attenuated ambient one.
    """
    delta = positions[:, :, None] - points[:, None, :]  # (3, k, n)
    sq = dot(delta, delta)
    ok = sq > 1e-24
    inv = jnp.where(ok, 1.0 / jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)
    dist = jnp.maximum(sq * inv, MIN_DISTANCE)  # |Δ| (0 where not ok), clamped for att
    return delta * inv, attenuation_factor(dist, attenuation)


def light_nodes(light: Light, points) -> LightNodes:
    """Per-node unit vectors to the light and att·spot weights (see :class:`LightNodes`)."""
    if isinstance(light, DirectionalLight):
        d = light.direction / jnp.sqrt(dot(light.direction, light.direction))
        return LightNodes((-d)[:, None, None], None, 1.0)
    if isinstance(light, TubeLight):
        k = light.samples
        t = (jnp.arange(k, dtype=points.dtype) + 0.5) / k  # midpoint rule
        nodes = light.start[:, None] + (light.end - light.start)[:, None] * t[None, :]
        to_light, att = _positional(nodes, light.attenuation, points)
        return LightNodes(to_light, att, 1.0 / k)
    to_light, att = _positional(light.position[:, None], light.attenuation, points)
    if isinstance(light, SpotLight):
        axis = light.direction / jnp.sqrt(dot(light.direction, light.direction))
        spot = spot_factor(to_light, axis, light.cutoff_deg, light.exponent)
        if spot is not None:
            att = att * spot
    elif not isinstance(light, PointLight):
        raise TypeError(f"unknown light type {type(light).__name__}")
    return LightNodes(to_light, att, 1.0)


# --------------------------------------------------------------------------- plan, terms, combine


class ShadingPlan(NamedTuple):
    """Static structure of a scene's shading: which terms exist (hashable, for jit)."""

    model: str
    global_ambient: bool
    lights: tuple[tuple[bool, bool, bool], ...]  # (ambient, diffuse, specular) per light
    clamp: bool = False

    @property
    def has_specular(self) -> bool:
        return any(s for _, _, s in self.lights)

    @property
    def has_ambient(self) -> bool:
        return self.global_ambient or any(a for a, _, _ in self.lights)

    @property
    def has_diffuse(self) -> bool:
        return any(d for _, d, _ in self.lights)


def make_plan(model: str, global_ambient, lights, clamp: bool = False,
              prune: bool = True) -> ShadingPlan:
    """Decide from concrete colours which terms a scene has (``prune=False`` keeps all,
    e.g. to differentiate in a light colour that is currently zero)."""
    import numpy as np

    def nonzero(x) -> bool:
        return (not prune) or bool(np.any(np.asarray(x) != 0))

    return ShadingPlan(
        model=model,
        global_ambient=nonzero(global_ambient),
        lights=tuple((nonzero(x.ambient), nonzero(x.diffuse), nonzero(x.specular))
                     for x in lights),
        clamp=clamp,
    )


def _weighted_colour(weights, colours):
    """Σ_j weights[j] (k_j, n) ⊗ colours[j] (3,) summed over nodes → (3, n)."""
    total = None
    for w, c in zip(weights, colours, strict=True):
        term = _col(c) * sum_leading(w)
        total = term if total is None else total + term
    return total


class ShadingTerms(Module):
    """The material-independent part of the image (see the module docstring).

    ``ambient`` and ``diffuse`` are (3, n), or None when the scene has no such term;
    ``spec_weight`` and ``spec_base`` are tuples with one (k, n) array per specular
    light (att·spot·f and the base b in [0, 1] of each of its k nodes), ``spec_colour``
    the matching (3,) colours per node; all None without specular light.  (Tuples, not
    stacked arrays, so XLA fuses the whole image into a few loops.)
    """

    ambient: jnp.ndarray | None
    diffuse: jnp.ndarray | None
    spec_weight: jnp.ndarray | None
    spec_base: jnp.ndarray | None
    spec_colour: jnp.ndarray | None
    num_samples: int = static_field(default=0)

    def specular(self, shininess):
        """S(n) = Σ_j w_j f_j b_j**n L_s,j: (3, n), or None."""
        return self.specular_lobe(lambda b: safe_pow(b, shininess))

    def specular_lobe(self, lobe):
        """Σ_j w_j f_j lobe(b_j) L_s,j: (3, n), or None — the specular image with another
        function of the base (a normalised or microfacet lobe, ``phongfit.lobes``)."""
        if self.spec_weight is None:
            return None
        values = [w * lobe(b) for w, b in zip(self.spec_weight, self.spec_base, strict=True)]
        return _weighted_colour(values, self.spec_colour)


def shading_terms(plan: ShadingPlan, normal, view, points, lights, global_ambient) -> ShadingTerms:
    """Evaluate everything that does not depend on the material (see the module docstring).

    ``normal``, ``view``, ``points``: (3, n) component-major surface fields.
    """
    n = normal.shape[1]
    dtype = normal.dtype
    ambient = diffuse = None
    if plan.global_ambient:
        ambient = jnp.broadcast_to(_col(global_ambient.astype(dtype)), (3, n))
    weights, bases, colours = [], [], []
    spec_base_fn = SPECULAR_BASES[plan.model]
    nrm, vw = normal[:, None, :], view[:, None, :]  # broadcast against (3, k, n)
    for light, (has_a, has_d, has_s) in zip(lights, plan.lights, strict=True):
        if not (has_a or has_d or has_s):
            continue
        nodes = light_nodes(light, points)
        w, scale = nodes.weight, nodes.colour_scale
        if has_a:
            wa = jnp.ones((n,), dtype) if w is None else sum_leading(w)
            term = _col(scale * light.ambient) * wa
            ambient = term if ambient is None else ambient + term
        if has_d or has_s:
            ndotl = dot(nrm, nodes.to_light)  # (k, n)
        if has_d:
            lam = jnp.maximum(ndotl, 0.0)
            term = _col(scale * light.diffuse) * sum_leading(lam if w is None else lam * w)
            diffuse = term if diffuse is None else diffuse + term
        if has_s:
            gate = (ndotl > 0.0).astype(dtype)  # f_i: no highlight on faces turned away
            ws = gate if w is None else gate * w
            weights.append(ws)
            bases.append(jnp.broadcast_to(spec_base_fn(nrm, nodes.to_light, vw), ws.shape))
            colours.append(scale * light.specular)
    if weights:
        return ShadingTerms(ambient, diffuse, tuple(weights), tuple(bases), tuple(colours),
                            num_samples=n)
    return ShadingTerms(ambient, diffuse, None, None, None, num_samples=n)


def combine(terms: ShadingTerms, material: Material, clamp: bool = False):
    """RGBA of every sample, component-major (4, n):
    k_e + k_a A + k_d D + k_s S(n), alpha = k_d.alpha."""
    n = terms.num_samples
    rgb = jnp.broadcast_to(_col(material.emission[:3]), (3, n))
    if terms.ambient is not None:
        rgb = rgb + _col(material.ambient[:3]) * terms.ambient
    if terms.diffuse is not None:
        rgb = rgb + _col(material.diffuse[:3]) * terms.diffuse
    if terms.spec_weight is not None:
        rgb = rgb + _col(material.specular[:3]) * terms.specular(material.shininess)
    alpha = jnp.broadcast_to(material.diffuse[3], (1, n))
    out = jnp.concatenate([rgb, alpha], axis=0)
    return jnp.clip(out, 0.0, 1.0) if clamp else out


def shade(plan: ShadingPlan, normal: ArrayLike, view: ArrayLike, points: ArrayLike,
          lights: tuple[Light, ...], global_ambient: ArrayLike, material: Material) -> jax.Array:
    """RGBA (4, n) of samples with normals, view vectors and points given as (3, n)."""
    terms = shading_terms(plan, normal, view, points, lights, global_ambient)
    return combine(terms, material, plan.clamp)

r"""Converting a scene's material: θd at every light's highlight, and the image-level fit.

The Phong ↔ Blinn-Phong mapping (``phongfit.convert``) depends on the half angle θd
between L and V *where the highlight is*: :math:`\cos 2\theta_d = L\cdot V` at the point
of the visible surface where the light's lobe peaks.  Under a perspective camera with a
local viewer V changes across the image and a positional light's L across the surface, so
θd is found on the scene's own G-buffer, per light:

* the highlight is the visible sample where the light's specular term
  :math:`\sum_k w_k\,\mathrm{lobe}(b_k)` (source model, source exponent, attenuation and
  spot factor included) is largest; a tube light's θd is that of its dominant node there;
* θd = ½∠(L, V) with L and V at that sample (L from :func:`phongfit.shading.light_nodes`,
  V from the G-buffer: the local viewer's, or the camera axis for a non-local viewer);
* ``peak_base`` is the base (R·V or N·H) at that sample: 1 when the lobe's centre lies
  on the visible, lit surface, less when it is cut off (then θd is the nearest point's and
  the mapping's assumptions do not hold).

:func:`image_fit` is the reference the mapping approximates: the scene's own specular
image (specular colour × the source lobe, every light, every visible sample, unweighted)
against the target model's, one lobe parameter and a free scale
(:mod:`phongfit.lobe_fit`).  Everything here is float64 NumPy/JAX on whatever device
JAX uses.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from ._x64 import scoped
from .convert import half_angle_deg
from .lobe_fit import LobeFit, fit_parameter, scaled_residual
from .lobes import LOBES
from .render import as_dtype, compute_gbuffer
from .scene import LIGHT_TYPES, Material, Scene
from .shading import ShadingPlan, ShadingTerms, light_nodes, shading_terms

_LIGHT_NAMES = {cls: name for name, cls in LIGHT_TYPES.items()}
#: A highlight whose peak base is below this has its centre off the visible, lit surface.
CENTRE_VISIBLE_BASE = 0.99


@dataclass(frozen=True)
class LightHighlight:
    """Where light ``index`` puts its highlight and the local half angle there.

    ``theta_d_deg`` is None when the light lights no visible sample specularly;
    ``share`` is its fraction of the image's specular energy (Σ over samples and channels)."""

    index: int
    type: str
    theta_d_deg: float | None
    point: tuple[float, float, float] | None
    peak_base: float
    share: float

    @property
    def centre_visible(self) -> bool:
        return self.theta_d_deg is not None and self.peak_base >= CENTRE_VISIBLE_BASE

    def to_dict(self) -> dict:
        return {"light": self.index, "type": self.type, "theta_d_deg": self.theta_d_deg,
                "point": None if self.point is None else list(self.point),
                "peak_base": self.peak_base, "share": self.share,
                "centre_visible": self.centre_visible}


@functools.lru_cache(maxsize=16)
def _terms_fn(plan: ShadingPlan):
    return jax.jit(lambda n, v, p, lights, ga: shading_terms(plan, n, v, p, lights, ga))


def _has_specular(light) -> bool:
    return bool(np.any(np.asarray(light.specular) != 0))


@scoped
def specular_terms(scene: Scene, base_model: str) -> tuple[ShadingTerms, list[int], tuple]:
    """The scene's specular-only shading terms in float64 with ``base_model``'s base
    (``"phong"``: R·V, ``"blinn-phong"``: N·H); the light index of every term; the
    G-buffer fields (normal, view, points) as (3, n) float64 device arrays."""
    gb = compute_gbuffer(scene)
    if gb.num_samples == 0:
        raise ValueError("scene: the geometry covers no pixel")
    flags = tuple((False, False, _has_specular(x)) for x in scene.lights)
    plan = ShadingPlan(base_model, False, flags, False)
    fields = tuple(jnp.asarray(np.ascontiguousarray(a.T), jnp.float64)
                   for a in (gb.normal, gb.view, gb.position))
    terms = _terms_fn(plan)(*fields, as_dtype(scene.lights, jnp.float64), jnp.zeros(3))
    return terms, [i for i, f in enumerate(flags) if f[2]], fields


def _diffuse_image(scene: Scene, kd) -> jnp.ndarray:
    """kd ⊙ D: the scene's diffuse term (every light's max(N·L, 0)·att·spot·L_d), (3, n)."""
    gb = compute_gbuffer(scene)
    flags = tuple((False, bool(np.any(np.asarray(x.diffuse) != 0)), False) for x in scene.lights)
    if not any(f[1] for f in flags):
        raise ValueError("scene: no light has a diffuse colour")
    fields = tuple(jnp.asarray(np.ascontiguousarray(a.T), jnp.float64)
                   for a in (gb.normal, gb.view, gb.position))
    terms = _terms_fn(ShadingPlan(scene.model, False, flags, False))(
        *fields, as_dtype(scene.lights, jnp.float64), jnp.zeros(3))
    return kd[:, None] * terms.diffuse


@scoped
def light_highlights(scene: Scene, model: str, value: float) -> list[LightHighlight]:
    """θd at the highlight of every light of ``scene`` for a material of ``model`` with
    lobe parameter ``value`` (see the module docstring)."""
    lobe = LOBES[model]
    terms, index, (_, view, points) = specular_terms(scene, lobe.base)
    if terms.spec_weight is None:  # no light, or none with a specular colour
        raise ValueError("scene: no light has a specular colour")
    out = []
    energies = []
    for t, (w, b, colour) in enumerate(zip(terms.spec_weight, terms.spec_base,
                                           terms.spec_colour, strict=True)):
        per_node = np.asarray(w * lobe.fn(b, value))  # (k, n)
        lum = float(np.sum(np.asarray(colour)))
        energies.append(lum * float(np.sum(per_node)))
        per_sample = per_node.sum(axis=0)
        light = scene.lights[index[t]]
        kind = _LIGHT_NAMES[type(light)]
        if not np.any(per_sample > 0):
            out.append(LightHighlight(index[t], kind, None, None, 0.0, 0.0))
            continue
        i = int(np.argmax(per_sample))
        k = int(np.argmax(per_node[:, i]))
        p = points[:, i:i + 1]
        to_light = np.asarray(light_nodes(as_dtype(light, jnp.float64), p).to_light)
        to_light = to_light[:, min(k, to_light.shape[1] - 1), 0]
        theta = half_angle_deg(to_light, np.asarray(view[:, i]))
        out.append(LightHighlight(index[t], kind, theta,
                                  tuple(float(x) for x in np.asarray(p[:, 0])),
                                  float(np.asarray(b)[k, i]), 0.0))
    total = sum(energies)
    return [h if total <= 0 else
            LightHighlight(h.index, h.type, h.theta_d_deg, h.point, h.peak_base,
                           energies[j] / total) for j, h in enumerate(out)]


@functools.partial(jax.jit, static_argnames="model")
def _lobe_image(terms: ShadingTerms, colour, value, model: str):
    fn = LOBES[model].fn
    return colour[:, None] * terms.specular_lobe(lambda b: fn(b, value))


@functools.partial(jax.jit, static_argnames="model")
def _residual(terms: ShadingTerms, colour, target, value, model: str, mask=None, extra=None):
    """(relative RMS residual, best scale) of scale·candidate(value) (+ a free multiple of
    ``extra``, e.g. a diffuse image) against ``target``, over the samples where ``mask``
    is 1 (all by default): the scales are the linear least-squares solution."""
    c = _lobe_image(terms, colour, value, model)
    m = 1.0 if mask is None else mask
    t = target * m
    if extra is None:
        return scaled_residual(c * m, t)
    cols = jnp.stack([(c * m).ravel(), (extra * m).ravel()], axis=1)
    coef = jnp.linalg.lstsq(cols, t.ravel())[0]
    r = t.ravel() - cols @ coef
    return jnp.sqrt(jnp.sum(r * r) / jnp.sum(t * t)), coef[0]


@scoped
def image_fit(scene: Scene, from_model: str, value: float, to_model: str, start: float, *,
              material: Material | None = None, span: float = 16.0,
              min_fraction: float = 0.0, refit_diffuse: bool = False) -> LobeFit:
    """Fit ``to_model``'s lobe parameter and a free scale to the scene's own specular image
    of ``from_model`` with parameter ``value`` (least squares over every visible sample,
    unweighted; the specular colour of ``material``, default the scene's).

    The search is over [start/span, start·span] for shininess, [start/√span,
    min(1, start·√span)] for roughness (α ∝ 1/√n); ``scale`` of the result is
    ks_out / ks_in.  Other objectives, to measure how much the choice matters:
    ``min_fraction`` keeps only the samples where the target is at least that fraction
    of its peak; ``refit_diffuse`` adds the material's diffuse term to the target and
    refits its scale along with ks."""
    mat = scene.material if material is None else material
    colour = jnp.asarray(np.asarray(mat.specular, float)[:3])
    src, dst = LOBES[from_model], LOBES[to_model]
    src_terms = specular_terms(scene, src.base)[0]
    dst_terms = src_terms if dst.base == src.base else specular_terms(scene, dst.base)[0]
    if src_terms.spec_weight is None:
        raise ValueError("scene: no light has a specular colour")
    target = _lobe_image(src_terms, colour, jnp.float64(value), from_model)
    if not float(jnp.sum(target * target)) > 0:
        raise ValueError("scene: the specular image is black (no highlight to fit)")
    mask = extra = None
    if min_fraction > 0:
        total = jnp.sum(target, axis=0)
        mask = (total >= min_fraction * jnp.max(total)).astype(target.dtype)[None, :]
    if refit_diffuse:
        extra = _diffuse_image(scene, jnp.asarray(np.asarray(mat.diffuse, float)[:3]))
        target = target + extra

    def residual(p: float) -> tuple[float, float]:
        r, k = _residual(dst_terms, colour, target, jnp.float64(p), to_model, mask, extra)
        return float(r), float(k)

    if not start > 0:  # an exponent of 0: the lobe is the constant 1 in every model
        raise ValueError(f"{from_model} exponent {value:g}: a lobe of exponent 0 is constant "
                         "(the same in every model), so there is no lobe shape to fit; "
                         "its equivalent is exponent 0")
    if dst.parameter == "roughness":
        low, high = start / math.sqrt(span), min(1.0, start * math.sqrt(span))
    else:
        low, high = start / span, start * span
    return fit_parameter(residual, low, high)


# --------------------------------------------------------------------------- a whole conversion


def _phong_exponent(from_model: str, value_in: float, to_model: str, value_out: float):
    """The Phong exponent of a conversion with a Phong leg (the mapping's domain is in α)."""
    return value_in if from_model == "phong" else value_out if to_model == "phong" else None


@scoped
def convert_in_scene(scene: Scene | None, from_model: str, value: float, to_model: str, *,
                     theta_d_deg: float | None = None, light: int | None = None,
                     method: str = "least-squares", material: Material | None = None) -> dict:
    """Convert lobe parameter ``value`` of ``from_model`` to ``to_model`` (see
    :func:`phongfit.convert.convert_parameter`), taking θd from ``scene`` where the
    conversion has a Phong leg.

    θd: ``theta_d_deg`` when given; else, with a scene, light ``light``'s θd at its
    highlight, or — with no ``light`` — the only specular light's, or, with several lights,
    a tube light, or one outside the mapping's domain (α·cos³θd < 1.5, or the highlight's
    centre off the visible surface), the image-level least-squares value
    (:func:`image_fit`) is the answer; without a scene θd = 0 (a headlight), said so in
    ``theta_d_source`` and ``warnings``.
    Returns a JSON-able report: ``value``, ``ks_scale``, ``theta_d_deg``,
    ``theta_d_source``, ``lights`` (per light: θd, the converted value and scale),
    ``image_fit`` and ``warnings`` (lights disagreeing by more than the mapping's error,
    θd outside its validated domain, a highlight whose centre is
    off the visible surface, an image fit on its search bound)."""
    from .convert import MAPPING_DOMAIN, MAPPING_REL_ERROR, convert_parameter

    phong_leg = "phong" in (from_model, to_model) and from_model != to_model
    warnings: list[str] = []
    report: dict = {"lights": [], "image_fit": None}
    highlights: list[LightHighlight] = []
    if scene is not None:
        highlights = light_highlights(scene, from_model, value)
        for h in highlights:
            d = h.to_dict()
            if h.theta_d_deg is not None:
                d["value"], d["ks_scale"] = convert_parameter(value, from_model, to_model,
                                                              h.theta_d_deg, method=method)
            report["lights"].append(d)
        lit = [h for h in highlights if h.theta_d_deg is not None]
        if not lit:
            raise ValueError("scene: no light puts a specular highlight on the visible surface")
    if light is not None:
        if scene is None:
            raise ValueError("light: needs a scene")
        match = [h for h in highlights if h.index == light]
        if not match or match[0].theta_d_deg is None:
            raise ValueError(f"light: light {light} puts no specular highlight on the visible "
                             f"surface (scene has {len(scene.lights)} light(s))")

    fit_used = False
    if not phong_leg:
        theta, source = None, "not used (no Phong leg in this conversion)"
    elif theta_d_deg is not None:
        theta, source = float(theta_d_deg), "--theta-d"
    elif scene is None:
        theta, source = 0.0, "default 0 (headlight: no scene and no θd given)"
        warnings.append("θd = 0 assumed (a light along the view direction); give --theta-d "
                        "or --scene for the θd where the material is seen")
    else:
        lit = [h for h in highlights if h.theta_d_deg is not None]
        # a tube is an extended source: its highlight is a streak, not one lobe, so only
        # the image fit is an equivalent (measured: the dominant node's θd is 5% off)
        pick = ([h for h in lit if h.index == light] if light is not None
                else lit if len(lit) == 1 and lit[0].type != "tube" else [])
        if pick:
            theta = pick[0].theta_d_deg
            source = f"light {pick[0].index} ({pick[0].type}): local θd at its highlight"
            if not pick[0].centre_visible:
                warnings.append(f"light {pick[0].index}: its highlight's centre is off the "
                                f"visible lit surface (peak base {pick[0].peak_base:.3f}); "
                                "the mapping does not hold there")
                if light is None:
                    theta, fit_used = None, True
                    source = ("image-level least squares (the highlight's centre of light "
                              f"{pick[0].index} is off the visible surface)")
        else:
            theta, fit_used = None, True
            source = (f"image-level least squares over {len(lit)} lights" if len(lit) > 1
                      else f"image-level least squares (light {lit[0].index} is a tube: an "
                      "extended source)")
    out_value = out_scale = None
    if not fit_used:
        out_value, out_scale = convert_parameter(value, from_model, to_model, theta,
                                                 method=method)
        alpha = _phong_exponent(from_model, value, to_model, out_value)
        q = None if alpha is None or theta is None else alpha * math.cos(math.radians(theta)) ** 3
        if phong_leg and q is not None and q < MAPPING_DOMAIN:
            warnings.append(f"α·cos³θd = {q:.3g} < {MAPPING_DOMAIN}: outside the mapping's "
                            "validated domain (the lobe is cut by the terminator and the limb)")
            if scene is not None and theta_d_deg is None and light is None:
                theta, fit_used = None, True
                source = ("image-level least squares (the light's α·cos³θd is outside the "
                          "mapping's domain)")
    if scene is not None:
        start = out_value if out_value is not None else float(np.median(
            [d["value"] for d in report["lights"] if "value" in d]))
        f = image_fit(scene, from_model, value, to_model, start, material=material)
        report["image_fit"] = {"value": f.value, "ks_scale": f.scale, "residual": f.residual,
                               "at_bound": f.at_bound}
        if f.at_bound:
            warnings.append("image fit: the optimum is on the search bound (no interior "
                            "minimum); its value is not an equivalent")
        if fit_used:
            out_value, out_scale = f.value, f.scale
        vals = [d["value"] for d, h in zip(report["lights"], highlights, strict=True)
                if "value" in d and h.centre_visible]
        if phong_leg and len(vals) > 1 and max(vals) / min(vals) - 1.0 > MAPPING_REL_ERROR:
            warnings.append(f"lights disagree: the per-light values span {min(vals):.4g} to "
                            f"{max(vals):.4g} ({100 * (max(vals) / min(vals) - 1):.1f}% > the "
                            f"mapping's {100 * MAPPING_REL_ERROR:.1f}%)"
                            + ("; the image-level fit is used" if fit_used else ""))
    report.update(value=out_value, ks_scale=out_scale, theta_d_deg=theta,
                  theta_d_source=source, warnings=warnings)
    return report

r"""The fitting objective: views, the per-view linear design, residuals.

A :class:`View` is a target image of one scene (geometry, camera, lights); several views
share one material.  :func:`build_design` turns a view into a :class:`Design`: the
target and weights of its fitted pixels and everything of the shading that does not
depend on the material, computed **once** (:func:`phongfit.shading.shading_terms`):

.. math::

    y_{pc} \approx k_{e,c} + k_{a,c} A_{pc} + k_{d,c} D_{pc} + k_{s,c} S_{pc}(n),
    \qquad S_{pc}(n) = \sum_j w_{jp}\, e^{n \ell_{jp}}\, L_{s,jc},
    \qquad y_{p\alpha} \approx k_{d,\alpha}

for every fitted pixel *p* and channel *c*, with :math:`\ell = \log\max(b, 10^{-20})`
the log of the specular base (precomputed, so one evaluation costs one ``exp`` per
light node and pixel; :math:`\ell = -\infty` marks b = 0, where OpenGL's
:math:`0^n` is 1 at n = 0 and 0 for n > 0) — exactly :func:`phongfit.shading.combine`
without clamping.

Residual: :math:`r = w \odot (\text{model} - y)` over the fitted entries, with
:math:`w = 1/\sigma` (the per-entry noise; 1 when it is unknown) and :math:`w = 0` on
excluded entries.

Which pixels and entries are fitted
-----------------------------------
* Only pixels fully covered by the surface (:attr:`GBuffer.mask`) and inside the view's
  optional ``mask``; supersampled G-buffers (spp > 1) average their samples.
* **Saturation.** When the scene clamps (``"clamp": true``) or the target is quantised
  (8/16-bit), an RGB entry at the clip — :math:`y \ge 1 - \tau` or :math:`y \le 0` — is
  only a bound on the true value, so it is **excluded** (weight 0), never fitted as a
  true value.  :math:`\tau` is half a quantisation step for quantised targets, 1e-6
  otherwise.  Exclusion is per (pixel, channel): the channels of a pixel are separate
  equations (channel *c* depends only on the channel-*c* coefficients and n), so a
  pixel with a clipped red keeps its green and blue.  On the remaining entries the
  *unclamped* model is used: at the solution it is below the clip there, and it keeps
  the objective smooth (and linear in the colours for variable projection).  Alpha is
  not censored: an alpha of 1 is taken as kd.a = 1.
* **Quantised targets** (``quantization_step``, e.g. 1/255, with ``encoding`` "srgb" or
  "linear"): the pixels are the decoded linear values and each entry's noise is the
  quantisation error, :math:`\sigma_{\text{lin}} = \frac{d\,\text{linear}}{d\,\text{encoded}}
  \cdot \text{step}/\sqrt{12}` (computed as the linear width of one code / √12).
"""

from __future__ import annotations

import functools
import weakref
from dataclasses import dataclass
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from ..geometry.gbuffer import GBuffer
from ..render import DTYPES, compute_gbuffer
from ..scene import MODELS, Scene
from ..shading import POW_FLOOR, ShadingPlan, make_plan, shading_terms
from . import _aot
from . import params as P

FLOAT_SATURATION_TOL = 1e-6


# --------------------------------------------------------------------------- views


@dataclass(frozen=True, eq=False)
class View:
    """One target image of one scene.

    Attributes:
        target: (H, W, 4) linear straight RGBA (or (H, W, 3): alpha is then not fitted).
        scene: the scene that produced it (geometry, camera, lights, model, clamp); its
            material is ignored here (it is the fit's default start).
        sigma: noise standard deviation in linear units, a number or per pixel (H, W) or
            per entry (H, W, 4); None: unknown (uniform, estimated from the residual) or,
            for quantised targets, the quantisation noise.
        mask: optional (H, W) bool, the pixels to use (inside the object mask).
        quantization_step: one code in encoded units (1/255 for 8-bit) for quantised
            targets; None for float images.
        encoding: "srgb" or "linear": how a quantised target was encoded (``target``
            itself is always linear).
        name: a label for messages.
    """

    target: Any
    scene: Scene
    sigma: Any = None
    mask: Any = None
    quantization_step: float | None = None
    encoding: str = "linear"
    name: str = ""

    @classmethod
    def from_image(cls, image, scene: Scene, **kw) -> View:
        """A view of a :class:`phongfit.io.ImageData` (its pixels, quantisation, encoding)."""
        kw.setdefault("name", getattr(image, "path", ""))
        return cls(target=image.pixels, scene=scene,
                   quantization_step=getattr(image, "quantization_step", None),
                   encoding=getattr(image, "encoding", "linear"), **kw)

    @property
    def label(self) -> str:
        return self.name or "target"


# --------------------------------------------------------------------------- the design


class Design(eqx.Module):
    """Material-independent data of one view (see the module docstring); a pytree.

    Shapes: P fitted pixels, S = P·spp shading samples (grouped by pixel: samples
    ``p·spp … p·spp + spp − 1`` belong to pixel p), K specular light nodes.
    ``y``/``w`` (4, P); ``ambient``/``diffuse`` (3, P) (pixel means) or None when the
    scene has no such light; ``spec_weight`` (K, S) att·spot·[N·L>0], ``spec_logb``
    (K, S), ``spec_colour`` (K, 3), all None without specular light.

    The specular methods accept a scalar n or a batch (B,) and return (3, P) or (3, B, P)
    (component-major, as in :mod:`phongfit.shading`).
    """

    y: jax.Array
    w: jax.Array
    ambient: jax.Array | None
    diffuse: jax.Array | None
    spec_weight: jax.Array | None
    spec_logb: jax.Array | None
    spec_colour: jax.Array | None
    num_pixels: int = eqx.field(static=True)
    spp: int = eqx.field(static=True, default=1)

    @property
    def dtype(self):
        return self.y.dtype

    @property
    def has_specular(self) -> bool:
        return self.spec_weight is not None

    def _node_sum(self, per_node):
        r"""Σ_j L_s,j ⊗ q_j for per-node arrays q (K, ..., S) → (3, ..., P), the mean over
        each pixel's samples.  Unrolled over the nodes (XLA:CPU runs contractions over a
        short axis far slower than a fused sum)."""
        k = per_node.shape[0]
        if k <= 16:
            out = sum(self.spec_colour[j].reshape(3, *([1] * (per_node.ndim - 1)))
                      * per_node[j][None] for j in range(k))
        else:
            out = jnp.einsum("kc,k...->c...", self.spec_colour, per_node)
        if self.spp > 1:
            out = out.reshape(*out.shape[:-1], self.num_pixels, self.spp).mean(-1)
        return out

    def _logb(self, ndim: int):
        """(ℓ with 0 at the zero bases, the mask of positive bases), (K, 1…, S)."""
        extra = (slice(None),) + (None,) * ndim + (slice(None),)
        logb = self.spec_logb[extra]
        positive = logb > -jnp.inf
        return jnp.where(positive, logb, 0.0), positive

    def _powers(self, shininess):
        r"""(n ℓ, w b^n) per node: (K, ..., S) for n of shape (...).  b^n is
        :math:`e^{n\ell}` where b > 0 and OpenGL's 0^n (1 at n = 0, else 0) where b = 0
        (ℓ = −∞), as :func:`phongfit.shading.safe_pow`; ``nℓ`` is 0 at the zero bases, so
        the derivatives b^n·nℓ and b^n·ℓ stay finite."""
        n = jnp.asarray(shininess, self.dtype)
        logb, positive = self._logb(n.ndim)
        nl = n[..., None] * logb
        power = jnp.where(positive, jnp.exp(nl), (n == 0)[..., None].astype(self.dtype))
        return nl, self.spec_weight[(slice(None),) + (None,) * n.ndim + (slice(None),)] * power

    def _zeros(self, shininess):
        return jnp.zeros((3, *jnp.shape(shininess), self.num_pixels), self.dtype)

    def specular(self, shininess):
        r"""S(n) (3, ..., P): :math:`\sum_j w_j e^{n\ell_j} L_{s,j}`; zeros without specular
        light.  ``shininess`` is a scalar or a batch (...)."""
        if not self.has_specular:
            return self._zeros(shininess)
        return self._node_sum(self._powers(shininess)[1])

    def specular_and_dlog(self, shininess):
        r"""(S(n), ∂S/∂log n) with ∂S/∂log n = :math:`\sum_j w_j e^{n\ell_j}\, n\ell_j L_{s,j}`."""
        if not self.has_specular:
            z = self._zeros(shininess)
            return z, z
        nl, q = self._powers(shininess)
        return self._node_sum(q), self._node_sum(q * nl)

    def specular_and_dn(self, shininess):
        r"""(S(n), ∂S/∂n), one power per node and sample."""
        if not self.has_specular:
            z = self._zeros(shininess)
            return z, z
        _, q = self._powers(shininess)
        logb, _ = self._logb(jnp.ndim(shininess))
        return self._node_sum(q), self._node_sum(q * logb)

    def max_specular(self, shininess):
        """The largest specular weight·base^n over all nodes and samples (0 without)."""
        if not self.has_specular:
            return jnp.zeros((), self.dtype)
        return jnp.max(self._powers(shininess)[1])

    def rgba(self, x):
        """The model (4, P) for the physical parameter vector x (16,), unclamped."""
        x = jnp.asarray(x, self.dtype)
        rgb = jnp.broadcast_to(x[13:16, None], (3, self.num_pixels))
        if self.ambient is not None:
            rgb = rgb + x[0:3, None] * self.ambient
        if self.diffuse is not None:
            rgb = rgb + x[4:7, None] * self.diffuse
        if self.has_specular:
            rgb = rgb + x[8:11, None] * self.specular(x[P.SHININESS])
        alpha = jnp.broadcast_to(x[P.KD_ALPHA], (1, self.num_pixels))
        return jnp.concatenate([rgb, alpha], axis=0)

    def residual(self, x):
        """w ⊙ (model − y), (4, P)."""
        return self.w * (self.rgba(x) - self.y)


Problem = tuple[Design, ...]


def residual_vector(problem: Problem, x):
    """All views' weighted residuals, flattened (m,)."""
    return jnp.concatenate([d.residual(x).reshape(-1) for d in problem])


def cost(problem: Problem, x):
    """½‖r‖²."""
    return 0.5 * sum(jnp.sum(d.residual(x) ** 2) for d in problem)


# --------------------------------------------------------------------------- view → design


@dataclass(frozen=True)
class ViewInfo:
    """What :func:`build_design` learnt about a view (not needed inside the solvers)."""

    label: str
    plan: ShadingPlan
    num_pixels: int
    pixel_index: np.ndarray  # (P,) flat pixel index of each fitted pixel
    num_entries: int  # fitted (pixel, channel) entries (weight > 0)
    saturated: int  # RGB entries excluded as saturated / censored
    sigma_known: bool
    has_alpha: bool


@functools.lru_cache(maxsize=64)
def _terms_fn(plan: ShadingPlan, spp: int):
    def pixel_mean(a):
        if a is None or spp == 1:
            return a
        return a.reshape(a.shape[0], -1, spp).mean(-1)

    def fn(normal, view, points, lights, global_ambient):
        t = shading_terms(plan, normal, view, points, lights, global_ambient)
        amb, dif = pixel_mean(t.ambient), pixel_mean(t.diffuse)
        if t.spec_weight is None:
            return amb, dif, None, None, None
        weight = jnp.concatenate(t.spec_weight, axis=0)
        base = jnp.concatenate(t.spec_base, axis=0)
        # ℓ = log max(b, ε) where b > 0 (as safe_pow), −∞ marks b = 0 (0^n = [n = 0])
        logb = jnp.where(base > 0, jnp.log(jnp.clip(base, POW_FLOOR, 1.0)), -jnp.inf)
        colour = jnp.concatenate([jnp.broadcast_to(c, (w.shape[0], 3))
                                  for c, w in zip(t.spec_colour, t.spec_weight, strict=True)])
        return amb, dif, weight, logb, colour

    return jax.jit(fn)


class _Geometry(NamedTuple):
    pixels: np.ndarray  # (P,) flat index of the fitted pixels, ascending
    fields: tuple  # normal, view, position of the samples (3, S), grouped by pixel


_GEOMETRY_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _geometry(gb: GBuffer, npdt: np.dtype, mask, label: str) -> _Geometry:
    """The fitted pixels of a G-buffer and their samples on the device (cached when
    there is no user mask: fits change materials, never geometry)."""
    if mask is None:
        per_gb = _GEOMETRY_CACHE.setdefault(gb, {})
        if npdt in per_gb:
            return per_gb[npdt]
    use = gb.mask.reshape(-1)
    if mask is not None:
        m = np.asarray(mask, bool)
        if m.shape != (gb.height, gb.width):
            raise InputError(f"{label}: mask must be ({gb.height}, {gb.width}), got {m.shape}")
        use = use & m.reshape(-1)
    pixels = np.flatnonzero(use)
    if pixels.size == 0:
        raise InputError(f"{label}: no visible pixel: the object does not cover any pixel "
                         "of the image (check the camera, the geometry and the mask)")
    if gb.samples_per_pixel > 1:
        # samples of the fitted (fully covered) pixels, grouped by pixel: spp each
        samples = np.flatnonzero(use[gb.pixel_index])
        samples = samples[np.argsort(gb.pixel_index[samples], kind="stable")]
    else:
        order = np.empty(gb.width * gb.height, int)
        order[gb.pixel_index] = np.arange(gb.num_samples)
        samples = order[pixels]
    fields = tuple(jax.device_put(np.ascontiguousarray(a[samples].T, npdt))
                   for a in (gb.normal, gb.view, gb.position))
    geo = _Geometry(pixels, fields)
    if mask is None:
        _GEOMETRY_CACHE[gb][npdt] = geo
    return geo


def _terms(gb: GBuffer, geo: _Geometry, model: str, spp: int, lights, ambient, *,
           cache: bool):
    """The plan and shading terms of a view, computed once per G-buffer, lights and dtype
    (many targets of one scene — a batch, a noise study — share them)."""
    leaves, tree = jax.tree.flatten(lights)
    key = ("terms", model, spp, tree, ambient.dtype.str, ambient.tobytes(),
           tuple(a.tobytes() for a in leaves))
    per_gb = _GEOMETRY_CACHE.setdefault(gb, {}) if cache else {}
    if key not in per_gb:
        stale = [k for k in per_gb if isinstance(k, tuple) and k[0] == "terms"]
        for k in stale[:-15]:  # keep the 16 most recent light settings per G-buffer
            del per_gb[k]
        plan = make_plan(model, ambient, lights, clamp=False)
        args = (*geo.fields, lights, ambient)
        per_gb[key] = plan, _aot.call(("terms", plan, spp), _terms_fn(plan, spp), *args)
    return per_gb[key]


@functools.lru_cache(maxsize=32)
def _ones(rows: int, cols: int, npdt: np.dtype):
    """A device array of ones (cached: designs share it; arrays are immutable)."""
    return jnp.ones((rows, cols), npdt)


def _quantisation_width(target: np.ndarray, step: float, encoding: str) -> np.ndarray:
    """Linear width of one code at each entry (H, W, 4) (alpha is never encoded)."""
    width = np.full(target.shape, float(step))
    if encoding == "srgb":
        from ..io import srgb_decode, srgb_encode

        e = srgb_encode(np.clip(target[..., :3], 0.0, None))
        width[..., :3] = (srgb_decode(np.minimum(e + step / 2, 1.0))
                          - srgb_decode(np.maximum(e - step / 2, 0.0)))
    return width


def _entry_sigma(sigma, shape, label: str) -> np.ndarray | None:
    if sigma is None:
        return None
    s = np.asarray(sigma, float)
    h, w, _ = shape
    if s.ndim == 0:
        s = np.full((h, w, 4), float(s))
    elif s.shape == (h, w):
        s = np.repeat(s[..., None], 4, axis=2)
    elif s.shape != (h, w, 4):
        raise InputError(f"{label}: sigma must be a number, ({h}, {w}) or ({h}, {w}, 4), "
                         f"got shape {s.shape}")
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InputError(f"{label}: sigma must be finite and positive")
    return s


def check_view(view: View) -> tuple[np.ndarray, bool]:
    """Validate a view's target; returns it as (H, W, 4) float64 and whether it had alpha."""
    label = view.label
    scene = view.scene
    if not isinstance(scene, Scene):
        raise InputError(f"{label}: expected a phongfit Scene, got {type(scene).__name__}")
    raw = view.target
    kind = getattr(getattr(raw, "dtype", None), "kind", None)
    if kind is None:
        try:
            kind = np.asarray(raw).dtype.kind
        except (TypeError, ValueError, RecursionError):
            kind = "O"
    if kind in "biu":
        raise InputError(f"{label}: target: an integer/bool array ({np.asarray(raw).dtype}) "
                         "holds codes, not linear values; decode it first (phongfit.read_image "
                         "reads the file, or divide by 255 and decode sRGB, giving the View "
                         "quantization_step=1/255)")
    if kind == "c":
        raise InputError(f"{label}: target: complex values are not an image")
    try:
        target = np.asarray(raw, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{label}: the target is not a numeric image") from None
    if target.ndim != 3 or target.shape[2] not in (3, 4):
        raise InputError(f"{label}: expected an (H, W, 3) or (H, W, 4) image, got shape "
                         f"{target.shape}")
    h, w = target.shape[:2]
    if (w, h) != (scene.image.width, scene.image.height):
        raise InputError(f"{label}: image is {w}x{h} but the scene renders "
                         f"{scene.image.width}x{scene.image.height}")
    if not scene.lights:
        raise InputError(f"{label}: the scene has no lights (a fit needs at least one)")
    has_alpha = target.shape[2] == 4
    if not has_alpha:
        target = np.concatenate([target, np.ones((h, w, 1))], axis=2)
    if view.encoding not in ("srgb", "linear"):
        raise InputError(f"{label}: encoding must be 'srgb' or 'linear', got {view.encoding!r}")
    return target, has_alpha


def build_design(view: View, model: str | None = None, dtype="float32", *,
                 host: bool = False) -> tuple[Design, ViewInfo]:
    """Precompute the material-independent data of ``view`` (see the module docstring).

    ``model`` overrides the scene's ("blinn-phong" or "phong").  ``host``: keep the
    target and weights (``y``, ``w``) as NumPy arrays (a batch stacks them on the host
    and transfers them once).  Raises
    :class:`~phongfit.errors.InputError` for a wrong size, non-finite pixels, a scene
    without lights or no usable pixel.
    """
    label = view.label
    target, has_alpha = check_view(view)
    scene = view.scene
    if model is not None:
        if model not in MODELS:
            raise InputError(f"unknown model {model!r} (expected one of {', '.join(MODELS)})")
        scene = scene.replace(model=model)
    h, w = target.shape[:2]

    gb = compute_gbuffer(scene)
    npdt = np.dtype(DTYPES[dtype] if isinstance(dtype, str) else dtype)
    geo = _geometry(gb, npdt, view.mask, label)
    pixels = geo.pixels
    flat = target.reshape(h * w, 4)
    y = flat[pixels]
    if not np.all(np.isfinite(y)):
        bad = int(np.sum(~np.all(np.isfinite(y), axis=1)))
        raise InputError(f"{label}: {bad} visible pixel(s) are NaN or infinite")
    # sums of squares over every pixel must stay finite in the fit's dtype
    limit = float(np.sqrt(np.finfo(npdt).max)) / (1e3 * max(int(y.size), 1))
    if y.size and float(np.max(np.abs(y))) > limit:
        raise InputError(f"{label}: pixel values up to {float(np.max(np.abs(y))):.3g} overflow "
                         f"{npdt.name} sums (limit {limit:.3g}); fit with dtype float64 or "
                         "rescale the image")

    # noise, quantisation and saturation
    sigma = _entry_sigma(view.sigma, (h, w, 4), label)
    quantised = view.quantization_step is not None
    if quantised:
        qstep = float(view.quantization_step)
        if not (0 < qstep < 1):
            raise InputError(f"{label}: quantization_step must be in (0, 1), got {qstep}")
        width = _quantisation_width(target, qstep, view.encoding).reshape(h * w, 4)[pixels]
        if sigma is None:
            sigma_p = width / np.sqrt(12.0)
        else:
            sigma_p = sigma.reshape(h * w, 4)[pixels]
        tol_hi = 0.5 * width[:, :3]
    else:
        sigma_p = None if sigma is None else sigma.reshape(h * w, 4)[pixels]
        tol_hi = FLOAT_SATURATION_TOL
    # weights: None while they are all 1 (the common case: then made on the device)
    weight = None if sigma_p is None else 1.0 / sigma_p
    n_saturated = 0
    if scene.clamp or quantised:
        saturated = (y[:, :3] >= 1.0 - tol_hi) | (y[:, :3] <= 0.0)
        n_saturated = int(saturated.sum())
        if n_saturated:
            weight = np.ones_like(y) if weight is None else weight
            weight[:, :3][saturated] = 0.0
            if not np.any(weight[:, :3] > 0):
                raise InputError(f"{label}: no usable pixel: every visible RGB value is "
                                 "saturated")
    if not has_alpha:
        weight = np.ones_like(y) if weight is None else weight
        weight[:, 3] = 0.0

    # shading terms, once
    spp = gb.samples_per_pixel
    lights = jax.tree.map(lambda a: np.asarray(a, npdt), scene.lights)
    ambient = np.asarray(scene.global_ambient, npdt)
    plan, (amb, dif, sw, slogb, scol) = _terms(gb, geo, scene.model, spp, lights, ambient,
                                               cache=view.mask is None)
    put = (lambda a: np.ascontiguousarray(a.T, npdt)) if host else (
        lambda a: jax.device_put(np.ascontiguousarray(a.T, npdt)))
    if weight is None:
        w_dev = _ones(4, int(pixels.size), npdt)
        entries = 4 * int(pixels.size)
    else:
        w_dev = put(weight)
        entries = int(np.sum(weight > 0))
    design = Design(
        y=put(y), w=w_dev, ambient=amb, diffuse=dif,
        spec_weight=sw, spec_logb=slogb, spec_colour=scol,
        num_pixels=int(pixels.size), spp=spp)
    info = ViewInfo(label=label, plan=plan, num_pixels=int(pixels.size), pixel_index=pixels,
                    num_entries=entries, saturated=n_saturated,
                    sigma_known=sigma_p is not None,
                    has_alpha=has_alpha)
    return design, info


def build_problem(views, model: str | None = None, dtype="float32", *, host: bool = False
                  ) -> tuple[Problem, tuple[ViewInfo, ...]]:
    """:func:`build_design` for every view."""
    built = [build_design(v, model, dtype, host=host) for v in views]
    return tuple(d for d, _ in built), tuple(i for _, i in built)


__all__ = ["View", "Design", "Problem", "ViewInfo", "build_design", "build_problem",
           "residual_vector", "cost"]

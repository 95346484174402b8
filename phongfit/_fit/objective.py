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

Shading frequency.  With ``"shading": "vertex"`` (GL_SMOOTH) the terms are evaluated at
the mesh's vertices and interpolated with each sample's perspective-correct barycentrics
:math:`\beta`: :math:`A_p = \sum_i \beta_i A_{v_i}` (likewise D) and
:math:`S_p(n) = \sum_i \beta_i \sum_j w_{j v_i} e^{n \ell_{j v_i}} L_{s,j}`, which is the
same structure with three sub-samples per sample (weights :math:`3\beta_i w`, the design's
``spp`` tripled), so every solver, identifiability and the uncertainties work on it
unchanged; ``"flat"`` (GL_FLAT) takes one sub-sample, the face's last vertex.  OpenGL
clamps vertex colours before interpolating, so in a clamped ``"vertex"`` view a pixel
next to a vertex at the clip is not the linear model: :func:`censor_vertex_clamp` leaves
those entries out at a fitted solution, repeated until the set is stable
(:func:`phongfit._fit.engine.settle_vertex_clamp`).

Residual: :math:`r = w \odot (\text{model} - y)` over the fitted entries, with
:math:`w = 1/\sigma` (the per-entry noise; 1 when it is unknown) and :math:`w = 0` on
excluded entries.

Which pixels and entries are fitted
-----------------------------------
* Only pixels fully covered by the surface (:attr:`GBuffer.mask`) and inside the view's
  optional ``mask``; supersampled G-buffers (spp > 1) average their samples.
* **Saturation.** When the scene clamps (``"clamp": true``), the target is quantised
  (8/16-bit), or a float target reaches exactly 1 and never exceeds it (an image clipped
  at white, whatever its scene says), an RGB entry at the clip — :math:`y \ge 1 - \tau`,
  a code 0, or a float exactly 0 in a clamped scene — is only a bound on the true value,
  so it is **excluded** (weight 0), never fitted as a true value (where the noise is
  known or estimated, the engine fits these entries, and a clipped float's exact 0s, as
  censored instead: :mod:`phongfit._fit.censoring`).  A float below 0 is kept: no clamped render is
  negative (every shading term is ≥ 0), so it is noise on a dark value, and leaving it
  out kept only the positive noise there.  :math:`\tau` is half a quantisation step for
  quantised targets, 1e-6 otherwise.  Exclusion is per (pixel, channel): the channels of
  a pixel are separate equations (channel *c* depends only on the channel-*c* coefficients
  and n), so a pixel with a clipped red keeps its green and blue.  On the remaining entries the
  *unclamped* model is used: at the solution it is below the clip there, and it keeps
  the objective smooth (and linear in the colours for variable projection).  Alpha is
  fitted as values here; a noisy alpha clipped at 1 gets kd.a from its censored
  likelihood afterwards (:func:`phongfit._fit.engine._censored_alpha`).
* **Quantised targets** (``quantization_step``, e.g. 1/255, with ``encoding`` "srgb" or
  "linear"): the pixels are the decoded linear values and each entry's noise is the
  quantisation error, :math:`\sigma_{\text{lin}} = \frac{d\,\text{linear}}{d\,\text{encoded}}
  \cdot \text{step}/\sqrt{12}` (computed as the linear width of one code / √12).
"""

from __future__ import annotations

import dataclasses
import functools
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._pytree import Module, static_field
from ..errors import InputError
from ..geometry.gbuffer import GBuffer
from ..render import DTYPES, compute_gbuffer, interpolate
from ..scene import MODELS, Scene
from ..shading import POW_FLOOR, ShadingPlan, make_plan, power_of_log, shading_terms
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
        lossy: the codec of a lossy file (:class:`phongfit.io.codecs.JpegCodec` for a
            JPEG, from :meth:`from_image`); None for lossless targets.  A fit of a lossy
            view corrects the codec's bias (:mod:`phongfit._fit.lossy`).
        white_margin: codes below white that are also taken as saturated (excluded) in a
            quantised target, 0 by default: a lossy codec spreads a highlight clipped at
            white over the codes below 255 (JPEG ringing), and a clipped entry decoded
            at 250 is not a measurement of an unclipped 0.96.  Set by the lossy
            correction from the codec's own image of the fit
            (:func:`phongfit._fit.lossy.white_margin`), and kept by its replicates.
        censored: (H, W, 3) bool or None: the RGB entries at the code-0 edge of a
            censored fit (:mod:`phongfit._fit.censoring`, set by the engine): the code-0
            ones, whose target is their working response (fitted with their σ even at or
            below 0, not left out as saturated), and those whose model value is just
            above the edge (their noise is truncated by it); all are left out of the
            residual's noise and correlation estimates.
    """

    target: Any
    scene: Scene
    sigma: Any = None
    mask: Any = None
    quantization_step: float | None = None
    encoding: str = "linear"
    name: str = ""
    lossy: Any = None
    white_margin: int = 0
    censored: Any = None

    @classmethod
    def from_image(cls, image, scene: Scene, **kw) -> View:
        """A view of a :class:`phongfit.io.ImageData` (its pixels, quantisation, encoding)."""
        kw.setdefault("name", getattr(image, "path", ""))
        if "lossy" not in kw and getattr(image, "format", None) and getattr(image, "path", ""):
            from ..io.codecs import codec_of

            kw["lossy"] = codec_of(image.path, image.format)
        # an image without an alpha channel (JPEG, RGB PNG/EXR) says nothing about kd.a:
        # its pixels' filled-in alpha of 1 is not a measurement
        pixels = image.pixels if getattr(image, "has_alpha", True) else image.pixels[..., :3]
        return cls(target=pixels, scene=scene,
                   quantization_step=getattr(image, "quantization_step", None),
                   encoding=getattr(image, "encoding", "linear"), **kw)

    def quantisation_sigma(self) -> np.ndarray:
        """(H, W, 4) the quantisation noise of a quantised target's codes: each code's
        linear width / √12 (an RGB target gets alpha 1, as the fit does); 0 for floats."""
        from ..io import quantisation_width  # when needed: phongfit.io loads OpenImageIO

        target = with_alpha(np.asarray(self.target, float))
        if self.quantization_step is None:
            return np.zeros(target.shape)
        return quantisation_width(target, float(self.quantization_step),
                                  self.encoding) / np.sqrt(12.0)

    def rendered(self, x, model: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(RGB (H, W, 3), object mask (H, W)) of the view's scene rendered at material
        x (16,) in float64 (``model`` replacing the scene's shading model when given)."""
        from ..render import render

        scene = self.scene if model is None else self.scene.replace(model=model)
        img = np.asarray(render(scene, dtype="float64", material=P.to_material(x)), float)
        return img[..., :3], img[..., 3] > 0

    @property
    def label(self) -> str:
        return self.name or "target"


# --------------------------------------------------------------------------- the design


class Design(Module):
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
    num_pixels: int = static_field()
    spp: int = static_field(default=1)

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
        (ℓ = −∞), by :func:`phongfit.shading.power_of_log`; ``nℓ`` is 0 at the zero bases,
        so the derivatives b^n·nℓ and b^n·ℓ stay finite."""
        n = jnp.asarray(shininess, self.dtype)
        logb, positive = self._logb(n.ndim)
        nl = n[..., None] * logb
        power = power_of_log(logb, positive, n[..., None])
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


def as_views(target, scene: Scene | None = None) -> list[View]:
    """The views ``fit`` was given: a :class:`View`, a list of them, a ``(target, scene)``
    pair, or a target image with ``scene``."""
    if scene is not None:
        return as_views(View(target, scene))
    if isinstance(target, View):
        if not isinstance(target.scene, Scene):  # None, a dict: AttributeError before
            raise TypeError(f"{target.label}: View.scene: expected a phongfit Scene, got "
                            f"{type(target.scene).__name__}")
        return [target]
    if (isinstance(target, tuple) and len(target) == 2 and isinstance(target[1], Scene)):
        return [View(*target)]
    if isinstance(target, Sequence) and not isinstance(target, (str, bytes)):
        views = []
        for item in target:
            views.extend(as_views(item, None))
        if views:
            return views
    raise InputError("fit: expected a View, a list of Views or (target, scene)")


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
    exact_alpha: float | None = None  # the alpha when it is one value on every fitted pixel
    shading: str = "pixel"
    vertex_clamp: VertexClamp | None = None  # clamped "vertex" views (see censor_vertex_clamp)
    censored: np.ndarray | None = None  # (3, P) the working-response entries (View.censored)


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
    samples: np.ndarray  # (S,) G-buffer sample index of each, grouped by pixel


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
    geo = _Geometry(pixels, fields, samples)
    if mask is None:
        _GEOMETRY_CACHE[gb][npdt] = geo
    return geo


def _terms(gb: GBuffer, geo: _Geometry, model: str, spp: int, lights, ambient, *,
           cache: bool, tag: str = "pixel", defer: bool = False):
    """The plan and shading terms of a view, computed once per G-buffer, lights and dtype
    (many targets of one scene — a batch, a noise study — share them); ``tag`` says
    whether ``geo`` holds the pixels' samples or the mesh's vertices.  With ``defer``,
    the terms may come as :class:`_DeferredTerms` (their program compiling in the
    background)."""
    leaves, tree = jax.tree.flatten(lights)
    key = ("terms", model, spp, tree, ambient.dtype.str, ambient.tobytes(),
           tuple(a.tobytes() for a in leaves), tag)
    per_gb = _GEOMETRY_CACHE.setdefault(gb, {}) if cache else {}
    if key not in per_gb:
        stale = [k for k in per_gb if isinstance(k, tuple) and k[0] == "terms"]
        for k in stale[:-15]:  # keep the 16 most recent light settings per G-buffer
            del per_gb[k]
        plan = make_plan(model, ambient, lights, clamp=False)
        args = (*geo.fields, lights, ambient)
        program = ("terms", plan, spp), _terms_fn(plan, spp)
        # (one thread of code generation: it compiles while the caller traces the solve)
        shapes = _aot.compile_ahead(*program, *args, serial=True) if defer else None
        terms = _DeferredTerms(shapes, program, args, per_gb, key, plan)
        if shapes is not None:
            return plan, terms
        terms.get()
    return per_gb[key]


class _DeferredTerms(NamedTuple):
    """Shading terms whose program compiles in the background (:func:`_terms` with
    ``defer``): ``shapes`` the results' :class:`jax.ShapeDtypeStruct`; :meth:`get`
    waits for the program, runs it and keeps the terms in the G-buffer's cache."""

    shapes: tuple
    program: tuple
    args: tuple
    per_gb: dict
    key: tuple
    plan: ShadingPlan

    def get(self) -> tuple:
        if self.key not in self.per_gb:
            self.per_gb[self.key] = self.plan, _aot.call(*self.program, *self.args)
        return self.per_gb[self.key][1]


@functools.lru_cache(maxsize=8)
def _interp_fn(spp: int, m: int):
    r"""Jitted: vertex terms (·, V) → the design's per-pixel / per-sample terms.

    A sample *s* with vertex weights :math:`\beta_{si}` (i < m) on vertices
    :math:`v_{si}` has :math:`A_s = \sum_i \beta_{si} A_{v_{si}}` (likewise D), and its
    specular sum becomes m sub-samples of weight :math:`m\,\beta_{si}\,w_{j v_{si}}` and
    log base :math:`\ell_{j v_{si}}` — the design's pixel mean over its ``spp·m``
    sub-samples is then exactly the interpolated :math:`S_p(n)`, so every solver works on
    it unchanged."""
    def pixel_mean(a):
        return a if spp == 1 else a.reshape(a.shape[0], -1, spp).mean(-1)

    def fn(amb, dif, weight, logb, index, beta):
        def interp(a):
            return None if a is None else pixel_mean(interpolate(a, index, beta))

        if weight is None:
            return interp(amb), interp(dif), None, None
        flat_index, flat_beta = index.reshape(-1), beta.reshape(-1)
        return (interp(amb), interp(dif), weight[:, flat_index] * (m * flat_beta),
                logb[:, flat_index])

    return jax.jit(fn)


class VertexClamp(NamedTuple):
    """Per-vertex data of a clamped ``"vertex"``-shaded view, to find the pixels whose
    triangle has a vertex colour at the clip (:func:`clamped_vertex_entries`)."""

    ambient: np.ndarray | None  # (3, V)
    diffuse: np.ndarray | None  # (3, V)
    spec_weight: np.ndarray | None  # (K, V)
    spec_logb: np.ndarray | None  # (K, V), −inf at b = 0
    spec_colour: np.ndarray | None  # (K, 3)
    pixel_vertices: np.ndarray  # (P, spp·3) the vertices each fitted pixel interpolates


def _vertex_terms(gb: GBuffer, geo: _Geometry, mode: str, model: str, lights, ambient,
                  npdt: np.dtype, *, cache: bool):
    """The plan, the design's interpolated terms and sub-samples per pixel of a
    ``"vertex"``/``"flat"`` view: :func:`phongfit.shading.shading_terms` at the mesh's
    vertices (the same terms as per pixel), mapped to the fitted samples."""
    vd = gb.vertices
    if vd is None:
        from ..scene import SPHERE_SHADING_HINT

        raise InputError(f"shading: {mode!r} needs mesh vertices: {SPHERE_SHADING_HINT}")
    per_gb = _GEOMETRY_CACHE.setdefault(gb, {}) if cache else {}
    fkey = ("vertex-fields", npdt.str)
    if fkey not in per_gb:
        per_gb[fkey] = tuple(jax.device_put(np.ascontiguousarray(a.T, npdt))
                             for a in (vd.normal, vd.view, vd.position))
    vgeo = _Geometry(np.arange(vd.num_vertices), per_gb[fkey], np.arange(vd.num_vertices))
    plan, (amb, dif, sw, slogb, scol) = _terms(gb, vgeo, model, 1, lights, ambient,
                                               cache=cache, tag="vertex")
    index, beta = vd.interpolation(mode)
    index, beta = index[geo.samples], beta[geo.samples]
    spp = gb.samples_per_pixel
    out = _aot.call(("vertex-interp", spp, index.shape[1]), _interp_fn(spp, index.shape[1]),
                    amb, dif, sw, slogb, jax.device_put(index),
                    jax.device_put(np.asarray(beta, npdt)))
    def host(a):
        return None if a is None else np.asarray(a, float)

    clamp = VertexClamp(host(amb), host(dif), host(sw), host(slogb), host(scol),
                        index.reshape(-1, spp * index.shape[1]))
    return plan, (*out[:2], out[2], out[3], scol), spp * index.shape[1], clamp


def clamped_vertex_entries(vc: VertexClamp, x, margin: float = 2e-3) -> np.ndarray:
    r"""(P, 3) bool: the RGB entries of pixels interpolating a vertex whose unclamped
    colour :math:`k_e + k_a A_v + k_d D_v + k_s S_v(n)` at the parameters ``x`` reaches
    ``1 − margin``.  OpenGL clamps that vertex colour before interpolating, so there the
    image is not the (linear) interpolated model; like saturated pixels these entries are
    only bounds and are left out of the fit."""
    x = np.asarray(x, float)
    nv = int(vc.pixel_vertices.max()) + 1
    c = np.broadcast_to(x[13:16, None], (3, nv)).copy()
    if vc.ambient is not None:
        c += x[0:3, None] * vc.ambient[:, :nv]
    if vc.diffuse is not None:
        c += x[4:7, None] * vc.diffuse[:, :nv]
    if vc.spec_weight is not None:
        n = x[P.SHININESS]
        logb = vc.spec_logb[:, :nv]
        with np.errstate(invalid="ignore", over="ignore"):
            power = np.where(logb > -np.inf, np.exp(n * np.where(logb > -np.inf, logb, 0.0)),
                             float(n == 0))
        c += x[8:11, None] * (vc.spec_colour.T @ (vc.spec_weight[:, :nv] * power))
    hot = c >= 1.0 - margin  # (3, V)
    return np.any(hot[:, vc.pixel_vertices], axis=2).T


@functools.lru_cache(maxsize=32)
def _ones(rows: int, cols: int, npdt: np.dtype):
    """A device array of ones (cached: designs share it; arrays are immutable; made on the
    host and transferred: an eager ``jnp.ones`` compiles two tiny XLA programs)."""
    return jax.device_put(np.ones((rows, cols), npdt))


MIN_NOISE_SIGMA, MAX_NOISE_SIGMA = 1e-15, 1e15  # beyond: no image's noise (1/σ² overflows)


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
    if np.any(s < MIN_NOISE_SIGMA) or np.any(s > MAX_NOISE_SIGMA):
        raise InputError(f"{label}: sigma must be in [{MIN_NOISE_SIGMA:g}, "
                         f"{MAX_NOISE_SIGMA:g}] (linear units), got values in "
                         f"[{float(s.min()):.3g}, {float(s.max()):.3g}]")
    return s


def with_alpha(target: np.ndarray) -> np.ndarray:
    """An (H, W, 3 or 4) target as (H, W, 4): alpha 1 added to RGB (RGBA as it is)."""
    if target.shape[2] == 4:
        return target
    return np.concatenate([target, np.ones(target.shape[:2] + (1,))], axis=2)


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
    target = with_alpha(target)
    if view.encoding not in ("srgb", "linear"):
        raise InputError(f"{label}: encoding must be 'srgb' or 'linear', got {view.encoding!r}")
    return target, has_alpha


class StagedDesign(NamedTuple):
    """A view's design whose shading terms may still be compiling
    (:func:`stage_design`): ``info``; :meth:`abstract` the design with the terms'
    shapes in place of their values (None when they are computed already);
    :meth:`design` the design itself (waiting for the terms' program)."""

    info: ViewInfo
    terms: Any  # the shading terms (a 5-tuple) or a _DeferredTerms
    make: Any  # (terms...) -> Design

    def abstract(self) -> Design | None:
        if not isinstance(self.terms, _DeferredTerms):
            return None
        return self.make(*self.terms.shapes)

    def design(self) -> Design:
        terms = self.terms.get() if isinstance(self.terms, _DeferredTerms) else self.terms
        return self.make(*terms)


def clipped_at_white(rgb: np.ndarray) -> bool:
    """Whether float colours were clipped at white: they reach exactly 1 and never exceed
    it (an unclipped noisy or HDR value above 1, or a continuous one at exactly 1, is not
    a clip)."""
    rgb = np.asarray(rgb)
    return bool(rgb.size) and float(np.max(rgb)) <= 1.0 and bool(np.any(rgb == 1.0))


def build_design(view: View, model: str | None = None, dtype="float32", *,
                 host: bool = False) -> tuple[Design, ViewInfo]:
    """Precompute the material-independent data of ``view`` (see the module docstring).

    ``model`` overrides the scene's ("blinn-phong" or "phong").  ``host``: keep the
    target and weights (``y``, ``w``) as NumPy arrays (a batch stacks them on the host
    and transfers them once).  Raises
    :class:`~phongfit.errors.InputError` for a wrong size, non-finite pixels, a scene
    without lights or no usable pixel.
    """
    staged = stage_design(view, model, dtype, host=host)
    return staged.design(), staged.info


def stage_design(view: View, model: str | None = None, dtype="float32", *,
                 host: bool = False, defer: bool = False) -> StagedDesign:
    """:func:`build_design` in two stages: with ``defer``, the shading terms' program
    compiles in the background (:func:`~phongfit._fit._aot.compile_ahead`) and
    :meth:`StagedDesign.abstract` gives the design's shapes before it is done, so that a
    fit can trace its next programs meanwhile.  Arguments and errors as
    :func:`build_design`.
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
    censored = None
    if view.censored is not None:
        censored = np.asarray(view.censored, bool).reshape(h * w, 3)[pixels]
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
        # when needed: phongfit.io loads OpenImageIO
        from ..io import quantisation_width, srgb_decode

        # (a censored fit's working responses may be below 0 or above 1: their codes'
        # width is code 0's or the top code's)
        coded = target if view.censored is None else np.clip(target, 0.0, 1.0)
        width = quantisation_width(coded, qstep, view.encoding).reshape(h * w, 4)[pixels]
        if sigma is None:
            sigma_p = width / np.sqrt(12.0)
        else:
            sigma_p = sigma.reshape(h * w, 4)[pixels]
        tol_hi = 0.5 * width[:, :3]
        margin = int(view.white_margin)
        if margin > 0:  # codes 255 - margin … 255 are saturated too (View.white_margin)
            edge = 1.0 - (margin + 0.5) * qstep
            floor = float(srgb_decode(edge)) if view.encoding == "srgb" else edge
            tol_hi = np.maximum(tol_hi, 1.0 - floor)
    else:
        sigma_p = None if sigma is None else sigma.reshape(h * w, 4)[pixels]
        tol_hi = FLOAT_SATURATION_TOL
    # weights: None while they are all 1 (the common case: then made on the device)
    weight = None if sigma_p is None else 1.0 / sigma_p
    n_saturated = 0
    # a float target whose colours reach exactly 1 and never exceed it was clipped at
    # white (as every image file is), whatever the scene says: those entries are bounds
    # (fitted as values, a noisy red plastic's clipped highlight pulled ks.r 5.7 standard
    # errors low); its exact 0s stay measurements here (a noise-free render has true 0s)
    # and are censored by the engine where the residual shows noise (censoring)
    white_clipped = not quantised and not scene.clamp and clipped_at_white(y[:, :3])
    if scene.clamp or quantised or white_clipped:
        # at or below 0: a code 0, or a float at the clip; a float below 0 cannot be a
        # clamped render's value (every shading term is >= 0): noise, so a measurement
        dark = (y[:, :3] <= 0.0 if quantised else y[:, :3] == 0.0 if scene.clamp
                else np.zeros(y[:, :3].shape, bool))
        saturated = (y[:, :3] >= 1.0 - tol_hi) | dark
        if censored is not None:  # working responses: fitted (View.censored)
            saturated &= ~censored
        n_saturated = int(saturated.sum())
        if n_saturated:
            weight = np.ones_like(y) if weight is None else weight
            weight[:, :3][saturated] = 0.0
            if not np.any(weight[:, :3] > 0):
                raise InputError(f"{label}: no usable pixel: every visible RGB value is "
                                 "saturated")
    # a noise-free alpha (every fitted entry the same value, as a render's or an opaque
    # photograph's 1) is not a measurement with noise: kd.a is that value (prepare holds
    # it there), and its entries, fitted with a residual of exactly 0, would dilute a
    # residual-estimated noise by the alpha's share of the entries (a quarter: standard
    # errors 13 % short on every float RGBA file with an exact alpha)
    exact_alpha = (float(y[0, 3]) if has_alpha and y.shape[0] and np.all(y[:, 3] == y[0, 3])
                   else None)
    if not has_alpha or exact_alpha is not None:
        weight = np.ones_like(y) if weight is None else weight
        weight[:, 3] = 0.0

    # shading terms, once (at the pixels' samples, or at the vertices and interpolated)
    spp = gb.samples_per_pixel
    lights = jax.tree.map(lambda a: np.asarray(a, npdt), scene.lights)
    ambient = np.asarray(scene.global_ambient, npdt)
    vclamp = None
    if scene.shading == "pixel":
        plan, terms = _terms(gb, geo, scene.model, spp, lights, ambient,
                             cache=view.mask is None, defer=defer)
        design_spp = spp
    else:
        plan, terms, design_spp, vclamp = _vertex_terms(
            gb, geo, scene.shading, scene.model, lights, ambient, npdt,
            cache=view.mask is None)
        # flat: a pixel is its provoking vertex's clamped colour, so the saturation rule
        # above is exact; vertex: see censor_vertex_clamp
        if not (scene.clamp and scene.shading == "vertex"):
            vclamp = None
    put = (lambda a: np.ascontiguousarray(a.T, npdt)) if host else (
        lambda a: jax.device_put(np.ascontiguousarray(a.T, npdt)))
    if weight is None:
        w_dev = _ones(4, int(pixels.size), npdt)
        entries = 4 * int(pixels.size)
    else:
        w_dev = put(weight)
        entries = int(np.sum(weight > 0))
    y_dev = put(y)

    def design(amb, dif, sw, slogb, scol) -> Design:
        return Design(y=y_dev, w=w_dev, ambient=amb, diffuse=dif, spec_weight=sw,
                      spec_logb=slogb, spec_colour=scol, num_pixels=int(pixels.size),
                      spp=design_spp)

    info = ViewInfo(label=label, plan=plan, num_pixels=int(pixels.size), pixel_index=pixels,
                    num_entries=entries, saturated=n_saturated,
                    sigma_known=sigma_p is not None,
                    has_alpha=has_alpha, exact_alpha=exact_alpha,
                    shading=scene.shading, vertex_clamp=vclamp,
                    censored=None if censored is None else censored.T.copy())
    return StagedDesign(info, terms, design)


def censor_vertex_clamp(problem: Problem, infos, x) -> tuple[Problem, tuple, int]:
    """Leave out (weight 0) the RGB entries :func:`clamped_vertex_entries` finds at ``x``
    in every clamped ``"vertex"`` view; returns the new problem and infos and how many
    entries were newly left out (0: nothing changed).  Entries once left out stay out."""
    new_problem, new_infos, added = [], [], 0
    for design, info in zip(problem, infos, strict=True):
        if info.vertex_clamp is None:
            new_problem.append(design)
            new_infos.append(info)
            continue
        hot = clamped_vertex_entries(info.vertex_clamp, x)  # (P, 3)
        w = np.array(design.w)
        fresh = hot.T & (w[:3] > 0)
        count = int(fresh.sum())
        if count:
            w[:3][fresh] = 0.0
            if not np.any(w[:3] > 0):
                raise InputError(f"{info.label}: no usable pixel: every visible RGB value "
                                 "is at or next to a clamped vertex colour")
            put = jax.device_put if isinstance(design.w, jax.Array) else np.asarray
            design = dataclasses.replace(design, w=put(w.astype(design.dtype)))
            info = dataclasses.replace(info, num_entries=info.num_entries - count,
                                       saturated=info.saturated + count)
        new_problem.append(design)
        new_infos.append(info)
        added += count
    return tuple(new_problem), tuple(new_infos), added


def build_problem(views, model: str | None = None, dtype="float32", *, host: bool = False,
                  ahead=None) -> tuple[Problem, tuple[ViewInfo, ...]]:
    """:func:`build_design` for every view.  ``ahead(problem, infos)``, when given, is
    called with the problem's shapes (:meth:`StagedDesign.abstract`) while the shading
    terms' programs compile in the background, when they do (a fit traces its solve
    then)."""
    staged = [stage_design(v, model, dtype, host=host, defer=ahead is not None)
              for v in views]
    infos = tuple(s.info for s in staged)
    if ahead is not None:
        abstract = tuple(s.abstract() for s in staged)
        if all(a is not None for a in abstract):
            ahead(abstract, infos)
    return tuple(s.design() for s in staged), infos


__all__ = ["View", "Design", "Problem", "ViewInfo", "StagedDesign", "build_design",
           "stage_design", "build_problem",
           "residual_vector", "cost", "censor_vertex_clamp", "clamped_vertex_entries"]

r"""Pixel sampling for fits: fit a subset of the covered pixels, as a :class:`View` mask.

:func:`sample_mask` returns an (H, W) bool mask, so it composes with ``View.mask`` (pass
the existing mask as ``within``, or intersect).  The fitted pixels are a subset of the
G-buffer's fully covered pixels (:attr:`phongfit.geometry.gbuffer.GBuffer.mask`), and
exactly :math:`k = \max(1, \operatorname{round}(f \cdot N))` of them are kept for a
fraction *f* of the *N* usable pixels (a fixed count: fits of the same scene and
fraction share one compiled program).

Strategies
----------
``"uniform"``
    Jittered stratified sampling in raster order: the N usable pixels, in row-major
    order, are cut into k equal strata :math:`[iN/k, (i+1)N/k)` and one pixel is drawn
    uniformly from each.  Unbiased like a uniform random subset, but evenly spread
    over the object (no clusters, no holes).
``"highlight"``
    The highlight cores first, then a uniform (stratified) subset of the rest.  A core
    pixel is one where some light node's specular base — :math:`N\cdot H` (Blinn-Phong)
    or :math:`R\cdot V` (Phong), on a lit face with non-zero attenuation·spot weight,
    from :func:`phongfit.shading.shading_terms` — is at least ``threshold``
    (default :data:`~phongfit._fit.varpro.GRID_TOP_BASE` = 0.99, the cores varpro's
    grid already favours).  Cores are ranked by their largest base and at most
    ``core_share`` of the k pixels (default ½) go to them; the rest of the budget is
    drawn uniformly from the remaining pixels.  The cores hold the top of every
    highlight, :math:`b^n \ge 0.99^n`: for n ≈ 50 the region where the sensitivity
    :math:`b^n\, n\log b` to log n is near its maximum 1/e, for large n the whole lobe,
    which a uniform subset of a few percent mostly misses.  Measured
    (``experiments/speed_accuracy.py``, W1 sphere 256², σ = 0.01, RMSE of n over the
    Cramér–Rao bound of the *full* image): gold (n = 51.2) at 10 % of the pixels 3.0
    (uniform 4.2); gold with n = 1000 at 10 %, 1 %, 0.3 %: 0.95, 2.2, 5.8 (uniform
    3.8, 15, 25).  The price: the colours get half the budget, so their error is ≈ √2
    larger than with uniform sampling (pooled over the ten parameters 3.5 against 3.1
    at 10 %).

Both are deterministic for a given ``seed``.  The bases depend only on geometry and
lights (not on the material), so the mask can be computed before any fit.  Caveat: for
clamped or 8-bit targets the brightest core pixels may be saturated and excluded by
the fit (:mod:`~phongfit._fit.objective`), which the mask cannot know.
"""

from __future__ import annotations

import functools
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from ..geometry.gbuffer import GBuffer
from ..render import compute_gbuffer
from ..scene import Scene
from ..shading import ShadingPlan, make_plan, shading_terms
from .varpro import GRID_TOP_BASE

STRATEGIES: tuple[str, ...] = ("uniform", "highlight")
CORE_SHARE = 0.5  # "highlight": at most this share of the sampled pixels are cores


def check_fraction(fraction: float) -> float:
    """``fraction`` as a float in (0, 1]; :class:`InputError` otherwise."""
    try:
        f = float(fraction)
    except (TypeError, ValueError):
        raise InputError(f"fraction: expected a number in (0, 1], got {fraction!r}") from None
    if not (np.isfinite(f) and 0.0 < f <= 1.0):
        raise InputError(f"fraction: must be in (0, 1], got {fraction!r}")
    return f


def check_strategy(strategy: str) -> str:
    if strategy not in STRATEGIES:
        raise InputError(f"unknown sampling strategy {strategy!r} (expected one of "
                         f"{', '.join(STRATEGIES)})")
    return strategy


@functools.lru_cache(maxsize=16)
def _base_fn(plan: ShadingPlan):
    """Jitted: per sample, the largest specular base over the lit nodes (−1: none)."""
    def fn(normal, view, points, lights, global_ambient):
        t = shading_terms(plan, normal, view, points, lights, global_ambient)
        best = jnp.full(normal.shape[1:], -1.0, normal.dtype)
        for w, b in zip(t.spec_weight, t.spec_base, strict=True):
            best = jnp.maximum(best, jnp.max(jnp.where(w > 0, b, -1.0), axis=0))
        return best

    return jax.jit(fn)


_BASE_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_CACHE_PER_GBUFFER = 8


def max_specular_base(scene: Scene) -> np.ndarray:
    """(H, W) float: per pixel, the largest specular base (N·H or R·V by the scene's
    model) over every specular light node and sample of the pixel where that node lights
    the surface (weight att·spot·[N·L > 0] > 0); −1 where no specular light reaches it
    or the pixel is not covered.  The bases are those of
    :func:`phongfit.shading.shading_terms`, in one jitted float32 call (resolution 6e-8
    near 1: enough to rank pixels and to compare with a threshold), cached per G-buffer
    and lights (the mask of a scene can then be drawn again for ~nothing)."""
    return _cached_base(scene).copy()


def _cached_base(scene: Scene) -> np.ndarray:
    """:func:`max_specular_base` without the defensive copy (callers must not write)."""
    gb = compute_gbuffer(scene)
    plan = make_plan(scene.model, scene.global_ambient, scene.lights, clamp=False)
    key = (plan, jax.tree.structure(scene.lights),
           tuple(np.asarray(a, np.float64).tobytes() for a in jax.tree.leaves(scene.lights)),
           np.asarray(scene.global_ambient, np.float64).tobytes())
    per_gb = _BASE_CACHE.setdefault(gb, {})
    if key not in per_gb:
        per_gb[key] = _max_base(gb, plan, scene)
        while len(per_gb) > _CACHE_PER_GBUFFER:
            del per_gb[next(iter(per_gb))]
    return per_gb[key]


def clear_cache() -> None:
    """Forget the cached highlight bases (:func:`max_specular_base`)."""
    _BASE_CACHE.clear()


def _max_base(gb: GBuffer, plan: ShadingPlan, scene: Scene) -> np.ndarray:
    out = np.full(gb.width * gb.height, -1.0)
    if not plan.has_specular or gb.num_samples == 0:
        return out.reshape(gb.height, gb.width)
    lights = jax.tree.map(lambda a: np.asarray(a, np.float32), scene.lights)
    fields = [np.ascontiguousarray(a.T, np.float32) for a in (gb.normal, gb.view, gb.position)]
    best = np.asarray(_base_fn(plan)(*fields, lights,
                                     np.asarray(scene.global_ambient, np.float32)), float)
    if gb.samples_per_pixel == 1:  # one sample per pixel: the indices are distinct
        out[gb.pixel_index] = best
    else:
        np.maximum.at(out, gb.pixel_index, best)
    return out.reshape(gb.height, gb.width)


def _stratified(candidates: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k of the (ascending) ``candidates``, one uniformly from each of k equal strata."""
    n = candidates.size
    if k >= n:
        return candidates
    lo = (np.arange(k) * n) // k
    hi = (np.arange(1, k + 1) * n) // k  # hi > lo since k < n
    return candidates[lo + (rng.random(k) * (hi - lo)).astype(int)]


def sample_mask(scene: Scene, fraction: float, strategy: str = "uniform", seed: int = 0, *,
                within: np.ndarray | None = None, threshold: float = GRID_TOP_BASE,
                core_share: float = CORE_SHARE) -> np.ndarray:
    """The (H, W) bool mask of the pixels to fit: ``fraction`` of the usable pixels (the
    G-buffer's covered pixels, inside ``within`` when given), by ``strategy``
    ("uniform" or "highlight", see the module docstring).

    Exactly ``max(1, round(fraction·N))`` pixels are set for N usable pixels; the mask is
    a subset of ``compute_gbuffer(scene).mask`` (and of ``within``).

    Raises:
        InputError: ``fraction`` outside (0, 1], an unknown strategy, a ``within`` of the
            wrong shape, or no usable pixel.
    """
    f = check_fraction(fraction)
    check_strategy(strategy)
    if not 0.0 <= core_share <= 1.0:
        raise InputError(f"core_share: must be in [0, 1], got {core_share!r}")
    gb = compute_gbuffer(scene)
    usable = gb.mask.copy()
    if within is not None:
        m = np.asarray(within, bool)
        if m.shape != usable.shape:
            raise InputError(f"within: mask must be {usable.shape}, got {m.shape}")
        usable &= m
    flat = np.flatnonzero(usable.reshape(-1))
    if flat.size == 0:
        raise InputError("sample_mask: no usable pixel (the object covers no pixel of the "
                         "image inside the mask)")
    k = max(1, int(round(f * flat.size)))
    rng = np.random.default_rng(seed)
    chosen = np.zeros(usable.size, bool)
    if k >= flat.size:
        chosen[flat] = True
        return chosen.reshape(usable.shape)
    rest = flat
    if strategy == "highlight":
        base = _cached_base(scene).reshape(-1)[flat]
        core = np.flatnonzero(base >= threshold)
        take = min(core.size, int(np.floor(core_share * k)))
        if take:
            # the largest bases first (stable: ties in raster order)
            top = core[np.argsort(-base[core], kind="stable")[:take]]
            chosen[flat[top]] = True
            keep = np.ones(flat.size, bool)
            keep[top] = False
            rest = flat[keep]  # ascending, as _stratified expects
            k -= take
    chosen[_stratified(rest, k, rng)] = True
    return chosen.reshape(usable.shape)


__all__ = ["STRATEGIES", "CORE_SHARE", "sample_mask", "max_specular_base", "check_fraction",
           "check_strategy", "clear_cache"]

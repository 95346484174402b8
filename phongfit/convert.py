r"""Converting specular lobes: Phong, Blinn-Phong, normalised Blinn-Phong, Beckmann, GGX.

Phong's highlight is :math:`(R\cdot V)^\alpha`, Blinn-Phong's :math:`(N\cdot H)^\beta`
(DESIGN.md; the other lobes are in :mod:`phongfit.lobes`).  Which β reproduces a Phong
highlight of exponent α depends on the half angle :math:`\theta_d` between L and V *at
the highlight* (:math:`\cos 2\theta_d = L\cdot V` there: under a perspective camera with
a local viewer, or a positional light, this is not the angle between L and the camera
axis — :mod:`phongfit.scene_convert` finds it on a scene's G-buffer) and, for small
exponents, on how the match is measured.

The objective.  Every mapping here approximates one fit: the other model's lobe, with
its specular scale ks free, fitted by **unweighted least squares over the whole lobe**
(every visible pixel of a render, no threshold, nothing else refitted) — see
:mod:`phongfit.lobe_fit`.  Other objectives give other answers, far apart at large θd
(``experiments/results/convert_accuracy/summary.md``, orthographic sphere, α = 10–1000):
fitting only the pixels >= 10% of the peak puts this mapping 24.6–201% off at
θd = 60–70°, refitting the diffuse term with ks 0.1–18%.  The recommended mapping
(``method="least-squares"``) is

.. math::

    \beta = 4\alpha\cos\theta_d + 2\cos^2\theta_d \qquad (\alpha \ge 1),

continued linearly to :math:`\beta(0) = 0` below α = 1 (at α = β = 0 both models give
the same constant highlight), and the scale that comes with it is
:math:`k_s' = s\,k_s`, :math:`s = 2\sqrt{\cos\theta_d}/(1+\cos\theta_d)`
(:func:`least_squares_ks_scale`).

Derivation.  Write the normal near the highlight's centre H as tangent offsets
:math:`(x, y)` from H, x in the plane of L and V, y across it.  To second order

.. math::

    R\cdot V = 1 - 2x^2 - 2\cos^2\theta_d\,y^2, \qquad
    N\cdot H = 1 - (x^2 + y^2)/2,

so :math:`(R\cdot V)^\alpha \approx e^{-2\alpha(x^2 + \cos^2\theta_d\,y^2)}` is an
anisotropic Gaussian with precisions :math:`a = 4\alpha` (in the plane: the exact
:math:`\angle(R, V) = 2\angle(N, H)` gives the classic β = 4α) and
:math:`b = 4\alpha\cos^2\theta_d` (across it), while :math:`(N\cdot H)^\beta \approx
e^{-\beta(x^2+y^2)/2}` is isotropic.  The least-squares fit of
:math:`k\,e^{-\beta r^2/2}` with k free to the anisotropic lobe, with any smooth
weighting of the normals (an image of a smooth surface), maximises
:math:`\langle T, M\rangle^2/\langle M, M\rangle \propto \beta/((a+\beta)(b+\beta))`,
whose maximum is the geometric mean :math:`\beta = \sqrt{ab} = 4\alpha\cos\theta_d`.
The next order at θd = 0, for the orthographic sphere (where the image is uniform in
:math:`u = \sin^2\angle(N, V)`, :math:`T = (1-2u)^\alpha`, :math:`M = (1-u)^{\beta/2}`),
gives :math:`\beta = 4\alpha + 2 + O(1/\alpha)`; the measured offset follows
:math:`2\cos^2\theta_d` to within 0.1 for θd <= 40° (it is smaller beyond, where it
matters only at small α, outside the range of validity below).

Measured accuracy, by that objective (``experiments/phong_vs_blinn.py``: float64
renders, 1 <= α <= 1000, 0 <= θd <= 80°; details and tables in
``experiments/results/phong_vs_blinn/summary.md``).  Against the fitted β on the unit
sphere (orthographic and perspective, θd the local half angle at the highlight) the
mapping is within 3.0% wherever :math:`\alpha\cos^3\theta_d \ge 1.5` (median 0.04%;
within 1.1% where :math:`\alpha\cos^3\theta_d \ge 3`), and :func:`blinn_to_phong_exponent`
is within 1.8% of the reverse fits (α fitted to Blinn renders).  At α = 1000 the fitted
β/α equals 4cos θd to 0.1% for every θd up to 80°.  Below :math:`\alpha\cos^3\theta_d
\approx 1` (e.g. α < 10 at θd = 60°, α < 300 at θd = 80°) the lobe is cut by the
terminator and the limb and the fitted β falls far below any closed form.  On the teapot
the mapping holds for θd <= 22.5° (within 5% for α >= 3.16; the teapots.c light is
θd = 22.5°); at larger θd its highlights sit on small features and the whole-object fit is
object-dependent (between 4α·cos²θd and 4α).  The fitted ks is s·ks to within
[0.9998, 1.012] (Phong → Blinn) and [0.993, 1.0004] (Blinn → Phong) where
:math:`\alpha\cos^3\theta_d \ge 10`, [0.997, 1.065] and [0.960, 1.002] where it is
>= 1.5; s itself is 1 at θd = 0, 0.992 at 39.5°, 0.943 at 60°, 0.808 at 75°, so keeping
ks is right only for θd <~ 40°.  The classic β = 4α is within 5% only for θd <~ 18° and
α >= 10.

Roughness.  Blinn-Phong n ↔ Beckmann or GGX roughness uses the standard
:math:`\alpha = \sqrt{2/(n+2)}` (Walter et al. 2007) with the peak-matching scale
πα² (:math:`D(0) = 1/(\pi\alpha^2)`); normalised Blinn-Phong keeps n with scale
8π/(n+8) (exact).  Measured by the same least-squares study
(``experiments/results/convert_accuracy/summary.md``, orthographic sphere, θd = 0 and
39.5°): for n >= 10 the mapped Beckmann α is within 0.84% of the fitted one (0.04% for
n >= 56; 8.4% at n = 1) and the reverse n within 2.9%; the fitted scale is
0.951–0.999 × πα².  GGX's longer tail makes the same formula 4.97–5.87% low in α for
n >= 100 (within 6.5% over 1 <= n <= 1000; reverse n within 11.5% for n >= 10) and its
fitted scale 1.14–1.17 × πα².

Other methods: ``"classic"`` (β = 4α, θd ignored) and ``"half-maximum"`` (the Blinn
lobe has its half maximum where the Phong lobe has, in the plane of incidence:
:math:`\beta = \ln 2 / (-\ln\cos\delta)` with :math:`\cos 2\delta = 2^{-1/\alpha}`,
times cos θd; β = 4.82 at α = 1, θd = 0).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike

from .lobes import CONVERT_MODELS, LOBES
from .scene import Material

#: β/α of the classic rule and the large-α, θd = 0 limit of every method.
LARGE_ALPHA_SLOPE = 4.0
#: The O(1) term of the least-squares mapping at θd = 0 (β = 4α + 2).
SMALL_ALPHA_OFFSET = 2.0
METHODS = ("least-squares", "classic", "half-maximum")
#: The least-squares mapping's measured error bound (``experiments/phong_vs_blinn.py``: max
#: |β_map/β_fit − 1| over the trusted sphere fits) and the domain it holds in: α·cos³θd >= 1.5.
MAPPING_REL_ERROR = 0.030
MAPPING_DOMAIN = 1.5


def _cos_theta(theta_d_deg: float | None) -> float:
    """cos θd; ``None`` means θd = 0 (light along the view direction)."""
    theta = 0.0 if theta_d_deg is None else float(theta_d_deg)
    if not 0.0 <= theta < 90.0:
        raise ValueError(f"theta_d_deg: expected 0 <= θd < 90 degrees, got {theta_d_deg!r}")
    return math.cos(math.radians(theta))


#: The largest exponent taken (a scene's shininess is at most 1e12 too): beyond it the
#: mappings overflow (4·1e308 is inf) and the image-level fits have nothing to resolve.
MAX_EXPONENT = 1e12
#: The smallest roughness taken: its Blinn-Phong exponent 2/α² − 2 is MAX_EXPONENT.
MIN_ROUGHNESS = math.sqrt(2.0 / (MAX_EXPONENT + 2.0))


def _check(values: ArrayLike, name: str) -> np.ndarray:
    x = np.asarray(values, dtype=float)
    if np.any(~np.isfinite(x)) or np.any(x < 0) or np.any(x > MAX_EXPONENT):
        raise ValueError(f"{name}: exponents must be finite and in [0, {MAX_EXPONENT:g}], "
                         f"got {values!r}")
    return x


def _out(x: np.ndarray):
    return float(x) if x.ndim == 0 else x


def half_angle_deg(to_light: ArrayLike, to_viewer: ArrayLike) -> float:
    """θd = ½·∠(L, V) in degrees, from (not necessarily unit) vectors towards the light
    and the viewer.  teapots.c: L ∝ (0, 3, 3), V = +z gives 22.5°."""
    light = np.asarray(to_light, float)
    view = np.asarray(to_viewer, float)
    c = float(light @ view / (np.linalg.norm(light) * np.linalg.norm(view)))
    return 0.5 * math.degrees(math.acos(min(1.0, max(-1.0, c))))


def half_maximum_blinn_exponent(alpha: ArrayLike, theta_d_deg: float | None = None):
    r"""β whose half-maximum angle matches Phong's in the plane of incidence, times cos θd.

    :math:`(R\cdot V)^\alpha = 1/2` at :math:`\cos 2\delta = 2^{-1/\alpha}`, and
    :math:`(\cos\delta)^\beta = 1/2` gives
    :math:`\beta = 2\ln 2/\ln\bigl(2/(1 + 2^{-1/\alpha})\bigr)` → 4α + ln 2 for large α
    and → 2 as α → 0 (β(0) is set to 0).
    """
    a = _check(alpha, "alpha")
    c = _cos_theta(theta_d_deg)
    with np.errstate(divide="ignore", invalid="ignore"):
        beta = 2.0 * math.log(2.0) / np.log(2.0 / (1.0 + np.exp2(-1.0 / a)))
    return _out(np.where(a > 0, c * beta, 0.0))


def _half_maximum_phong_exponent(beta: np.ndarray, c: float) -> np.ndarray:
    """Inverse of :func:`half_maximum_blinn_exponent`.  Its range is β > 2cos θd (as
    α → 0 Phong's half-maximum angle ∠(R, V) tends to 90°, i.e. ∠(N, H) to 45°, where
    Blinn's half maximum needs β = 2); smaller β map to α = 0."""
    b = beta / c
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = -math.log(2.0) / np.log(2.0 * np.exp2(-2.0 / b) - 1.0)
    return np.where(b > 2.0, alpha, 0.0)


def phong_to_blinn_exponent(alpha: ArrayLike, theta_d_deg: float | None = None, *,
                            method: str = "least-squares") -> float | np.ndarray:
    r"""The Blinn-Phong exponent β equivalent to the Phong exponent α.

    Args:
        alpha: Phong exponent(s) α >= 0 (scalar or array).
        theta_d_deg: half the angle between L and V, in degrees (0 <= θd < 90);
            ``None`` means 0 (headlight).  See :func:`half_angle_deg`.
        method: ``"least-squares"`` (recommended):
            :math:`\beta = 4\alpha\cos\theta_d + 2\cos^2\theta_d` for α >= 1 and
            :math:`\alpha(4\cos\theta_d + 2\cos^2\theta_d)` below;
            ``"classic"``: β = 4α; ``"half-maximum"``: see
            :func:`half_maximum_blinn_exponent`.

    Returns:
        β, a float for scalar input, else an array.  Strictly increasing in α.
    """
    a = _check(alpha, "alpha")
    c = _cos_theta(theta_d_deg)
    if method == "least-squares":
        return _out(LARGE_ALPHA_SLOPE * c * a + SMALL_ALPHA_OFFSET * c * c * np.minimum(a, 1.0))
    if method == "classic":
        return _out(LARGE_ALPHA_SLOPE * a)
    if method == "half-maximum":
        return half_maximum_blinn_exponent(a, theta_d_deg)
    raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")


def blinn_to_phong_exponent(beta: ArrayLike, theta_d_deg: float | None = None, *,
                            method: str = "least-squares") -> float | np.ndarray:
    r"""The Phong exponent α equivalent to the Blinn-Phong exponent β: the exact inverse
    of :func:`phong_to_blinn_exponent` (same arguments).

    For ``"least-squares"``: :math:`\alpha = (\beta - 2\cos^2\theta_d)/(4\cos\theta_d)`
    when :math:`\beta \ge 4\cos\theta_d + 2\cos^2\theta_d` (α >= 1), else
    :math:`\beta/(4\cos\theta_d + 2\cos^2\theta_d)`.
    """
    b = _check(beta, "beta")
    c = _cos_theta(theta_d_deg)
    if method == "least-squares":
        knee = LARGE_ALPHA_SLOPE * c + SMALL_ALPHA_OFFSET * c * c  # β at α = 1
        return _out(np.where(b >= knee, (b - SMALL_ALPHA_OFFSET * c * c) / (LARGE_ALPHA_SLOPE * c),
                             b / knee))
    if method == "classic":
        return _out(b / LARGE_ALPHA_SLOPE)
    if method == "half-maximum":
        return _out(_half_maximum_phong_exponent(b, c))
    raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")


# --------------------------------------------------------------------------- other models


def roughness_from_blinn_exponent(n: ArrayLike):
    r"""Beckmann / GGX roughness equivalent to the Blinn-Phong exponent n:
    :math:`\alpha = \sqrt{2/(n+2)}` (Walter et al. 2007, eq. 37 — the exponent whose
    normalised lobe :math:`\frac{n+2}{2\pi}\cos^n\theta_h` has Beckmann's second-order
    expansion about θh = 0).  n = 0 gives α = 1."""
    x = _check(n, "shininess")
    return _out(np.sqrt(2.0 / (x + 2.0)))


def blinn_exponent_from_roughness(alpha: ArrayLike):
    r"""The exact inverse of :func:`roughness_from_blinn_exponent`:
    :math:`n = 2/\alpha^2 - 2`, for roughness 0 < α <= 1 (α > 1 has no exponent >= 0)."""
    a = np.asarray(alpha, dtype=float)
    if np.any(~np.isfinite(a)) or np.any(a <= 0) or np.any(a > 1):
        raise ValueError(f"roughness: expected 0 < α <= 1, got {alpha!r}")
    if np.any(a < MIN_ROUGHNESS):  # 1/α² overflows (1e-300: ZeroDivisionError)
        raise ValueError(f"roughness: expected α >= {MIN_ROUGHNESS:.4g} (Blinn-Phong exponent "
                         f"<= {MAX_EXPONENT:g}), got {alpha!r}")
    return _out(2.0 / (a * a) - 2.0)


def least_squares_ks_scale(theta_d_deg: float | None = None) -> float:
    r"""The least-squares ks scale of a Phong ↔ Blinn-Phong conversion (large α):
    :math:`s = 2\sqrt{\cos\theta_d}/(1 + \cos\theta_d)`, in both directions.

    With the Gaussian lobes of the module docstring (Phong precisions a = 4α, b = 4α·cos²θd,
    Blinn β = √(ab)), :math:`\langle T, M\rangle/\langle M, M\rangle
    = 2\beta/\sqrt{(a+\beta)(b+\beta)}` and, fitting Phong to Blinn,
    :math:`\langle M, T\rangle/\langle T, T\rangle` is the same number.  s = 1 at θd = 0,
    0.9992 at 22.5°, 0.992 at 39.5°, 0.943 at 60°, 0.808 at 75°.  Measured (the sphere fits
    of ``experiments/phong_vs_blinn.py``): fitted ks / s in [0.9998, 1.012] (Phong → Blinn)
    and [0.993, 1.0004] (Blinn → Phong) where α·cos³θd >= 10; [0.997, 1.065] and
    [0.960, 1.002] where α·cos³θd >= 1.5."""
    c = _cos_theta(theta_d_deg)
    return 2.0 * math.sqrt(c) / (1.0 + c)


def _to_blinn(value: float, model: str, theta_d_deg, method: str) -> tuple[float, float]:
    """(Blinn-Phong exponent, ks_Blinn / ks_model) of ``value`` in ``model``."""
    if model == "blinn-phong" or model == "normalised-blinn-phong":
        n = float(_check(value, "shininess"))
        return n, (1.0 if model == "blinn-phong" else (n + 8.0) / (8.0 * math.pi))
    if model == "phong":
        n = float(phong_to_blinn_exponent(value, theta_d_deg, method=method))
        return n, least_squares_ks_scale(theta_d_deg) if method == "least-squares" else 1.0
    n = float(blinn_exponent_from_roughness(value))  # beckmann, ggx
    return n, 1.0 / (math.pi * float(value) ** 2)


def _from_blinn(n: float, model: str, theta_d_deg, method: str) -> tuple[float, float]:
    """(value in ``model``, ks_model / ks_Blinn) of the Blinn-Phong exponent n."""
    if model == "blinn-phong":
        return n, 1.0
    if model == "normalised-blinn-phong":
        return n, 8.0 * math.pi / (n + 8.0)
    if model == "phong":
        a = float(blinn_to_phong_exponent(n, theta_d_deg, method=method))
        # least squares is not an involution: the reverse fit's scale is the same s, not 1/s
        return a, least_squares_ks_scale(theta_d_deg) if method == "least-squares" else 1.0
    r = float(roughness_from_blinn_exponent(n))
    return r, math.pi * r * r


def convert_parameter(value: float, from_model: str, to_model: str,
                      theta_d_deg: float | None = None, *,
                      method: str = "least-squares") -> tuple[float, float]:
    r"""Convert a lobe parameter between any two of ``phongfit.lobes.CONVERT_MODELS``.

    Returns ``(value_out, ks_scale)``: the other model's shininess (``phong``,
    ``blinn-phong``, ``normalised-blinn-phong``) or roughness (``beckmann``, ``ggx``), and
    the factor by which the specular colour changes (ks_out = ks_scale · ks_in).  Blinn-Phong
    is the hub:

    * phong ↔ blinn-phong: :func:`phong_to_blinn_exponent` at ``theta_d_deg`` (``method``),
      ks scale :func:`least_squares_ks_scale` s(θd) in *both* directions (each direction's
      least-squares fit loses the same share of the lobe, so a round trip scales ks by s²
      while the exponent comes back exactly); 1 for the other methods, which match peaks;
    * blinn-phong ↔ normalised-blinn-phong: the same n, ks scale :math:`8\pi/(n+8)` (exact:
      the same lobe);
    * blinn-phong ↔ beckmann / ggx: :func:`roughness_from_blinn_exponent`, ks scale
      :math:`\pi\alpha^2` (the peaks match: :math:`D(\theta_h = 0) = 1/(\pi\alpha^2)`).

    θd matters only for the Phong leg.
    """
    for name, model in (("from_model", from_model), ("to_model", to_model)):
        if model not in CONVERT_MODELS:
            raise ValueError(f"{name}: expected one of {', '.join(CONVERT_MODELS)}, got {model!r}")
    if method not in METHODS:
        raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    _cos_theta(theta_d_deg)  # validate θd even where the conversion does not use it
    if from_model == to_model:
        return float(value), 1.0
    n, s_in = _to_blinn(value, from_model, theta_d_deg, method)
    out, s_out = _from_blinn(n, to_model, theta_d_deg, method)
    return out, s_in * s_out


def convert_material(material: Material, from_model: str, to_model: str,
                     theta_d_deg: float | None = None, *,
                     method: str = "least-squares") -> Material:
    """``material`` with its shininess converted from ``from_model`` to ``to_model``
    (``"phong"``, ``"blinn-phong"`` or ``"normalised-blinn-phong"``) by
    :func:`convert_parameter`, and its specular RGB multiplied by the least-squares ks
    scale (the specular alpha, every other colour and the emission are kept).  The same
    model returns ``material`` itself.  Roughness models have no shininess field: use
    :func:`convert_parameter`."""
    for name, model in (("from_model", from_model), ("to_model", to_model)):
        if model not in CONVERT_MODELS or LOBES[model].parameter != "shininess":
            raise ValueError(f"{name}: expected one of phong, blinn-phong, "
                             f"normalised-blinn-phong, got {model!r}")
    if from_model == to_model:
        return material
    value, scale = convert_parameter(float(np.asarray(material.shininess)), from_model,
                                     to_model, theta_d_deg, method=method)
    spec = np.asarray(material.specular, float).copy()
    spec[:3] *= scale
    return dataclasses.replace(material, shininess=np.array(value), specular=spec)

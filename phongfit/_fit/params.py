r"""The material as a parameter vector, and the transforms the solvers work in.

Layout
------
A material is the 16-vector :math:`x` (physical units, in this order)::

    ka.r ka.g ka.b ka.a  kd.r kd.g kd.b kd.a  ks.r ks.g ks.b ks.a  shininess  ke.r ke.g ke.b

(``ke`` is the emission).  :data:`NAMES` lists them; :func:`to_vector` and
:func:`to_material` convert.  Group names expand: ``ka``/``ambient``, ``kd``/``diffuse``,
``ks``/``specular``, ``ke``/``emission`` (their RGB, plus alpha for ``ka``/``kd``/``ks``),
``n``/``shininess``; a name may also be written with a field name, ``diffuse.r``.

Transforms
----------
Every coefficient is non-negative, and many true values are exactly 0 (the plastics
have ka = 0, almost every row has ke = 0), so the transform must reach 0 exactly and
stay smooth there.

* **Variable projection** (``"varpro"``) needs no transform for the colours: for a
  fixed n they are the solution of a *bounded* linear least-squares problem
  (non-negative least squares over at most four columns per channel), where exact
  zeros are natural — they are the active bounds.  Only :math:`t = \log n` is searched.
* **Generic solvers** (LM, Gauss-Newton, dogleg, BFGS, L-BFGS, Adam) work in
  :math:`\theta` with

  .. math:: x = \theta^2 \quad(\text{colours}), \qquad n = e^{\theta_n}.

  :math:`\theta^2` is smooth (entire), attains 0 at :math:`\theta = 0`, and needs no
  clipping or projection.  Its Jacobian :math:`\partial x/\partial\theta = 2\theta`
  vanishes at 0, which has two consequences that the code handles: (i) identifiability
  and standard errors are always computed in the physical :math:`x`, never in
  :math:`\theta`; (ii) :math:`\theta = 0` is a stationary point, so a free coefficient
  whose start is exactly 0 starts at :data:`START_FLOOR` instead.  Towards a true 0
  Gauss-Newton halves :math:`\theta` per step (the residual is quadratic in it), and
  Levenberg-Marquardt, whose damping does not shrink there (its quadratic model is poor
  in θ²), is slower still.  Any smooth transform that is ≥ 0 and reaches 0 has a zero
  derivative there, so instead of fighting that tail the generic solvers end with an
  exact *projection*: the colours are re-solved at the solver's n by the same bounded
  linear least squares as variable projection (``polish``, on by default), which puts
  zeros exactly at 0, and convergence is judged by the first-order conditions of the
  bounded problem (see :mod:`phongfit._fit.solvers`).
  (Softplus was rejected: 0 is reached only as :math:`\theta\to-\infty`, one e-fold
  per step.)

Shininess 0
-----------
:math:`n = e^{\theta_n}` cannot be 0.  n = 0 is legal (OpenGL's default) and means
:math:`b^0 = 1`: the highlight is the specular colour on every lit pixel.  It is
handled as follows: a start of n = 0 is started at :data:`SHININESS_START_FLOOR`
(:math:`b^{0.01}` differs from :math:`b^0` by at most 1% of :math:`|\log b|`);
variable projection has n = 0 *exactly* as the first point of its coarse grid and
returns 0 (with the colours solved there) when that point fits best, so truly n = 0
materials are recovered exactly (a true n in (0, 0.1) is resolved only as well as the
grid's first step).  Generic solvers drift towards
:math:`\theta_n\to-\infty` in that case and report a small n.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from ..scene import Material

NAMES: tuple[str, ...] = (
    "ka.r", "ka.g", "ka.b", "ka.a",
    "kd.r", "kd.g", "kd.b", "kd.a",
    "ks.r", "ks.g", "ks.b", "ks.a",
    "shininess",
    "ke.r", "ke.g", "ke.b",
)
NUM_PARAMS = len(NAMES)
INDEX: dict[str, int] = {name: i for i, name in enumerate(NAMES)}

KA = (0, 1, 2)
KD = (4, 5, 6)
KS = (8, 9, 10)
KE = (13, 14, 15)
KA_ALPHA, KD_ALPHA, KS_ALPHA = 3, 7, 11
SHININESS = 12
COLOURS = tuple(i for i in range(NUM_PARAMS) if i != SHININESS)  # the θ² parameters

# Linear columns of channel c, in the order varpro uses: [ke, ka, kd, ks] (see objective.py).
LINEAR_INDEX = np.array([[KE[c], KA[c], KD[c], KS[c]] for c in range(3)])  # (3, 4)

START_FLOOR = 1e-3  # a free colour starting at exactly 0 starts here (θ = 0 is stationary)
SHININESS_START_FLOOR = 1e-2  # a free shininess starting at 0 starts here (log 0 = −∞)

_GROUPS = {
    "ka": ("ka.r", "ka.g", "ka.b", "ka.a"), "ambient": ("ka.r", "ka.g", "ka.b", "ka.a"),
    "kd": ("kd.r", "kd.g", "kd.b", "kd.a"), "diffuse": ("kd.r", "kd.g", "kd.b", "kd.a"),
    "ks": ("ks.r", "ks.g", "ks.b", "ks.a"), "specular": ("ks.r", "ks.g", "ks.b", "ks.a"),
    "ke": ("ke.r", "ke.g", "ke.b"), "emission": ("ke.r", "ke.g", "ke.b"),
    "n": ("shininess",), "shininess": ("shininess",), "ns": ("shininess",),
}
_PREFIX = {"ambient": "ka", "diffuse": "kd", "specular": "ks", "emission": "ke"}


def expand_names(names: str | Iterable[str]) -> tuple[str, ...]:
    """Canonical parameter names from names or groups (``"kd"``, ``"ks.r,shininess"``).

    Raises :class:`~phongfit.errors.InputError` for an unknown name.
    """
    if isinstance(names, str):
        names = [names]
    out: list[str] = []
    for item in names:
        for raw in str(item).split(","):
            name = raw.strip().lower()
            if not name:
                continue
            group, dot, comp = name.partition(".")
            group = _PREFIX.get(group, group)
            canon = f"{group}{dot}{comp}"
            if canon in INDEX:
                out.append(canon)
            elif not dot and group in _GROUPS:
                out.extend(_GROUPS[group])
            else:
                raise InputError(f"unknown parameter {raw.strip()!r} "
                                 f"(expected one of {', '.join(NAMES)} or a group "
                                 "ka, kd, ks, ke, shininess)")
    return tuple(dict.fromkeys(out))


def indices(names: str | Iterable[str]) -> np.ndarray:
    """The indices in :data:`NAMES` of names or groups (:func:`expand_names`), in order:
    ``indices("specular")`` is ``[8, 9, 10, 11]``."""
    return np.array([INDEX[name] for name in expand_names(names)], int)


def index_of(name: str) -> int:
    """The index in :data:`NAMES` of one parameter (``"ks.r"``, ``"specular.r"``, ``"n"``).

    Raises :class:`~phongfit.errors.InputError` for an unknown name or a group of several.
    """
    found = expand_names(name)
    if len(found) != 1:
        raise InputError(f"{name!r} names {len(found)} parameters, not one "
                         f"(e.g. {found[0] if found else 'kd.r'})")
    return INDEX[found[0]]


def mask_of(names: Iterable[str]) -> np.ndarray:
    """Boolean (16,) mask of the named parameters."""
    m = np.zeros(NUM_PARAMS, bool)
    m[indices(list(names))] = True
    return m


def to_vector(material: Material) -> np.ndarray:
    """The (16,) float64 physical vector of ``material``."""
    m = material
    return np.concatenate([
        np.asarray(m.ambient, float).reshape(4), np.asarray(m.diffuse, float).reshape(4),
        np.asarray(m.specular, float).reshape(4), np.asarray(m.shininess, float).reshape(1),
        np.asarray(m.emission, float).reshape(-1)[:3],
    ])


def to_material(x) -> Material:
    """A :class:`~phongfit.scene.Material` from a (16,) vector (NumPy or JAX; traceable)."""
    xp = jnp if not isinstance(x, np.ndarray) else np
    return Material(ambient=x[0:4], diffuse=x[4:8], specular=x[8:12], shininess=x[12],
                    emission=xp.asarray(x[13:16]))


def per_field(values: Sequence) -> dict:
    """Group a per-parameter sequence into FIT.json's per-field layout::

        {"ambient": [4], "diffuse": [4], "specular": [4], "shininess": v, "emission": [3]}
    """
    v = list(values)
    return {"ambient": v[0:4], "diffuse": v[4:8], "specular": v[8:12], "shininess": v[12],
            "emission": v[13:16]}


# --------------------------------------------------------------------------- θ transform


def theta_from_x(x, free_idx: Sequence[int]):
    """θ of the free parameters (see the module docstring): √x for colours, log n.

    Starts below :data:`START_FLOOR` / :data:`SHININESS_START_FLOOR` (e.g. exactly 0)
    start at the floor.
    """
    x = jnp.asarray(x)
    idx = jnp.asarray(np.asarray(free_idx, int))
    xf = x[idx]
    is_n = jnp.asarray(np.asarray(free_idx) == SHININESS)
    colour = jnp.sqrt(jnp.maximum(xf, START_FLOOR))
    logn = jnp.log(jnp.maximum(xf, SHININESS_START_FLOOR))
    return jnp.where(is_n, logn, colour)


def x_from_theta(theta, x_fixed, free_idx: Sequence[int]):
    """The physical (16,) vector: ``x_fixed`` with the free entries θ² (colours) / e^θ (n)."""
    idx = np.asarray(free_idx, int)
    is_n = jnp.asarray(idx == SHININESS)
    values = jnp.where(is_n, jnp.exp(theta), theta * theta)
    return jnp.asarray(x_fixed).at[jnp.asarray(idx)].set(values)

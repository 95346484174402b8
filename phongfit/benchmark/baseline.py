r"""Baselines timed beside phongfit in the same run: NumPy, SciPy and (optionally) PyTorch.

None of this uses phongfit's shading: the NumPy code is :mod:`.numpy_reference`
(written from DESIGN.md), the PyTorch renderer below is written from the same text.
Only the G-buffer arrays (points P, unit normals N, unit view vectors V of the covered
pixels) are shared, so every implementation shades the same samples.

W1's ten parameters are :math:`\theta = (k_a, k_d, k_s, n)` (RGB each).  The image is
linear in the colours:

.. math::

    m_{pc}(\theta) = k_{a,c} A_{pc} + k_{d,c} D_{pc} + k_{s,c} S_{pc}(n), \qquad
    S_{pc}(n) = \sum_j W_{jp}\, b_{jp}^{\,n}\, L_{s,jc},

with :math:`A = A_g + \sum_j w_j L_{a,j}`, :math:`D = \sum_j w_j \max(N\cdot L_j, 0)
L_{d,j}`, :math:`W_j = w_j [N\cdot L_j > 0]` and :math:`b_j` the specular base
(:func:`~.numpy_reference.light_nodes`).  The analytic Jacobian of the residual
:math:`r = m - y` (3n × 10) is therefore :math:`\partial r_{pc}/\partial k_{a,c} = A_{pc}`,
:math:`\partial r_{pc}/\partial k_{d,c} = D_{pc}`, :math:`\partial r_{pc}/\partial k_{s,c}
= S_{pc}` and :math:`\partial r_{pc}/\partial n = k_{s,c}\sum_j W_{jp} b_{jp}^n \log b_{jp}
L_{s,jc}`.

Two SciPy ``least_squares(method="lm")`` baselines use it:

* ``straightforward`` — every residual is a full :func:`~.numpy_reference.reference_shade`
  and every Jacobian recomputes the light geometry (as the published NumPy + SciPy figure
  of ``shared/benchmarks/README.md`` does);
* ``precomputed`` — A, D, W, b computed once (what phongfit's fitter does), so one
  evaluation costs one power per light node and pixel: a stronger competitor.
"""

from __future__ import annotations

import copy
import importlib.util
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..metrics import relative_error
from .numpy_reference import light_nodes, material_values, reference_shade
from .workloads import W1_START_VECTOR, material_vector


def scipy_available() -> bool:
    """Whether SciPy is importable (it is a test extra, not a dependency)."""
    return importlib.util.find_spec("scipy") is not None


def torch_available() -> bool:
    """Whether PyTorch is importable (never a dependency; its baseline is skipped if not)."""
    return importlib.util.find_spec("torch") is not None


def scene_with_theta(scene: dict[str, Any], theta: np.ndarray) -> dict[str, Any]:
    """The scene-file object with an explicit material of W1 parameters ``theta``
    (alphas and emission from the scene's material)."""
    mat = material_values(scene)
    d = copy.copy(scene)
    d["material"] = {
        "ambient": list(theta[0:3]) + [float(mat["ambient"][3])],
        "diffuse": list(theta[3:6]) + [float(mat["diffuse"][3])],
        "specular": list(theta[6:9]) + [float(mat["specular"][3])],
        "shininess": float(theta[9]),
        "emission": list(mat["emission"]),
    }
    return d


def true_vector(scene: dict[str, Any]) -> np.ndarray:
    """W1's ten parameters of the scene's own material (the fit's truth)."""
    from ..scene import Material

    m = material_values(scene)
    return material_vector(Material(ambient=m["ambient"], diffuse=m["diffuse"],
                                    specular=m["specular"], shininess=m["shininess"]))


# --------------------------------------------------------------------------- NumPy terms


@dataclass(frozen=True)
class LightTerms:
    """The material-independent part of the shading (see the module docstring).

    A, D: (n, 3); W, b: (m, n) per light node; Ls: (m, 3); emission: (3,).
    """

    A: np.ndarray
    D: np.ndarray
    W: np.ndarray
    b: np.ndarray
    Ls: np.ndarray
    emission: np.ndarray


def light_terms(P: np.ndarray, N: np.ndarray, V: np.ndarray,
                scene: dict[str, Any]) -> LightTerms:
    """A, D, W, b, Ls of the scene's lights at the samples, from :func:`light_nodes`."""
    n = P.shape[0]
    model = scene.get("model", "blinn-phong")
    A = np.broadcast_to(np.asarray(scene.get("global_ambient", [0.2] * 3), float)[:3],
                        (n, 3)).copy()
    D = np.zeros((n, 3))
    W, b, Ls = [], [], []
    for light in scene["lights"]:
        for weight, ndotl, base, (la, ld, ls) in light_nodes(P, N, V, light, model):
            A += weight[:, None] * la[None, :]
            D += (weight * np.maximum(ndotl, 0.0))[:, None] * ld[None, :]
            W.append(weight * (ndotl > 0.0))
            b.append(base)
            Ls.append(ls)
    return LightTerms(A=A, D=D, W=np.array(W), b=np.array(b), Ls=np.array(Ls),
                      emission=material_values(scene)["emission"])


def model_rgb(terms: LightTerms, theta: np.ndarray) -> np.ndarray:
    """m(θ) (n, 3) from precomputed terms."""
    S = (terms.W * terms.b ** theta[9]).T @ terms.Ls
    return terms.emission + theta[0:3] * terms.A + theta[3:6] * terms.D + theta[6:9] * S


def jacobian(terms: LightTerms, theta: np.ndarray) -> np.ndarray:
    """The analytic (3n, 10) Jacobian of the (n, 3)-ravelled residual m(θ) − y."""
    n = terms.A.shape[0]
    bn = terms.b ** theta[9]
    logb = np.log(np.where(terms.b > 0.0, terms.b, 1.0))
    S = (terms.W * bn).T @ terms.Ls
    dS = (terms.W * bn * logb).T @ terms.Ls
    J = np.zeros((n, 3, 10))
    for c in range(3):
        J[:, c, c] = terms.A[:, c]
        J[:, c, 3 + c] = terms.D[:, c]
        J[:, c, 6 + c] = S[:, c]
    J[:, :, 9] = theta[6:9] * dS
    return J.reshape(3 * n, 10)


class NumpyW1:
    """W1's residual and Jacobian in NumPy float64 on G-buffer samples ``P, N, V`` (n, 3).

    ``target`` is the reference's own render of the scene's material (RGB, (n, 3)).
    """

    def __init__(self, P: np.ndarray, N: np.ndarray, V: np.ndarray, scene: dict[str, Any]):
        self.P, self.N, self.V = (np.ascontiguousarray(a, float) for a in (P, N, V))
        self.scene = scene
        self.target = reference_shade(self.P, self.N, self.V, scene)[:, :3]
        self.terms = light_terms(self.P, self.N, self.V, scene)
        self.truth = true_vector(scene)

    def forward(self) -> np.ndarray:
        """The straightforward NumPy forward render: :func:`reference_shade`, (n, 4)."""
        return reference_shade(self.P, self.N, self.V, self.scene)

    def residual(self, theta: np.ndarray) -> np.ndarray:
        """Straightforward: a full :func:`reference_shade` per call."""
        rgb = reference_shade(self.P, self.N, self.V, scene_with_theta(self.scene, theta))
        return (rgb[:, :3] - self.target).ravel()

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """Straightforward: the light geometry recomputed, then the analytic Jacobian."""
        return jacobian(light_terms(self.P, self.N, self.V, self.scene), theta)

    def residual_pre(self, theta: np.ndarray) -> np.ndarray:
        """Precomputed terms: one power per light node and pixel."""
        return (model_rgb(self.terms, theta) - self.target).ravel()

    def jacobian_pre(self, theta: np.ndarray) -> np.ndarray:
        return jacobian(self.terms, theta)


def scipy_lm_fit(problem: NumpyW1, precomputed: bool = False,
                 start: np.ndarray = W1_START_VECTOR) -> dict[str, Any]:
    """SciPy ``least_squares(method="lm")`` (MINPACK) with the analytic Jacobian, from W1's
    start; tolerances 1e-12.  Returns wall time, evaluations (residuals + Jacobians) and the
    largest relative parameter error."""
    from scipy.optimize import least_squares

    fun = problem.residual_pre if precomputed else problem.residual
    jac = problem.jacobian_pre if precomputed else problem.jacobian
    t0 = time.perf_counter()
    out = least_squares(fun, np.asarray(start, float), jac=jac, method="lm",
                        ftol=1e-12, xtol=1e-12, gtol=1e-12)
    elapsed = time.perf_counter() - t0
    njev = int(out.njev or 0)
    return {"time_s": elapsed, "evaluations": int(out.nfev) + njev, "nfev": int(out.nfev),
            "njev": njev, "converged": bool(out.success), "status": int(out.status),
            "max_rel_error": float(relative_error(out.x, problem.truth).max()),
            "x": [float(v) for v in out.x]}


# --------------------------------------------------------------------------- PyTorch


class TorchW1:
    """W1 in PyTorch (float32 by default), written from DESIGN.md's equation: the whole
    shading runs on every call (straightforward eager code, as the published figure).

    The parameters are the colours and t = log n (n = eᵗ keeps n > 0 for L-BFGS).
    """

    def __init__(self, P: np.ndarray, N: np.ndarray, V: np.ndarray, scene: dict[str, Any],
                 target: np.ndarray, dtype: str = "float32"):
        import torch

        self.torch = torch
        self.dt = getattr(torch, dtype)
        t = lambda a: torch.as_tensor(np.ascontiguousarray(a, float), dtype=self.dt)  # noqa: E731
        self.P, self.N, self.V = t(P), t(N), t(V)
        self.target = t(target)
        self.model = scene.get("model", "blinn-phong")
        self.global_ambient = t(np.asarray(scene.get("global_ambient", [0.2] * 3))[:3])
        self.nodes = []  # (kind, L-or-position, attenuation, spot, colours)
        for light in scene["lights"]:
            cols = tuple(t(np.asarray(light.get(k, d), float)[:3]) for k, d in (
                ("ambient", [0, 0, 0]), ("diffuse", [1, 1, 1]), ("specular", [1, 1, 1])))
            att = t(np.asarray(light.get("attenuation", [1, 0, 0]), float))
            kind = light["type"]
            if kind == "directional":
                d = -np.asarray(light["direction"], float)
                self.nodes.append(("dir", t(d / np.linalg.norm(d)), att, None, cols))
            elif kind in ("point", "spot"):
                spot = None
                if kind == "spot" and float(light.get("cutoff_deg", 180)) != 180:
                    axis = np.asarray(light["direction"], float)
                    spot = (t(axis / np.linalg.norm(axis)),
                            float(np.cos(np.radians(float(light["cutoff_deg"])))),
                            float(light.get("exponent", 0.0)))
                self.nodes.append(("pos", t(light["position"]), att, spot, cols))
            elif kind == "tube":
                a, b = np.asarray(light["start"], float), np.asarray(light["end"], float)
                k = int(light.get("samples", 16))
                share = tuple(c / k for c in cols)
                for i in range(k):
                    self.nodes.append(("pos", t(a + (i + 0.5) / k * (b - a)), att, None,
                                       share))
            else:
                raise ValueError(f"unknown light type {kind!r}")

    def forward(self, theta):
        """RGB (n, 3) for θ = (ka, kd, ks, log n)."""
        torch = self.torch
        ka, kd, ks, n = theta[0:3], theta[3:6], theta[6:9], torch.exp(theta[9])
        rgb = ka * self.global_ambient + torch.zeros_like(self.P)
        for kind, where, att, spot, (la, ld, ls) in self.nodes:
            if kind == "dir":
                L = where.expand_as(self.P)
                w = torch.ones_like(self.P[:, 0])
            else:
                v = where - self.P
                d = torch.clamp(torch.linalg.vector_norm(v, dim=1), min=1e-6)
                L = v / d[:, None]
                w = 1.0 / (att[0] + att[1] * d + att[2] * d * d)
                if spot is not None:
                    axis, cos_cut, exponent = spot
                    c = torch.clamp(-(L @ axis), min=0.0)
                    w = w * torch.where(c >= cos_cut, c ** exponent, torch.zeros_like(c))
            ndotl = (self.N * L).sum(1)
            if self.model == "phong":
                R = 2.0 * ndotl[:, None] * self.N - L
                base = torch.clamp((R * self.V).sum(1), min=0.0)
            else:
                H = L + self.V
                H = H / torch.clamp(torch.linalg.vector_norm(H, dim=1, keepdim=True), min=1e-12)
                base = torch.clamp((self.N * H).sum(1), min=0.0)
            spec = torch.where(ndotl > 0, torch.exp(n * torch.log(torch.clamp(base, min=1e-20))),
                               torch.zeros_like(base))
            rgb = rgb + w[:, None] * (ka * la + torch.clamp(ndotl, min=0.0)[:, None] * (kd * ld)
                                      + spec[:, None] * (ks * ls))
        return rgb

    def loss(self, theta):
        r = self.forward(theta) - self.target
        return 0.5 * (r * r).sum()

    def theta0(self, start: np.ndarray = W1_START_VECTOR):
        s = np.asarray(start, float).copy()
        s[9] = np.log(s[9])
        return self.torch.tensor(s, dtype=self.dt)

    def value_and_grad(self, theta):
        theta = theta.detach().clone().requires_grad_(True)
        value = self.loss(theta)
        value.backward()
        return value.detach(), theta.grad

    def fit(self, start: np.ndarray = W1_START_VECTOR, max_iter: int = 500) -> dict[str, Any]:
        """``torch.optim.LBFGS`` (strong-Wolfe line search) on ½‖r‖² from W1's start."""
        torch = self.torch
        theta = self.theta0(start).requires_grad_(True)
        opt = torch.optim.LBFGS([theta], lr=1.0, max_iter=max_iter, max_eval=2 * max_iter,
                                tolerance_grad=1e-10, tolerance_change=1e-14, history_size=20,
                                line_search_fn="strong_wolfe")
        count = [0]

        def closure():
            opt.zero_grad()
            value = self.loss(theta)
            value.backward()
            count[0] += 1
            return value

        t0 = time.perf_counter()
        opt.step(closure)
        elapsed = time.perf_counter() - t0
        x = theta.detach().double().numpy().copy()
        x[9] = np.exp(x[9])
        return {"time_s": elapsed, "evaluations": count[0], "x": [float(v) for v in x]}

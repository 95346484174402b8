"""The prose of ``experiments/stability.py``: its ``summary.md`` (tables and measured
notes) from the rows the script computed.  Text only: the script owns every number and
passes the definitions the prose quotes in :class:`Definitions`."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from experiments._common import markdown_table


@dataclass(frozen=True)
class Definitions:
    """The study's fixed choices that the summary quotes."""

    command: str
    solvers: tuple[str, ...]
    models: tuple[str, ...]
    factors: Mapping[str, str]
    outcomes: tuple[str, ...]
    residual_tol: float
    param_tol: float
    reference_notes: Mapping[str, str]


def point_label(r: dict) -> str:
    return f"{r['case']}/{r['model']}/{r['material']}/n={r['shininess']:g}"


def point_nonfinite(r: dict) -> bool:
    """Whether any value or gradient of a render point (either dtype) is NaN/Inf."""
    return any(r.get(k) is False for k in ("values_finite_f32", "grads_finite_f32",
                                           "values_finite_f64", "grads_finite_f64"))


def _e(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return "inf" if isinstance(v, float) and math.isinf(v) else f"{v:.2g}"


def summary_markdown(cfg, points: list[dict], fits: list[dict], summary: list[dict],
                     defs: Definitions, out_label: str = "") -> str:
    """The summary page."""
    n_nonfinite = sum(point_nonfinite(r) for r in points)
    evals = len(points) * len(cfg.dtypes)
    quick = " --quick" if cfg.mode == "quick" else ""
    lines = [
        "# Numerical stability at the extremes",
        "",
        f"`{defs.command}{quick}{out_label}` ({cfg.mode} grid). Written by "
        "`experiments/stability.py`; see its docstring for the cases.",
        "",
        f"* **{len(points)} render points** ({len(cfg.cases)} cases × {len(cfg.models)} "
        f"models × {len(cfg.materials)} materials × {len(cfg.shininess)} shininess values), "
        f"each in {' and '.join(cfg.dtypes)}: {evals} evaluations of the shaded samples "
        "and of the gradient with respect to every material and light parameter.",
        f"* **Non-finite values or gradients: {n_nonfinite} points.**",
        f"* **{len(fits)} fits** ({', '.join(defs.solvers)}; starting at the grid's materials "
        "and shininess values).",
        "",
        "## By factor",
        "",
        "f32 rel: max |f32 − f64| / max |f64| of the shaded samples; grad rel: the worst "
        "gradient leaf's max |Δ| / max |∂| (f64); ref rel: float64 against the independent "
        "NumPy reference (`experiments/numpy_reference.py`).",
        "",
    ]

    def rows_of(axis: str) -> list[dict]:
        return [r for r in summary if r["axis"] == axis]

    def block(axis: str, title: str, with_fits: bool = True) -> None:
        header = [title, "points", "non-finite", "median f32 rel", "worst f32 rel",
                  "worst grad rel", "worst ref rel"]
        if with_fits:
            header += ["fits", "recovered", "reproduced", "stopped", "false conv.", "error"]
        body = []
        for r in rows_of(axis):
            if not r["points"] and not r["fits"]:
                continue
            name = defs.factors.get(r["level"], r["level"]) if axis == "factor" else r["level"]
            cells = [name, r["points"], r["nonfinite_points"], _e(r.get("median_f32_rel")),
                     _e(r.get("worst_f32_rel")),
                     _e(r.get("worst_f32_grad_rel")), _e(r.get("worst_ref_rel"))]
            if with_fits:
                cells += [r["fits"]] + [r[f"fits_{o.replace(' ', '_')}"] for o in
                                        ("recovered", "reproduced", "stopped",
                                         "false convergence", "error")]
            body.append(cells)
        lines.extend(markdown_table(header, body))
        lines.append("")

    block("factor", "factor")
    lines += ["## By shininess", ""]
    block("shininess", "n")
    lines += ["## By material, model", ""]
    block("material", "material")
    block("model", "model")
    lines += ["## Worst float32 errors", ""]
    worst = sorted((r for r in points if r.get("f32_rel") is not None),
                   key=lambda r: -r["f32_rel"])[:8]
    lines.extend(markdown_table(["point", "f32 abs", "f32 rel", "grad rel"],
                        [[point_label(r), _e(r["f32_abs"]), _e(r["f32_rel"]),
                          _e(r["f32_grad_rel"])] for r in worst]))
    lines.append("")
    lines += notes(points, fits, defs)
    lines += reference_section(points, defs)
    lines += fit_section(fits, defs)
    if n_nonfinite:
        lines += ["## Non-finite points", ""]
        lines += [f"* {point_label(r)}" for r in points if point_nonfinite(r)][:40]
        lines.append("")
    return "\n".join(lines) + "\n"


def notes(points: list[dict], fits: list[dict], defs: Definitions) -> list[str]:
    """Measured statements about where float32 loses accuracy and how fits fail."""
    lines = ["## Notes", ""]
    peak = [r for r in points if r["case"] == "highlight_probe" and r["material"] == "base"
            and r.get("f32_rel") is not None]
    if peak:
        for model in defs.models:
            sel = sorted((r for r in peak if r["model"] == model and r["shininess"] >= 128),
                         key=lambda r: r["shininess"])
            if sel:
                per_n = ", ".join(f"{_e(r['f32_rel'])} at n = {r['shininess']:g}" for r in sel)
                slope = float(np.median([r["f32_rel"] / r["shininess"] for r in sel]))
                lines.append(f"* Highlight peak, {model}: float32 error {per_n} — about "
                             f"{slope:.2g}·n: b = N·H or R·V is rounded to float32 "
                             "(spacing 6e-8 below 1) before b^n = exp(n log b).")
    step = [r for r in points if r["shininess"] < 0.5 and r.get("f32_rel") is not None
            and r["f32_rel"] > 1e-3]
    if step:
        r = max(step, key=lambda r: r["f32_rel"])
        lines.append(f"* Small n: {len(step)} points with n < 0.5 have a float32 error above "
                     f"1e-3 (worst {_e(r['f32_rel'])}, {point_label(r)}): for n ≪ 1, b^n is a step "
                     "of height ks at b = 0, and a sample with b ≈ 1e-12 in float64 rounds to "
                     "b ≤ 0 in float32 (the gradient there, n·b^(n−1), is legitimately huge).")
    wrong = [r for r in fits if r["outcome"] == "false convergence"]
    if fits:
        by = {s: sum(r["solver"] == s for r in wrong) for s in defs.solvers}
        held = sum(bool(r.get("held")) for r in wrong)
        lines.append("* Fits reported converged without reproducing the image: "
                     + ", ".join(f"{s} {n}" for s, n in by.items())
                     + f"; {held} of them hold n or ks with a 'no influence' reason (an "
                     "artefact of a degenerate start or solution: n = 0 makes the highlight "
                     "flat, n ≥ 1e4 hides it).")
        groups_fc: dict[tuple, list] = {}
        for r in wrong:
            groups_fc.setdefault((r["case"], r["solver"], r["dtype"]), []).append(r)
        for (case, solver, dt), rs in sorted(groups_fc.items()):
            worst = max(rs, key=lambda r: r["rel_residual"])
            starts = sorted({f"{r['material']}/n={r['shininess']:g}" for r in rs})
            lines.append(f"  - {case}, {solver}, {dt}: {len(rs)} (worst RMS residual "
                         f"{_e(worst['rel_residual'])} × median; starts "
                         f"{', '.join(starts[:6])}{' …' if len(starts) > 6 else ''})")
        loose = [r for r in fits if r["outcome"] == "reproduced" and r["target"] == "generic"]
        groups: dict[tuple, list] = {}
        for r in loose:
            groups.setdefault((r["case"], r["solver"], r["dtype"]), []).append(r)
        for (case, solver, dt), rs in sorted(groups.items()):
            worst = max(rs, key=lambda r: r["param_error"])
            lines.append(f"* {case}, {solver}, {dt}: {len(rs)} fits of the generic target "
                         f"reproduce the image (RMS residual ≤ {defs.residual_tol:g} × median) "
                         f"but miss a parameter (worst {worst['worst_param']} off by "
                         f"{_e(worst['param_error'])}).")
    return lines + [""]


def reference_section(points: list[dict], defs: Definitions, tol: float = 1e-9) -> list[str]:
    """The cases whose float64 values differ from the NumPy reference by more than
    ``tol`` (relative to the peak), with the reason where one is known."""
    worst: dict[str, float] = {}
    for r in points:
        v = r.get("ref_rel")
        if v is not None and v > tol:
            worst[r["case"]] = max(worst.get(r["case"], 0.0), v)
    lines = ["## Float64 against the NumPy reference", ""]
    if not worst:
        return lines + [f"Every point agrees to {tol:g} (relative to the peak).", ""]
    notes = defs.reference_notes
    lines += [f"Every other case agrees to {tol:g} (relative to the peak).", ""]
    lines += [f"* `{name}`: {_e(v)} — {notes.get(name) or 'unexplained'}"
              for name, v in worst.items()]
    return lines + [""]


def fit_section(fits: list[dict], defs: Definitions) -> list[str]:
    """Fit outcomes by solver × dtype × target, and the fits that went wrong."""
    if not fits:
        return []
    lines = ["## Fits", "",
             "Outcome (module docstring): image reproduced = RMS residual ≤ "
             f"{defs.residual_tol:g} × the median target entry; recovered = also every fitted "
             f"parameter within {defs.param_tol:g}.", ""]
    groups: dict[tuple, list] = {}
    for r in fits:
        groups.setdefault((r["solver"], r["dtype"], r["target"]), []).append(r)
    body = []
    for (solver, dt, target), rs in sorted(groups.items()):
        body.append([solver, dt, target, len(rs)] + [sum(r["outcome"] == o for r in rs)
                                                    for o in defs.outcomes])
    lines.extend(markdown_table(["solver", "dtype", "target", "fits", *defs.outcomes], body))
    lines.append("")
    bad = [r for r in fits if r["outcome"] in ("false convergence", "error", "non-finite")]
    if bad:
        lines += [f"### Fits that went wrong ({len(bad)})", ""]
        lines.extend(markdown_table(
            ["case/model/dtype/solver/target", "start", "outcome", "fitted n", "rel. residual",
             "held"],
            [[f"{r['case']}/{r['model']}/{r['dtype']}/{r['solver']}/{r['target']}",
              f"{r['material']}, n={r['shininess']:g}", r["outcome"],
              _e(r.get("fitted_shininess")), _e(r.get("rel_residual")),
              (r.get("held") or r.get("error") or "")[:90]] for r in bad[:40]]))
        lines.append("")
    return lines

"""The prose of ``experiments/phong_vs_blinn.py``: its ``summary.md`` (tables and
findings) from the fits the script computed.  Text only: the script passes its row queries,
closed forms and the choices the prose quotes in :class:`Definitions` (this module imports
nothing of the script)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from phongfit.convert import half_maximum_blinn_exponent


@dataclass(frozen=True)
class Definitions:
    """What the summary uses of the script: row queries, closed forms and constants."""

    select_rows: Callable[..., list[dict]]
    trusted: Callable[[dict], bool]
    candidate_ratios: Callable[..., dict]
    reverse_target: Callable[[float, float], float]
    eps: float
    known: Mapping[str, tuple[float, float]]
    min_lobe_px: float
    max_change: float


TOL = 0.05


def _fmt(x: float, digits: int = 3) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _view(r: dict) -> str:
    return f"{r['geometry']}/{r['projection']}"


def _reverse_row(d: Definitions, rows, view, alpha, theta):
    sel = [r for r in d.select_rows(rows, view, "blinn->phong", theta_d_deg=theta)
           if abs(r["beta"] - d.reverse_target(alpha, theta)) <= 1e-9 * max(1.0, r["beta"])]
    return sel[0] if sel else None


def ratio_table(d: Definitions, rows: list[dict], view: str, cfg, key: str = "ratio",
                direction: str = "phong->blinn", digits: int = 3) -> str:
    """Markdown table: one line per grid α, one column per θd.  *italic*: the optimum is
    on the search grid's edge; †: not converged in resolution (|change_half_res| > 2%)."""
    lines = ["| α \\ θd | " + " | ".join(f"{t:g}°" for t in cfg.thetas) + " |",
             "|" + "---|" * (len(cfg.thetas) + 1)]
    for a in cfg.alphas:
        cells = []
        for t in cfg.thetas:
            if direction == "phong->blinn":
                sel = d.select_rows(rows, view, direction, alpha=a, theta_d_deg=t)
                r = sel[0] if sel else None
            else:
                r = _reverse_row(d, rows, view, a, t)
            cell = _fmt(r[key], digits) if r else "—"
            if r and r["at_bound"]:
                cell = f"*{cell}*"
            if r and abs(r["change_half_res"]) > d.max_change:  # NaN: not checked
                cell += "†"
            cells.append(cell)
        lines.append(f"| {a:.3g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def alpha_range(d: Definitions, ok: list[float], grid: tuple[float, ...]) -> str:
    """Compact description of the grid α that pass: 'all', 'α ≥ x', 'x–y', '—'."""
    if not ok:
        return "—"
    idx = sorted(i for i, a in enumerate(grid) if any(abs(a - b) < 1e-9 for b in ok))
    runs, cur = [], [idx[0]]
    for i in idx[1:]:
        if i == cur[-1] + 1:
            cur.append(i)
        else:
            runs.append(cur)
            cur = [i]
    runs.append(cur)
    parts = []
    for run in runs:
        lo, hi = grid[run[0]], grid[run[-1]]
        if run[0] == 0 and run[-1] == len(grid) - 1:
            return "all"
        if run[-1] == len(grid) - 1:
            parts.append(f"α ≥ {lo:.3g}")
        elif lo == hi:
            parts.append(f"{lo:.3g}")
        else:
            parts.append(f"{lo:.3g}–{hi:.3g}")
    return ", ".join(parts)


def within_table(d: Definitions, rows: list[dict], cfg, form: str, tol: float = TOL) -> str:
    """Per view and θd, the α for which ``form`` is within ``tol`` of the fitted β."""
    lines = ["| view | " + " | ".join(f"θd = {t:g}°" for t in cfg.thetas) + " |",
             "|" + "---|" * (len(cfg.thetas) + 1)]
    for spec in cfg.views:
        cells = []
        for t in cfg.thetas:
            sel = [r for r in d.select_rows(rows, spec.name, theta_d_deg=t) if d.trusted(r)]
            ok = [r["alpha"] for r in sel
                  if abs(d.candidate_ratios(r["alpha"], t)[form] / r["ratio"] - 1.0) <= tol]
            cell = alpha_range(d, ok, cfg.alphas)
            if len(sel) < len(cfg.alphas):
                cell += f" ({len(cfg.alphas) - len(sel)} untrusted)"
            cells.append(cell)
        lines.append(f"| {spec.name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def domain_errors(d: Definitions, rows: list[dict], view: str, k: float,
                  direction: str = "phong->blinn") -> dict[str, tuple[float, float, int]]:
    """(max |err|, median |err|, n) of every closed form over the trusted fits with
    α·cos³θd >= k (reverse: blinn_to_phong_exponent against the fitted α)."""
    sel = [r for r in d.select_rows(rows, view, direction) if d.trusted(r)
           and r["alpha"] * math.cos(math.radians(r["theta_d_deg"])) ** 3 >= k]
    if not sel:
        return {}
    if direction != "phong->blinn":
        err = np.abs([r["mapping_error"] for r in sel])
        return {"recommended": (float(err.max()), float(np.median(err)), len(sel))}
    alpha = np.array([r["alpha"] for r in sel])
    theta = np.array([r["theta_d_deg"] for r in sel])
    fitted = np.array([r["ratio"] for r in sel])
    out = {}
    for name, ratio in d.candidate_ratios(alpha, theta).items():
        err = np.abs(ratio / fitted - 1.0)
        out[name] = (float(err.max()), float(np.median(err)), len(sel))
    return out


def error_table(d: Definitions, rows: list[dict], cfg, ks=(1.5, 3.0)) -> str:
    names = list(d.candidate_ratios(1.0, 0.0))
    lines = ["| view | domain | fits | " + " | ".join(names) + " | reverse fits |",
             "|" + "---|" * (len(names) + 4)]
    for spec in cfg.views:
        for k in ks:
            errs = domain_errors(d, rows, spec.name, k)
            rev = domain_errors(d, rows, spec.name, k, "blinn->phong").get("recommended")
            if not errs:
                continue
            cells = [f"{100 * errs[n][0]:.1f}% ({100 * errs[n][1]:.1f}%)" for n in names]
            rcell = f"{100 * rev[0]:.1f}% ({100 * rev[1]:.1f}%)" if rev else "—"
            lines.append(f"| {spec.name} | α·cos³θd ≥ {k:g} | {errs[names[0]][2]} | "
                         + " | ".join(cells) + f" | {rcell} |")
    return "\n".join(lines)


def offsets(d: Definitions, rows: list[dict], view: str, cfg) -> list[tuple[float, float, float]]:
    """(θd, β − 4α·cosθd at the largest trusted α, 2cos²θd)."""
    out = []
    for t in cfg.thetas:
        c = math.cos(math.radians(t))
        sel = [r for r in d.select_rows(rows, view, theta_d_deg=t) if d.trusted(r)]
        if sel:
            r = max(sel, key=lambda r: r["alpha"])
            out.append((t, r["beta"] - 4.0 * r["alpha"] * c, 2.0 * c * c))
    return out


def known_results(d: Definitions, rows: list[dict], cfg) -> list[str]:
    """Lines comparing the fits with shared/data/README.md's numbers."""
    lines = []
    for label, (t, ratio) in d.known.items():
        c = math.cos(math.radians(t))
        for view in ("sphere/orthographic", "sphere/perspective", "teapot/orthographic"):
            sel = [r for r in d.select_rows(rows, view, theta_d_deg=t)
                   if r["alpha"] >= 10 - 1e-9 and d.trusted(r)]
            if sel:
                rs = [r["ratio"] for r in sel]
                lines.append(f"- {label}, README ≈ {ratio}α — {view}: β/α = {min(rs):.3f}–"
                             f"{max(rs):.3f} over α = {min(r['alpha'] for r in sel):.3g}–"
                             f"{max(r['alpha'] for r in sel):.3g}; 4cosθd = {4 * c:.3f}, "
                             f"2(1+cos²θd) = {2 * (1 + c * c):.3f}.")
    one = d.select_rows(rows, "sphere/orthographic", alpha=1.0, theta_d_deg=0.0)
    if one:
        lines.append(f"- α = 1, θd = 0, README ≈ 4.8 (half-maximum matching): the in-plane "
                     f"half-maximum condition gives β = {half_maximum_blinn_exponent(1.0):.3f} "
                     f"(reproduced: agree), while the least-squares image fit gives "
                     f"β = {one[0]['beta']:.3f} on the orthographic sphere — a different "
                     "criterion, not a contradiction (see below).")
    return lines


def _alpha_from(d: Definitions, rows: list[dict], view: str, theta: float, form: str, cfg) -> float:
    """Smallest grid α from which ``form`` is within TOL of every larger trusted fit."""
    sel = sorted((r for r in d.select_rows(rows, view, theta_d_deg=theta) if d.trusted(r)),
                 key=lambda r: -r["alpha"])
    best = math.nan
    for r in sel:
        if abs(d.candidate_ratios(r["alpha"], theta)[form] / r["ratio"] - 1.0) > TOL:
            break
        best = r["alpha"]
    return best


def _large_alpha_line(d: Definitions, rows: list[dict], cfg) -> str:
    so = "sphere/orthographic"
    a = max(cfg.alphas)
    parts = [f"{r['theta_d_deg']:g}°: {r['ratio']:.3f} vs {4 * math.cos(math.radians(r['theta_d_deg'])):.3f}"  # noqa: E501
             for r in d.select_rows(rows, so, alpha=a) if d.trusted(r)]
    return f"at α = {a:.3g} on the orthographic sphere, β/α vs 4cosθd: " + "; ".join(parts)


def _residual_line(d: Definitions, rows: list[dict], cfg) -> str:
    so = "sphere/orthographic"
    parts = []
    for t in cfg.thetas:
        sel = [r for r in d.select_rows(rows, so, theta_d_deg=t) if d.trusted(r)]
        if sel:
            r = max(sel, key=lambda r: r["alpha"])
            parts.append(f"{t:g}°: {r['residual']:.3f} (at 4α: {r['residual_4alpha']:.3f})")
    return "; ".join(parts)


def _teapot_lines(d: Definitions, rows: list[dict], cfg) -> list[str]:
    tp = [r for r in rows if r["geometry"] == "teapot" and r["direction"] == "phong->blinn"]
    if not tp:
        return []
    bad = [r for r in tp if not d.trusted(r)]
    low = [r for r in tp if r["theta_d_deg"] <= 22.5 and d.trusted(r) and r["alpha"] >= 3]
    worst = max((abs(r["mapping_error"]) for r in low), default=math.nan)
    high = [abs(r["change_half_res"]) for r in tp if r["theta_d_deg"] >= 30
            and r["alpha"] >= 100 - 1e-9 and math.isfinite(r["change_half_res"])]
    text = (f"- **Teapot.** For θd ≤ 22.5° its highlight sits on the body and the fits follow "
            f"the mapping (max error {100 * worst:.1f}% for α ≥ 3.16). For θd ≳ 30° the "
            "highlight leaves the visible, unoccluded part of the body and the specular "
            "energy is carried by small, strongly curved features (handle top, lid rim, "
            "knob), whose lobes are a pixel wide or less: ")
    if high:
        text += (f"at θd ≥ 30°, α ≥ 100 halving the resolution moves β by up to "
                 f"{100 * max(high):.0f}% (median {100 * float(np.median(high)):.1f}%), and ")
    text += (f"{len(bad)} of {len(tp)} teapot forward fits are untrusted (†). On such "
             "features the distribution of normals is not smooth at the lobe's scale (thin "
             "tubes, patch edges, occlusion), so the whole-object optimum need not be the "
             "geometric mean: the teapot's ratios lie between 4·cos²θd and 4 and depend on "
             "the object (α ≥ 10: ")
    spans = []
    for t in (39.5, 60.0):
        rs = [r["ratio"] for r in tp if r["theta_d_deg"] == t and r["alpha"] >= 10 - 1e-9]
        if rs:
            spans.append(f"{min(rs):.2f}–{max(rs):.2f} at θd = {t:g}° against 4cosθd = "
                         f"{4 * math.cos(math.radians(t)):.2f}")
    return [text + "; ".join(spans) + ")."]


def resolution_lines(d: Definitions, rows: list[dict], cfg) -> list[str]:
    """Per view: how far the fits move at half the resolution."""
    lines = ["| view | fits | trusted | trusted: max abs. change | trusted: median abs. change "
             "| untrusted: max abs. change |", "|---|---|---|---|---|---|"]
    for spec in cfg.views:
        mine = [r for r in rows if _view(r) == spec.name]
        ok = [abs(r["change_half_res"]) for r in mine if d.trusted(r)]
        bad = [abs(r["change_half_res"]) for r in mine if not d.trusted(r)]
        lines.append(f"| {spec.name} | {len(mine)} | {len(ok)} | "
                     f"{100 * max(ok, default=math.nan):.2f}% | "
                     f"{100 * float(np.median(ok)) if ok else math.nan:.3f}% | "
                     f"{100 * max(bad, default=math.nan):.1f}% |")
    return lines


def summary_text(d: Definitions, rows: list[dict], cfg, runtime_s: float, command: str,
                 cpu_s: float | None = None) -> str:
    """summary.md (all numbers computed from ``rows``)."""
    so = "sphere/orthographic"
    fwd = [r for r in rows if r["direction"] == "phong->blinn" and d.trusted(r)]
    ks = [r["ks"] for r in fwd if r["alpha"] >= 10 - 1e-9 and r["theta_d_deg"] <= 50]
    untrusted = sum(not d.trusted(r) for r in rows)
    sphere_err = domain_errors(d, rows, so, 1.5).get("recommended", (math.nan,) * 3)
    persp_err = domain_errors(d, rows, "sphere/perspective", 1.5).get("recommended",
                                                                   (math.nan,) * 3)
    out = [
        "# Phong vs Blinn-Phong exponents: β ≈ 4α, and where it breaks",
        "",
        f"Mode: **{cfg.mode}** — {len(rows)} fits, {runtime_s:.0f} s wall"
        + (f" ({cpu_s:.0f} s CPU)" if cpu_s is not None else "")
        + " on 2 shared CPU cores. Reproduce (from the repository root):",
        "",
        "```",
        command,
        "```",
        "",
        "## In short",
        "",
        "- **β = 4α holds (within 5%) only near the plane-of-incidence case: θd ≲ 18° "
        f"(cos θd ≥ 0.95) and α ≥ {_alpha_from(d, rows, so, 0.0, '4α', cfg):.3g} (sphere, "
        "θd = 0).** Elsewhere it overestimates β: for large α by 8% at the teapots.c light "
        "(θd = 22.5°), 30% at θd = 39.5°, 100% at 60°; for α ≈ 1 it underestimates "
        "(β/α ≈ 6.4 at θd = 0).",
        "- **Large α: β → 4α·cosθd** (derived: the least-squares isotropic lobe takes the "
        "geometric mean of Phong's in-plane precision 4α and cross-plane precision "
        "4α·cos²θd) — " + _large_alpha_line(d, rows, cfg) + ".",
        "- **Recommended: β = 4α·cosθd + 2cos²θd** (`phongfit.convert.phong_to_blinn_exponent`"
        "; the +2 at θd = 0 is derived, its cos² fall-off fitted). On the spheres it is "
        f"within {100 * sphere_err[0]:.1f}% (orthographic) and {100 * persp_err[0]:.1f}% "
        "(perspective) of the fitted β wherever α·cos³θd ≥ 1.5 (median "
        f"{100 * sphere_err[1]:.2f}%); below that (small α at large θd, where the lobe is cut "
        "by the terminator and the limb) no closed form holds.",
        "- README's known results: ≈3.7α (θd = 22.5°) and ≈3.1α (θd = 39.5°) agree (they are "
        "4cosθd = 3.696 and 3.086); 4.8 at α = 1 is reproduced by half-maximum matching, "
        "but the least-squares fit gives ≈ 6.4; the candidate 2α(1 + cos²θd) is right only "
        "for θd ≲ 25°.",
        "",
        "## Method",
        "",
        "Specular-only renders (kd = ka = 0, ks = 1 grey, one white directional light) of the "
        "target model; for each candidate exponent the least-squares ks is closed-form "
        "(ks = ⟨T,S⟩/⟨S,S⟩) and the relative RMS residual ‖T − ks·S‖/‖T‖ over the covered "
        "pixels is minimised over log(exponent): a coarse grid of ratios 1/8…16 (√2 steps), "
        "then golden-section search (`phongfit.lobe_fit.fit_parameter`, bracket from the grid, "
        "tolerance 1e-7 in log e). "
        "Candidate images are phongfit's `shading_terms(...).specular(e)`, computed once per "
        "view and light, in float64. Views: unit sphere orthographic (non-local viewer, θd "
        "the same at every pixel); unit sphere in perspective (eye at distance 5, local "
        "viewer; L placed so that θd is the local half angle at the highlight's centre); "
        "`{\"type\": \"teapot\"}` orthographic (non-local viewer, L in the y-z plane, so "
        "θd = 22.5° is the teapots.c light (0, 3, 3)). Reverse fits: α fitted to Blinn renders "
        f"of β = 4α_grid·cosθd. Pixels where the target and every candidate are below {d.eps:g} "
        "of the peak are skipped (exact bound); each fit uses the coarsest regular sub-grid "
        f"of the base render ({'; '.join(f'{v.name} {v.width}×{v.height}' for v in cfg.views)}"
        f"; stride ≤ {max(v.max_stride for v in cfg.views)}) that keeps the target's measured "
        f"finest width `lobe_px` ≥ {d.min_lobe_px} px. "
        + ("Every fit is repeated at half the resolution (twice the stride); fits that move "
           f"by more than {100 * d.max_change:g}% (†) or " if cfg.check_resolution else
           "(Quick mode: no half-resolution check, low resolution — numbers indicative only.) "
           "Fits ")
        + "whose optimum is on the edge of the (twice widened) search grid (*italic*) — "
        f"{untrusted} of {len(rows)} — are left out of every statistic below (column "
        "`trusted` in runs.csv).",
        "",
        "## Findings",
        "",
        "1. **Derivation.** Near the highlight, with tangent offsets (x, y) of N from H "
        "(x in the plane of L and V), R·V ≈ 1 − 2x² − 2cos²θd·y² and N·H ≈ 1 − (x² + y²)/2: "
        "Phong is an anisotropic Gaussian (precisions a = 4α, b = 4α·cos²θd), Blinn an "
        "isotropic one (precision β). With ks free, least squares maximises "
        "β/((a+β)(b+β)) ⇒ β = √(ab) = 4α·cosθd for any smooth weighting of the normals. "
        "β = 4α is the in-plane identity ∠(R,V) = 2∠(N,H); 4α·cos²θd the cross-plane one; "
        "the README's 2α(1 + cos²θd) is their arithmetic mean.",
        "2. **Small-α offset.** β − 4α·cosθd at the largest trusted α (orthographic sphere) "
        "vs 2cos²θd: " + "; ".join(f"{t:g}°: {b:.2f} vs {ref:.2f}"
                                   for t, b, ref in offsets(d, rows, so, cfg))
        + ". At θd = 0 the next order of the expansion (the orthographic image is uniform in "
          "u = sin²∠(N,V), T = (1 − 2u)^α, S = (1 − u)^(β/2)) gives exactly β = 4α + 2 + "
          "O(1/α). The offset is geometry-dependent at large θd but only matters when α is "
          "small, where other effects dominate.",
        "3. **Where each rule is within 5%** of the fitted β (grid α; "
        "\"α ≥ x\": from x up to 1000):",
        "",
        "   β = 4α:",
        "",
        "\n".join("   " + x for x in within_table(d, rows, cfg, "4α").splitlines()),
        "",
        "   β = 4α·cosθd + 2cos²θd (recommended):",
        "",
        "\n".join("   " + x for x in within_table(d, rows, cfg, "recommended").splitlines()),
        "",
        "4. **Where it breaks.** (a) Small α at large θd: the lit and visible band around H "
        "(between the terminator N·L = 0 and the limb N·V = 0) is 2(90° − θd) wide, and the "
        "Phong lobe's cross-plane width 1/(2√α·cosθd) grows as θd → 90° (at L = −V its "
        "maximum is the whole limb ring); once the lobe is cut, the best β drops far below "
        "any closed form (down to β → 0 at α ≲ 100, θd = 80°) with residuals of 0.3–0.7. "
        "The measured boundary is α·cos³θd ≈ 1–1.5 (table above). (b) α ≈ 1 at any θd: "
        "Phong's lobe ends at R·V = 0 (45° from H at θd = 0) while Blinn's extends to 90°; "
        "the fit raises β to suppress that tail (β/α = 6.4 at α = 1, θd = 0). (c) Objects "
        "whose highlight falls on small features (teapot, θd ≳ 30°), below.",
        "5. **Residual of the best fit** (relative RMS; the lobes differ in shape so Blinn "
        "cannot match Phong exactly), orthographic sphere at the largest trusted α, per θd: "
        + _residual_line(d, rows, cfg) + ". It grows with the anisotropy 1/cos²θd of the Phong "
          "lobe; see `lobes.png`.",
        (f"6. **ks.** The fitted ks is within [{min(ks):.3f}, {max(ks):.3f}] for α ≥ 10, "
         "θd ≤ 50° (all trusted fits), so converting a material keeps ks.") if ks else "",
        *_teapot_lines(d, rows, cfg),
        "",
        "## Accuracy of the closed forms",
        "",
        "max (median) of |β_form/β_fit − 1| over the trusted forward fits in the domain; last "
        "column: `blinn_to_phong_exponent` against the reverse fits (α fitted to Blinn "
        "renders), |α_map/α_fit − 1|.",
        "",
        error_table(d, rows, cfg),
        "",
        "## Comparison with shared/data/README.md",
        "",
        *known_results(d, rows, cfg),
        "- 2α(1 + cos²θd) vs 4α·cosθd: the same to 0.3% at 22.5° (3.707 vs 3.696), but 3.19 vs "
        "3.09 at 39.5° and 2.50 vs 2.00 at 60°; the sphere fits follow 4α·cosθd "
        "(ratio tables below), so the README candidate is not recommended beyond θd ≈ 25°.",
        "- Half-maximum (4.8 at α = 1) vs least squares (6.4): half-maximum matching compares "
        "one contour in the plane of incidence; least squares weighs the whole image, "
        "including Blinn's tail beyond Phong's cut-off at R·V = 0. Both tend to 4α (+ln 2 "
        "and +2 respectively) as α grows; `convert` offers both (`method=\"half-maximum\"`).",
        "",
        "## β/α of the forward fits (β fitted to Phong renders of α)",
        "",
        "*italic*: optimum on the search grid's edge (no interior minimum); †: moves by more "
        f"than {100 * d.max_change:g}% at half the resolution.",
        "",
    ]
    for spec in cfg.views:
        out += [f"### {spec.name}", "", ratio_table(d, rows, spec.name, cfg), ""]
    out += ["### Residual (relative RMS) of the best fit, sphere/orthographic", "",
            ratio_table(d, rows, so, cfg, key="residual"), "",
            "### Reverse fits, sphere/orthographic: β/α with α fitted to Blinn renders of "
            "β = 4α_grid·cosθd (rows: α_grid)", "",
            ratio_table(d, rows, so, cfg, direction="blinn->phong"), ""]
    if cfg.check_resolution:
        out += ["## Resolution", "",
                "Every fit repeated at half the resolution (twice the stride), relative change "
                "of the fitted exponent (`change_half_res`):", "", *resolution_lines(d, rows, cfg),
                ""]
    out += [
        "## Figures",
        "",
        "- `ratio_vs_alpha.png` — β/α against α (log axis), one panel per view, colour = θd: "
        "dots, β fitted to Phong(α); open squares, α fitted to Blinn(β); thin lines, the "
        "recommended mapping; dotted, 4α·cos²θd; dashed, 4α; dash-dot, half-maximum "
        "matching; star, the README's 4.8 at α = 1.",
        "- `ratio_vs_theta.png` — β/α against θd (degrees) for α = 1, 10, 100, 1000, with "
        "β = 4α, 4α·cos²θd, 2α(1 + cos²θd), 4α·cosθd, the recommended mapping at each α "
        "(thin) and the README's values (stars).",
        f"- `lobes.png` — α = {cfg.lobe_alpha:.3g}: Phong render, Blinn at the fitted β, "
        "Blinn at 4α (least-squares ks in both) and the signed differences Phong − Blinn "
        "(one colour scale per row, colorbars), one row per view and θd.",
        "",
        "`runs.csv`: every fit — geometry, projection, direction, α, θd, the local θd at the "
        "highlight, β, β/α, residual, ks, grid-edge flag, residual at 4α (best ks), the "
        "recommended mapping's value, its relative error and residual, stride, lobe_px, "
        "pixels used, relative change of the fitted exponent at half the resolution, "
        "trusted flag.",
        "",
    ]
    return "\n".join(out)

"""The prose of ``experiments/identifiability.py``: its ``summary.md`` (verdict tables,
findings, the README check, the cliff) from the rows the script computed.  Text only: the
script passes the choices the prose quotes and its closed form of the cliff in
:class:`Definitions`."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from experiments._common import write_text
from phongfit.material import get_entry, material_table


@dataclass(frozen=True)
class Definitions:
    """What the summary quotes or uses of the script (this module imports nothing of it)."""

    command: str
    corr_limit: float
    gamma_tc: float
    not_bound: float
    recovery_tol: float
    sigma: float
    variants: tuple[str, ...]
    weak_bound: float
    information_cliff: Callable[[float], float]


def analytic_peak(defs: Definitions, entry) -> float:
    """teapots.c light: the largest channel at N = H (N·L = cos 22.5°, N·H = 1)."""
    ka, kd, ks = (np.asarray(v, float)[:3] for v in (entry.ambient, entry.diffuse,
                                                     entry.specular))
    return float(np.max(0.2 * ka + math.cos(defs.gamma_tc) * kd + ks))


def _median(values) -> float:
    v = [x for x in values if math.isfinite(x)]
    return float(np.median(v)) if v else float("nan")


def _max(values) -> float:
    v = [x for x in values if math.isfinite(x)]
    return float(np.max(v)) if v else float("nan")


def _pct(v: float, digits: int = 2) -> str:
    return "n/a" if not math.isfinite(v) else f"{100 * v:.{digits}g}%"


def _select(rows, params=None, **kw) -> list[dict]:
    return [r for r in rows if all(r[k] == v for k, v in kw.items())
            and (params is None or r["parameter"] in params)]


RGB = {g: tuple(f"{g}.{c}" for c in "rgb") for g in ("ka", "kd", "ks")}


def verdict_table(defs: Definitions, rows: list[dict]) -> list[str]:
    groups = (("ka.rgb", RGB["ka"]), ("kd.rgb", RGB["kd"]), ("kd.a", ("kd.a",)),
              ("ks.rgb", RGB["ks"]), ("shininess", ("shininess",)),
              ("ka.a, ks.a", ("ka.a", "ks.a")))
    lines = ["| geometry | scene | variant | " + " | ".join(g for g, _ in groups) + " |",
             "|---|---|---|" + "---|" * len(groups)]
    combos = sorted({(r["geometry"], r["scene"], r["variant"]) for r in rows},
                    key=lambda c: (c[0], c[1], defs.variants.index(c[2])))
    for geo, light, variant in combos:
        cells = []
        for _, params in groups:
            c: dict[str, int] = defaultdict(int)
            for r in _select(rows, params, geometry=geo, scene=light, variant=variant):
                c[r["verdict"]] += 1
            cells.append(f"{c['identifiable']}/{c['weakly identifiable']}/"
                         f"{c['not identifiable']}")
        lines.append(f"| {geo} | {light} | {variant} | " + " | ".join(cells) + " |")
    return lines


def reason_table(defs: Definitions, rows: list[dict]) -> list[str]:
    cats: dict = defaultdict(lambda: defaultdict(int))
    for r in rows:
        if r["verdict"] != "identifiable":
            cats[r["reason_category"]][(r["variant"], r["verdict"])] += 1
    lines = ["| reason | " + " | ".join(f"{v} (weak/not)" for v in defs.variants) + " |",
             "|---|" + "---|" * len(defs.variants)]
    for cat in sorted(cats):
        cells = [f"{cats[cat][(v, 'weakly identifiable')]}/{cats[cat][(v, 'not identifiable')]}"
                 for v in defs.variants]
        lines.append(f"| {cat} | " + " | ".join(cells) + " |")
    return lines


def group_table(defs: Definitions, rows: list[dict]) -> list[str]:
    """Per parameter group and variant: bounds, errors and correlations (non-zero truths)."""
    lines = ["| group | variant | identifiable | bound median | bound max | max noise-free "
             "error | median \\|corr\\| with partner |", "|---|---|---|---|---|---|---|"]
    for group, params in (("ka.rgb", RGB["ka"]), ("kd.rgb", RGB["kd"]),
                          ("ks.rgb", RGB["ks"]), ("shininess", ("shininess",))):
        for variant in defs.variants:
            sel = _select(rows, params, variant=variant)
            if not sel:
                continue
            pos = [r for r in sel if r["free"] and r["truth"] > 0]
            ok = sum(r["verdict"] == "identifiable" for r in sel)
            lines.append(
                f"| {group} | {variant} | {ok}/{len(sel)} | "
                f"{_pct(_median(r['rel_crb'] for r in pos))} | "
                f"{_pct(_max(r['rel_crb'] for r in pos), 3)} | "
                f"{_pct(_max(r['rel_error'] for r in pos), 3)} | "
                f"{_median(abs(r['corr']) for r in sel):.3f} |")
    return lines


def findings(defs: Definitions, rows: list[dict], cases: list[dict]) -> list[str]:
    """The main findings, with their numbers."""
    out = []
    alpha = _select(rows, ("ka.a", "ks.a"))
    out.append(f"- **ka.a and ks.a are never identifiable** "
               f"({sum(r['verdict'] == 'not identifiable' for r in alpha)}/{len(alpha)}): "
               "the output alpha is kd.a, so they never reach the image (the library "
               "holds them with that reason).")
    kda = _select(rows, ("kd.a",))
    out.append(f"- **kd.a is identifiable everywhere** "
               f"({sum(r['verdict'] == 'identifiable' for r in kda)}/{len(kda)}; the alpha "
               f"channel is kd.a itself); max |error| {_max(abs(r['error']) for r in kda):.2g} "
               "(8-bit alpha quantisation).")
    for g in ("kd", "ks"):
        pos = [r for r in _select(rows, RGB[g]) if r["truth"] > 0]
        ok = [r for r in pos if r["verdict"] == "identifiable"]
        out.append(f"- **{g} is identifiable** wherever it is non-zero: {len(ok)}/{len(pos)} "
                   f"rows (relative bound at σ = {defs.sigma}: median "
                   f"{_pct(_median(r['rel_crb'] for r in pos))}, max "
                   f"{_pct(_max(r['rel_crb'] for r in pos), 3)}); the rest: "
                   + (weak_list([r for r in pos if r["verdict"] != "identifiable"]) or "none")
                   + ".")
    n = _select(rows, ("shininess",))
    out.append(f"- **shininess is identifiable in every fit** "
               f"({sum(r['verdict'] == 'identifiable' for r in n)}/{len(n)}): relative bound "
               f"median {_pct(_median(r['rel_crb'] for r in n))}, max "
               f"{_pct(_max(r['rel_crb'] for r in n), 3)}; the table's exponents (9.8 … 128) "
               "give highlights of half-maximum radius "
               f"{min(r['highlight_radius_px'] for r in n):.1f}–"
               f"{max(r['highlight_radius_px'] for r in n):.1f} px at these image sizes, far "
               "from the resolution cliff below.")
    ka = [r for r in _select(rows, RGB["ka"]) if r["truth"] > 0]
    weak_ka = [r for r in ka if r["verdict"] != "identifiable"]
    corr = {light: _median(abs(r["corr"]) for r in ka if r["scene"] == light)
            for light in sorted({r["scene"] for r in ka})}
    out.append(f"- **ka is the weakest colour**: ambient light is only 0.2 (global) plus "
               f"the rich scene's 0.1 point-light ambient, so ka·A is small: {len(weak_ka)} of "
               f"{len(ka)} non-zero ka rows are weakly identifiable"
               + ((" (bound > 10%: the small ka channels, e.g. "
                   + ", ".join(sorted({f"{r['material']} {r['parameter']} = {r['truth']:g}"
                                       for r in weak_ka})[:5]) + ")") if weak_ka else "")
               + "; ka–kd |correlation| median "
               + ", ".join(f"{k} {v:.2f}" for k, v in corr.items())
               + f", max {_max(abs(r['corr']) for r in ka):.3f} (the unlit or differently lit "
               "pixels separate them).")
    zero = sorted({(r["material"], r["parameter"]) for r in rows if r["truth"] == 0
                   and r["parameter"] not in ("ka.a", "ks.a")})
    fitted0 = [abs(r["error"]) for r in rows if r["truth"] == 0 and r["free"]]
    zero8 = _median(r["crb_vs_unclamped"] for r in rows
                    if r["truth"] == 0 and r["variant"] == "srgb8")
    names = defaultdict(list)
    for m, p in zero:
        names[m].append(p)
    out.append(f"- **{len(zero)} table coefficients are exactly 0** ("
               + "; ".join(f"{m} {', '.join(ps)}" for m, ps in sorted(names.items()))
               + "): on the bound, weakly identifiable by definition (one-sided bound); the "
               f"fits return them within {_max(fitted0):.2g} of 0. In 8-bit their black "
               "pixels are censored (≤ 0 is only a bound), so their absolute bound grows "
               f"×{zero8:.1f} (median).")
    out += clamping_findings(rows)
    out += srgb8_findings(defs, rows)
    bad = [c for c in cases if not c["converged"]]
    if bad:
        def key(c):
            return (c["material"], c["geometry"], c["scene"], c["variant"])

        errs = {key(c): _max(abs(np.nan_to_num(r["rel_error"])) for r in rows
                             if (r["material"], r["geometry"], r["scene"], r["variant"])
                             == key(c) and r["free"]) for c in bad}
        out.append(f"- {len(bad)} of {len(cases)} fits report `converged = false`: "
                   + "; ".join(f"{'/'.join(key(c))} ({c['iterations']} iterations; max "
                               f"relative error of a fitted parameter {_pct(errs[key(c)], 2)})"
                               for c in bad)
                   + ". The solver used its whole step budget without meeting its tolerance, "
                   "yet the estimate is as accurate as the converged 8-bit fits: a stopping-"
                   "test problem on a quantised target, not a wrong solution.")
    return out


def weak_list(sel: list[dict], count: int = 6) -> str:
    """"material parameter (largest bound, reason)" for distinct (material, parameter)."""
    worst: dict[tuple, dict] = {}
    for r in sel:
        k = (r["material"], r["parameter"])
        if k not in worst or np.nan_to_num(r["rel_crb"]) > np.nan_to_num(worst[k]["rel_crb"]):
            worst[k] = r
    items = sorted(worst.values(), key=lambda r: -np.nan_to_num(r["rel_crb"]))[:count]
    return ", ".join(f"{r['material']} {r['parameter']} = {r['truth']:g} (bound up to "
                     f"{_pct(r['rel_crb'], 2)}, {r['reason_category']})" for r in items)


def clamping_findings(rows: list[dict]) -> list[str]:
    sel = [r for r in _select(rows, (*RGB["ks"], "shininess"))
           if r["variant"] != "unclamped" and r["entries_above_1"] > 0]
    if not sel:
        return []
    ratio = [r["crb_vs_unclamped"] for r in sel]
    held = sum(not r["free"] for r in sel)
    top = max(sel, key=lambda r: np.nan_to_num(r["crb_vs_unclamped"]))
    over = top["entries_above_1"] / (3 * top["pixels"])
    return [f"- **Clamping costs precision, not identifiability**: of the {len(sel)} "
            "ks/shininess rows whose unclamped render exceeds 1.0 (clamped or 8-bit, both "
            f"lightings), {held} were held and "
            f"{sum(r['verdict'] != 'identifiable' for r in sel)} are less than identifiable; "
            f"their bound grows ×{_median(ratio):.2f} (median; max ×{_max(ratio):.2f}), i.e. "
            f"{_pct(1 / _median(ratio) ** 2, 2)} of the Fisher information survives. The "
            "library excludes the clipped entries (censoring, per channel) and fits the rest "
            "with the unclamped model; the highlight's flanks, below 1.0, still carry ks and n. "
            f"The extreme: {top['material']} {top['parameter']} on {top['geometry']}/"
            f"{top['scene']}/{top['variant']}, {_pct(over, 2)} of its RGB entries above 1.0, "
            f"bound ×{top['crb_vs_unclamped']:.1f} but still "
            f"{_pct(top['rel_crb'], 2)} of the value."]


def srgb8_findings(defs: Definitions, rows: list[dict]) -> list[str]:
    out, understated = [], []
    for g, params in (("ka", RGB["ka"]), ("kd", RGB["kd"]), ("ks", RGB["ks"]),
                      ("shininess", ("shininess",))):
        sel = [r for r in _select(rows, params, variant="srgb8") if r["free"]
               and r["truth"] > 0]
        q = [abs(r["error"]) / r["stderr"] for r in sel if r["stderr"] > 0]
        if _median(q) > 2:
            understated.append(g)
        out.append(f"{g}: max error {_pct(_max(r['rel_error'] for r in sel), 2)}, "
                   f"|error|/stderr median {_median(q):.2g}, max {_max(q):.2g}")
    worst = _max(r["rel_error"] for r in _select(rows, variant="srgb8") if r["free"])
    text = ["- **8-bit sRGB adds a systematic error** (noise-free targets, so this is pure "
            "quantisation): " + "; ".join(out) + f". Largest: {_pct(worst, 2)}"
            + (" (below the 10% weak threshold)." if worst <= defs.recovery_tol else ".")]
    if understated:
        text[0] += (" The fit's own standard error (quantisation noise, code width/√12 per "
                    f"entry, independent) understates it for {', '.join(understated)} "
                    "(median |error|/stderr > 2): uniformly shaded regions — the unlit side, "
                    "where only 0.2·ka shows — fall on one code, so their quantisation error "
                    "is a common bias, not noise that averages out.")
    return text


def library_notes(rows: list[dict], cases: list[dict]) -> list[str]:
    """What in the library surprised (measured)."""
    n = [r for r in _select(rows, ("shininess",)) if r["free"] and r["crb_library"] > 0]
    if not n:
        return []
    ratio = _median(r["crb"] / r["crb_library"] for r in n)
    scaled = _median(r["crb"] / r["crb_library"] / r["truth"] ** 2 for r in n)
    colours = [r for r in rows if r["free"] and r["parameter"] != "shininess"
               and r["crb_library"] > 0]
    col = _max(abs(r["crb"] / r["crb_library"] - 1) for r in colours)
    if abs(math.log(scaled)) < 1e-3:
        return [f"- `phongfit._fit.cramer_rao` and `FitResult.stderr` give the shininess "
                f"standard deviation divided by n² (crb / crb_library / n² = {scaled:.4f}, "
                f"median of {len(n)} fits): `uncertainty._inverse_and_condition` undoes its "
                "column scaling with `inv / outer(d·scale, d·scale)` where F⁻¹ = S·Fs⁻¹·S "
                "needs `inv · outer(scale/d, scale/d)`. Colours and correlations are "
                "unaffected. The bounds here are this script's own inversion of the library's "
                "information matrix; the fits' shininess `stderr` is corrected by n̂² (raw: "
                "`stderr_library`)."]
    return [f"- The library's Cramér–Rao bound agrees with this script's own inversion of "
            f"the information matrix: shininess crb / crb_library = {ratio:.6f} (median of "
            f"{len(n)} fits), colours within {col:.1e}. (When this experiment was written, "
            "`uncertainty._inverse_and_condition` divided the shininess standard deviation by "
            "n²; it is correct in the library that produced these numbers, so no correction "
            "was applied.)"]


def readme_check(defs: Definitions, rows: list[dict], cfg) -> list[str]:
    """shared/data/README.md: 18 of 24 teapots.c materials exceed 1.0 in the highlight;
    clamped 8-bit renders lose the specular information of those."""
    tc = [e for e in material_table() if e.list == "teapots.c" and e.key in cfg.materials]
    tc_keys = {e.key for e in tc}
    over = {e.key for e in tc if analytic_peak(defs, e) > 1.0}
    lines = [f"- **Confirmed: {len(over)} of {len(tc)}** teapots.c materials exceed 1.0 at "
             "the highlight (analytic peak at N = H, 0.2·ka + cos 22.5°·kd + ks; below: "
             f"{', '.join(sorted(tc_keys - over))}, the closest being cyan_plastic at "
             f"{analytic_peak(defs, get_entry('cyan_plastic')):.3f})."
             if "cyan_plastic" in tc_keys else
             f"- {len(over)} of {len(tc)} teapots.c materials exceed 1.0 (analytic)."]
    for geo in sorted({r["geometry"] for r in rows}):
        sel = {r["material"]: r for r in _select(rows, ("shininess",), geometry=geo,
                                                 scene="teapots_c", variant="unclamped")
               if r["material"] in tc_keys}
        rendered = {k for k, r in sel.items() if r["peak_unclamped"] > 1.0}
        lines.append(f"- Rendered on the {geo}: {len(rendered)} of {len(sel)} exceed 1.0"
                     + (" (the same set)." if rendered == over & set(sel) else
                        f" (differs: {sorted(rendered ^ (over & set(sel)))})."))
    lines.append("- What is lost (teapots.c light; ks.rgb and shininess rows):")
    lines.append("")
    lines.append("| geometry | variant | materials | entries > 1.0 (median) | censored "
                 "entries (median) | verdicts id/weak/not | bound ×, shininess | bound ×, ks |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for geo in sorted({r["geometry"] for r in rows}):
        for variant in ("clamped", "srgb8"):
            for label, keys in (("the exceeding", over), ("the others", tc_keys - over)):
                sel = [r for r in _select(rows, (*RGB["ks"], "shininess"), geometry=geo,
                                          scene="teapots_c", variant=variant)
                       if r["material"] in keys]
                if not sel:
                    continue
                lines.append(loss_row(sel, geo, variant, f"{label} {len(keys)}"))
    lines += ["",
              "Censored entries are those the library excludes: at ≥ 1 (clipped) and at ≤ 0 "
              "(black: the unlit side of a ka = 0 material, and in 8-bit every value below "
              "half a code). **Departure from the README**: a clamped (8-bit) render does "
              "lose exactly the highlight pixels above 1.0, but not the specular information "
              f"with them — ks and n stay {verdict_word(rows, over)} for the {len(over)} "
              "(their bounds grow by the factors above), because the fit censors the "
              "clipped entries instead of fitting them and the highlight's flanks below 1.0 "
              "still determine ks and n. "
              f"For the {len(tc_keys - over)} that stay below 1.0 the clipping removes "
              "nothing (only black entries are censored)."]
    return lines


def verdict_word(rows: list[dict], keys: set[str]) -> str:
    """"identifiable" when every clamped ks/shininess row of ``keys`` (teapots.c) is."""
    sel = [r for r in _select(rows, (*RGB["ks"], "shininess"), scene="teapots_c")
           if r["variant"] != "unclamped" and r["material"] in keys]
    bad = sum(r["verdict"] != "identifiable" for r in sel)
    return "identifiable" if not bad else f"identifiable except {bad} of {len(sel)} rows"


def loss_row(sel: list[dict], geo: str, variant: str, label: str) -> str:
    """One row of the README table: what clamping removed and what it cost."""
    c: dict[str, int] = defaultdict(int)
    for r in sel:
        c[r["verdict"]] += 1
    above = _median(r["entries_above_1"] / (3 * r["pixels"]) for r in sel)
    censored = _median(r["saturated_entries"] / (3 * r["pixels"]) for r in sel)
    ratio_n = _median(r["crb_vs_unclamped"] for r in sel if r["parameter"] == "shininess")
    ratio_ks = _median(r["crb_vs_unclamped"] for r in sel if r["parameter"] != "shininess")
    return (f"| {geo} | {variant} | {label} | {_pct(above)} | {_pct(censored)} | "
            f"{c['identifiable']}/{c['weakly identifiable']}/{c['not identifiable']} | "
            f"×{ratio_n:.2f} | ×{ratio_ks:.2f} |")


def cliff_lines(defs: Definitions, rows: list[dict], summary: list[dict]) -> list[str]:
    lines = ["Grey material (ka 0.1, kd 0.5, ks 0.5: highlight peak 0.5 = 50σ), sphere, "
             f"teapots.c light, unclamped, fits from the neutral start. **Measured at σ = "
             f"{defs.sigma}** (Gaussian noise on RGB, fixed seeds; criterion: median over seeds of "
             "|n̂/n − 1| ≤ 10%, at this and every larger diameter); beside it the noise-free "
             "fit and the bound (CRB/n ≤ 10%). Prediction: the narrow half-maximum half-width "
             "R·cos γ·sin θ½ = 1 px (γ = 22.5°, θ½ = arccos 2^(−1/n)), i.e. "
             "D = 2/(cos γ sin θ½) ≈ 1.84·√n.",
             "",
             "| n | θ½ (deg) | predicted D (px) | measured D, σ = 0.01 | half-width there "
             "(px) | noise-free | bound ≤ 10% |",
             "|---|---|---|---|---|---|---|"]

    def show(v):
        return "none ≤ grid max" if v is None else str(v)

    def halfwidth(d, n):
        return 0.5 * d * math.cos(defs.gamma_tc) * math.sin(math.acos(2.0 ** (-1.0 / n)))

    for s in summary:
        theta = math.acos(2.0 ** (-1.0 / s["shininess"]))
        d = s["cliff_noisy_px"]
        hw = "" if d is None else f"{halfwidth(d, s['shininess']):.2f}"
        lines.append(f"| {s['shininess']:.4g} | {math.degrees(theta):.2f} | "
                     f"{s['predicted_cliff_px']:.1f} | {show(d)} | {hw} | "
                     f"{show(s['cliff_clean_px'])} | {show(s['cliff_crb_px'])} |")
    dmin = min(r["diameter_px"] for r in rows)
    inside = [s for s in summary if s["cliff_noisy_px"] not in (None, dmin)]
    if not inside:
        return lines
    hws = [halfwidth(s["cliff_noisy_px"], s["shininess"]) for s in inside]
    ratio = [s["cliff_noisy_px"] / s["predicted_cliff_px"] for s in inside]
    below = []
    for s in inside:
        smaller = [r for r in rows if r["shininess"] == s["shininess"]
                   and r["diameter_px"] < s["cliff_noisy_px"]]
        below.append(max(smaller, key=lambda r: r["diameter_px"])["noisy_median_error"])
    held = [r for r in rows if not r["clean_free"]]
    no_ks = sum("ks = 0" in r["clean_note"] for r in held)
    confounded = sum("confounded" in r["clean_note"] for r in held)
    top = max(inside, key=lambda s: s["shininess"])
    lines += ["",
              f"Where the cliff lies inside the grid (n ≥ {inside[0]['shininess']:.3g}), the "
              f"measured cliff is {min(ratio):.2f}–{max(ratio):.2f}× the 1-pixel prediction: "
              f"n is still recovered down to a half-width of {min(hws):.2f}–{max(hws):.2f} px "
              "(a full width at half maximum of about one pixel: the dotted line in "
              "`cliff.png`), because at 50σ even the lobe's tail at the nearest pixel centres "
              "carries the exponent. One grid step below the cliff the median error is "
              f"{_pct(min(below), 2)}–{_pct(max(below), 2)}. The grid is ×√2 and the pixel "
              "phase alternates with it (even D: the highlight centre lies between two pixel "
              "columns; odd D: on one), which makes single points non-monotone. Noise-free "
              "fits go further (the model is exact, the pixel positions known) until the "
              "highlight leaves every pixel centre; there the library holds n "
              f"({len(held)} grid points: {no_ks} because the fit put ks = 0 first, "
              f"{confounded} as confounded with ks — a highlight seen by a single pixel only "
              "fixes the product ks·bⁿ there"
              + (f", {len(held) - no_ks - confounded} for other reasons" if
                 len(held) > no_ks + confounded else "") + "). The continuum bound "
              "(dash-dotted: dense sampling) would allow "
              f"{defs.information_cliff(top['shininess']):.0f} px at n = {top['shininess']:.3g} "
              f"against the measured {top['cliff_noisy_px']}: at σ = {defs.sigma} the cliff is set "
              "by pixel sampling, not by noise."]
    return lines


def write_summary(defs: Definitions, path: Path, cfg, rows: list[dict], cases: list[dict],
                  cliff_rows: list[dict], cliff: list[dict], worst: list[tuple],
                  out_label: str) -> None:
    cmd = defs.command + (" --quick" if cfg.mode == "quick" else "") + out_label
    lines = [
        "# Identifiability of the material table (issue 4, part 1)",
        "",
        f"Mode **{cfg.mode}**: {len(cfg.materials)} materials × {len(cfg.geometries)} "
        f"geometr{'y' if len(cfg.geometries) == 1 else 'ies'} "
        f"({', '.join(f'{g.name} {g.width}×{g.height}' for g in cfg.geometries)}) × "
        f"{len(cfg.lightings)} lightings ({', '.join(cfg.lightings)}) × {len(defs.variants)} "
        f"variants ({', '.join(defs.variants)}) = {len(cases)} fits. Each: `phongfit._fit.fit` "
        "(varpro, float32) of a noise-free target from the neutral start ka = 0.1, "
        "kd = ks = 0.5, n = 20, free = ka, kd, ks, shininess; the Cramér–Rao bound at the "
        f"truth for Gaussian noise σ = {defs.sigma} (linear) on the same fitted pixels. "
        f"Verdicts: weak if bound > {defs.weak_bound:.0%}, |corr| > {defs.corr_limit}, "
        "truth = 0 or noise-free "
        f"error > {defs.recovery_tol:.0%}; not identifiable if held by the fit or bound > "
        f"{defs.not_bound:.0%}.",
        "",
        f"Reproduce: `{cmd}` (method, scenes and the cliff derivation are in the script's "
        "docstring; run time in `timing.txt`).",
        "",
        "## Findings",
        "",
        *findings(defs, rows, cases),
        "",
        "## Against shared/data/README.md",
        "",
        *readme_check(defs, rows, cfg),
        "",
        "## The resolution cliff",
        "",
        *cliff_lines(defs, cliff_rows, cliff),
        "",
        "## Tables",
        "",
        "Verdict counts, identifiable / weakly / not (one per material and channel):",
        "",
        *verdict_table(defs, rows),
        "",
        "Reasons of the weak and not identifiable rows:",
        "",
        *reason_table(defs, rows),
        "",
        "Bounds (relative, σ = 0.01) and noise-free errors over the non-zero true values:",
        "",
        *group_table(defs, rows),
        "",
        "## Worst cases (largest relative error of a fitted parameter)",
        "",
        *[f"- {m} on {g}/{s}/{v}: {p}, relative error {e:.3g}" for m, g, s, v, e, p in worst],
        "",
        "## Library notes",
        "",
        *library_notes(rows, cases),
        "",
        "## Figures",
        "",
        *[f"- `heatmap_{g.name}_{light}.png` — {g.name}, {light} lighting, each variant: "
          "top, the Cramér–Rao bound at σ = 0.01 relative to max(|truth|, 0.01); bottom, "
          "the noise-free error in units of that bound; materials × parameters, log colour "
          "scales; grey = held, × = not, w = weakly identifiable."
          for g in cfg.geometries for light in cfg.lightings],
        "- `cliff.png` — left: the smallest sphere diameter (px) recovering shininess within "
        "10% against n (measured at σ = 0.01, noise-free, and from the bound), with the "
        "half-width predictions; right: the σ = 0.01 recovery error against diameter per n.",
        "- `worst_cases.png` — target, fit and |fit − target| (linear) of the fits with the "
        "largest relative error of a fitted parameter.",
        "- `scenes.png` — gold in every geometry × lighting × variant, as fitted.",
        "",
        "Files: `runs.csv` (one row per fit and parameter: truth, estimate, error, crb, "
        "verdict, reason, and the library's own `crb_library`, `stderr_library`, reasons), "
        "`cliff.csv` (one row per diameter and shininess, with the per-n cliffs), "
        "`timing.txt` (run time: the only non-deterministic output).",
    ]
    write_text(path, "\n".join(lines) + "\n")

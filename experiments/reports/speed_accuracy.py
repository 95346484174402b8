"""The prose of ``experiments/speed_accuracy.py``: its ``presets.md`` (the presets'
checks, the Pareto fronts, the per-knob tables) from the rows the script measured.  Text
only: the script passes its row analyses and the choices the prose quotes in
:class:`Definitions`."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from experiments._common import write_text
from phongfit._fit.presets import get_preset


@dataclass(frozen=True)
class Definitions:
    """What the summary quotes or uses of the script (this module imports nothing of it)."""

    command: str
    problems: tuple[str, ...]
    sigma: float
    targets: Mapping[str, tuple[float, float, float]]
    time_margin: float
    ms: Callable[[float], str]
    ok: Callable[[dict], bool]
    true: Callable[[object], bool]
    cpu_time: Callable[[dict], float]
    pareto_rows: Callable[..., tuple[list[dict], list[int]]]
    recommend: Callable[..., dict]
    total_time: Callable[[dict], float]


def _e(v) -> str:
    v = float(v) if v not in ("", None) else float("nan")
    return "–" if math.isnan(v) else f"{v:.1e}"


def _r(v) -> str:
    v = float(v) if v not in ("", None) else float("nan")
    return "–" if math.isnan(v) else f"{v:.2f}"


def _rr(r: dict, key: str) -> str:
    """Pooled ratio (largest per-parameter ratio)."""
    return f"{_r(r[key])} ({_r(r[key + '_max'])})"


def knob_tables(defs: Definitions, rows: list[dict]) -> list[str]:
    """Per knob, the base and the knob's rows of both problems."""
    lines = []
    knobs = []
    for r in rows:
        for t in str(r.get("knobs", "")).split("+"):
            if t and t not in knobs and t not in ("base", "cross"):
                knobs.append(t)
    head = ("| problem | setting | pixels | compile | time | error (noise-free) | "
            "error σ | RMSE/CRB | RMSE/CRB(base) | n: RMSE/CRB(base) |")
    for knob in knobs:
        lines += [f"**{knob}**", "", head, "|---|---|---|---|---|---|---|---|---|---|"]
        for p in defs.problems:
            sel = [r for r in rows if r["problem"] == p and not r.get("preset") and
                   ({"base", knob} & set(str(r.get("knobs", "")).split("+")))]
            if not any(knob in str(r.get("knobs", "")) for r in sel):
                continue
            for r in sel:
                lines.append(_table_row(defs, r))
        lines.append("")
    return lines


def _table_row(defs: Definitions, r: dict) -> str:
    if not defs.ok(r):
        return f"| {r['problem']} | {r['label']} | – | – | – | {r['status']} | | | | |"
    flag = "" if defs.true(r["complete"]) else " (lost a parameter)"
    return (f"| {r['problem']} | {r['label']}{flag} | {r['pixels']} | "
            f"{float(r['compile_s']):.1f} s | {defs.ms(defs.total_time(r))} | {_e(r['error'])} | "
            f"{_e(r['error_noisy'])} | {_rr(r, 'rmse_crb')} | {_rr(r, 'rmse_crb_base')} | "
            f"{_r(r.get('n_rmse_crb_base'))} |")


def preset_lines(defs: Definitions, checks: list[dict], rows: list[dict], cfg) -> list[str]:
    lines = ["## Recommended by the data", "",
             f"The fastest setting a preset can express (base resolution {cfg.base_size}², "
             "exact model) within each target, by CPU time (fit + mask; the steadier figure "
             f"under load), the simplest among those within {defs.time_margin:g}× of the fastest "
             "(fewest changes from `fit()`'s defaults), from `results.csv`. The presets are "
             "tuned on the sphere; the teapot's own pick is shown for comparison.", "",
             "| problem | preset | target: error ≤; RMSE/CRB(base) ≤ pooled, shininess | "
             "recommended setting | CPU | wall | compile | error | error σ | RMSE/CRB(base) | "
             "n: RMSE/CRB(base) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for problem in defs.problems:
        rec = defs.recommend(rows, problem, base_size=cfg.base_size) if rows else {}
        for name, (err, pooled, shininess) in defs.targets.items():
            r = rec.get(name)
            target = f"{err:g}; {pooled:g}, {shininess:g}"
            if r is None:
                lines.append(f"| {problem} | {name} | {target} | none measured "
                             "| | | | | | | |")
                continue
            lines.append(f"| {problem} | {name} | {target} | {r['label']} | "
                         f"{defs.ms(defs.cpu_time(r))} | {defs.ms(defs.total_time(r))} | "
                         f"{float(r['compile_s']):.1f} s | {_e(r['error'])} | "
                         f"{_e(r['error_noisy'])} | {_rr(r, 'rmse_crb_base')} | "
                         f"{_r(r.get('n_rmse_crb_base'))} |")
    lines += ["", "## The library's presets (`phongfit._fit.presets.PRESETS`), checked", "",
              "Each measured through `apply_preset` (time = the fit after compilation plus "
              "the mask, median; *interleaved* = the wall time of `apply_preset` + `fit`, the "
              "three presets timed in turn so that they share the load: compare these), "
              "noise-free and at σ = 0.01; the promise is the noise-free error bound.", "",
              "| preset | settings | problem | pixels | compile | time | time, interleaved | "
              "error | promised | kept | error σ | RMSE/CRB | RMSE/CRB(base) | "
              "n: RMSE/CRB(base) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in checks:
        p = get_preset(c["preset"])
        desc = (f"{p.dtype}, {p.solver}, tol {p.tol if p.tol is not None else 'default'}, "
                f"{p.pixel_fraction:g} {p.sampling}")
        if not defs.ok(c):
            lines.append(f"| {c['preset']} | {desc} | {c['problem']} {c.get('size', '')} | "
                         f"{c['status']} | | | | | | | | | | |")
            continue
        kept = float(c["error"]) <= p.promised_error and defs.true(c["complete"])
        lines.append(f"| {c['preset']} | {desc} | {c['problem']} {c['size']}² | {c['pixels']} | "
                     f"{float(c['compile_s']):.1f} s | {defs.ms(defs.total_time(c))} | "
                     + (defs.ms(c['time_interleaved_s']) if c.get('time_interleaved_s') else '–')
                     + " | "
                     f"{_e(c['error'])} | "
                     f"{p.promised_error:g} | {'yes' if kept else '**no**'} | "
                     f"{_e(c['error_noisy'])} | {_rr(c, 'rmse_crb')} | "
                     f"{_rr(c, 'rmse_crb_base')} | {_r(c.get('n_rmse_crb_base'))} |")
    return lines


def pareto_lines(defs: Definitions, rows: list[dict]) -> list[str]:
    lines = []
    for p in defs.problems:
        for key, what in (("error", "noise-free"), ("error_noisy", f"σ = {defs.sigma}")):
            sel, front = defs.pareto_rows(rows, p, key)
            if not sel:
                continue
            pts = ", ".join(f"{sel[i]['label']} ({defs.ms(defs.cpu_time(sel[i]))} CPU, "
                            f"{_e(sel[i][key])})" for i in front)
            lines.append(f"- {p}, {what}: {pts}")
    return lines


def write_markdown(defs: Definitions, path: Path, cfg, rows: list[dict], checks: list[dict],
                   runtime: str, out_label: str) -> None:
    cmd = defs.command + (" --quick" if cfg.mode == "quick" else "") + out_label
    lines = [
        "# Speed against accuracy of fitting, and the presets (issue 5, part 1)", "",
        f"Mode **{cfg.mode}**: `{cmd}`. Run time: {runtime}. Method, knobs and metrics: the "
        "script's docstring. Base: "
        f"{cfg.base_size}², every covered pixel, float32, varpro, default tolerance, exact "
        f"model, Blinn-Phong; noise σ = {defs.sigma}; {cfg.repeats} timed repeats, {cfg.seeds} "
        "noise draws per setting. Sphere = W1 (gold; presets tuned here), teapot = the "
        "default scene's lights (jade; presets checked here). Times: the whole `fit()` "
        "after compilation plus the sampling mask, medians on a shared 2-core CPU "
        "(±30 %); compile = the first call in a fresh process.", "",
        *preset_lines(defs, checks, rows, cfg), "",
        "## Pareto fronts (time, error)", "", *pareto_lines(defs, rows), "",
        "Figures: `pareto_sphere.png`, `pareto_teapot.png`.", "",
        "## Per knob (one factor at a time, with the base)", "",
        "Columns: time = fit after compilation + mask; error = noise-free max relative "
        "error; error σ = its median over the noise draws; RMSE/CRB = the RMS over the "
        "ten parameters and the draws of error / Cramér–Rao bound of the pixels used, in "
        "brackets the largest per-parameter RMSE / bound (≈ 1.3 for an efficient "
        "estimator and 10 draws); RMSE/CRB(base) = the same against the full base image's "
        "bound.", "",
        *knob_tables(defs, rows),
    ]
    write_text(path, "\n".join(lines) + "\n")

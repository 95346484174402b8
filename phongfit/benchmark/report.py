"""What a benchmark run writes: the markdown table and goals (``table.md``), the JSON of
the result (``results.json``) and the log–log plot of the scaling sweeps
(``scaling.png``), each written atomically."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .rows import row_median


def format_time(v: float | None) -> str:
    if v is None:
        return "–"
    if v < 1e-3:
        return f"{1e3 * v:.3f} ms"
    if v < 1.0:
        return f"{1e3 * v:.3g} ms"
    return f"{v:.3g} s"


def _fmt_compile(c: dict[str, float] | None) -> str:
    if not c:
        return "–"
    parts = [f"{c[k]:.2g}" if c.get(k) is not None else "–" for k in ("forward", "value_and_grad",
                                                         "jacobian", "fit")]
    return "/".join(parts) + " s"


def _fmt_mem(m: dict[str, Any] | None) -> str:
    if not m or m.get("peak_rss_delta_mib") is None:
        return "–"
    return f"{m['peak_rss_delta_mib']:.0f} MiB"


def _fmt_err(v: float | None) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.1e}"


TABLE_HEADER = ("workload", "implementation", "dtype", "pixels", "visibility",
                "compile fwd/grad/jac/fit", "forward", "fwd + grad", "Jacobian", "whole fit",
                "evaluations", "max rel. error", "peak RSS Δ")


def format_table(rows: list[dict[str, Any]]) -> str:
    """One markdown table of every row (medians)."""
    lines = ["| " + " | ".join(TABLE_HEADER) + " |",
             "|" + "|".join("---" for _ in TABLE_HEADER) + "|"]
    for r in rows:
        cells = [r["workload"], r["implementation"], r["dtype"],
                 "–" if r.get("pixels") is None else f"{r['pixels']:,}",
                 format_time(row_median(r, "visibility_s")), _fmt_compile(r.get("compile_s")),
                 format_time(row_median(r, "forward_s")),
                 format_time(row_median(r, "value_and_grad_s")),
                 format_time(row_median(r, "jacobian_s")), format_time(row_median(r, "fit_s")),
                 "–" if r.get("evaluations") is None else str(r["evaluations"]),
                 _fmt_err(r.get("max_rel_error")), _fmt_mem(r.get("memory"))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_goals(gs: list[dict[str, Any]]) -> str:
    lines = ["| goal | measured | ratio | target | met | basis |", "|---|---|---|---|---|---|"]
    for g in gs:
        met = "–" if g["met"] is None else ("met" if g["met"] else "**not met**")
        ratio = "–" if g["ratio"] is None else f"{g['ratio']:.1f}×"
        lines.append(f"| {g['goal']} | {g['value']} | {ratio} | {g['target']} | {met} | "
                     f"{g['basis']} |")
    return "\n".join(lines)


def format_report(result: dict[str, Any]) -> str:
    """table.md: the table, the goals, the scaling exponents, notes and the machine."""
    m = result["machine"]
    cfg = result["config"]
    head = (f"# phongfit benchmark ({'quick' if cfg['quick'] else 'full'})\n\n"
            f"{m['cpu_model']}, {m['usable_cpus']} usable of {m['cpu_count']} CPUs, "
            f"JAX {m['versions']['jax']} ({m['jax_backend']}), {m['platform']}; "
            f"load average {result['load_average_start']} at start, "
            f"{result['load_average_end']} at end. Medians; repeats {cfg['repeats']} "
            f"(fits {cfg['fit_repeats']}, baselines {cfg['baseline_repeats']}). "
            f"Compile = first call (s). Peak RSS Δ: {result['memory_method']}.\n")
    loads = [x["load"][0] for x in result.get("load_average_samples", []) if x.get("load")]
    cpus = m.get("usable_cpus") or m.get("cpu_count") or 1
    if loads and max(loads) > cpus:
        head += (f"\n**The machine was loaded** (1-minute load up to {max(loads):.1f} on {cpus} "
                 "CPUs, from other work): every time is inflated, long calls more than short "
                 "ones, and PyTorch's OpenMP threads suffer most from oversubscription.\n")
    parts = [head, format_table(result["rows"]), "", "## Goals (issue 5)", "",
             format_goals(result["goals"])]
    sc = result.get("scaling")
    if sc:
        parts += ["", "## Scaling (forward, medians)", ""]
        for curve in sc.values():
            pts = ", ".join(f"{p['x']:,}: {format_time(p['forward_s'])}" for p in curve["points"])
            parts.append(f"* {curve['x_label']}: exponent {curve['exponent']:.2f} "
                         f"(largest 3: {curve['tail_exponent']:.2f}; of the minima "
                         f"{curve['min_exponent']:.2f}, largest 3 "
                         f"{curve['min_tail_exponent']:.2f}) — {pts}")
        parts.append("\n![scaling](scaling.png)")
    notes = []
    for row in result["rows"]:
        if row.get("note"):
            notes.append(f"* {row['workload']} {row['implementation']}: {row['note']}")
    for w, ex in result["extras"].items():
        agree = ex.get("numpy_agreement_f64")
        if agree:
            notes.append(f"* {w}: NumPy reference vs phongfit, float64 RGBA on the same "
                         f"G-buffer: max |Δ| {agree['max_abs_diff']:.1e} "
                         f"(relative {agree['max_rel_diff']:.1e})")
        for key in ("torch", "batched_errors", "scene_source"):
            if key in ex:
                notes.append(f"* {w} {key}: {ex[key]}")
    if notes:
        parts += ["", "## Notes", ""] + notes
    return "\n".join(parts) + "\n"


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The JSON-able part of a :func:`~phongfit.benchmark.suite.run_suite` result (keys
    starting with ``_`` dropped, non-finite floats as None)."""
    return _jsonable({k: v for k, v in result.items() if not k.startswith("_")})


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def write_results(result: dict[str, Any], out: Path, png: bytes | None) -> list[Path]:
    """results.json, table.md and scaling.png (each written atomically) in ``out``."""
    from ..io import atomic_write_bytes, atomic_write_text

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{out}: cannot create the output folder: {e.strerror}") from e
    result = public(result)
    written = [out / "results.json", out / "table.md"]
    atomic_write_text(written[0], json.dumps(result, indent=2) + "\n")
    atomic_write_text(written[1], format_report(result))
    if png is not None:
        atomic_write_bytes(out / "scaling.png", png)  # (InputError when it cannot)
        written.append(out / "scaling.png")
    return written


def plot_scaling(scaling: dict[str, Any]) -> bytes:
    """Log–log plots of the three sweeps (PNG bytes), the fitted exponents in the legends."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    for ax, (key, title) in zip(axes, (("pixels", "pixels"), ("lights", "lights"),
                                        ("batch", "batch size")), strict=True):
        curve = scaling[key]
        x = np.array([p["x"] for p in curve["points"]], float)
        t = np.array([p["forward_s"] for p in curve["points"]], float)
        k, kt = curve["exponent"], curve["tail_exponent"]
        tmin = np.array([p["min_s"] for p in curve["points"]], float)
        ax.loglog(x, 1e3 * t, "o-", label=f"median: k = {k:.2f} (largest 3: {kt:.2f})")
        ax.loglog(x, 1e3 * tmin, "s-", alpha=0.6, markersize=4,
                  label=f"minimum: k = {curve['min_exponent']:.2f} "
                        f"(largest 3: {curve['min_tail_exponent']:.2f})")
        if len(x) >= 2 and np.isfinite(k):
            c = np.exp(np.mean(np.log(t) - k * np.log(x)))
            ax.loglog(x, 1e3 * c * x ** k, "--", color="grey", label=f"fit c·x^{k:.2f}")
            ax.loglog(x, 1e3 * t[-1] * x / x[-1], ":", color="black", alpha=0.5,
                      label="linear (k = 1)")
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.yaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(curve["x_label"])
        ax.set_ylabel("forward time (ms)")
        ax.set_title(f"time against {title}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


__all__ = ["TABLE_HEADER", "format_time", "format_table", "format_goals", "format_report",
           "public", "write_results", "plot_scaling"]

"""Issue 5's goals, each with the ratio measured in the run (or against a quoted
figure) and met / not met.  Nothing here asserts a time: a goal not met is reported."""

from __future__ import annotations

from typing import Any

import numpy as np

from .report import format_time
from .rows import QUOTED, find_row, row_median

#: Tail exponent up to which a curve counts as linear (sub-linear is fine).
LINEAR_EXPONENT_LIMIT = 1.15


def goals(rows: list[dict[str, Any]], scaling: dict[str, Any] | None,
          extras: dict[str, Any]) -> list[dict[str, Any]]:
    """Issue 5's goals with the ratio measured in this run (or against a quoted figure)."""
    out = []

    def add(goal: str, ratio: float | None, target: str, met: bool | None, basis: str,
            value: str = "") -> None:
        out.append({"goal": goal, "ratio": ratio, "target": target, "met": met,
                    "basis": basis, "value": value})

    ours = find_row(rows, "W1", "phongfit")
    fit_s = row_median(ours, "fit_s")
    if ours is not None:
        torch_row = find_row(rows, "W1", "PyTorch")
        tt = row_median(torch_row, "fit_s")
        if tt is not None and fit_s:
            r = tt / fit_s
            basis = "measured, same run" if torch_row["measured"] else "vs quoted 0.31 s"
            also = f"; vs quoted 0.31 s: {QUOTED['torch']['fit_s'] / fit_s:.1f}×" \
                if torch_row["measured"] else ""
            add("W1 whole fit ≥ 10× faster than PyTorch L-BFGS", r, "≥ 10×", r >= 10, basis,
                f"{format_time(fit_s)} vs {format_time(tt)}{also}")
        lm = (find_row(rows, "W1", "NumPy reference + SciPy")
              or find_row(rows, "W1", "NumPy + SciPy"))
        lt = row_median(lm, "fit_s")
        if lt is not None and fit_s:
            r = lt / fit_s
            pre = row_median(find_row(rows, "W1", "NumPy + SciPy LM, light"), "fit_s")
            extra = f"; vs precomputed-terms LM {pre / fit_s:.1f}×" if pre else ""
            if lm["measured"]:
                extra += f"; vs quoted 0.61 s: {QUOTED['scipy']['fit_s'] / fit_s:.1f}×"
            basis = "measured, same run" if lm["measured"] else "vs quoted 0.61 s"
            add("W1 whole fit ≥ 20× faster than SciPy LM", r, "≥ 20×", r >= 20, basis,
                f"{format_time(fit_s)} vs {format_time(lt)}{extra}")
        fwd = row_median(ours, "forward_s")
        if fwd:
            r = QUOTED["drjit"]["forward_s"] / fwd
            add("W1 forward no slower than Dr.Jit LLVM", r, "≥ 1× (0.38 ms)", r >= 1,
                "vs quoted 0.38 ms (Dr.Jit not run here)", format_time(fwd))
        np_row = find_row(rows, "W1", "NumPy")
        npf = row_median(np_row, "forward_s")
        if npf and fwd:
            add("W1 forward vs NumPy f64 (information)", npf / fwd, "–", None,
                "measured, same run", f"{format_time(fwd)} vs {format_time(npf)}")
    w2 = find_row(rows, "W2", "phongfit")
    if w2 is not None:
        v = row_median(w2, "visibility_s")
        add("W2 visibility (G-buffer) under 1 s", 1.0 / v if v else None, "< 1 s",
            v is not None and v < 1.0, "measured (median, uncached)",
            f"{format_time(v)} (cold {format_time(w2['visibility_s']['cold'])})")
    if scaling is not None:
        for key, goal in (("lights", "W2 shading cost linear in lights"),
                          ("pixels", "forward cost linear in pixels")):
            k = scaling[key]["tail_exponent"]
            c = scaling[key]
            add(goal, None, f"exponent ≤ {LINEAR_EXPONENT_LIMIT}", bool(
                np.isfinite(k) and k <= LINEAR_EXPONENT_LIMIT),
                "exponent of the medians, largest 3 points",
                f"k = {k:.2f} (all points {c['exponent']:.2f}; of the minima: largest 3 "
                f"{c['min_tail_exponent']:.2f}, all {c['min_exponent']:.2f})")
    else:
        add("W2 shading cost linear in lights", None, f"exponent ≤ {LINEAR_EXPONENT_LIMIT}",
            None, "not measured (--no-scaling)")
    w3 = extras.get("W3")
    if w3 is not None:
        r = w3.get("throughput_ratio")
        seq = row_median(find_row(rows, "W3", "phongfit sequential"), "fit_s")
        bat = row_median(find_row(rows, "W3", "phongfit batched"), "fit_s")
        value = f"{w3['materials']} fits: {format_time(seq)} sequential" + (
            f" vs {format_time(bat)} batched" if bat is not None else "")
        add("W3 batched throughput ≥ 5× sequential", r, "≥ 5×",
            None if r is None else r >= 5,
            "measured, same run" if r is not None else w3.get("batched", "not available"),
            value)
    return out


__all__ = ["LINEAR_EXPONENT_LIMIT", "goals"]

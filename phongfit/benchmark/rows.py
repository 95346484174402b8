"""The benchmark's result records: one row (a dict) per workload × implementation, the
rows of figures quoted rather than measured, and look-ups into a list of rows.

A row's ``*_s`` fields are timing stats (``{"median", "min", ...}``) or None; a quoted
row carries plain medians and ``measured=False``.
"""

from __future__ import annotations

from typing import Any

#: Figures quoted from ``shared/benchmarks/README.md`` (not measured here).
QUOTED = {
    "drjit": {"implementation": "Dr.Jit 1.5 LLVM + SciPy L-BFGS-B", "dtype": "float32",
              "forward_s": 0.38e-3, "value_and_grad_s": 3.0e-3, "fit_s": 0.42,
              "max_rel_error": 9e-7},
    "torch": {"implementation": "PyTorch 2.13 CPU + torch.optim.LBFGS", "dtype": "float32",
              "forward_s": 6.9e-3, "value_and_grad_s": 7.8e-3, "fit_s": 0.31,
              "max_rel_error": 2.7e-7},
    "scipy": {"implementation": "NumPy + SciPy least_squares LM (analytic Jacobian)",
              "dtype": "float64", "forward_s": 22.6e-3, "jacobian_s": 53e-3, "fit_s": 0.61,
              "max_rel_error": 1e-16},
}
QUOTED_SOURCE = "shared/benchmarks/README.md (quoted, not measured in this run)"


def new_row(workload: str, implementation: str, dtype: str, **fields: Any) -> dict[str, Any]:
    """A measured row: every column present (None where not measured), ``fields`` over it."""
    row = {"workload": workload, "implementation": implementation, "dtype": dtype,
           "measured": True, "pixels": None, "visibility_s": None, "compile_s": None,
           "forward_s": None, "value_and_grad_s": None, "jacobian_s": None, "fit_s": None,
           "evaluations": None, "max_rel_error": None, "memory": None, "note": ""}
    row.update(fields)
    return row


def quoted_row(workload: str, key: str) -> dict[str, Any]:
    """The row of :data:`QUOTED` ``[key]``, labelled quoted, ``measured=False``."""
    q = dict(QUOTED[key])
    impl = q.pop("implementation")
    med = {k: ({"median": v} if k.endswith("_s") else v) for k, v in q.items() if k != "dtype"}
    return new_row(workload, f"{impl} (quoted)", q["dtype"], measured=False, source=QUOTED_SOURCE,
                **med)


def row_median(row: dict[str, Any] | None, key: str) -> float | None:
    """The median of ``row[key]`` (a stats dict or a plain figure), None when absent."""
    if row is None or row.get(key) is None:
        return None
    v = row[key]
    return v["median"] if isinstance(v, dict) else v


def find_row(rows: list[dict[str, Any]], workload: str, prefix: str) -> dict[str, Any] | None:
    """The first row of ``workload`` whose implementation starts with ``prefix``."""
    for r in rows:
        if r["workload"] == workload and r["implementation"].startswith(prefix):
            return r
    return None


__all__ = ["QUOTED", "QUOTED_SOURCE", "new_row", "quoted_row", "row_median", "find_row"]

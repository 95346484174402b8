"""Smoke test of experiments/phong_vs_blinn.py: ``--quick`` into a temporary folder."""

import csv
import re

import pytest

from experiments.phong_vs_blinn import main

FIGURES = ("ratio_vs_alpha.png", "ratio_vs_theta.png", "lobes.png")


@pytest.mark.slow  # (suite time: a heavy run; `pytest -m slow` runs it)
def test_quick_run_writes_results(tmp_path):
    assert main(["--quick", "--out", str(tmp_path)]) == 0
    for name in (*FIGURES, "runs.csv", "summary.md"):
        assert (tmp_path / name).stat().st_size > 0, name
    for name in FIGURES:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    with open(tmp_path / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows
    assert {"geometry", "projection", "direction", "alpha", "theta_d_deg", "beta", "ratio",
            "residual"} <= set(rows[0])
    assert {r["direction"] for r in rows} == {"phong->blinn", "blinn->phong"}
    assert {r["geometry"] for r in rows} == {"sphere", "teapot"}
    assert {r["projection"] for r in rows} == {"orthographic", "perspective"}
    big = [r for r in rows if r["geometry"] == "sphere" and r["projection"] == "orthographic"
           and r["direction"] == "phong->blinn" and float(r["theta_d_deg"]) == 0.0
           and float(r["alpha"]) >= 100]
    assert big and all(abs(float(r["ratio"]) - 4.0) < 0.05 for r in big)

    summary = (tmp_path / "summary.md").read_text()
    assert "β = 4α·cosθd + 2cos²θd" in summary
    assert "python experiments/phong_vs_blinn.py --quick" in summary
    assert len(re.findall(r"\d+\.\d{3}", summary)) > 20  # the tables carry numbers

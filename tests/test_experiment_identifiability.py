"""Smoke test of experiments/identifiability.py: ``--quick`` into a temporary folder.

Run as a subprocess: the script sets ``XLA_FLAGS`` (cheap compilation) before the JAX
backend starts, which an in-process run after other JAX tests could not do.
"""

import csv
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "experiments" / "identifiability.py"
FIGURES = ("heatmap_sphere_teapots_c.png", "heatmap_sphere_rich.png", "cliff.png",
           "worst_cases.png", "scenes.png")
RUN_COLUMNS = {"material", "geometry", "scene", "variant", "parameter", "truth", "estimate",
               "error", "crb", "verdict", "reason"}
CLIFF_COLUMNS = {"shininess", "diameter_px", "predicted_cliff_px", "noisy_median_error",
                 "clean_error", "crb_rel", "cliff_noisy_px"}


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow  # (suite time: a heavy run; `pytest -m slow` runs it)
def test_quick_run_writes_results(tmp_path):
    done = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", str(tmp_path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    for name in (*FIGURES, "runs.csv", "cliff.csv", "summary.md"):
        assert (tmp_path / name).stat().st_size > 0, name
    for name in FIGURES:
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name

    rows = _rows(tmp_path / "runs.csv")
    assert rows and RUN_COLUMNS <= set(rows[0])
    assert {r["variant"] for r in rows} == {"unclamped", "clamped", "srgb8"}
    assert {r["scene"] for r in rows} == {"teapots_c", "rich"}
    verdicts = {r["verdict"] for r in rows}
    assert verdicts <= {"identifiable", "weakly identifiable", "not identifiable"}

    # the alphas of ka and ks never reach the image; kd is identifiable and recovered
    for r in rows:
        if r["parameter"] in ("ka.a", "ks.a"):
            assert r["verdict"] == "not identifiable" and r["reason"], r
    gold_kd = [r for r in rows if r["material"] == "gold" and r["parameter"].startswith("kd.")
               and r["parameter"] != "kd.a"]
    assert gold_kd and all(r["verdict"] == "identifiable" for r in gold_kd)
    exact = [r for r in gold_kd if r["variant"] == "unclamped"]
    assert all(abs(float(r["error"])) < 1e-4 for r in exact)
    # a coefficient at 0 (cyan plastic's kd.r) is not called fully identifiable
    zero = [r for r in rows if r["material"] == "cyan_plastic" and r["parameter"] == "kd.r"]
    assert zero and all(r["verdict"] != "identifiable" for r in zero)
    # the bound is finite and positive wherever a parameter was fitted
    assert all(float(r["crb"]) > 0 for r in rows if r["free"] == "true")

    cliff = _rows(tmp_path / "cliff.csv")
    assert cliff and CLIFF_COLUMNS <= set(cliff[0])
    low = [r for r in cliff if float(r["shininess"]) == 10.0]
    assert low and all(float(r["noisy_median_error"]) < 0.1 for r in low)

    summary = (tmp_path / "summary.md").read_text()
    assert "python experiments/identifiability.py --quick" in summary
    assert "resolution cliff" in summary.lower()

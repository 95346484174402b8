"""Recover every material of ``data_synthetic/`` (43 rows × sphere/teapot × both models).

    python experiments/table_recovery.py [--dtype float64|float32] [--solver varpro]

Each noise-free linear EXR is fitted from the neutral start (not the truth) with the
scene it recorded; prints the largest relative error of the identifiable parameters
(absolute where the truth is 0) and lists the parameters flagged unidentifiable.  It
writes no files (nothing in ``experiments/results/`` comes from it).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

if __name__ == "__main__":  # as a script: the checkout's `experiments` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments._common import ROOT, bootstrap  # noqa: E402

bootstrap(x64=False)  # (fit() scopes float64 itself when --dtype float64 asks for it)

from phongfit._fit import NEUTRAL_START, View, fit  # noqa: E402
from phongfit._fit import params as P  # noqa: E402
from phongfit.io import read_image  # noqa: E402
from phongfit.material import get_material  # noqa: E402
from phongfit.scene import scene_from_dict  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dtype", default="float64", choices=["float32", "float64"])
    parser.add_argument("--solver", default="varpro")
    args = parser.parse_args(argv)
    items = json.loads((ROOT / "data_synthetic" / "manifest.json").read_text())["items"]
    worst_rel, worst_abs, held, unconverged = 0.0, 0.0, Counter(), []
    for item in (i for i in items if i["encoding"] == "linear"):
        scene = scene_from_dict(item["scene"])
        view = View.from_image(read_image(ROOT / "data_synthetic" / item["image"]), scene)
        r = fit(view, solver=args.solver, dtype=args.dtype, start=NEUTRAL_START)
        truth = P.to_vector(get_material(item["material"]))
        free = [i for i, n in enumerate(P.NAMES) if n not in r.reasons]
        t, x = truth[free], np.asarray(r.x)[free]
        nz = t != 0
        worst_rel = max(worst_rel, float(np.max(np.abs(x[nz] - t[nz]) / t[nz], initial=0)))
        worst_abs = max(worst_abs, float(np.max(np.abs(x[~nz] - t[~nz]), initial=0)))
        held.update(r.reasons.keys())
        if not r.converged:
            unconverged.append(item["image"])
        print(f"{item['image']:60s} max rel {np.max(np.abs(x[nz] - t[nz]) / t[nz]):.2e}",
              flush=True)
    print(f"\n{len([i for i in items if i['encoding'] == 'linear'])} fits, {args.dtype}, "
          f"{args.solver}: largest relative error {worst_rel:.2e} (non-zero truths), "
          f"largest absolute error {worst_abs:.2e} (zero truths), not converged: "
          f"{len(unconverged)} {unconverged[:5]}")
    print("held (not identifiable), times:", dict(held))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The whole-process competitor of ``phongfit fit W1.exr``: a plain NumPy + SciPy script
doing the same fit, as a user would write it (no JAX is imported).

``python -m phongfit.benchmark.scipy_script TARGET.exr -o fit.json``: read the target
image and the scene recorded in it, compute the sphere's G-buffer
(:func:`~.numpy_reference.reference_gbuffer`), fit W1's ten parameters with SciPy's
``least_squares(method="lm")`` from W1's published start on the precomputed light terms
with the analytic Jacobian (:mod:`.baseline`, the stronger of its two SciPy variants),
and write the material and its largest relative error against the recorded material as
JSON.  ``phongfit bench --processes`` times it beside ``phongfit fit``.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m phongfit.benchmark.scipy_script")
    p.add_argument("target")
    p.add_argument("-o", "--output", default="fit-scipy.json")
    args = p.parse_args(argv)

    from scipy.optimize import least_squares

    from ..io import read_image, read_metadata
    from ..metrics import relative_error
    from .baseline import jacobian, light_terms, model_rgb
    from .numpy_reference import material_values, reference_gbuffer
    from .workloads import W1_START_VECTOR

    image = read_image(args.target).pixels
    scene = read_metadata(args.target)["scene"]
    gb = reference_gbuffer(scene)
    target = np.asarray(image, float)[gb["mask"]][:, :3]
    terms = light_terms(gb["P"], gb["N"], gb["V"], scene)
    out = least_squares(lambda th: (model_rgb(terms, th) - target).ravel(),
                        np.asarray(W1_START_VECTOR, float), jac=lambda th: jacobian(terms, th),
                        method="lm", ftol=1e-12, xtol=1e-12, gtol=1e-12)
    m = material_values(scene)
    truth = np.concatenate([m["ambient"][:3], m["diffuse"][:3], m["specular"][:3],
                            [m["shininess"]]])
    x = out.x
    result = {"material": {"ambient": list(x[0:3]), "diffuse": list(x[3:6]),
                           "specular": list(x[6:9]), "shininess": float(x[9])},
              "converged": bool(out.success), "evaluations": int(out.nfev + (out.njev or 0)),
              "max_rel_error": float(relative_error(x, truth).max())}
    with open(args.output, "w") as fh:
        json.dump(result, fh, indent=2)
    return 0 if out.success else 3


if __name__ == "__main__":
    sys.exit(main())

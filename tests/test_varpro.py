"""Variable projection's assembly of the NNLS problems (``varpro._augmented``) and the
placement of the solved coefficients, checked against a direct NumPy construction of the
weighted columns on a random design, with held colours (emission everywhere, ks in one
channel) moved to the right-hand side."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from phongfit._fit import params as P
from phongfit._fit import varpro as V
from phongfit._fit.objective import Design

N_VALUES = np.array([0.0, 3.0, 40.0])


def _design(rng, pixels=50, nodes=2) -> Design:
    y = rng.uniform(0.0, 1.0, (4, pixels))
    w = rng.uniform(0.5, 2.0, (4, pixels))
    logb = np.log(rng.uniform(0.05, 1.0, (nodes, pixels)))
    logb[0, :5] = -np.inf  # zero bases: 0^n
    return Design(y=jnp.asarray(y), w=jnp.asarray(w),
                  ambient=jnp.asarray(rng.uniform(0.0, 1.0, (3, pixels))),
                  diffuse=jnp.asarray(rng.uniform(0.0, 1.0, (3, pixels))),
                  spec_weight=jnp.asarray(rng.uniform(0.0, 1.0, (nodes, pixels))),
                  spec_logb=jnp.asarray(logb),
                  spec_colour=jnp.asarray(rng.uniform(0.2, 1.0, (nodes, 3))),
                  num_pixels=pixels)


def _specular(d: Design, n: float) -> np.ndarray:
    """S(n) (3, P) = Σ_k L_k w_k b_k^n, with 0^n = 1 at n = 0 (independent of Design)."""
    logb = np.asarray(d.spec_logb)
    power = np.where(np.isfinite(logb), np.exp(n * np.where(np.isfinite(logb), logb, 0.0)),
                     1.0 if n == 0 else 0.0)
    return np.einsum("kc,kp->cp", np.asarray(d.spec_colour), np.asarray(d.spec_weight) * power)


def _setup():
    rng = np.random.default_rng(7)
    d = _design(rng)
    free = np.zeros(P.NUM_PARAMS, bool)
    free[[*P.KA, *P.KD, P.KS[0], P.KS[1], P.SHININESS]] = True  # ke and ks.b held
    x0 = rng.uniform(0.1, 0.5, P.NUM_PARAMS)
    return d, free, x0


def test_augmented_matrix_is_the_gram_matrix_of_target_and_columns():
    """H[..., c, b] = Gram of [W y'', W A, W D, W S(n_b)] with y'' = y − ke − ks_held S."""
    d, free, x0 = _setup()
    with jax.enable_x64(True):
        columns = V.Columns.of(free)
        x_lin = jnp.asarray(x0)[jnp.asarray(P.LINEAR_INDEX)]
        views, gram = V._prepare((d,), x_lin, columns)
        sws = [v.w[:, None] * v.design.specular(jnp.asarray(N_VALUES)) for v in views]
        ks_fixed = jnp.where(columns.free[:, 3], 0.0, x_lin[:, 3])
        H = np.asarray(V._augmented(gram, V._pixel_sums(views, sws), ks_fixed, columns))
    assert columns.solved == (1, 2, 3) and H.shape == (4, 4, 3, len(N_VALUES))
    y, w = np.asarray(d.y)[:3], np.asarray(d.w)[:3]
    ke, ks = x0[list(P.KE)], np.where(free[list(P.KS)], 0.0, x0[list(P.KS)])
    for b, n in enumerate(N_VALUES):
        S = _specular(d, n)
        for c in range(3):
            rhs = y[c] - ke[c] - ks[c] * S[c]
            X = w[c] * np.stack([rhs, np.asarray(d.ambient)[c], np.asarray(d.diffuse)[c], S[c]])
            np.testing.assert_allclose(H[:, :, c, b], X @ X.T, rtol=1e-12)


def test_full_places_solved_and_held_coefficients():
    """(3, B, 4) from the NNLS columns (ka, kd, ks): solved where free, x0's where held."""
    d, free, x0 = _setup()
    columns = V.Columns.of(free)
    x_lin = x0[P.LINEAR_INDEX]
    solved = np.arange(1.0, 1.0 + 3 * 3 * 2).reshape(3, 3, 2)  # (m, 3, B)
    with jax.enable_x64(True):
        full = np.asarray(V._full(columns, jnp.asarray(x_lin), jnp.asarray(solved)))
        x = np.asarray(V.assemble_vectors(jnp.asarray(x0), jnp.asarray(full),
                                          jnp.asarray([5.0, 6.0]), jnp.asarray(0.25), free))
    for c in range(3):
        for j in range(4):
            want = (solved[columns.solved.index(j), c] if columns.free[c, j]
                    else np.full(2, x_lin[c, j]))
            np.testing.assert_array_equal(full[c, :, j], want)
    # and the 16-vectors: every entry where the parameter layout puts it
    for c in range(3):
        for j in range(4):
            np.testing.assert_array_equal(x[:, P.LINEAR_INDEX[c, j]], full[c, :, j])
    np.testing.assert_array_equal(x[:, P.SHININESS], [5.0, 6.0])
    for i in (P.KA_ALPHA, P.KD_ALPHA, P.KS_ALPHA):  # held here: x0's
        np.testing.assert_array_equal(x[:, i], x0[i])
    free[P.KD_ALPHA] = True  # a free kd.a is the weighted alpha mean
    with jax.enable_x64(True):
        x = np.asarray(V.assemble_vectors(jnp.asarray(x0), jnp.asarray(full),
                                          jnp.asarray([5.0, 6.0]), jnp.asarray(0.25), free))
    np.testing.assert_array_equal(x[:, P.KD_ALPHA], 0.25)

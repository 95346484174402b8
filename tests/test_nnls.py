"""The few-column NNLS of variable projection against SciPy's active-set NNLS
(Lawson–Hanson), an independent implementation, on random small problems."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import nnls as scipy_nnls

from phongfit._fit.nnls import nnls


def _problems(rng, n, m, rows=40):
    """N random least-squares problems (rows × m), some with a negative unconstrained
    solution (so bounds are active), some with a column of zeros."""
    M = rng.normal(size=(n, rows, m))
    M[n // 3, :, m - 1] = 0.0  # a column of zeros: never in the solution
    truth = rng.normal(size=(n, m))
    y = np.einsum("nrj,nj->nr", M, truth) + 0.1 * rng.normal(size=(n, rows))
    return M, y


@pytest.mark.parametrize("m", [1, 3, 4])
def test_nnls_matches_scipy(m):
    rng = np.random.default_rng(m)
    M, y = _problems(rng, 24, m)
    free = np.ones((24, m), bool)
    free[5, 0] = False  # a column held at 0 in one problem
    yM = np.concatenate([y[:, :, None], M], axis=2)
    H = np.einsum("nri,nrj->ijn", yM, yM)  # the Gram matrix of [y, M]
    with jax.enable_x64(True):
        out = jax.jit(nnls)(jnp.asarray(H), jnp.asarray(free.T))
        beta, active, cost, inverse = (np.asarray(a) for a in out)
    for i in range(24):
        cols = np.flatnonzero(free[i] & np.any(M[i] != 0, axis=0))
        ref = np.zeros(m)
        if cols.size:  # (SciPy aborts on an empty or all-zero matrix; the answer is 0)
            ref[cols], _ = scipy_nnls(M[i][:, cols], y[i])
        np.testing.assert_allclose(beta[:, i], ref, atol=1e-10)
        # the cost is the residual of that solution; exact zeros are the inactive bounds
        np.testing.assert_allclose(cost[i], np.sum((y[i] - M[i] @ ref) ** 2), rtol=1e-9)
        assert np.all(beta[~active[:, i], i] == 0.0)
        # the inverse is (M_SᵀM_S)⁻¹ on the chosen face
        S = np.flatnonzero(active[:, i])
        np.testing.assert_allclose(inverse[np.ix_(S, S, [i])][..., 0],
                                   np.linalg.inv(M[i][:, S].T @ M[i][:, S]), rtol=1e-8)


def test_no_column_costs_the_whole_target():
    """With every column held there is nothing to solve: β = 0 and the cost is ‖Wy‖²."""
    yy = np.array([2.0, 0.5])
    out = nnls(jnp.asarray(yy).reshape(1, 1, 2), jnp.zeros((0, 2), bool))
    np.testing.assert_array_equal(np.asarray(out.cost), yy)
    assert out.beta.shape == (0, 2) and out.inverse.shape == (0, 0, 2)

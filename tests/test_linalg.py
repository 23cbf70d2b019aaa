"""The compiled linear-algebra helpers against numpy."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.linalg import (
    axpy_rows,
    lu_factor,
    lu_solve,
    matmul_into,
    sym_update,
)


@pytest.mark.parametrize("n", [1, 6, 13, 30])
def test_lu_solve_equals_numpy_solve(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        a = rng.normal(size=(n, n))
        b = rng.normal(size=(n, 4))
        lu, piv, x = a.copy(), np.empty(n, dtype=np.int64), b.copy()
        assert lu_factor(lu, piv)
        lu_solve(lu, piv, x)
        np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-8, atol=1e-10)
    singular = np.ones((n, n))
    singular[0, 0] = 0.0 if n == 1 else 1.0
    assert not lu_factor(singular, np.empty(n, dtype=np.int64))


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12), m=st.integers(1, 8))
def test_products_and_updates_equal_numpy(seed, n, m):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(n, m)), rng.normal(size=(m, n))
    out = np.empty((n, n))
    matmul_into(a, b, out)
    np.testing.assert_allclose(out, a @ b, rtol=1e-12, atol=1e-12)
    matmul_into(a, b.T.copy().T, out)  # a transposed view, as the EKF passes J.T
    np.testing.assert_allclose(out, a @ b, rtol=1e-12, atol=1e-12)
    v, s = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    expected = v + 0.5 * s @ b
    axpy_rows(v, s, b, 0.5)
    np.testing.assert_allclose(v, expected, rtol=1e-12, atol=1e-12)
    P, X, V = rng.normal(size=(n, n)), rng.normal(size=(m, n)), rng.normal(size=(m, n))
    C = X.T @ V
    expected = 0.5 * (P + P.T) - (C + C.T)
    sym_update(P, X, V)
    np.testing.assert_allclose(P, expected, rtol=1e-12, atol=1e-12)

"""Small dense linear algebra for the compiled filter kernels (odometry EKF, localization).

Every function works in place on caller-owned float64 arrays and is compiled with
``imavctl.jit.njit``, so a filter step calls them without leaving machine code. The sizes are
those of the filters (6x6 pose blocks, a stacked update of a few dozen rows), where a loop beats
a LAPACK call's overhead.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from imavctl.jit import njit

Array = NDArray[np.float64]
IndexArray = NDArray[np.int64]


@njit
def matmul_into(a: Array, b: Array, out: Array) -> None:
    """out = a @ b (``b`` may be a transposed view: ``a @ c.T`` reads both along rows)."""
    n, k_dim = a.shape
    m = b.shape[1]
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for k in range(k_dim):
                acc += a[i, k] * b[k, j]
            out[i, j] = acc


@njit
def lu_factor(a: Array, piv: IndexArray) -> bool:
    """In-place LU with partial pivoting (LAPACK getrf's choice of pivot); False if singular."""
    n = a.shape[0]
    for k in range(n):
        p = k
        best = abs(a[k, k])
        for i in range(k + 1, n):
            v = abs(a[i, k])
            if v > best:
                best, p = v, i
        piv[k] = p
        if a[p, k] == 0.0:
            return False
        if p != k:
            for j in range(n):
                a[k, j], a[p, j] = a[p, j], a[k, j]
        inv = 1.0 / a[k, k]
        for i in range(k + 1, n):
            f = a[i, k] * inv
            a[i, k] = f
            if f != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= f * a[k, j]
    return True


@njit
def lu_solve(lu: Array, piv: IndexArray, b: Array) -> None:
    """Solve (P L U) x = b in place for the columns of b (shape (n, m): m right-hand sides)."""
    n, m = b.shape
    for k in range(n):
        p = piv[k]
        if p != k:
            for j in range(m):
                b[k, j], b[p, j] = b[p, j], b[k, j]
    for i in range(n):
        for k in range(i):
            f = lu[i, k]
            if f != 0.0:
                for j in range(m):
                    b[i, j] -= f * b[k, j]
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            f = lu[i, k]
            if f != 0.0:
                for j in range(m):
                    b[i, j] -= f * b[k, j]
        inv = 1.0 / lu[i, i]
        for j in range(m):
            b[i, j] *= inv


@njit
def axpy_rows(out: Array, a: Array, b: Array, scale: float) -> None:
    """out += scale * a @ b, row by row (axpy inner loops: numba vectorises these)."""
    m, n = b.shape
    for p in range(out.shape[0]):
        row = out[p]
        for q in range(m):
            w = scale * a[p, q]
            if w != 0.0:
                bq = b[q]
                for j in range(n):
                    row[j] += w * bq[j]


@njit
def sym_update(P: Array, X: Array, V: Array) -> None:
    """P <- sym(P) - (C + C') with C = X' V (X, V: (m, n)), as sym(P - 2 C), in one sweep over P:
    row i gets its m axpys (X, V stay in cache), then is averaged with the rows above it (one
    pass over a large P is what costs)."""
    m, n = X.shape
    for i in range(n):
        pi = P[i]
        for p in range(m):
            w = 2.0 * X[p, i]
            if w != 0.0:
                vp = V[p]
                for j in range(n):
                    pi[j] -= w * vp[j]
        for j in range(i):
            v = 0.5 * (pi[j] + P[j, i])
            pi[j] = v
            P[j, i] = v

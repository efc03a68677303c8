"""Small dense linear algebra in numba, shared by the front end's and the back end's kernels.

Plain loops in a fixed order, no BLAS: the result does not depend on the thread count
(the BA's deterministic mode relies on that) and small systems skip LAPACK's call overhead.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def cholesky_solve(S, rhs):  # pragma: no cover - compiled
    """``S^-1 rhs`` of a symmetric (n, n) ``S`` by a plain Cholesky factorisation: ``(x, ok)``, ok False
    (and x zero) when a pivot is not positive, i.e. S is not positive definite."""
    n = S.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = S[i, j]
            for q in range(j):
                acc -= L[i, q] * L[j, q]
            if i == j:
                if acc <= 0.0:
                    return rhs * 0.0, False
                L[i, i] = np.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    y = np.empty(n)
    for i in range(n):
        acc = rhs[i]
        for q in range(i):
            acc -= L[i, q] * y[q]
        y[i] = acc / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for q in range(i + 1, n):
            acc -= L[q, i] * x[q]
        x[i] = acc / L[i, i]
    return x, True

"""Small dense linear algebra compiled with Numba, for the hot loop (no allocation, no LAPACK
call overhead on 2×2 … 7×7 systems)."""

import numpy as np

from smcarm._jit import kernel


@kernel
def lu_solve(A, b, out):
    """Solve ``A x = b`` into ``out`` by Gaussian elimination with partial pivoting.

    ``A`` and ``b`` are overwritten (``A`` holds the upper factor afterwards, so the product of
    its diagonal is ``±det A``). Returns False if ``A`` is singular or not finite.
    """
    n = b.shape[0]
    for col in range(n):
        piv = col
        best = abs(A[col, col])
        for r in range(col + 1, n):
            if abs(A[r, col]) > best:
                best = abs(A[r, col])
                piv = r
        if best == 0.0 or not np.isfinite(best):
            return False
        if piv != col:
            for c in range(n):
                A[col, c], A[piv, c] = A[piv, c], A[col, c]
            b[col], b[piv] = b[piv], b[col]
        for r in range(col + 1, n):
            f = A[r, col] / A[col, col]
            if f != 0.0:
                for c in range(col, n):
                    A[r, c] -= f * A[col, c]
                b[r] -= f * b[col]
    for r in range(n - 1, -1, -1):
        acc = b[r]
        for c in range(r + 1, n):
            acc -= A[r, c] * out[c]
        out[r] = acc / A[r, r]
    return True

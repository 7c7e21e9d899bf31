"""Small dense linear algebra compiled with Numba, for the hot loop (no allocation, no LAPACK
call overhead on 2×2 … 7×7 systems)."""

import numpy as np

from smcarm._jit import inline_kernel, kernel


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


@inline_kernel
def solve2(A, b, out):
    """:func:`lu_solve` for a 2 × 2 system, unrolled (the same operations in the same order, so
    the same bits), inlined where it is called; ``A`` and ``b`` are left as they were. Returns
    False if ``A`` is singular or not finite."""
    a00, a01, a10, a11 = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
    b0, b1 = b[0], b[1]
    best = abs(a00)
    if abs(a10) > best:
        best = abs(a10)
        a00, a01, a10, a11 = a10, a11, a00, a01
        b0, b1 = b1, b0
    if best == 0.0 or not np.isfinite(best):
        return False
    f = a10 / a00
    if f != 0.0:
        a11 -= f * a01
        b1 -= f * b0
    best = abs(a11)
    if best == 0.0 or not np.isfinite(best):
        return False
    x1 = b1 / a11
    out[1] = x1
    out[0] = (b0 - a01 * x1) / a00
    return True

"""The Numba configurations smcarm compiles with.

``kernel``: model and control-law kernels. Not cached on their own: they are compiled into the
closed loops of :mod:`smcarm.engine.cache`, which are cached on disk as a whole (and keyed by
the source of the code they contain, so an edited kernel is never served stale).
``error_model="numpy"`` lets a division by zero give ``inf``/``nan`` (caught by the simulator's
divergence check) instead of a Python exception, which removes a branch from every division in
the hot loop.

``inline_kernel``: small helpers, additionally inlined into their callers at the Numba level.

``cached_kernel``: stand-alone functions called from Python (batched solves), cached on disk;
their entries are verified and, damaged, rebuilt with one notice
(:func:`smcarm._numba.cached_jit`).
"""

from numba import njit

from smcarm._numba import cached_jit

kernel = njit(error_model="numpy")
inline_kernel = njit(error_model="numpy", inline="always")
cached_kernel = cached_jit(error_model="numpy")

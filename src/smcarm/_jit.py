"""The one Numba configuration smcarm compiles with.

``cache=True`` keeps compiled code on disk between processes. ``error_model="numpy"`` lets a
division by zero give ``inf``/``nan`` (caught by the simulator's divergence check) instead of a
Python exception, which removes a branch from every division in the hot loop. ``inline_kernel``
additionally inlines small helpers into their callers at the Numba level.
"""

from numba import njit

kernel = njit(cache=True, error_model="numpy")
inline_kernel = njit(cache=True, error_model="numpy", inline="always")

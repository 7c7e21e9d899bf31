"""The pieces of one closed-loop stage that do not call a law or a model kernel, for the
Python-path loop (:mod:`smcarm._pyloop`).

They are the same statements, in the same order, as the corresponding parts of the compiled
:func:`smcarm.simulator._loop`, which spells them out in place on purpose: calling them from
``_loop`` (inlined by Numba) made the 2R paper loop 50 % slower (CTC 10.3 → 15.3 ms, BIFTSMC
28.6 → 35.0 ms per 15-s run, measured with the benchmark's method), the cost of reference
counting the many array arguments. ``tests/test_pyloop.py`` checks that the two loops agree to
1e-12, so a change in one that is not made in the other fails there.
"""

import numpy as np

from ._jit import inline_kernel
from .linalg import lu_solve
from .plant import friction_kernel


@inline_kernel
def stage_state(x, K, A, h, j, n, qs, dqs, zs):
    """Stage state ``x + h Σ_l A[j, l] K[l]``, split into ``q``, ``q̇``, ``z``."""
    for m in range(x.shape[0]):
        acc = x[m]
        for l in range(j):
            acc += h * A[j, l] * K[l, m]
        if m < n:
            qs[m] = acc
        elif m < 2 * n:
            dqs[m - n] = acc
        else:
            zs[m - 2 * n] = acc


@inline_kernel
def tracking_errors(k, j, qs, dqs, ref, e, de, ddr):
    """``e = q − q_ref``, ``ė = q̇ − q̇_ref`` and ``q̈_ref`` of stage ``j`` of step ``k``."""
    for i in range(qs.shape[0]):
        e[i] = qs[i] - ref[k, j, 0, i]
        de[i] = dqs[i] - ref[k, j, 1, i]
        ddr[i] = ref[k, j, 2, i]


@inline_kernel
def scaled_nominal(nom_scale, Mt, ht, Mh, hh):
    """``M̂ = s M``, ``ĥ = s h`` for a nominal model that is an exactly scaled copy."""
    n = ht.shape[0]
    for i in range(n):
        hh[i] = nom_scale * ht[i]
        for l in range(n):
            Mh[i, l] = nom_scale * Mt[i, l]


@inline_kernel
def clip_torque(tau, tau_cap):
    """``τ`` clipped to ``±tau_cap`` in place (comparisons, so that a NaN torque stays NaN)."""
    for i in range(tau.shape[0]):
        if tau[i] > tau_cap[i]:
            tau[i] = tau_cap[i]
        elif tau[i] < -tau_cap[i]:
            tau[i] = -tau_cap[i]


@inline_kernel
def plant_acceleration(k, j, dqs, tau, Mt, ht, fric, dist, fr, rhs, qdd):
    """Eq. (1): solve ``M q̈ = τ − C q̇ − G − F(q̇) − τ_d`` (``Mt`` is overwritten)."""
    friction_kernel(dqs, fric, fr)
    for i in range(dqs.shape[0]):
        rhs[i] = tau[i] - ht[i] - fr[i] - dist[k, j, i]
    return lu_solve(Mt, rhs, qdd)


@inline_kernel
def store_derivative(K, j, dqs, qdd, dz, continuous):
    """Row ``j`` of the stage derivatives: ``[q̇, q̈, ż]`` (``ż = 0`` in sampled mode, where the
    law's states advance once per control period)."""
    n = dqs.shape[0]
    for i in range(n):
        K[j, i] = dqs[i]
        K[j, n + i] = qdd[i]
    for m in range(dz.shape[0]):
        K[j, 2 * n + m] = dz[m] if continuous else 0.0


@inline_kernel
def record(k, qs, dqs, zs, tau, qdd, fr, dist, T_q, T_dq, T_z, T_tau, T_qdd, T_fric, T_dist):
    """Store the sample at ``t_k`` (stage 0 of step ``k``), with the friction and disturbance
    that entered the plant's equation there."""
    for i in range(qs.shape[0]):
        T_q[k, i] = qs[i]
        T_dq[k, i] = dqs[i]
        T_tau[k, i] = tau[i]
        T_qdd[k, i] = qdd[i]
        T_fric[k, i] = fr[i]
        T_dist[k, i] = dist[k, 0, i]
    for m in range(zs.shape[0]):
        T_z[k, m] = zs[m]


@inline_kernel
def advance(x, K, b, h, n, sample, hold, dz, qmax, dqmax):
    """Runge–Kutta update of ``x`` in place (plus the law states' control-period Euler step at
    a sample); True if the new state is not finite or out of bounds."""
    bad = False
    for m in range(x.shape[0]):
        acc = 0.0
        for j in range(b.shape[0]):
            acc += b[j] * K[j, m]
        x[m] += h * acc
        if sample and m >= 2 * n:
            x[m] += hold * h * dz[m - 2 * n]
        if not np.isfinite(x[m]):
            bad = True
        elif m < n and abs(x[m]) > qmax:
            bad = True
        elif n <= m < 2 * n and abs(x[m]) > dqmax:
            bad = True
    return bad

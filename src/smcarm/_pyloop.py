"""The closed loop for models whose kernels are not Numba functions (e.g. Pinocchio's).

:func:`loop` is :func:`smcarm.simulator._loop` (same arguments, same stage ordering, same
continuous and sampled semantics, same records and status) with its time stepping kept in
Python so that the two model kernels can be any Python callables. Everything between two
model evaluations (the stage state, the errors, the law's torque, friction, the plant's
``M q̈ = rhs`` solve, the law's ``ż``, the Runge–Kutta update and the divergence check) runs in
small compiled helpers, in the same floating-point order as ``_loop``. A stage therefore costs two
(or four, for a nominal model that is not a scaled copy) model calls plus two compiled calls,
instead of the thousands of interpreted operations a literal Python run of ``_loop`` takes.

For a compiled model wrapped as non-compiled (its Numba kernels called from Python), the result
equals the compiled loop's bit for bit; tests/test_pyloop.py checks that to 1e-12.

The part of a stage that calls the law's kernels (``_finish``) is specialised per law the way
``_loop`` is (:mod:`smcarm._loopcache`): the kernels are bound as globals of a generated module
that Numba caches on disk, so only the first process that uses a law pays for its compile.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._jit import cached_kernel
from ._loopcache import specialise
from ._stage import (
    advance,
    clip_torque,
    plant_acceleration,
    record,
    scaled_nominal,
    stage_state,
    store_derivative,
    tracking_errors,
)
from .deployment import actuate, estimate, freeze_winding, measure


def _finish(k, j, t, qs, dqs, zs, ref, dist, Mt, ht, Mh, hh, nom_scale, control, hold,
            sample, fric, gains, e, de, ddr, fr, rhs, tau, qdd, w, dz, K,
            T_q, T_dq, T_z, T_tau, T_qdd, T_fric, T_dist, tau_cap, deploy, dep_i, dep_f, qm, dqm,
            cmd, pend, lim, trial, zt, est, qdd_est, h, torque_k, zdot_k):
    """Everything of a stage after the model evaluations (``_loop``'s statements, same order).

    Returns False if the plant's mass matrix is singular.
    """
    nz = zs.shape[0]
    tracking_errors(k, j, qs, dqs, ref, e, de, ddr)
    if deploy and j == 0 and sample:
        # what a real controller sees: measured state (Mh, hh evaluated there by the caller)
        tracking_errors(k, j, qm, dqm, ref, e, de, ddr)
        torque_k(t, e, de, ddr, zs, Mh, hh, gains, w, cmd)
        actuate(cmd, pend, tau, lim, k == 0, dep_i, dep_f)
        clip_torque(tau, tau_cap)
    elif control:
        if nom_scale > 0.0:
            scaled_nominal(nom_scale, Mt, ht, Mh, hh)
        torque_k(t, e, de, ddr, zs, Mh, hh, gains, w, tau)
        clip_torque(tau, tau_cap)
    if not plant_acceleration(k, j, dqs, tau, Mt, ht, fric, dist, fr, rhs, qdd):
        return False
    if hold == 0:
        zdot_k(t, e, de, ddr, qdd, zs, gains, w, dz)
    store_derivative(K, j, dqs, qdd, dz, hold == 0)
    if j == 0:
        record(k, qs, dqs, zs, tau, qdd, fr, dist, T_q, T_dq, T_z, T_tau, T_qdd, T_fric, T_dist)
        if sample and nz > 0 and not deploy:
            zdot_k(t, e, de, ddr, qdd, zs, gains, w, dz)
        elif sample and nz > 0:
            if dep_i[2] > 0:
                estimate(dqm, est, k == 0, hold * h, dep_i, dep_f, qdd_est)
            else:
                for i in range(qdd.shape[0]):
                    qdd_est[i] = qdd[i]
            zdot_k(t, e, de, ddr, qdd_est, zs, gains, w, dz)
            if dep_i[3] > 0:
                for m in range(nz):
                    zt[m] = zs[m] + hold * h * dz[m]
                torque_k(t, e, de, ddr, zt, Mh, hh, gains, w, trial)
                freeze_winding(cmd, lim, trial, dz, nz)
    return True


#: ``_finish`` compiled with the law's kernels as arguments: the fallback for kernels that cannot
#: be imported by name (specialisations with the kernels bound are cached on disk instead).
_finish_generic = njit(error_model="numpy")(_finish)


# the two stage pieces the Python loop calls directly, compiled once and cached on disk
_stage_state_py = cached_kernel(stage_state.py_func)
_advance_py = cached_kernel(advance.py_func)


def _stage_finish(torque_k, zdot_k):
    """``_finish`` for one law: a cached specialisation, or the generic compile with the
    kernels appended to the arguments."""
    spec = specialise(_finish, {"torque_k": torque_k, "zdot_k": zdot_k})
    if spec is not None:
        return spec
    return lambda *args: _finish_generic(*args, torque_k, zdot_k)


def loop(q0, dq0, z0, h, nsteps, A, b, c, ref, dist, p_true, p_nom, nom_scale, M_k, bias_k,
         fric, torque_k, zdot_k, gains, hold, dep_i, dep_f, noise, tau_cap, qmax, dqmax, T_q,
         T_dq, T_z, T_tau, T_qdd, T_fric, T_dist):
    """:func:`smcarm.simulator._loop` with Python-callable model kernels ``M_k``, ``bias_k``.

    Same arguments, records and return value (index of the first bad step, ``-1`` when the run
    completed). ``M_k`` receives the stage's ``q`` and writes into a scratch matrix that the
    plant's solve overwrites, exactly as in ``_loop``.

    Deployment conditions (``dep_i[0] = 1``: sensors, estimated acceleration, actuator limits,
    anti-windup) follow ``_loop`` statement for statement: at a control instant the state is
    measured here, the nominal model is evaluated at the measured state, and ``finish`` does the
    rest.
    """
    finish = _stage_finish(torque_k, zdot_k)
    n = q0.shape[0]
    nz = z0.shape[0]
    S = b.shape[0]
    x = np.concatenate([q0, dq0, z0]).astype(float)
    K = np.zeros((S, 2 * n + nz))
    qs, dqs, zs = np.empty(n), np.empty(n), np.empty(nz)
    e, de, ddr = np.empty(n), np.empty(n), np.empty(n)
    Mh, Mt = np.empty((n, n)), np.empty((n, n))
    hh, ht, fr, rhs = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    tau, qdd = np.zeros(n), np.zeros(n)
    w = np.full(8 * n + 8, np.nan)  # laws' scratch; NaN: no memo hit before a write
    dz = np.zeros(nz)
    evaluate_nominal = not nom_scale > 0.0
    deploy = hold > 0 and dep_i[0] > 0
    qm, dqm = np.empty(n), np.empty(n)
    cmd, pend, lim, trial = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    zt, est, qdd_est = np.empty(nz), np.zeros((4, n)), np.zeros(n)
    for k in range(nsteps + 1):
        last = k == nsteps
        sample = hold > 0 and k % hold == 0
        for j in range(1 if last else S):
            _stage_state_py(x, K, A, h, j, n, qs, dqs, zs)
            t = (k + c[j]) * h
            M_k(qs, p_true, Mt)
            bias_k(qs, dqs, p_true, ht)
            control = hold == 0 or (j == 0 and sample)
            if deploy and j == 0 and sample:
                measure(qs, dqs, noise, k // hold, dep_f, qm, dqm)
                M_k(qm, p_nom, Mh)
                bias_k(qm, dqm, p_nom, hh)
            elif control and evaluate_nominal:
                M_k(qs, p_nom, Mh)
                bias_k(qs, dqs, p_nom, hh)
            if not finish(k, j, t, qs, dqs, zs, ref, dist, Mt, ht, Mh, hh, nom_scale, control,
                          hold, sample, fric, gains, e, de, ddr, fr, rhs, tau, qdd, w, dz, K,
                          T_q, T_dq, T_z, T_tau, T_qdd, T_fric, T_dist, tau_cap, deploy, dep_i,
                          dep_f, qm, dqm, cmd, pend, lim, trial, zt, est, qdd_est, h):
                return k
        if last:
            break
        if _advance_py(x, K, b, h, n, sample, hold, dz, qmax, dqmax):
            return k + 1
    return -1

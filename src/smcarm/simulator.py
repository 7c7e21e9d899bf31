"""The closed loop in time: the only module that knows about time stepping.

``simulate(scenario)`` integrates the plant and the controller with a fixed-step explicit
Runge–Kutta method (``dp5`` by default, Simulink's ODE5). Two modes:

* **continuous** (``control_period = 0``, the paper's setting): the controller is evaluated inside
  every stage and its internal states are part of the ODE state; BIFTSMC receives the plant's
  acceleration at the same stage (READING-NOTES on Eq. (24)).
* **sampled** (``control_period = m·dt``): at each control instant the controller reads the state,
  computes a torque held constant (zero-order hold) for ``m`` plant steps, and advances its
  internal states by one forward-Euler step of the control period using the acceleration at that
  instant.

Exogenous signals (the reference and the disturbance) depend on time only, so they are evaluated
once, vectorised, at every stage time before the loop; the loop itself is Numba-compiled for
compiled models (one specialisation per model/law pair, kept in Numba's on-disk cache); for models
that are not (e.g. Pinocchio) :func:`smcarm._pyloop.loop` runs the same algorithm with the time
stepping in Python and everything between two model calls compiled.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
from numba import njit

from ._loopcache import compiled_loop
from ._pyloop import loop as python_loop
from .deployment import actuate, estimate, freeze_winding, measure
from .errors import ScenarioError, SimulationDiverged
from .integrators import TABLEAUX
from .linalg import lu_solve
from .plant import Disturbance, friction_kernel
from .result import Result

#: A state beyond these magnitudes counts as diverged (rad, rad/s).
DIVERGENCE_BOUND = (1e3, 1e5)


def _loop(q0, dq0, z0, h, nsteps, A, b, c, ref, dist, p_true, p_nom, nom_scale, M_k, bias_k,
          fric, torque_k, zdot_k, gains, hold, dep_i, dep_f, noise, qmax, dqmax, T_q, T_dq, T_z,
          T_tau, T_qdd):
    """Fixed-step closed loop; fills the ``T_*`` records and returns the index of the first
    non-finite or out-of-bound step (``-1`` when the run completed).

    ``nom_scale > 0`` says the nominal model is exactly ``nom_scale ×`` the plant's (true for
    every scenario built with ``RobotModel.scaled``), so ``M̂`` and ``ĥ`` are obtained by scaling
    the plant's instead of a second evaluation; ``nom_scale = 0`` evaluates ``p_nom``.

    The state ``x = [q, q̇, z]`` is kept in one vector for the Runge–Kutta update; each stage
    copies it into separate work arrays (no slicing in the hot path, no allocation per step).

    Deployment (issue 3; sampled mode only, ``dep_i[0] = 1``): at each control instant the law
    sees measured ``q, q̇`` (``deployment.measure``, noise sample ``k // hold`` of ``noise``), its
    nominal model is evaluated at the measured state, its torque goes through
    ``deployment.actuate`` (delay, saturation, rate limit), BIFTSMC's ``q̈`` comes from
    ``deployment.estimate`` when ``dep_i[2] > 0``, and ``deployment.freeze_winding`` protects the
    internal states when ``dep_i[3] = 1``. ``dep_i[0] = 0`` leaves the loop as it was.
    """
    n = q0.shape[0]
    nz = z0.shape[0]
    S = b.shape[0]
    nx = 2 * n + nz
    x = np.empty(nx)
    x[:n] = q0
    x[n:2 * n] = dq0
    x[2 * n:] = z0
    K = np.zeros((S, nx))
    qs = np.empty(n)
    dqs = np.empty(n)
    zs = np.empty(nz)
    e = np.empty(n)
    de = np.empty(n)
    ddr = np.empty(n)
    Mh = np.empty((n, n))
    Mt = np.empty((n, n))
    hh = np.empty(n)
    ht = np.empty(n)
    fr = np.empty(n)
    rhs = np.empty(n)
    tau = np.zeros(n)
    qdd = np.zeros(n)
    w = np.full(8 * n + 8, np.nan)  # laws' scratch; NaN: no memo hit before a write
    dz = np.zeros(nz)
    deploy = hold > 0 and dep_i[0] > 0
    qm = np.empty(n)
    dqm = np.empty(n)
    cmd = np.zeros(n)
    pend = np.zeros(n)
    lim = np.zeros(n)
    trial = np.zeros(n)
    zt = np.empty(nz)
    est = np.zeros((4, n))
    qdd_est = np.zeros(n)
    for k in range(nsteps + 1):
        last = k == nsteps
        sample = hold > 0 and k % hold == 0
        for j in range(1 if last else S):
            for m in range(nx):
                acc = x[m]
                for l in range(j):
                    acc += h * A[j, l] * K[l, m]
                if m < n:
                    qs[m] = acc
                elif m < 2 * n:
                    dqs[m - n] = acc
                else:
                    zs[m - 2 * n] = acc
            t = (k + c[j]) * h
            for i in range(n):
                e[i] = qs[i] - ref[k, j, 0, i]
                de[i] = dqs[i] - ref[k, j, 1, i]
                ddr[i] = ref[k, j, 2, i]
            M_k(qs, p_true, Mt)
            bias_k(qs, dqs, p_true, ht)
            if deploy and j == 0 and sample:
                # what a real controller sees: measured state, its own model there
                measure(qs, dqs, noise, k // hold, dep_f, qm, dqm)
                for i in range(n):
                    e[i] = qm[i] - ref[k, j, 0, i]
                    de[i] = dqm[i] - ref[k, j, 1, i]
                M_k(qm, p_nom, Mh)
                bias_k(qm, dqm, p_nom, hh)
                torque_k(t, e, de, ddr, zs, Mh, hh, gains, w, cmd)
                actuate(cmd, pend, tau, lim, k == 0, dep_i, dep_f)
            elif hold == 0 or (j == 0 and sample):
                if nom_scale > 0.0:
                    for i in range(n):
                        hh[i] = nom_scale * ht[i]
                        for l in range(n):
                            Mh[i, l] = nom_scale * Mt[i, l]
                else:
                    M_k(qs, p_nom, Mh)
                    bias_k(qs, dqs, p_nom, hh)
                torque_k(t, e, de, ddr, zs, Mh, hh, gains, w, tau)
            # plant, Eq. (1): M q̈ = τ − C q̇ − G − F(q̇) − τ_d
            friction_kernel(dqs, fric, fr)
            for i in range(n):
                rhs[i] = tau[i] - ht[i] - fr[i] - dist[k, j, i]
            if not lu_solve(Mt, rhs, qdd):
                return k
            for i in range(n):
                K[j, i] = dqs[i]
                K[j, n + i] = qdd[i]
            if hold == 0:
                zdot_k(t, e, de, ddr, qdd, zs, gains, w, dz)
                for m in range(nz):
                    K[j, 2 * n + m] = dz[m]
            else:
                for m in range(nz):
                    K[j, 2 * n + m] = 0.0
            if j == 0:
                for i in range(n):
                    T_q[k, i] = qs[i]
                    T_dq[k, i] = dqs[i]
                    T_tau[k, i] = tau[i]
                    T_qdd[k, i] = qdd[i]
                for m in range(nz):
                    T_z[k, m] = zs[m]
                if sample and nz > 0 and not deploy:
                    zdot_k(t, e, de, ddr, qdd, zs, gains, w, dz)
                elif sample and nz > 0:
                    if dep_i[2] > 0:
                        estimate(dqm, est, k == 0, hold * h, dep_i, dep_f, qdd_est)
                    else:
                        for i in range(n):
                            qdd_est[i] = qdd[i]
                    zdot_k(t, e, de, ddr, qdd_est, zs, gains, w, dz)
                    if dep_i[3] > 0:
                        for m in range(nz):
                            zt[m] = zs[m] + hold * h * dz[m]
                        torque_k(t, e, de, ddr, zt, Mh, hh, gains, w, trial)
                        freeze_winding(cmd, lim, trial, dz, nz)
        if last:
            break
        bad = False
        for m in range(nx):
            acc = 0.0
            for j in range(S):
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
        if bad:
            return k + 1
    return -1


#: The loop compiled with kernels as arguments: not cacheable on disk (see ``_loopcache``), the
#: fallback for kernels that cannot be imported by name.
_loop_generic = njit(error_model="numpy")(_loop)


def _exact_scale(model, nominal, scale: float) -> float:
    """``scale`` if ``nominal`` is exactly ``model.scaled(scale)``, else 0 (evaluate both)."""
    if not model.inertial_index or model.params.shape != nominal.params.shape:
        return 0.0
    expect = model.params.copy()
    expect[list(model.inertial_index)] *= scale
    return float(scale) if np.array_equal(expect, nominal.params) else 0.0


def time_grid(t_end: float, dt: float) -> np.ndarray:
    """Sample times ``0, dt, …, t_end`` (``t_end`` must be a whole number of steps)."""
    n = int(round(t_end / dt))
    if n < 1 or abs(n * dt - t_end) > 1e-9 * max(1.0, t_end):
        raise ScenarioError(f"t_end = {t_end} s is not a whole number of steps dt = {dt} s",
                            field="simulation.t_end")
    return np.arange(n + 1) * dt


_REF_CACHE: OrderedDict = OrderedDict()
_DIST_CACHE: OrderedDict = OrderedDict()
_EXO_CACHE_SIZE = 4


def _cached(cache: OrderedDict, obj, key: tuple, make):
    """LRU lookup keyed by ``id(obj)`` and the grid (the object is kept: ids can be reused)."""
    hit = cache.get(key)
    if hit is not None and hit[0] is obj:
        cache.move_to_end(key)
        return hit[1]
    val = make()
    val.flags.writeable = False
    cache[key] = (obj, val)
    while len(cache) > _EXO_CACHE_SIZE:
        cache.popitem(last=False)
    return val


_BASIS_CACHE: OrderedDict = OrderedDict()


def _disturbance_samples(disturbance, t_stage: np.ndarray, grid: tuple) -> np.ndarray:
    """``τ_d`` at the stage times. For a sum of sinusoids the unit terms ``sin(ω t + φ)`` are
    cached by frequency and phase, so Monte Carlo draws of the amplitudes or the offset cost a
    weighted sum instead of new sines."""
    if not isinstance(disturbance, Disturbance):
        return disturbance(t_stage)
    f, ph = disturbance.frequency, disturbance.phase
    key = (f.shape, f.tobytes(), ph.tobytes()) + grid
    basis = _BASIS_CACHE.get(key)
    if basis is None:
        basis = np.sin(t_stage[:, None, None] * f + ph)          # (M, K, n)
        _BASIS_CACHE[key] = basis
        while len(_BASIS_CACHE) > _EXO_CACHE_SIZE:
            _BASIS_CACHE.popitem(last=False)
    else:
        _BASIS_CACHE.move_to_end(key)
    return np.einsum("mkn,kn->mn", basis, disturbance.amplitude) + disturbance.offset


def exogenous_signals(reference, disturbance, t: np.ndarray, dt: float, tab) -> tuple:
    """Reference ``(q, q̇, q̈)`` and disturbance at every stage time of every step.

    Returns ``ref`` of shape ``(N+1, S, 3, n)`` and ``dist`` of shape ``(N+1, S, n)``. They
    depend on time only, so they are computed once per grid and kept in small caches (read-only
    arrays). The reference and the disturbance are cached separately: Monte Carlo draws that
    change the disturbance keep the reference (whose inverse kinematics is the costly part).
    """
    grid = (len(t), float(dt), tab.name)
    t_stage = None

    def stages():
        nonlocal t_stage
        if t_stage is None:
            t_stage = (t[:, None] + tab.c[None, :] * dt).ravel()       # (N+1)·S stage times
        return t_stage

    def make_ref():
        qr, dqr, ddqr = reference.sample(stages())
        n = qr.shape[1]
        return np.stack([qr, dqr, ddqr], axis=1).reshape(len(t), tab.stages, 3, n)

    def make_dist():
        d = _disturbance_samples(disturbance, stages(), grid)
        return np.ascontiguousarray(d.reshape(len(t), tab.stages, d.shape[-1]))

    ref = _cached(_REF_CACHE, reference, (id(reference),) + grid, make_ref)
    dist = _cached(_DIST_CACHE, disturbance, (id(disturbance),) + grid, make_dist)
    return ref, dist


def clear_signal_cache() -> None:
    """Forget the cached reference/disturbance samples (see :func:`exogenous_signals`)."""
    _REF_CACHE.clear()
    _DIST_CACHE.clear()
    _BASIS_CACHE.clear()


def simulate(scenario) -> Result:
    """Run one closed loop.

    Parameters
    ----------
    scenario : Scenario
        Plant, nominal model, reference, one controller and simulation options.

    Returns
    -------
    Result
        Arrays sampled every ``dt`` (rows = times): ``t``, ``q``, ``dq``, ``q_ref``, ``dq_ref``,
        ``ddq_ref``, ``tau``, ``qdd``, ``z``, and task-space ``x``, ``x_ref`` when the reference
        is a task-space one.

    Raises
    ------
    SimulationDiverged
        If the state stops being finite or leaves the bounds ``DIVERGENCE_BOUND``; carries the
        time and state of the last good sample.
    """
    sc = scenario
    sc.check()  # timing, deployment and memory, before anything is allocated
    opt = sc.sim
    tab = TABLEAUX[opt.method]
    t = time_grid(opt.t_end, opt.dt)
    nsteps = len(t) - 1
    hold = 0
    if opt.control_period > 0:
        hold = int(round(opt.control_period / opt.dt))
        if hold < 1 or abs(hold * opt.dt - opt.control_period) > 1e-9:
            raise ScenarioError(f"control_period = {opt.control_period} s must be a whole "
                                f"multiple of dt = {opt.dt} s", field="simulation.control_period")
    n = sc.plant.n
    dep = sc.deployment
    if dep.active and hold == 0:
        raise ScenarioError("deployment options need a sampled controller "
                            "(simulation.control_period > 0)", field="deployment")
    dep_i, dep_f = dep.pack(n, opt.control_period)
    noise = dep.noise(n, nsteps // hold + 1 if hold else 1)
    ref, dist = exogenous_signals(sc.reference, sc.plant.disturbance, t, opt.dt, tab)
    q0 = ref[0, 0, 0] + sc.q0_offset
    dq0 = ref[0, 0, 1] * 0.0 + sc.dq0
    z0 = sc.law.initial_state(n)
    T_q = np.full((len(t), n), np.nan)
    T_dq, T_tau, T_qdd = T_q.copy(), T_q.copy(), T_q.copy()
    T_z = np.full((len(t), len(z0)), np.nan)
    model, nominal = sc.plant.model, sc.nominal
    if model.mass_matrix_kernel is not nominal.mass_matrix_kernel:
        raise ScenarioError("the nominal model must be a re-parameterisation of the plant's",
                            field="nominal")
    scale = _exact_scale(model, nominal, sc.nominal_scale)
    fric = sc.plant.friction.as_array()
    kernels = (model.mass_matrix_kernel, model.bias_kernel, sc.law.torque, sc.law.zdot)
    cached = compiled_loop(*kernels) if model.compiled else None
    common = (q0, dq0, z0, opt.dt, nsteps, tab.A, tab.b, tab.c, ref, dist, model.params,
              nominal.params, scale)
    tail = (DIVERGENCE_BOUND[0], DIVERGENCE_BOUND[1], T_q, T_dq, T_z, T_tau, T_qdd)
    if cached is not None:
        # = _loop minus the 4 kernels
        status = cached(*common, fric, sc.gains, hold, dep_i, dep_f, noise, *tail)
    else:
        # non-compiled kernels (Pinocchio): the Python-path loop, same algorithm (_pyloop)
        loop = _loop_generic if model.compiled else python_loop
        status = loop(*common, kernels[0], kernels[1], fric, kernels[2], kernels[3], sc.gains,
                      hold, dep_i, dep_f, noise, *tail)
    if status >= 0:
        k = max(status - 1, 0)
        raise SimulationDiverged(t[k], T_q[k], T_dq[k], label=f"{sc.name}/{sc.law.label}")
    x = x_ref = None
    if hasattr(sc.reference, "task") and model.fk is not None:
        x = model.fk(T_q, model.params)
        x_ref = sc.reference.task(t)
    return Result(t=t, q=T_q, dq=T_dq, q_ref=ref[:, 0, 0].copy(), dq_ref=ref[:, 0, 1].copy(),
                  ddq_ref=ref[:, 0, 2].copy(), tau=T_tau, qdd=T_qdd, z=T_z, x=x, x_ref=x_ref,
                  controller=sc.law.label, scenario=sc.name, window=sc.window,
                  task_labels=model.task_labels)

"""The closed loop in time: the only module that knows about time stepping.

``simulate(scenario)`` integrates the plant and the controller with a fixed-step explicit
Runge–Kutta method (``dp5`` by default, Simulink's ODE5). Two modes:

* **continuous** (``control_period = 0``, the paper's setting): the controller is evaluated inside
  every stage and its internal states are part of the ODE state; BIFTSMC receives the plant's
  acceleration at the same stage (docs/paper-notes.md on Eq. (24)).
* **sampled** (``control_period = m·dt``): at each control instant the controller reads the
  (measured) state, computes a torque held constant (zero-order hold) for ``m`` plant steps, and
  advances its internal states by one forward-Euler step of the control period using the
  acceleration at that instant (the plant's, or an estimate). This is exactly what
  :class:`smcarm.Controller` does in a real loop: both call the same engine functions.

Exogenous signals (the reference and the disturbance) depend on time only, so they are evaluated
once, vectorised, at every stage time before the loop. The loop is the engine's
(:mod:`smcarm.engine.template`), compiled per (model, law) pair and kept on disk; kernels Numba
cannot compile run the same loop as plain Python.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from .engine.cache import call
from .errors import ScenarioError, SimulationDiverged
from .integrators import TABLEAUX
from .plant import Disturbance
from .result import Result

#: A state beyond these magnitudes counts as diverged (rad, rad/s).
DIVERGENCE_BOUND = (1e3, 1e5)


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


def run_loop(law, model, *args) -> int:
    """``loop(*args)`` of the engine for this (model, law) pair (see
    :mod:`smcarm.engine.template`): compiled when Numba can compile the kernels, else the
    Python-path fallback, announced once per pair."""
    return call("loop", model.mass_matrix_kernel, model.bias_kernel, law, *args)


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
    tau_limit = np.full(n, np.inf)
    if getattr(opt, "saturate", False) and getattr(model, "torque_limit", None) is not None:
        tau_limit = np.broadcast_to(np.asarray(model.torque_limit, float), (n,)).copy()
    status = run_loop(sc.law, model, q0, dq0, z0, opt.dt, nsteps, tab.A, tab.b, tab.c, ref,
                      dist, model.params, nominal.params, scale, fric, sc.gains,
                      sc.law.work_size(n), hold, dep_i, dep_f, noise, tau_limit,
                      DIVERGENCE_BOUND[0], DIVERGENCE_BOUND[1], T_q, T_dq, T_z, T_tau, T_qdd)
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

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
from dataclasses import replace

import numpy as np

from .engine.cache import call
from .errors import ScenarioError, SimulationDiverged
from .integrators import TABLEAUX
from .metrics import DEFAULT_LOST, DEFAULT_STEP_TOL
from .plant import clear_basis_cache
from .result import Result

#: A state beyond these magnitudes counts as diverged (rad, rad/s).
DIVERGENCE_BOUND = (1e3, 1e5)

def error_weights(tab, estimate: bool = True) -> np.ndarray:
    """The loop's ``E`` argument: ``b − b̂`` of ``tab``'s embedded pair (DP5), or empty (no
    estimate) when ``estimate`` is false or ``tab`` has none (``rk4``, ``euler``)."""
    w = tab.error_weights
    return np.empty(0) if not estimate or w is None else w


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
        # the plant's own evaluation path (sines, steps, offset; its sine cache behind it)
        sample = getattr(disturbance, "sample", None)
        d = sample(stages(), key=grid) if sample is not None else disturbance(stages())
        return np.ascontiguousarray(d.reshape(len(t), tab.stages, d.shape[-1]))

    ref = _cached(_REF_CACHE, reference, (id(reference),) + grid, make_ref)
    dist = _cached(_DIST_CACHE, disturbance, (id(disturbance),) + grid, make_dist)
    return ref, dist


def clear_signal_cache() -> None:
    """Forget the cached reference/disturbance samples (see :func:`exogenous_signals`)."""
    _REF_CACHE.clear()
    _DIST_CACHE.clear()
    clear_basis_cache()


def torque_cap(scenario) -> np.ndarray:
    """Per-joint clip of the applied torque: the model's ``torque_limit`` when
    ``[simulation] saturate`` is on, else ``inf`` (no clip)."""
    model = scenario.plant.model
    n = scenario.plant.n
    if not getattr(scenario.sim, "saturate", False):
        return np.full(n, np.inf)
    if model.torque_limit is None:
        raise ScenarioError("saturate = true needs the robot's torque limits (robot.torque_limit "
                            "or the URDF's effort limits)", scenario.source, "simulation.saturate")
    return np.broadcast_to(np.asarray(model.torque_limit, float), (n,)).copy()


def run_loop(law, model, *args) -> int:
    """``loop(*args)`` of the engine for this (model, law) pair (see
    :mod:`smcarm.engine.template`): compiled when Numba can compile the kernels, else the
    Python-path fallback, announced once per pair."""
    return call("loop", model.mass_matrix_kernel, model.bias_kernel, law, *args)


def controller_deployment(scenario):
    """The ``[deployment]`` a sampled controller of ``scenario`` runs with: the scenario's, with
    ``[simulation] saturate`` folded into its torque limit (the actuator then clips, and the
    anti-windup sees it, in the simulator and in :class:`smcarm.Controller` alike)."""
    dep = scenario.deployment
    if not getattr(scenario.sim, "saturate", False):
        return dep
    n = scenario.plant.n
    cap = np.minimum(torque_cap(scenario), np.broadcast_to(
        np.asarray(dep.torque_limit, float), (n,)))
    return replace(dep, torque_limit=cap)


def _run(scenario, estimate: bool = True) -> tuple[dict, np.ndarray, np.ndarray]:
    """The closed loop of :func:`simulate`: its records ``T_*`` (``q``, ``dq``, ``z``, ``tau``,
    ``qdd``, ``fric``, ``dist``, ``err``: the local error estimate of the joint positions
    [rad], NaN where there is none), the time grid and the reference samples; ``estimate =
    False`` skips the estimate (its cost: benchmarks/bench_single_run.py)."""
    sc = scenario
    hold = sc.check()  # timing, deployment and memory, before anything is allocated
    opt = sc.sim
    tab = TABLEAUX[opt.method]
    t = time_grid(opt.t_end, opt.dt)
    nsteps = len(t) - 1
    n = sc.plant.n
    dep = controller_deployment(sc) if hold else sc.deployment
    dep_i, dep_f = dep.pack(n, opt.control_period)
    noise = dep.noise(n, nsteps // hold + 1 if hold else 1)
    ref, dist = exogenous_signals(sc.reference, sc.plant.disturbance, t, opt.dt, tab)
    q0 = ref[0, 0, 0] + sc.q0_offset
    dq0 = ref[0, 0, 1] * 0.0 + sc.dq0
    z0 = sc.law.initial_state(n)
    rec = {k: np.full((len(t), n), np.nan) for k in ("q", "dq", "tau", "qdd", "fric", "dist")}
    rec["z"] = np.full((len(t), len(z0)), np.nan)
    rec["err"] = np.full(len(t), np.nan)  # stays NaN without an embedded pair (rk4, euler)
    model, nominal = sc.plant.model, sc.nominal
    if model.mass_matrix_kernel is not nominal.mass_matrix_kernel:
        raise ScenarioError("the nominal model must be a re-parameterisation of the plant's",
                            field="nominal")
    scale = _exact_scale(model, nominal, sc.nominal_scale)
    # the plant's friction object gives the loops their coefficients (friction_kernel evaluates)
    fric = sc.plant.friction.as_array()
    status = run_loop(sc.law, model, q0, dq0, z0, opt.dt, nsteps, tab.A, tab.b, tab.c, ref,
                      dist, model.params, nominal.params, scale, fric, sc.gains,
                      sc.law.work_size(n), sc.law.input_offsets(n), hold, dep_i, dep_f, noise,
                      torque_cap(sc) if hold == 0 else np.full(n, np.inf),
                      DIVERGENCE_BOUND[0], DIVERGENCE_BOUND[1], rec["q"], rec["dq"], rec["z"],
                      rec["tau"], rec["qdd"], rec["fric"], rec["dist"],
                      error_weights(tab, estimate), rec["err"])
    if status >= 0:
        k = max(status - 1, 0)
        raise SimulationDiverged(t[k], rec["q"][k], rec["dq"][k],
                                 label=f"{sc.name}/{sc.law.label}")
    return rec, t, ref


def applied_plant_terms(scenario) -> dict[str, np.ndarray]:
    """Run ``scenario`` and return what its closed loop applied at each sample time.

    Returns
    -------
    dict
        ``t`` (N,) and, shape (N, n): ``q``, ``dq``, ``tau``, ``qdd``, and ``fric``, ``dist``:
        ``F(q̇)`` and ``τ_d(t)`` as they entered the plant's equation ``M q̈ = τ − h − F − τ_d``,
        recorded inside the loop. They equal ``plant.friction(dq)`` and ``plant.disturbance(t)``
        (tests/test_plant.py).
    """
    rec, t, _ = _run(scenario)
    return {"t": t, **rec}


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
        is a task-space one; ``status`` (``ok`` or ``lost``) and ``status_detail`` from
        :func:`smcarm.metrics.run_status`.

    Raises
    ------
    SimulationDiverged
        If the state stops being finite or leaves the bounds ``DIVERGENCE_BOUND``; carries the
        time and state of the last good sample.
    """
    from .metrics import run_status

    sc = scenario
    if getattr(sc.plant, "engine", "smcarm") == "mujoco":
        from .mujoco_plant import simulate_mujoco

        return simulate_mujoco(sc)
    rec, t, ref = _run(sc)
    model = sc.plant.model
    x = x_ref = None
    if hasattr(sc.reference, "task") and model.fk is not None:
        x = model.fk(rec["q"], model.params)
        x_ref = sc.reference.task(t)
    res = Result(t=t, q=rec["q"], dq=rec["dq"], q_ref=ref[:, 0, 0].copy(),
                 dq_ref=ref[:, 0, 1].copy(), ddq_ref=ref[:, 0, 2].copy(), tau=rec["tau"],
                 qdd=rec["qdd"], z=rec["z"], x=x, x_ref=x_ref, controller=sc.law.label,
                 scenario=sc.name, window=sc.window, task_labels=model.task_labels,
                 lost=getattr(sc, "lost", None) or DEFAULT_LOST,
                 torque_limit=model.torque_limit, velocity_limit=model.velocity_limit,
                 err=rec["err"], step_tol=getattr(sc, "step_tol", DEFAULT_STEP_TOL))
    res.status, res.status_detail = run_status(res)
    return res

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
(:mod:`smcarm.engine.template`), compiled once per model kind and kept on disk, with the law's
kernels compiled on their own; kernels Numba cannot compile run the same loop as plain Python.
"""

from __future__ import annotations

import numpy as np

from smcarm.analysis.result import Result
from smcarm.engine.cache import call
from smcarm.engine.prepare import (  # noqa: F401  (re-exported: the simulator's public names)
    DIVERGENCE_BOUND,
    PreparedRun,
    clear_exogenous_cache,
    controller_deployment,
    error_weights,
    exogenous_signals,
    finish,
    prepare,
    time_grid,
    torque_cap,
)
from smcarm.errors import ScenarioError, SimulationDiverged
from smcarm.plant.terms import clear_basis_cache


def clear_signal_cache() -> None:
    """Forget the cached reference/disturbance samples (see :func:`exogenous_signals`)."""
    clear_exogenous_cache()
    clear_basis_cache()


def run_loop(law, model, *args) -> int:
    """``loop(*args)`` of the engine for this model and law (see
    :mod:`smcarm.engine.template`): compiled when Numba can compile the kernels, else the
    Python-path fallback, announced once per pair."""
    return call("loop", model.mass_matrix_kernel, model.bias_kernel, law, *args)


def run_prepared(p: PreparedRun, estimate: bool = True) -> dict[str, np.ndarray]:
    """The smcarm plant's closed loop of a prepared run: its records (``q``, ``dq``, ``z``,
    ``tau``, ``qdd``, ``fric``, ``dist``, ``err``; see :meth:`PreparedRun.records`);
    ``estimate = False`` leaves ``err`` NaN (the estimate's cost: bench_single_run.py).

    Raises
    ------
    SimulationDiverged
        If the state stops being finite or leaves ``DIVERGENCE_BOUND``.
    """
    sc = p.scenario
    rec = p.records()
    status = run_loop(sc.law, sc.plant.model, *p.loop_args(rec, estimate))
    if status >= 0:
        k = max(status - 1, 0)
        raise SimulationDiverged(p.t[k], rec["q"][k], rec["dq"][k], label=p.label)
    return rec


def run_records(scenario, estimate: bool = True) -> tuple[dict, np.ndarray, np.ndarray]:
    """The smcarm plant's records of ``scenario`` (:func:`run_prepared`), its sample times and
    its reference samples ``(N+1, S, 3, n)``."""
    p = prepare(scenario)
    return run_prepared(p, estimate), p.t, p.ref


def applied_plant_terms(scenario) -> dict[str, np.ndarray]:
    """Run ``scenario`` and return what its closed loop applied at each sample time.

    Returns
    -------
    dict
        ``t`` (N,) and, shape (N, n): ``q``, ``dq``, ``tau``, ``qdd``, and ``fric``, ``dist``:
        ``F(q̇)`` and ``τ_d(t)`` as they entered the plant's equation ``M q̈ = τ − h − F − τ_d``,
        recorded inside the loop. They equal ``plant.friction(dq)`` and ``plant.disturbance(t)``
        (tests/test_plant_terms.py).
    """
    rec, t, _ = run_records(scenario)
    rec.pop("err")
    return {"t": t, **rec}


def simulate(scenario) -> Result:
    """One closed loop on smcarm's own plant: ``finish(prepare(scenario))`` of
    :func:`run_prepared`. :func:`smcarm.simulate` (:mod:`smcarm.sim`) is the entry that also
    runs ``[plant] engine = "mujoco"``; the engine never imports the MuJoCo loop.

    Raises
    ------
    ScenarioError
        The scenario names ``engine = "mujoco"`` (run it with :func:`smcarm.simulate`).
    SimulationDiverged
        If the state stops being finite or leaves the bounds ``DIVERGENCE_BOUND``; carries the
        time and state of the last good sample.
    """
    if getattr(scenario.plant, "engine", "smcarm") == "mujoco":
        raise ScenarioError("engine = 'mujoco' runs through smcarm.simulate (smcarm.sim), not "
                            "the engine's own loop", getattr(scenario, "source", None),
                            "plant.engine")
    p = prepare(scenario)
    return finish(p, run_prepared(p))

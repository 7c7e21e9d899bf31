"""The MuJoCo loop: :class:`smcarm.plant.mujoco.MujocoPlant` driven by :class:`smcarm.Controller`
from one prepared run, as a robot's loop would drive the arm (docs/mujoco.md).

It sits above the engine and the controller (it uses both), so that the engine never imports
it; :func:`smcarm.sim.simulate` dispatches to it on ``[plant] engine = "mujoco"``.
"""

from __future__ import annotations

import numpy as np

from smcarm.analysis.result import Result
from smcarm.controller import Controller
from smcarm.engine.deployment import difference_velocity, measure
from smcarm.engine.prepare import DIVERGENCE_BOUND, finish, prepare
from smcarm.errors import SimulationDiverged
from smcarm.plant.mujoco import MujocoPlant, external_force


def simulate_mujoco(scenario) -> Result:
    """Run one closed loop with MuJoCo as the plant and :class:`smcarm.Controller` in the loop.

    Parameters
    ----------
    scenario : Scenario
        With a URDF robot; ``scenario.plant.integrator`` names MuJoCo's integrator.

    Returns
    -------
    Result
        Same fields as :func:`smcarm.simulate`, sampled every ``dt``; ``qdd`` is MuJoCo's
        acceleration at each sample under the force then applied.

    Raises
    ------
    ScenarioError
        MuJoCo missing, the robot not a URDF one, a URDF MuJoCo cannot load, a control period
        that is not a whole number of steps.
    SimulationDiverged
        If the state leaves :data:`smcarm.engine.prepare.DIVERGENCE_BOUND`.

    Notes
    -----
    A law with states under ``deployment.acceleration = "plant"`` gets MuJoCo's ``q̈`` at the
    control instant under the torque just computed, as smcarm's sampled mode does (``update`` is
    called once for the torque, the state restored, and called again with that ``q̈``). A real
    loop has no plant acceleration; name an estimator (``"levant"``, ``"filtered_difference"``).
    """
    p = prepare(scenario)
    return finish(p, run_mujoco(p))


def run_mujoco(p) -> dict[str, np.ndarray]:
    """The MuJoCo plant's closed loop of a prepared run (:func:`smcarm.engine.prepare.prepare`):
    its records, as :func:`smcarm.engine.simulator.run_prepared` gives them (``fric`` and ``dist``:
    the generalized force applied at each sample) plus the reference ``q_ref``, ``dq_ref``,
    ``ddq_ref`` sampled at the sample times. The controller runs with the prepared run's
    deployment (``[simulation] saturate`` folded into its torque limit), so the applied torque
    is clipped exactly as on the smcarm plant."""
    sc = p.scenario
    opt = sc.sim
    plant = sc.plant
    mp = MujocoPlant(plant.model, opt.dt, getattr(plant, "integrator", "RK4"), sc.source)
    t = p.t
    hold = p.hold or 1  # a continuous-time scenario's controller runs at dt
    P = hold * opt.dt if p.hold == 0 else opt.control_period
    n = sc.n
    qr, dqr, ddqr = (np.ascontiguousarray(a, dtype=float) for a in sc.reference.sample(t))
    dep = p.deployment
    ctrl = Controller(sc.law, sc.gains, sc.nominal, P, dep)
    dep_i, dep_f = dep.pack(n, P)
    noise = p.noise if p.hold else dep.noise(n, (len(t) - 1) // hold + 1)
    needs_qdd = ctrl.needs_acceleration
    q0 = qr[0] + sc.q0_offset
    dq0 = dqr[0] * 0.0 + sc.dq0
    mp.set_state(q0, dq0)
    ctrl.reset(q0, 0.0)
    rec = p.records()
    rec.pop("err")  # MuJoCo integrates: smcarm has no local error estimate of its steps
    T_q, T_dq, T_tau, T_qdd, T_z = rec["q"], rec["dq"], rec["tau"], rec["qdd"], rec["z"]
    qm, dqm, vel = np.empty(n), np.empty(n), np.zeros((2, n))
    tau = np.zeros(n)
    qmax, dqmax = DIVERGENCE_BOUND
    for k in range(len(t)):
        q, dq = mp.state()
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))
                and np.max(np.abs(q)) <= qmax and np.max(np.abs(dq)) <= dqmax):
            j = max(k - 1, 0)
            raise SimulationDiverged(t[j], T_q[j], T_dq[j], label=p.label)
        T_z[k] = ctrl.state.z  # the states the torque of this instant is computed from
        ext0 = external_force(plant, t[k], dq)
        if k % hold == 0:
            measure(q, dq, noise, k // hold, dep_f, qm, dqm)
            difference_velocity(qm, dqm, vel, k == 0, P, dep_i, dep_f)
            if needs_qdd:  # the plant's q̈ under the new torque, as the sampled simulator
                saved = ctrl.get_state()
                tau = ctrl.update(t[k], qm, dqm, qr[k], dqr[k], ddqr[k], np.zeros(n)).copy()
                mp.apply(tau - ext0)
                qdd_k = mp.acceleration()
                ctrl.set_state(saved)
                tau = ctrl.update(t[k], qm, dqm, qr[k], dqr[k], ddqr[k], qdd_k).copy()
            else:
                tau = ctrl.update(t[k], qm, dqm, qr[k], dqr[k], ddqr[k]).copy()
        T_q[k], T_dq[k], T_tau[k] = q, dq, tau
        mp.apply(tau - ext0)
        T_qdd[k] = mp.acceleration()
        if k < len(t) - 1:
            # τ_d at the step's midpoint: MuJoCo holds qfrc_applied over the step
            mp.apply(tau - external_force(plant, t[k] + 0.5 * opt.dt, dq))
            mp.step()
    rec.update(q_ref=qr, dq_ref=dqr, ddq_ref=ddqr)
    return rec

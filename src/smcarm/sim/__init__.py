"""One closed loop of a scenario, on the plant it names: :func:`simulate`.

``[plant] engine`` picks the loop: smcarm's own (:func:`smcarm.engine.simulator.run_prepared`) or
MuJoCo's (:func:`smcarm.sim.mujoco.run_mujoco`). This entry lives above the engine and the MuJoCo
loop so that the engine never imports the MuJoCo loop (tests/test_rooms.py); both loops start from
one :func:`~smcarm.engine.prepare.prepare` and end in one :func:`~smcarm.engine.prepare.finish`.
"""

from __future__ import annotations

from smcarm.analysis.result import Result
from smcarm.engine.prepare import finish, prepare
from smcarm.engine.simulator import run_prepared
from smcarm.sim.mujoco import run_mujoco


def simulate(scenario) -> Result:
    """Run one closed loop.

    Parameters
    ----------
    scenario : Scenario
        Plant, nominal model, reference, one controller and simulation options;
        ``scenario.plant.engine`` (``"smcarm"`` or ``"mujoco"``) picks the plant's loop.

    Returns
    -------
    Result
        Arrays sampled every ``dt`` (rows = times): ``t``, ``q``, ``dq``, ``q_ref``, ``dq_ref``,
        ``ddq_ref``, ``tau``, ``qdd``, ``z``, and task-space ``x``, ``x_ref`` when the reference
        is a task-space one; ``status`` (``ok`` or ``lost``) and ``status_detail`` from
        :func:`smcarm.analysis.metrics.run_status`.

    Raises
    ------
    SimulationDiverged
        If the state stops being finite or leaves the bounds ``DIVERGENCE_BOUND``; carries the
        time and state of the last good sample.
    ScenarioError
        ``engine = "mujoco"`` without MuJoCo installed, or a URDF MuJoCo cannot load.
    """
    p = prepare(scenario)
    if getattr(scenario.plant, "engine", "smcarm") == "mujoco":
        return finish(p, run_mujoco(p))
    return finish(p, run_prepared(p))

"""A closed-loop experiment as plain data: plant, nominal model, reference, one controller.

A :class:`Scenario` is what :func:`smcarm.simulate` runs. Scenario files (TOML) describe several
controllers on one setting; :func:`smcarm.load_scenarios` turns a file into one Scenario per
controller. Everything a run depends on is here, so two equal scenarios give equal results.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .controllers.base import ControlLaw
from .deployment import Deployment
from .metrics import DEFAULT_LOST
from .models.base import RobotModel
from .plant import Plant
from .references import TaskSpaceReference


@dataclass(frozen=True)
class SimOptions:
    """How time is stepped.

    Attributes
    ----------
    t_end : float
        Duration [s] (the paper evaluates errors up to 15 s).
    dt : float
        Fixed integration step [s] (the paper: 1 ms).
    method : {"dp5", "rk4", "euler"}
        Runge–Kutta tableau (``dp5`` = Simulink ODE5).
    control_period : float
        0 for a continuous-time controller evaluated at every stage; otherwise the sampling
        period of a zero-order-hold controller, a whole multiple of ``dt`` [s].
    saturate : bool
        Clip the applied torque at the model's ``torque_limit`` (default off, as in the paper).
    """

    t_end: float = 15.0
    dt: float = 1e-3
    method: str = "dp5"
    control_period: float = 0.0
    saturate: bool = False


@dataclass(frozen=True)
class Scenario:
    """One closed loop to simulate.

    Attributes
    ----------
    name : str
        Scenario name (e.g. ``"paper-case1"``).
    plant : Plant
        The true robot, friction and disturbance.
    nominal : RobotModel
        The controller's model (``M̂``, ``Ĉ``, ``Ĝ``); a scaled copy of the plant's model.
    nominal_scale : float
        The scale used to build ``nominal`` (1 = exact model; case 2: 0.7).
    reference : TaskSpaceReference
        Desired trajectory.
    law : ControlLaw
        The controller.
    gains : ndarray
        Packed, validated gains ``(len(law.params), n)``.
    gains_input : dict
        The gains as written (for reports).
    sim : SimOptions
    q0_offset : ndarray
        Initial position minus ``q_ref(0)`` [rad] (default 0: start on the reference).
    dq0 : ndarray
        Initial joint velocity [rad/s] (default 0: at rest).
    window : tuple of float
        Metric evaluation window [s].
    lost : tuple of float
        Window RMS tracking errors above which a run counts as ``lost``: joint [rad or m] and
        task space [m] (``[metrics] lost_joint``, ``lost_task``; :mod:`smcarm.metrics`).
    description, source : str
    deployment : Deployment
        Sensor, actuator and estimator conditions of a sampled controller (default: ideal).
    """

    name: str
    plant: Plant
    nominal: RobotModel
    nominal_scale: float
    reference: TaskSpaceReference
    law: ControlLaw
    gains: np.ndarray
    gains_input: dict = field(default_factory=dict)
    sim: SimOptions = field(default_factory=SimOptions)
    q0_offset: np.ndarray | None = None
    dq0: np.ndarray | None = None
    window: tuple[float, float] = (1.0, 15.0)
    lost: tuple[float, float] = DEFAULT_LOST
    description: str = ""
    source: str = "<scenario>"
    deployment: Deployment = field(default_factory=Deployment)

    def __post_init__(self):
        n = self.plant.n
        if self.q0_offset is None:
            object.__setattr__(self, "q0_offset", np.zeros(n))
        if self.dq0 is None:
            object.__setattr__(self, "dq0", np.zeros(n))

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.plant.n

    def with_gains(self, **gains) -> Scenario:
        """Copy with some gains changed (validated)."""
        merged = {**self.gains_input, **gains}
        return replace(self, gains=self.law.pack(merged, self.n), gains_input=merged)

    def with_deployment(self, **options) -> Scenario:
        """Copy with some :class:`~smcarm.deployment.Deployment` fields changed."""
        return replace(self, deployment=replace(self.deployment, **options))

    def with_sim(self, **options) -> Scenario:
        """Copy with some :class:`SimOptions` fields changed."""
        return replace(self, sim=replace(self.sim, **options))

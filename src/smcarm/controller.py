"""A control law as an object for a real control loop.

The lifecycle follows ros2_control's controllers (``on_configure``, ``on_activate``,
``update(time, period)``) in Python terms:

* **configure**: :class:`Controller` ``(law, gains, nominal, period, …)`` or
  :meth:`Controller.from_scenario`; gains are validated and packed, every buffer is allocated;
* **activate**: :meth:`Controller.reset` ``(q0, t0)``: states, estimator and actuator memory
  cleared;
* **update**: :meth:`Controller.update` ``(t, q, q̇, q_ref, q̇_ref, q̈_ref[, q̈])`` once per period,
  returning the torque to send. Given the reference, it allocates nothing.

``update`` calls the same engine functions as the simulator's sampled mode
(:func:`smcarm.engine.template.control_torque` and :func:`~smcarm.engine.template.control_states`):
the law's torque from the nominal model at the measured state, the actuator of ``[deployment]``
(one-sample delay, saturation, rate limit), the acceleration estimate (filtered difference or
Levant) and the conditional-integration anti-windup, then one Euler step of the law's states over
the period. So "simulate with ``control_period = P``" and "call ``update`` every ``P``" are the
same computation (tests/test_controller.py checks it to 1e-12).

The sensor side of ``[deployment]`` (noise, encoder quantization) is the plant's business: in a
real loop the measurements arrive as they are.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from .controllers.base import ControlLaw
from .deployment import Deployment
from .engine import template
from .engine.cache import call, closed_loop
from .errors import ScenarioError
from .models.base import RobotModel


@dataclass
class ControllerState:
    """Everything :meth:`Controller.update` carries from one period to the next.

    Attributes
    ----------
    z : ndarray
        The law's internal states (``law.states`` in blocks of ``n``).
    estimator : ndarray (4, n)
        Acceleration-estimator memory (previous velocity, filtered difference, Levant's z0, z1).
    pending : ndarray (n,)
        The command waiting one sample under ``delay_samples = 1``.
    tau : ndarray (n,)
        The torque last sent (the rate limit's reference).
    first : bool
        Whether the next update is the first after :meth:`Controller.reset`.
    t_last : float
        Time of the last update (``nan`` before the first).
    """

    z: np.ndarray
    estimator: np.ndarray
    pending: np.ndarray
    tau: np.ndarray
    first: bool = True
    t_last: float = math.nan
    work: np.ndarray = field(default=None, repr=False)  # the law's scratch (memo)


class Controller:
    """A sampled-data controller: one law, its gains, its nominal model, a period.

    Parameters
    ----------
    law : ControlLaw
    gains : mapping or ndarray
        Gains by name (validated like a scenario's, numbers or per-joint lists), or an array
        already packed by ``law.pack``.
    nominal : RobotModel
        The controller's model of the robot (``M̂``, ``ĥ``).
    period : float
        Control period ``P`` [s].
    deployment : Deployment, optional
        Actuator limits, delay, acceleration estimator and anti-windup (the sensor options are
        ignored here; see the module docstring). Default: ideal.
    reference : object with ``sample(t) -> (q, q̇, q̈)``, optional
        Lets :meth:`update` be called without the reference.
    """

    def __init__(self, law: ControlLaw, gains: Mapping | np.ndarray, nominal: RobotModel,
                 period: float, deployment: Deployment | None = None, reference=None):
        if not (isinstance(period, int | float) and period > 0 and math.isfinite(period)):
            raise ScenarioError(f"expected a control period > 0 s, got {period!r}",
                                field="period")
        n = nominal.n
        self.law = law
        self.nominal = nominal
        self.period = float(period)
        self.deployment = deployment or Deployment()
        self.reference = reference
        self.gains = (np.ascontiguousarray(gains, dtype=float) if isinstance(gains, np.ndarray)
                      else law.pack(dict(gains), n))
        self._dep_i, self._dep_f = self.deployment.pack(n, self.period)
        self._nz, self._nw = law.states_per_joint * n, law.work_size(n)
        self._inp = law.input_offsets(n)
        self._buf = np.zeros(template.controller_buffer_size(n, self._nz, self._nw))
        z, work, est, pend, tau = template.controller_views(self._buf, n, self._nz,
                                                            self._nw)[:5]
        self.state = ControllerState(z, est, pend, tau, work=work)
        self._no_qdd = np.zeros(n)
        self._needs_qdd = self._nz > 0 and self.deployment.acceleration == "plant"
        self._fn = None  # the engine's controller_update, resolved by the first update

    @classmethod
    def from_scenario(cls, scenario) -> Controller:
        """The controller of a sampled scenario (``simulation.control_period > 0``), with its
        law, gains, nominal model, deployment (``[simulation] saturate`` folded in) and
        reference, as :func:`smcarm.engine.prepare.prepare` assembles them."""
        if not scenario.sim.control_period > 0:
            raise ScenarioError("a Controller needs a sampled scenario "
                                "(simulation.control_period > 0)", scenario.source,
                                "simulation.control_period")
        from .engine.prepare import prepare

        p = prepare(scenario)
        return cls(scenario.law, scenario.gains, scenario.nominal, scenario.sim.control_period,
                   p.deployment, scenario.reference)

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.nominal.n

    @property
    def needs_acceleration(self) -> bool:
        """Whether :meth:`update` needs ``qdd``: a law with states and no estimator
        (``deployment.acceleration = "plant"``)."""
        return self._needs_qdd

    def __repr__(self) -> str:
        return (f"<Controller {self.law.key} n={self.n} P={self.period:g} s "
                f"nominal={self.nominal.name}>")

    def reset(self, q0: np.ndarray | None = None, t0: float = 0.0) -> None:
        """Activate: clear the law's states, the estimator and the actuator memory.

        ``q0`` and ``t0`` are where the loop starts; the integrals start empty, as in the
        simulator.
        """
        st = self.state
        st.z[:] = 0.0
        st.estimator[:] = 0.0
        st.pending[:] = 0.0
        st.tau[:] = 0.0
        st.work[:] = np.nan
        st.first = True
        st.t_last = float(t0) if q0 is None else math.nan

    def update(self, t: float, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray | None = None,
               dq_ref: np.ndarray | None = None, qdd_ref: np.ndarray | None = None,
               qdd: np.ndarray | None = None) -> np.ndarray:
        """One control period: the torque to apply from now until the next update.

        Parameters
        ----------
        t : float
            Time [s].
        q, dq : ndarray (n,)
            Measured joint positions and velocities (float64, contiguous: nothing is copied).
        q_ref, dq_ref, qdd_ref : ndarray (n,), optional
            The reference; taken from the controller's reference when omitted.
        qdd : ndarray (n,), optional
            Joint acceleration for the law's states when ``deployment.acceleration`` is
            ``"plant"`` (required then, for laws with states); ignored with an estimator.

        Returns
        -------
        ndarray (n,)
            The torque, in a buffer the next call overwrites (copy it to keep it).
        """
        if q_ref is None:
            if self.reference is None:
                raise ValueError("update() needs q_ref, dq_ref, qdd_ref: this controller has "
                                 "no reference")
            q_ref, dq_ref, qdd_ref = (a[0] for a in self.reference.sample(np.array([t])))
        if qdd is None:
            if self._needs_qdd:
                raise ValueError(f"{self.law.label} needs the joint acceleration: pass qdd, or "
                                 "configure an estimator (deployment.acceleration)")
            qdd = self._no_qdd
        st = self.state
        args = (st.first, float(t), q, dq, q_ref, dq_ref, qdd_ref, qdd, self.nominal.params,
                self.gains, self._dep_i, self._dep_f, self.period, self._buf, self._nz,
                self._nw, self._inp)
        if self._fn is not None:
            self._fn(*args)
        else:  # first call: compile (or fall back to the Python path), then keep the function
            M_k, bias_k = self.nominal.mass_matrix_kernel, self.nominal.bias_kernel
            call("controller_update", M_k, bias_k, self.law, *args)
            self._fn = closed_loop(M_k, bias_k, self.law).controller_update
        st.first = False
        st.t_last = float(t)
        return st.tau

    def get_state(self) -> dict:
        """A copy of the carried state (for checkpointing), as plain arrays and numbers."""
        st = self.state
        return {"z": st.z.copy(), "estimator": st.estimator.copy(),
                "pending": st.pending.copy(), "tau": st.tau.copy(), "work": st.work.copy(),
                "first": st.first, "t_last": st.t_last}

    def set_state(self, state: Mapping) -> None:
        """Restore a state from :meth:`get_state` (shapes are checked)."""
        st = self.state
        for name in ("z", "estimator", "pending", "tau", "work"):
            dst = getattr(st, name)
            src = np.asarray(state[name], dtype=float)
            if src.shape != dst.shape:
                raise ValueError(f"state {name!r}: expected shape {dst.shape}, got {src.shape}")
            dst[...] = src
        st.first = bool(state["first"])
        st.t_last = float(state["t_last"])

    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        d["law"] = self.law.key  # laws hold compiled kernels: pickle the name, look it up again
        d["_fn"] = None
        d["state"] = (self.state.first, self.state.t_last)  # its arrays are views of _buf
        return d

    def __setstate__(self, d: dict) -> None:
        from .controllers import get_law

        d["law"] = get_law(d["law"])
        first, t_last = d.pop("state")
        self.__dict__.update(d)
        z, work, est, pend, tau = template.controller_views(self._buf, self.n, self._nz,
                                                            self._nw)[:5]
        self.state = ControllerState(z, est, pend, tau, first, t_last, work)

"""A control law as an object for a real control loop.

The lifecycle follows ros2_control's controllers (``on_configure``, ``on_activate``,
``update(time, period)``) in Python terms:

* **configure**: :class:`Controller` ``(law, gains, nominal, period, …)`` or
  :meth:`Controller.from_scenario`; gains are validated and packed, every buffer is allocated;
* **activate**: :meth:`Controller.reset` ``(q0, t0)``: states, estimator and actuator memory
  cleared;
* **update**: :meth:`Controller.update` ``(t, q, q̇, q_ref, q̇_ref, q̈_ref[, q̈])`` once per period,
  returning the torque to send. It checks its input first (a refused call changes no state)
  and allocates nothing, given the reference or sampling its own.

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
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from smcarm.engine import template
from smcarm.engine.cache import call, closed_loop
from smcarm.engine.deployment import Deployment
from smcarm.engine.prepare import acceleration_supply, check_law
from smcarm.errors import ScenarioError
from smcarm.laws.base import ControlLaw
from smcarm.robots.base import RobotModel

#: Default accepted deviation of the time between updates from the period (a fraction of it).
JITTER = 0.1

_ND = np.ndarray
_F64 = np.dtype(np.float64)
# NumPy's NPY_ARRAY_C_CONTIGUOUS | ALIGNED | WRITEABLE bits of ``a.flags.num``: what Numba's
# array type depends on besides dtype and ndim (another layout, a read-only or an unaligned
# array would compile a new specialization of the update)
_FLAGS = 0x001 | 0x100 | 0x400
_UPDATE_ARRAYS = ("q", "dq", "q_ref", "dq_ref", "qdd_ref", "qdd")


def _describe(a) -> str:
    """``a`` in a few words for an error message: type, dtype, shape and layout."""
    if isinstance(a, np.ndarray):
        what = [f"{a.dtype} array of shape {a.shape}"]
        if not a.flags.c_contiguous:
            what.append("not C-contiguous")
        if not a.flags.writeable:
            what.append("read-only")
        if not a.flags.aligned:
            what.append("unaligned")
        return ", ".join(what)
    r = repr(a)
    return f"{type(a).__name__} {r if len(r) <= 60 else r[:57] + '...'}"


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
        Lets :meth:`update` be called without the reference. A reference that also has
        ``sample_into(t, out)`` (the shipped joint-space ones and the planar circle; ``out``: a
        flat buffer of ``3 n`` floats, see :mod:`smcarm.scenario.references`) is sampled into a
        preallocated buffer, without allocating.
    jitter : float
        Accepted deviation of the time between two updates from ``period``, as a fraction of
        it (default :data:`JITTER`, 10 %).
    """

    def __init__(self, law: ControlLaw, gains: Mapping | np.ndarray, nominal: RobotModel,
                 period: float, deployment: Deployment | None = None, reference=None,
                 jitter: float = JITTER):
        if not (isinstance(period, int | float) and period > 0 and math.isfinite(period)):
            raise ScenarioError(f"expected a control period > 0 s, got {period!r}",
                                field="period")
        if not (isinstance(jitter, int | float) and 0 <= jitter < 1):
            raise ScenarioError(f"expected a period jitter tolerance in [0, 1) (a fraction of "
                                f"the period), got {jitter!r}", field="jitter")
        n = nominal.n
        self.law = law
        self.nominal = nominal
        self.period = float(period)
        self.deployment = deployment or Deployment()
        self.reference = reference
        self.gains = (np.ascontiguousarray(gains, dtype=float) if isinstance(gains, np.ndarray)
                      else law.pack(dict(gains), n))
        # the law's first-run check and its own checks of this loop (no q0 yet: reset's)
        check_law(law, self.gains, self.period, nominal, None)
        self._dep_i, self._dep_f = self.deployment.pack(n, self.period)
        self._dep_i = acceleration_supply(law, self._dep_i)  # no estimate for a law without q̈
        self._nz, self._nw = law.states_per_joint * n, law.work_size(n)
        self._inp = law.input_offsets(n)
        self._buf = np.zeros(template.controller_buffer_size(n, self._nz, self._nw))
        z, work, est, pend, tau = template.controller_views(self._buf, n, self._nz,
                                                            self._nw)[:5]
        self.state = ControllerState(z, est, pend, tau, work=work)
        self._no_qdd = np.zeros(n)
        # q̈ is asked for only where the law declares it reads it (ControlLaw.reads)
        self._needs_qdd = law.reads_qdd and self.deployment.acceleration == "plant"
        self._fn = None  # the engine's controller_update, resolved by the first update
        self.jitter = float(jitter)
        self._shape = (n,)
        self._active = False  # set by reset (or set_state): update refuses to run before
        self._t0 = 0.0
        # the own reference is sampled into these rows (allocation-free where the reference
        # has a sample_into; see smcarm.scenario.references)
        self._ref = np.zeros((3, n))
        self._ref_rows = (self._ref[0], self._ref[1], self._ref[2])
        self._ref_flat = memoryview(self._ref.reshape(-1))  # item writes: 3x faster than NumPy's
        self._sample_into = getattr(reference, "sample_into", None)
        self._tail = self._compiled_tail()

    @classmethod
    def from_scenario(cls, scenario) -> Controller:
        """The controller of a sampled scenario (``simulation.control_period > 0``), with its
        law, gains, nominal model, deployment (``[simulation] saturate`` folded in) and
        reference, as :func:`smcarm.engine.prepare.prepare` assembles them."""
        if not scenario.sim.control_period > 0:
            raise ScenarioError("a Controller needs a sampled scenario "
                                "(simulation.control_period > 0)", scenario.source,
                                "simulation.control_period")
        from smcarm.engine.prepare import prepare

        p = prepare(scenario)
        return cls(scenario.law, scenario.gains, scenario.nominal, scenario.sim.control_period,
                   p.deployment, scenario.reference)

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.nominal.n

    @property
    def needs_acceleration(self) -> bool:
        """Whether :meth:`update` needs ``qdd``: a law that reads the joint acceleration
        (``law.reads_qdd``, see ``law.signals``) and no estimator
        (``deployment.acceleration = "plant"``)."""
        return self._needs_qdd

    def __repr__(self) -> str:
        return (f"<Controller {self.law.key} n={self.n} P={self.period:g} s "
                f"nominal={self.nominal.name}>")

    def reset(self, q0: np.ndarray | None = None, t0: float = 0.0) -> None:
        """Activate: clear the law's states, the estimator and the actuator memory.

        Parameters
        ----------
        q0 : ndarray (n,), optional
            Where the loop starts (checked: ``n`` finite numbers); the integrals start empty,
            as in the simulator.
        t0 : float
            Time of activation: the first :meth:`update` may not come before it.

        Raises
        ------
        ValueError
            ``q0`` of another length, or not finite; ``t0`` not a finite number. Nothing is
            changed then.
        """
        if q0 is not None:
            a = np.asarray(q0)
            if a.shape != self._shape or a.dtype.kind not in "iuf" or not np.all(
                    np.isfinite(a)):
                raise ValueError(f"reset(): q0: expected {self.n} finite numbers (one per "
                                 f"joint), got {_describe(q0)}")
        if isinstance(t0, bool) or not isinstance(t0, numbers.Real) or not math.isfinite(t0):
            raise ValueError(f"reset(): t0: expected a finite time in s, got {_describe(t0)}")
        st = self.state
        st.z[:] = 0.0
        st.estimator[:] = 0.0
        st.pending[:] = 0.0
        st.tau[:] = 0.0
        st.work[:] = np.nan
        st.first = True
        st.t_last = math.nan
        self._t0 = float(t0)
        self._active = True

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
            ``"plant"`` (required then for a law that reads it, :attr:`needs_acceleration`);
            ignored with an estimator.

        Returns
        -------
        ndarray (n,)
            The torque, in a buffer the next call overwrites (copy it to keep it).

        Raises
        ------
        ValueError
            Before :meth:`reset`; ``t`` not finite, before ``reset``'s ``t0``, or not one
            period after the last update within ``jitter`` (time going backwards, a repeated
            or a missed period); an array that is not a float64, C-contiguous, aligned,
            writable array of shape ``(n,)``, or that holds a NaN or an infinity; ``qdd``
            missing where the law needs it. A refused call changes no state.
        """
        # Every check runs before anything is written, so a refused call changes no state.
        # Wrong types, dtypes or layouts would make Numba compile a new specialization (2-3 s)
        # or fail with a long TypingError; a wrong length reads out of bounds or, in the RNEA's
        # parent walk, never ends. Finiteness is checked by the compiled function itself,
        # before it writes anything (a NumPy reduction per array costs more than the update).
        if not self._active:
            raise ValueError("update() before reset(): call reset(q0, t0) to activate the "
                             "controller")
        if type(t) is not float:
            if isinstance(t, bool) or not isinstance(t, numbers.Real):
                raise ValueError(f"update(): t: expected a finite time in s, got "
                                 f"{_describe(t)}")
            t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"update(): t: expected a finite time in s, got {t!r}")
        st = self.state
        P = self.period
        if st.first:
            if not t >= self._t0 - self.jitter * P:
                raise ValueError(f"update(): t = {t!r} s: expected a time not before reset's "
                                 f"t0 = {self._t0!r} s")
        elif not abs(t - st.t_last - P) <= self.jitter * P:
            raise ValueError(
                f"update(): t = {t!r} s comes {t - st.t_last!r} s after the last update: "
                f"expected the period {P!r} s within {self.jitter:.0%} (a missed or "
                f"repeated period, or time going backwards; reset() to start again)")
        # one expression per array, no helper call: this runs every period (measured by
        # benchmarks/bench_controller.py)
        shape = self._shape
        if not (type(q) is _ND and q.dtype is _F64 and q.shape == shape
                and q.flags.num & _FLAGS == _FLAGS):
            raise ValueError(self._expected("q", q))
        if not (type(dq) is _ND and dq.dtype is _F64 and dq.shape == shape
                and dq.flags.num & _FLAGS == _FLAGS):
            raise ValueError(self._expected("dq", dq))
        if q_ref is None:
            if dq_ref is not None or qdd_ref is not None:
                raise ValueError("update(): pass q_ref, dq_ref and qdd_ref together, or none")
            if self.reference is None:
                raise ValueError("update() needs q_ref, dq_ref, qdd_ref: this controller has "
                                 "no reference")
            if self._sample_into is not None:
                self._sample_into(t, self._ref_flat)
            else:  # a reference without sample_into: sample one time (allocates)
                for row, a in zip(self._ref, self.reference.sample(np.array([t])),
                                  strict=True):
                    row[:] = a[0]
            q_ref, dq_ref, qdd_ref = self._ref_rows
        else:
            if not (type(q_ref) is _ND and q_ref.dtype is _F64 and q_ref.shape == shape
                    and q_ref.flags.num & _FLAGS == _FLAGS):
                raise ValueError(self._expected("q_ref", q_ref))
            if not (type(dq_ref) is _ND and dq_ref.dtype is _F64 and dq_ref.shape == shape
                    and dq_ref.flags.num & _FLAGS == _FLAGS):
                raise ValueError(self._expected("dq_ref", dq_ref))
            if not (type(qdd_ref) is _ND and qdd_ref.dtype is _F64 and qdd_ref.shape == shape
                    and qdd_ref.flags.num & _FLAGS == _FLAGS):
                raise ValueError(self._expected("qdd_ref", qdd_ref))
        if qdd is None:
            if self._needs_qdd:
                raise ValueError(f"{self.law.label} needs the joint acceleration: pass qdd, or "
                                 "configure an estimator (deployment.acceleration)")
            qdd = self._no_qdd
        elif not (type(qdd) is _ND and qdd.dtype is _F64 and qdd.shape == shape
                  and qdd.flags.num & _FLAGS == _FLAGS):
            raise ValueError(self._expected("qdd", qdd))
        fn = self._fn
        if fn is not None:
            bad = fn(st.first, t, q, dq, q_ref, dq_ref, qdd_ref, qdd, *self._tail)
        else:  # first call: compile (or fall back to the Python path), then keep the function
            M_k, bias_k = self.nominal.mass_matrix_kernel, self.nominal.bias_kernel
            bad = call("controller_update", M_k, bias_k, self.law, st.first, t, q, dq, q_ref,
                       dq_ref, qdd_ref, qdd, *self._tail)
            cl = closed_loop(M_k, bias_k, self.law)
            self._fn = cl.module.controller_update
            self._tail = self._tail + (cl.law,)  # the law's kernels: the update's last argument
        if bad:
            name = _UPDATE_ARRAYS[bad - 1]
            value = (q, dq, q_ref, dq_ref, qdd_ref, qdd)[bad - 1]
            own = " (sampled from the controller's reference)" if (
                bad in (3, 4, 5) and q_ref is self._ref_rows[0]) else ""
            raise ValueError(f"update(): {name}{own}: expected finite numbers, got "
                             f"{np.array2string(value, precision=4)}")
        st.first = False
        st.t_last = t
        return st.tau

    def _compiled_tail(self) -> tuple:
        # the compiled update's arguments that do not change between calls, gathered once
        from smcarm.engine.prepare import law_parameters

        return (law_parameters(self.law, self.nominal), self.gains, self._dep_i, self._dep_f,
                self.period,
                self._buf, self._nz, self._nw, self._inp)

    def _expected(self, name: str, a) -> str:
        return (f"update(): {name}: expected a float64 array of shape ({self.n},), "
                f"C-contiguous, aligned and writable, got {_describe(a)}")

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
        self._active = True  # a restored checkpoint continues a started loop

    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        d["law"] = self.law.key  # laws hold compiled kernels: pickle the name, look it up again
        d["_fn"] = None
        d["state"] = (self.state.first, self.state.t_last)  # its arrays are views of _buf
        for k in ("_ref_rows", "_ref_flat", "_sample_into", "_tail"):
            del d[k]  # views, a memoryview, a bound method: rebuilt on load
        return d

    def __setstate__(self, d: dict) -> None:
        from smcarm.laws import get_law

        d["law"] = get_law(d["law"])
        first, t_last = d.pop("state")
        self.__dict__.update(d)
        z, work, est, pend, tau = template.controller_views(self._buf, self.n, self._nz,
                                                            self._nw)[:5]
        self.state = ControllerState(z, est, pend, tau, first, t_last, work)
        self._ref_rows = (self._ref[0], self._ref[1], self._ref[2])
        self._ref_flat = memoryview(self._ref.reshape(-1))
        self._sample_into = getattr(self.reference, "sample_into", None)
        self._tail = self._compiled_tail()

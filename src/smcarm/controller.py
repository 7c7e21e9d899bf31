"""A control law as an object for a real control loop.

The lifecycle follows ros2_control's controllers (``on_configure``, ``on_activate``,
``update(time, period)``, ``on_deactivate``, ``on_cleanup``) in Python terms:

* **construct**: :class:`Controller` ``(law, gains, nominal, period, …)`` or
  :meth:`Controller.from_scenario`; gains are validated and packed, every buffer is allocated
  (lifecycle ``"unconfigured"``);
* **configure**: :meth:`Controller.configure` compiles or loads the compiled update and runs
  one dry control instant on scratch state, so that the first :meth:`~Controller.update`
  costs what the others cost (``"inactive"``; :meth:`~Controller.activate` does it when it
  was not done);
* **activate**: :meth:`Controller.activate` ``(q0, t0)`` (alias :meth:`Controller.reset`):
  states, estimator, actuator memory and the missed-period count cleared (``"active"``);
* **update**: :meth:`Controller.update` ``(t, q, q̇, q_ref, q̇_ref, q̈_ref[, q̈])`` once per
  period, returning the torque to send. It checks its input first and never returns a
  non-finite torque: a refused call changes no state. It allocates nothing, given the
  reference or sampling its own;
* **deactivate** (:meth:`Controller.deactivate`, back to ``"inactive"``: ``update`` refused)
  and **cleanup** (:meth:`Controller.cleanup`, back to ``"unconfigured"``).

``update`` calls the same engine functions as the simulator's sampled mode
(:func:`smcarm.engine.template.control_torque` and :func:`~smcarm.engine.template.control_states`):
the law's torque from the nominal model at the measured state, the actuator of ``[deployment]``
(one-sample delay, saturation, rate limit), the acceleration estimate (filtered difference or
Levant) and the conditional-integration anti-windup, then one Euler step of the law's states over
the period. So "simulate with ``control_period = P``" and "call ``update`` every ``P``" are the
same computation (tests/test_controller.py checks it to 1e-12).

An update that does not come one period after the last (within ``jitter``) is, by default,
computed over the interval that really elapsed, and counted (:attr:`Controller.missed_periods`,
one :class:`MissedPeriodWarning` per activation); ``strict=True`` raises instead. Time going
backwards and a gap of more than ``max_gap`` periods are errors either way.

The sensor side of ``[deployment]`` (noise, encoder quantization) is the plant's business: in a
real loop the measurements arrive as they are.
"""

from __future__ import annotations

import math
import numbers
import warnings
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
#: Default longest interval between two updates, in periods, that the default missed-period
#: policy integrates the law's states over; a longer one means the loop stalled (an error).
MAX_GAP = 20.0
#: Magnitude of an input [rad, rad/s, rad/s²] beyond which it is named as the cause when the
#: torque comes out non-finite (no arm's joint reaches it; the law's products overflow long after)
INPUT_BOUND = 1e6
#: Dry updates that :meth:`Controller.configure` runs (and undoes): enough for the interpreter
#: to specialize ``update``'s code (benchmarks/bench_controller.py measures the first update)
DRY_INSTANTS = 10
#: The lifecycle states, in order (``Controller.lifecycle``)
LIFECYCLE = ("unconfigured", "inactive", "active")

_ND = np.ndarray
_F64 = np.dtype(np.float64)
# NumPy's NPY_ARRAY_C_CONTIGUOUS | ALIGNED | WRITEABLE bits of ``a.flags.num``: what Numba's
# array type depends on besides dtype and ndim (another layout, a read-only or an unaligned
# array would compile a new specialization of the update)
_FLAGS = 0x001 | 0x100 | 0x400
_UPDATE_ARRAYS = ("q", "dq", "q_ref", "dq_ref", "qdd_ref", "qdd")
# positions in the compiled update's constant arguments (_compiled_tail) of the packed
# deployment and the period (an off-period update passes its own), and of the buffer
_DEP_F, _PERIOD, _BUF = 3, 4, 5


class MissedPeriodWarning(RuntimeWarning):
    """An update came off its period and the controller went on over the elapsed time
    (issued once per activation; :attr:`Controller.missed_periods` counts the periods)."""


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
    work, zdot : ndarray
        The law's memo, and the derivative of its states that the last update stepped them by
        (what an update off the period catches up with).
    missed_periods : int
        Periods missed since activation (see :attr:`Controller.missed_periods`).
    off_period : int
        Updates since activation computed over an interval other than the period (late or
        early beyond the jitter tolerance).
    warned : bool
        Whether the :class:`MissedPeriodWarning` of this activation was given.
    """

    z: np.ndarray
    estimator: np.ndarray
    pending: np.ndarray
    tau: np.ndarray
    first: bool = True
    t_last: float = math.nan
    work: np.ndarray = field(default=None, repr=False)  # the law's scratch (memo)
    zdot: np.ndarray = field(default=None, repr=False)  # the last update's ż (its Euler step)
    missed_periods: int = 0
    off_period: int = 0
    warned: bool = False

    #: the scalar fields, as :meth:`Controller.get_state` names them
    SCALARS = ("first", "t_last", "missed_periods", "off_period", "warned")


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
        it (default :data:`JITTER`, 10 %). Within it, the update is one period.
    strict : bool
        Missed-period policy. ``False`` (default): an update outside the jitter tolerance is
        computed over the interval that really elapsed, and counted (:attr:`missed_periods`,
        one :class:`MissedPeriodWarning` per activation). ``True``: it is refused.
    max_gap : float
        Longest interval between two updates, in periods, that the default policy integrates
        over (default :data:`MAX_GAP`); a longer one is refused in either mode.
    """

    def __init__(self, law: ControlLaw, gains: Mapping | np.ndarray, nominal: RobotModel,
                 period: float, deployment: Deployment | None = None, reference=None,
                 jitter: float = JITTER, strict: bool = False, max_gap: float = MAX_GAP):
        if not (isinstance(period, int | float) and period > 0 and math.isfinite(period)):
            raise ScenarioError(f"expected a control period > 0 s, got {period!r}",
                                field="period")
        if not (isinstance(jitter, int | float) and 0 <= jitter < 1):
            raise ScenarioError(f"expected a period jitter tolerance in [0, 1) (a fraction of "
                                f"the period), got {jitter!r}", field="jitter")
        if not isinstance(strict, bool):
            raise ScenarioError(f"expected strict = True or False, got {strict!r}",
                                field="strict")
        if not (isinstance(max_gap, int | float) and not isinstance(max_gap, bool)
                and 1 + jitter < max_gap < math.inf):
            raise ScenarioError(f"expected max_gap, the longest interval between updates in "
                                f"periods, as a finite number > 1 + jitter = {1 + jitter:g}, "
                                f"got {max_gap!r}", field="max_gap")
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
        self._no_qdd = np.zeros(n)
        # q̈ is asked for only where the law declares it reads it (ControlLaw.reads)
        self._needs_qdd = law.reads_qdd and self.deployment.acceleration == "plant"
        self.jitter = float(jitter)
        self.strict = strict
        self.max_gap = float(max_gap)
        self._shape = (n,)
        self._stage = 0  # index in LIFECYCLE: update runs only when active
        self._t0 = 0.0
        # the own reference is sampled into these rows (allocation-free where the reference
        # has a sample_into; see smcarm.scenario.references)
        self._ref = np.zeros((3, n))
        self._bind(ControllerState(*(np.empty(0),) * 4))

    def _bind(self, old: ControllerState) -> None:
        """The state's views of ``_buf`` (its scalars taken from ``old``), the own reference's
        rows, the memoryviews that save and check the carried state, the compiled call's
        constant arguments: what a pickle cannot hold."""
        n, nz, nw = self.n, self._nz, self._nw
        views = template.controller_views(self._buf, n, nz, nw)
        z, work, est, pend, tau, dz = views[:5] + views[13:14]
        self.state = ControllerState(z, est, pend, tau, work=work, zdot=dz,
                                     **{k: getattr(old, k) for k in ControllerState.SCALARS})
        # what update carries is the buffer's head, z | work | estimator | pending | tau;
        # the whole buffer is saved before each compiled call and restored when the result is
        # not finite (the scratch too: its dz is the last update's ż, see _catch_up). The work
        # (memo) is NaN after a reset, so the finiteness check skips it.
        carried = z.size + work.size + est.size + pend.size + tau.size
        assert np.shares_memory(tau, self._buf[carried - n:carried])  # the order above
        self._buf_mv = memoryview(self._buf)
        self._saved_mv = memoryview(np.empty(self._buf.size))
        self._dz = dz
        self._z_mv = memoryview(self._buf[:nz])
        self._rest_mv = memoryview(self._buf[nz + nw:carried])
        self._ref_rows = (self._ref[0], self._ref[1], self._ref[2])
        self._ref_flat = memoryview(self._ref.reshape(-1))  # item writes: 3x faster than NumPy's
        self._sample_into = getattr(self.reference, "sample_into", None)
        self._fn = None  # the engine's controller_update, resolved by configure
        self._tail = self._compiled_tail()

    @classmethod
    def from_scenario(cls, scenario, **options) -> Controller:
        """The controller of a sampled scenario (``simulation.control_period > 0``), with its
        law, gains, nominal model, deployment (``[simulation] saturate`` folded in) and
        reference, as :func:`smcarm.engine.prepare.prepare` assembles them. ``options``:
        ``jitter``, ``strict``, ``max_gap`` (see :class:`Controller`)."""
        if not scenario.sim.control_period > 0:
            raise ScenarioError("a Controller needs a sampled scenario "
                                "(simulation.control_period > 0)", scenario.source,
                                "simulation.control_period")
        from smcarm.engine.prepare import prepare

        p = prepare(scenario)
        return cls(scenario.law, scenario.gains, scenario.nominal, scenario.sim.control_period,
                   p.deployment, scenario.reference, **options)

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

    @property
    def lifecycle(self) -> str:
        """``"unconfigured"``, ``"inactive"`` (configured) or ``"active"`` (updates run)."""
        return LIFECYCLE[self._stage]

    @property
    def missed_periods(self) -> int:
        """Periods missed since activation: an update ``dt`` after the last one, later than the
        jitter tolerance, counts ``max(1, round(dt / P) − 1)``."""
        return self.state.missed_periods

    @property
    def off_period_updates(self) -> int:
        """Updates since activation computed over an interval other than the period (late, or
        early beyond the jitter tolerance)."""
        return self.state.off_period

    def __repr__(self) -> str:
        return (f"<Controller {self.law.key} n={self.n} P={self.period:g} s "
                f"nominal={self.nominal.name} {self.lifecycle}>")

    # ---- lifecycle --------------------------------------------------------------------------

    def configure(self) -> Controller:
        """Compile (or load from the disk cache) the update and run dry control instants, so
        that the first :meth:`update` costs what the others cost.

        The first instant resolves the compiled function on a scratch buffer; then
        :data:`DRY_INSTANTS` updates run through :meth:`update` itself (its Python side warms
        up too: the interpreter specializes a function's code over its first calls), at the
        times ``k P``, with zeros for the measurements (and the reference, unless the
        controller has its own, which is sampled then). Their numbers are not used, and
        everything they wrote is put back: the state, the counts and the lifecycle are exactly
        as before. A no-op when already configured. Returns the controller.
        """
        if self._stage > 0:
            return self
        zero = np.zeros(self.n)
        tail = self._tail[:_BUF] + (np.zeros_like(self._buf),) + self._tail[_BUF + 1:]
        M_k, bias_k = self.nominal.mass_matrix_kernel, self.nominal.bias_kernel
        # zeros may be a singular point of a law (a fractional power of 0), which only the
        # Python path could raise on
        with np.errstate(all="ignore"):
            try:
                call("controller_update", M_k, bias_k, self.law, True, 0.0, *(zero,) * 6,
                     *tail)
            except ArithmeticError:
                pass
        cl = closed_loop(M_k, bias_k, self.law)
        self._fn = cl.module.controller_update
        self._tail = self._tail + (cl.law,)  # the law's kernels: the update's last argument
        self._stage = 1
        self._dry_run(zero)
        return self

    def _dry_run(self, zero: np.ndarray) -> None:
        st = self.state
        buf, ref, t0 = self._buf.copy(), self._ref.copy(), self._t0
        scalars = {k: getattr(st, k) for k in ControllerState.SCALARS}
        passed = () if self.reference is not None else (zero, zero, zero)
        qdd = zero if self._needs_qdd else None
        try:
            self._stage, self._t0, st.first = 2, 0.0, True
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for k in range(DRY_INSTANTS):
                    try:
                        _UPDATE(self, k * self.period, zero, zero, *passed, qdd=qdd)
                    except (ValueError, ArithmeticError):
                        pass  # a refusal at zeros (or of the reference): its numbers are unused
        finally:
            self._buf[:] = buf
            self._ref[:] = ref
            for k, v in scalars.items():
                setattr(st, k, v)
            self._t0, self._stage = t0, 1

    def activate(self, q0: np.ndarray | None = None, t0: float = 0.0) -> None:
        """Activate: clear the law's states, the estimator, the actuator memory and the
        missed-period count (configuring first when not done).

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
        self.configure()
        st = self.state
        st.z[:] = 0.0
        st.estimator[:] = 0.0
        st.pending[:] = 0.0
        st.tau[:] = 0.0
        st.work[:] = np.nan
        st.zdot[:] = 0.0
        st.first = True
        st.t_last = math.nan
        st.missed_periods = st.off_period = 0
        st.warned = False
        self._t0 = float(t0)
        self._stage = 2

    def reset(self, q0: np.ndarray | None = None, t0: float = 0.0) -> None:
        """:meth:`activate` (the name of the loop's restart): see there."""
        self.activate(q0, t0)

    def deactivate(self) -> None:
        """Back to ``"inactive"``: :meth:`update` is refused until :meth:`activate`; the state
        stays as the last update left it (to inspect). A no-op when not active."""
        self._stage = min(self._stage, 1)

    def cleanup(self) -> None:
        """Back to ``"unconfigured"``: the compiled update is let go (deactivating first);
        :meth:`configure` or :meth:`activate` loads it again."""
        if self._stage > 0:
            self._stage = 0
            self._fn = None
            self._tail = self._compiled_tail()

    # ---- the period -------------------------------------------------------------------------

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
            The torque, in a buffer the next call overwrites (copy it to keep it). Always
            finite.

        Raises
        ------
        ValueError
            When not active (before :meth:`activate`/:meth:`reset`, after :meth:`deactivate`);
            ``t`` not finite, before ``activate``'s ``t0``, not after the last update (time
            going backwards or repeated), more than ``max_gap`` periods after it, or (with
            ``strict=True``) not one period after it within ``jitter``; an array that is not a
            float64, C-contiguous, aligned, writable array of shape ``(n,)``, or that holds a
            NaN or an infinity; ``qdd`` missing where the law needs it; a torque or a state
            that comes out non-finite (naming an input beyond :data:`INPUT_BOUND` when there
            is one). A refused call changes no state.
        """
        # Every check runs before anything is written, so a refused call changes no state.
        # Wrong types, dtypes or layouts would make Numba compile a new specialization (2-3 s)
        # or fail with a long TypingError; a wrong length reads out of bounds or, in the RNEA's
        # parent walk, never ends. Finiteness is checked by the compiled function itself,
        # before it writes anything (a NumPy reduction per array costs more than the update).
        if self._stage != 2:
            raise ValueError(f"update() before reset(): the controller is {self.lifecycle}; "
                             f"call reset(q0, t0) (activate) to start it")
        if type(t) is not float:
            if isinstance(t, bool) or not isinstance(t, numbers.Real):
                raise ValueError(f"update(): t: expected a finite time in s, got "
                                 f"{_describe(t)}")
            t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"update(): t: expected a finite time in s, got {t!r}")
        st = self.state
        P = self.period
        tail = self._tail
        if st.first:
            if not t >= self._t0 - self.jitter * P:
                raise ValueError(f"update(): t = {t!r} s: expected a time not before reset's "
                                 f"t0 = {self._t0!r} s")
        elif not abs(t - st.t_last - P) <= self.jitter * P:
            tail = self._off_period(t, t - st.t_last)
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
        self._saved_mv[:] = self._buf_mv  # the whole buffer: a memoryview copy, 0.1 µs
        off = tail is not self._tail
        if off:
            self._catch_up(t - st.t_last - self.period)
        bad = self._fn(st.first, t, q, dq, q_ref, dq_ref, qdd_ref, qdd, *tail)
        if bad:  # a non-finite input, found before the compiled call wrote anything
            self._buf_mv[:] = self._saved_mv  # (the catch-up did)
            name = _UPDATE_ARRAYS[bad - 1]
            value = (q, dq, q_ref, dq_ref, qdd_ref, qdd)[bad - 1]
            raise ValueError(f"update(): {name}{self._own(bad, q_ref)}: expected finite "
                             f"numbers, got {np.array2string(value, precision=4)}")
        if off:
            self._catch_up(self.period - (t - st.t_last))
        # a sum of the carried numbers is finite only if each one is (a NaN or an infinity
        # propagates): a few hundred ns, where NumPy's isfinite costs microseconds. A sum that
        # overflows from finite numbers is told apart by the exact check.
        if not math.isfinite(sum(self._z_mv) + sum(self._rest_mv)) and not self._finite():
            self._buf_mv[:] = self._saved_mv
            raise ValueError(self._non_finite(t, (q, dq, q_ref, dq_ref, qdd_ref, qdd)))
        if off:
            self._count_off_period(t, t - st.t_last)
        st.first = False
        st.t_last = t
        return st.tau

    def _catch_up(self, h: float) -> None:
        """Add ``h ż`` to the law's states (``ż``: the buffer's ``dz``, what the last compiled
        call stepped them by), for an update ``dt`` after the last one, ``dt ≠ P``.

        Each update steps the states by ``P ż`` (forward Euler over the coming period). Before
        the off-period update, ``h = dt − P``: the states then moved ``dt ż_last`` over the
        interval that really elapsed. After it, ``h = P − dt``: its own step, made over ``dt``
        (the compiled call's period then), goes back to ``P ż``, the next interval being
        expected to be a period again.
        """
        if self._nz:
            with np.errstate(all="ignore"):  # a non-finite ż: update's check refuses it next
                self.state.z += h * self._dz
    def _off_period(self, t: float, dt: float) -> tuple:
        """The compiled call's constant arguments for an update ``dt`` after the last one,
        outside the jitter tolerance: the deployment packed for ``dt`` and ``dt`` as the
        period, so that the acceleration estimator and the rate limit span the interval that
        elapsed (:meth:`_catch_up` does the law's states). Raises where the policy refuses
        it."""
        P = self.period
        why = ("time going backwards or repeated" if not dt > 0 else
               f"more than max_gap = {self.max_gap:g} periods: the loop stalled"
               if dt > self.max_gap * P else
               "a missed or early period, refused under strict=True" if self.strict else None)
        if why is not None:
            raise ValueError(f"update(): t = {t!r} s comes {dt!r} s after the last update: "
                             f"expected the period {P!r} s within {self.jitter:.0%} ({why}; "
                             f"reset() to start again)")
        _, dep_f = self.deployment.pack(self.n, dt)
        tail = list(self._tail)
        tail[_DEP_F], tail[_PERIOD] = dep_f, dt
        return tuple(tail)

    def _count_off_period(self, t: float, dt: float) -> None:
        st = self.state
        P = self.period
        missed = max(1, round(dt / P) - 1) if dt > P else 0
        st.missed_periods += missed
        st.off_period += 1
        if not st.warned:
            st.warned = True
            what = (f"{missed} missed period{'s' if missed > 1 else ''}" if missed else
                    "early")
            warnings.warn(f"smcarm.Controller: the update at t = {t:.6g} s came {dt:.3g} s "
                          f"after the last one (period {P:g} s, {what}); it went on over the "
                          f"elapsed time, as it will for the next ones without saying so: "
                          f"controller.missed_periods counts them (strict=True refuses them)",
                          MissedPeriodWarning, stacklevel=3)

    def _finite(self) -> bool:
        st = self.state
        return bool(np.all(np.isfinite(st.z)) and np.all(np.isfinite(st.estimator))
                    and np.all(np.isfinite(st.pending)) and np.all(np.isfinite(st.tau)))

    def _own(self, bad: int, q_ref) -> str:
        return (" (sampled from the controller's reference)"
                if bad in (3, 4, 5) and q_ref is self._ref_rows[0] else "")

    def _non_finite(self, t: float, arrays: tuple) -> str:
        """The one-line error of an update whose torque or state came out non-finite (after
        restoring the state; the tried numbers are in the buffer's scratch no more)."""
        for k, (name, a) in enumerate(zip(_UPDATE_ARRAYS, arrays, strict=True)):
            big = float(np.max(np.abs(a)))
            if big > INPUT_BOUND and not (name == "qdd" and a is self._no_qdd):
                return (f"update(): {name}{self._own(k + 1, arrays[2])}: expected magnitudes "
                        f"up to {INPUT_BOUND:g}, got {np.array2string(a, precision=4)}: "
                        f"the torque came out non-finite at t = {t!r} s (nothing was changed)")
        return (f"update(): {self.law.label} gave a non-finite torque or state from finite "
                f"inputs at t = {t!r} s (q = {np.array2string(arrays[0], precision=4)}); "
                f"nothing was changed: the controller holds the last update's state")

    def _compiled_tail(self) -> tuple:
        # the compiled update's arguments that do not change between calls, gathered once
        # (their order: _DEP_F, _PERIOD, _BUF)
        from smcarm.engine.prepare import law_parameters

        return (law_parameters(self.law, self.nominal), self.gains, self._dep_i, self._dep_f,
                self.period,
                self._buf, self._nz, self._nw, self._inp)

    def _expected(self, name: str, a) -> str:
        return (f"update(): {name}: expected a float64 array of shape ({self.n},), "
                f"C-contiguous, aligned and writable, got {_describe(a)}")

    # ---- checkpoints ------------------------------------------------------------------------

    def get_state(self) -> dict:
        """A copy of the carried state (for checkpointing), as plain arrays and numbers: the
        law's states, the estimator, the pending command, the torque, the law's memo, the
        last step's derivative, whether the next update is the first, the last update's time,
        the missed-period counts, the activation time and the lifecycle state."""
        st = self.state
        out = {name: getattr(st, name).copy() for name in _STATE_ARRAYS}
        out.update({k: getattr(st, k) for k in ControllerState.SCALARS})
        out.update(t0=self._t0, lifecycle=self.lifecycle)
        return out

    def set_state(self, state: Mapping) -> None:
        """Restore a state from :meth:`get_state` (everything is checked before anything is
        written), with its lifecycle state (configuring when it is configured or active)."""
        st = self.state
        keys = _STATE_ARRAYS + ControllerState.SCALARS + ("t0", "lifecycle")
        missing = [k for k in keys if k not in state]
        if missing:
            raise ValueError(f"set_state(): expected a state from get_state(), missing "
                             f"{', '.join(missing)}")
        arrays = {}
        for name in _STATE_ARRAYS:
            dst = getattr(st, name)
            src = np.asarray(state[name], dtype=float)
            if src.shape != dst.shape:
                raise ValueError(f"set_state(): {name}: expected shape {dst.shape}, got "
                                 f"{src.shape}")
            arrays[name] = src
        counts = (state["missed_periods"], state["off_period"])
        if not all(isinstance(c, numbers.Integral) and c >= 0 for c in counts):
            raise ValueError(f"set_state(): missed_periods, off_period: expected counts >= 0, "
                             f"got {counts!r}")
        if state["lifecycle"] not in LIFECYCLE:
            raise ValueError(f"set_state(): lifecycle: expected one of {LIFECYCLE}, got "
                             f"{state['lifecycle']!r}")
        stage = LIFECYCLE.index(state["lifecycle"])
        if stage:
            self.configure()
        else:
            self.cleanup()
        for name, src in arrays.items():
            getattr(st, name)[...] = src
        st.first, st.t_last = bool(state["first"]), float(state["t_last"])
        st.missed_periods, st.off_period = int(counts[0]), int(counts[1])
        st.warned = bool(state["warned"])
        self._t0 = float(state["t0"])
        self._stage = stage

    def __getstate__(self) -> dict:
        d = self.__dict__.copy()
        d["law"] = self.law.key  # laws hold compiled kernels: pickle the name, look it up again
        # the state's arrays are views of _buf; the rest is rebuilt by _bind (views,
        # memoryviews, a bound method, the compiled function)
        d["state"] = {k: getattr(self.state, k) for k in ControllerState.SCALARS}
        for k in ("_buf_mv", "_saved_mv", "_dz", "_z_mv", "_rest_mv", "_ref_rows",
                  "_ref_flat", "_sample_into", "_fn", "_tail"):
            del d[k]
        return d

    def __setstate__(self, d: dict) -> None:
        from smcarm.laws import get_law

        d["law"] = get_law(d["law"])
        scalars = d.pop("state")
        stage = d.pop("_stage")
        self.__dict__.update(d)
        self._stage = 0
        self._bind(ControllerState(*(np.empty(0),) * 4, **scalars))
        if stage:  # a configured controller comes back configured: its first update is cheap
            self.configure()
        self._stage = stage


# the update that configure's dry run warms: this function itself, whatever replaces the
# class attribute (a test's spy counts only the loop's calls)
_UPDATE = Controller.update
# the carried arrays of ControllerState, as get_state names them
_STATE_ARRAYS = ("z", "estimator", "pending", "tau", "work", "zdot")

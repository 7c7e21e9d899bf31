"""A closed-loop experiment as plain data: plant, nominal model, reference, one controller.

A :class:`Scenario` is what :func:`smcarm.simulate` runs. Scenario files (TOML) describe several
controllers on one setting; :func:`smcarm.load_scenarios` turns a file into one Scenario per
controller. Everything a run depends on is here, so two equal scenarios give equal results.
"""

from __future__ import annotations

import functools
import math
import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace

import numpy as np

from smcarm.analysis.metrics import DEFAULT_LOST, DEFAULT_STEP_TOL
from smcarm.engine.deployment import Deployment
from smcarm.engine.integrators import TABLEAUX
from smcarm.errors import ScenarioError
from smcarm.laws.base import ControlLaw
from smcarm.plant.terms import Plant
from smcarm.robots.base import RobotModel
from smcarm.scenario.references import TaskSpaceReference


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


#: Scenarios already checked: id → (weak reference, hold); kept outside the instance so that
#: ``Scenario(**sc.__dict__)`` still works.
_CHECKED: dict[int, tuple] = {}

#: Largest run accepted [bytes of its records and exogenous samples]: 4 GiB.
MAX_RUN_BYTES = 4 << 30
#: Below this many steps ``t_end / dt`` is exact enough to check for a whole number of steps.
_EXACT_STEPS = 1e15


def default_window(t_end: float) -> list[float]:
    """Metric window when ``[metrics] window`` is not given: ``[min(1, t_end/15), t_end]``.

    The paper scores its 15 s runs on [1, 15] s, leaving out the first second of start-up
    transient; a run of any other length is scored to its end, leaving out the same first second
    (or, under 15 s, the same first fifteenth of the run).
    """
    return [min(1.0, t_end / 15.0), float(t_end)]


def check_window(window, sim: SimOptions) -> None:
    """Refuse a metric window that does not fit the run ``sim`` (one line naming
    ``metrics.window``): ``0 <= t0 < t1 <= t_end`` and at least one step wide."""
    w0, w1 = (float(w) for w in window)
    if not (0.0 <= w0 < w1 <= sim.t_end + 1e-12):
        raise ScenarioError(f"expected a window 0 <= t0 < t1 <= t_end = {sim.t_end:g} s, got "
                            f"[{w0:g}, {w1:g}]; give with_sim(window=(t0, t1))",
                            field="metrics.window")
    if w1 - w0 < sim.dt * (1 - 1e-9):
        raise ScenarioError(f"expected a window of at least one step dt = {sim.dt:g} s, got "
                            f"[{w0:g}, {w1:g}]", field="metrics.window")


def check_timing(sim: SimOptions) -> tuple[float, int]:
    """Check ``sim`` without running anything; return ``(steps, hold)``.

    The one timing check: the loader, :meth:`Scenario.check` and so every entry (through
    :func:`smcarm.engine.prepare.prepare`) call it, and it is done once per distinct
    ``SimOptions`` (memoised; a refusal is not).

    ``steps = t_end / dt`` (a float: it may be astronomically large, the size check refuses it)
    and ``hold`` the number of steps per control period (0: continuous controller).

    Raises
    ------
    ScenarioError
        ``t_end`` or ``dt`` not finite and positive, ``dt > t_end``, ``t_end`` not a whole number
        of steps, ``control_period`` below ``dt``, above ``t_end`` or not a multiple of ``dt``.
    """
    try:
        return _check_timing(sim)
    except TypeError:  # unhashable options (an array where a number belongs)
        return _check_timing.__wrapped__(sim)


@functools.lru_cache(maxsize=64)
def _check_timing(sim: SimOptions) -> tuple[float, int]:
    t_end, dt, cp = float(sim.t_end), float(sim.dt), float(sim.control_period)
    if not (math.isfinite(t_end) and t_end > 0):
        raise ScenarioError(f"expected a finite t_end > 0, got {t_end:g}", field="simulation.t_end")
    if not (math.isfinite(dt) and dt > 0):
        raise ScenarioError(f"expected a finite dt > 0, got {dt:g}", field="simulation.dt")
    if sim.method not in TABLEAUX:
        raise ScenarioError(f"expected one of {sorted(TABLEAUX)}, got {sim.method!r}",
                            field="simulation.method")
    if dt > t_end:
        raise ScenarioError(f"dt = {dt:g} s is longer than t_end = {t_end:g} s",
                            field="simulation.dt")
    steps = t_end / dt
    if steps < _EXACT_STEPS:
        k = round(steps)
        if abs(k * dt - t_end) > 1e-9 * max(1.0, t_end):
            raise ScenarioError(f"t_end = {t_end:g} s is not a whole number of steps dt = "
                                f"{dt:g} s ({steps:.6g} steps)", field="simulation.t_end")
    if not (math.isfinite(cp) and cp >= 0):
        raise ScenarioError(f"expected a finite control_period >= 0, got {cp:g}",
                            field="simulation.control_period")
    hold = 0
    if cp > 0:
        if cp > t_end:
            raise ScenarioError(f"control_period = {cp:g} s is longer than t_end = {t_end:g} s",
                                field="simulation.control_period")
        hold = round(cp / dt)
        if hold < 1 or abs(hold * dt - cp) > 1e-9:
            what = "shorter than" if hold < 1 else "not a whole multiple of"
            raise ScenarioError(f"control_period = {cp:g} s is {what} dt = {dt:g} s",
                                field="simulation.control_period")
    return steps, hold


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
        The packed, validated gains ``(len(law.rows), n)``: the one record of the gains. Give
        either a mapping (name → a number or ``n`` numbers; packed by ``law.pack``, defaults
        filled in) or an array packed for ``law``; :attr:`gains_input` is derived from it. An
        array packed for another law (``replace(sc, law=other)`` keeping the old gains), of the
        wrong shape, or out of range is refused (:class:`ScenarioError`).
    sim : SimOptions
    q0_offset : ndarray
        Initial position minus ``q_ref(0)`` [rad] (default 0: start on the reference).
    dq0 : ndarray
        Initial joint velocity [rad/s] (default 0: at rest).
    window : tuple of float
        Metric evaluation window [s]; default :func:`default_window` of ``sim.t_end``. A window
        equal to that default follows the duration in :meth:`with_sim`.
    lost : tuple of float
        Window RMS tracking errors above which a run counts as ``lost``: joint [rad or m] and
        task space [m] (``[metrics] lost_joint``, ``lost_task``; :mod:`smcarm.analysis.metrics`).
    step_tol : float
        ``step_err`` above which a run is flagged step-dependent (``[metrics] step_tol``).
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
    sim: SimOptions = field(default_factory=SimOptions)
    q0_offset: np.ndarray | None = None
    dq0: np.ndarray | None = None
    window: tuple[float, float] | None = None
    lost: tuple[float, float] = DEFAULT_LOST
    description: str = ""
    source: str = "<scenario>"
    deployment: Deployment = field(default_factory=Deployment)
    step_tol: float = DEFAULT_STEP_TOL

    def __post_init__(self):
        n = self.plant.n
        object.__setattr__(self, "gains", _settle_gains(self.law, self.gains, n, self.source))
        if self.q0_offset is None:
            object.__setattr__(self, "q0_offset", np.zeros(n))
        if self.dq0 is None:
            object.__setattr__(self, "dq0", np.zeros(n))
        if self.window is None:
            object.__setattr__(self, "window", tuple(default_window(self.sim.t_end)))

    def __setstate__(self, state):
        # an unpickled scenario (a worker's) keeps its gains' tag: replacing its law is refused
        # as in the parent process
        self.__dict__.update(state)
        _tag(self.gains, self.law)

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.plant.n

    @property
    def gains_input(self) -> dict:
        """The gains by name, derived from :attr:`gains`: every gain the law declares
        (defaults included), a float where all joints share it, else a list of ``n`` floats.
        What ``scenario.toml`` writes and :meth:`with_gains` starts from."""
        return unpack_gains(self.law, self.gains)

    def __repr__(self) -> str:
        # the generated repr prints every array and Numba dispatcher (kilobytes); one line is
        # what a notebook or a log needs
        sim = self.sim
        cp = f", control_period={sim.control_period:g}" if sim.control_period else ""
        dep = ", deployment" if self.deployment.active else ""
        return (f"Scenario({self.name!r}, {self.law.label}, robot={self.plant.model.name} "
                f"(n={self.n}), nominal_scale={self.nominal_scale:g}, "
                f"t_end={sim.t_end:g}, dt={sim.dt:g}, {sim.method}{cp}{dep}, "
                f"window=[{self.window[0]:g}, {self.window[1]:g}])")

    def record_bytes(self) -> float:
        """Memory a run of this scenario needs at least [bytes]: the records
        ``(N+1)·(4n + nz)·8`` plus the exogenous samples ``(N+1)·S·4n·8`` (reference and
        disturbance at the ``S`` stages of every step)."""
        n, nz = self.n, self.law.states_per_joint * self.n
        steps = float(self.sim.t_end) / float(self.sim.dt) + 1.0
        stages = TABLEAUX[self.sim.method].stages if self.sim.method in TABLEAUX else 1
        return steps * (4 * n + nz) * 8.0 + steps * stages * 4 * n * 8.0

    def check(self) -> int:
        """Every check that needs no simulation: timing (:func:`check_timing`), deployment
        options that need a sampled controller, and the memory a run would need
        (``MAX_RUN_BYTES``). Returns the steps per control period (0: continuous).

        Raises
        ------
        ScenarioError
            Naming the field (``simulation.t_end``, …); the loader adds the file.
        """
        done = _CHECKED.get(id(self))
        if done is not None and done[0]() is self:
            return done[1]  # a frozen scenario is checked once (loader, prepare, Controller)
        steps, hold = check_timing(self.sim)
        if self.deployment.active and hold == 0:
            raise ScenarioError("deployment options need a sampled controller: set "
                                "simulation.control_period > 0", field="deployment")
        need = self.record_bytes()
        if not need <= MAX_RUN_BYTES:
            many = f"{steps:.3g}" if math.isfinite(steps) else "more than 1e308"
            raise ScenarioError(f"t_end / dt = {many} steps would need {_size(need)} of memory "
                                f"for the run's records; the limit is {_size(MAX_RUN_BYTES)}: "
                                "shorten t_end or enlarge dt", field="simulation")
        _CHECKED[id(self)] = (weakref.ref(self), hold)
        weakref.finalize(self, _CHECKED.pop, id(self), None)
        return hold

    def with_gains(self, **gains) -> Scenario:
        """Copy with some gains changed (validated); the others keep their values."""
        return replace(self, gains={**self.gains_input, **gains})

    def with_law(self, law: str | ControlLaw, **gains) -> Scenario:
        """Copy with another controller: ``law`` (a registry name, ``"biftsmc+ndob"`` included,
        or a :class:`~smcarm.laws.ControlLaw`) at ``gains`` (by name, validated by the
        law's ``pack``; every gain the law needs).

        Raises
        ------
        ScenarioError
            Unknown law, a missing or unknown gain, a gain out of range.
        """
        if isinstance(law, str):
            from smcarm.laws.registry import get_law

            law = get_law(law, self.source, "law")
        return replace(self, law=law, gains=dict(gains))

    def with_deployment(self, **options) -> Scenario:
        """Copy with some :class:`~smcarm.engine.deployment.Deployment` fields changed (validated:
        a one-line :class:`ScenarioError` naming ``deployment.<field>``)."""
        unknown = sorted(set(options) - {f.name for f in fields(Deployment)})
        if unknown:
            raise ScenarioError(f"unknown deployment option {unknown[0]!r}",
                                field=f"deployment.{unknown[0]}")
        dep = replace(self.deployment, **options)
        dep.check_size(self.n)
        return replace(self, deployment=dep)

    def with_sim(self, window: tuple[float, float] | None = None, **options) -> Scenario:
        """Copy with some :class:`SimOptions` fields changed.

        The metric window follows: ``window`` when given; else a window equal to the default
        for the old ``t_end`` (:func:`default_window`, the shipped scenarios' ``[1, 15]`` at
        15 s) becomes the default for the new one; any other window is kept.

        Raises
        ------
        ScenarioError
            The window (given or kept) does not fit the new run (``metrics.window``).
        """
        sim = replace(self.sim, **options)
        if window is None:
            window = self.window
            if tuple(window) == tuple(default_window(self.sim.t_end)):
                window = default_window(sim.t_end)
        window = (float(window[0]), float(window[1]))
        check_window(window, sim)
        return replace(self, sim=sim, window=window)


#: Gain arrays a scenario holds: id → (weak reference, the law and its rows the array was packed
#: for), kept outside the array so that ``replace(sc, law=other)`` keeping the old array is caught.
_PACKED: dict[int, tuple] = {}


def _tag(arr: np.ndarray, law: ControlLaw) -> None:
    _PACKED[id(arr)] = (weakref.ref(arr), law, law.rows)
    weakref.finalize(arr, _PACKED.pop, id(arr), None)


def unpack_gains(law: ControlLaw, gains: np.ndarray) -> dict:
    """The named gains of an array packed by ``law.pack``: name → a float (all joints equal) or
    a list of floats per joint; derived rows are left out (``pack`` computes them again)."""
    out = {}
    for row, p in enumerate(law.params):
        vals = [float(x) for x in gains[row]]
        out[p.name] = vals[0] if all(v == vals[0] for v in vals) else vals
    return out


def _settle_gains(law: ControlLaw, gains, n: int, source: str) -> np.ndarray:
    """The scenario's packed gains from a mapping or an array (see :class:`Scenario`)."""
    prefix = f"laws.{law.key}"
    if isinstance(gains, Mapping):
        packed = law.pack(dict(gains), n, source, prefix)
        _tag(packed, law)
        return packed
    if not isinstance(gains, np.ndarray):
        raise ScenarioError(f"expected the gains as a mapping (name -> value) or an array packed "
                            f"by law.pack, got {type(gains).__name__}", source, prefix)
    known = _PACKED.get(id(gains))
    if known is not None and known[0]() is gains:
        if known[1] is law:
            return gains  # packed for this law already (with_sim, with_deployment, …)
        if known[2] != law.rows:  # the rows would mean other gains
            raise ScenarioError(f"the gains were packed for law {known[1].key!r} (gains "
                                f"{', '.join(known[1].gain_names)}), not for {law.key!r}: give "
                                f"the new law's gains, e.g. sc.with_law({law.key!r}, "
                                f"{', '.join(f'{k}=...' for k in law.gain_names)})", source, prefix)
        # same gains by name (a variant of the law): checked against its ranges below
    shape = (len(law.rows), n)
    if gains.shape != shape or not np.issubdtype(gains.dtype, np.number):
        raise ScenarioError(f"expected packed gains of shape {shape} (rows {', '.join(law.rows)}) "
                            f"for {law.label}, got {gains.dtype} {gains.shape}; pass a mapping "
                            "or law.pack(...)", source, prefix)
    packed = law.pack(unpack_gains(law, gains), n, source, prefix)
    if not np.array_equal(packed, gains):  # derived rows computed from other gains
        raise ScenarioError(f"the gains' derived rows ({', '.join(law.derived)}) do not follow "
                            f"from its gains; pass a mapping or law.pack(...)", source, prefix)
    _tag(packed, law)
    return packed


def _size(nbytes: float) -> str:
    """``4 GiB``, ``1.2e+07 GiB``: a byte count in plain words."""
    gib = nbytes / (1 << 30)
    if not math.isfinite(gib):
        return "more than 1e308 GiB"
    if gib >= 1e4:
        return f"{gib:.2g} GiB"
    return f"{gib:.3g} GiB" if gib >= 0.1 else f"{nbytes / (1 << 20):.3g} MiB"

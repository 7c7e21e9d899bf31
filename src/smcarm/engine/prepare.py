"""One assembly of a run: a scenario becomes a :class:`PreparedRun` once, and every way into a
closed loop (:func:`smcarm.simulate`, the MuJoCo plant, :meth:`smcarm.Controller.from_scenario`,
Monte Carlo workers, tuning trials) starts from it and ends in :func:`finish`.

:func:`prepare` checks the scenario (:meth:`smcarm.Scenario.check`: timing, deployment, memory),
then builds what the loop needs: the time grid, the exogenous samples (reference and
disturbance at every stage), the plant terms (friction coefficients), the torque cap of
``[simulation] saturate``, the controller's deployment (saturate folded in), the initial state
and the task space. :func:`finish` turns the loop's records into the one :class:`Result`, with
one :func:`~smcarm.analysis.metrics.run_status` (lost thresholds, limit columns).

This module imports no entry (simulator, controller, MuJoCo plant): they all import it.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, replace

import numpy as np

from smcarm.analysis.metrics import DEFAULT_LOST, DEFAULT_STEP_TOL, run_status
from smcarm.analysis.result import Result
from smcarm.engine.integrators import TABLEAUX, Tableau
from smcarm.engine.records import (  # noqa: F401  (the loop's records, named here too)
    ControlRecord,
    DeploymentRecord,
    ExogenousRecord,
    OutputRecord,
    PlantRecord,
)
from smcarm.errors import ScenarioError

#: A state beyond these magnitudes counts as diverged (rad, rad/s).
DIVERGENCE_BOUND = (1e3, 1e5)

#: Record names of a run, shape ``(N+1, n)`` each, besides ``z`` ``(N+1, nz)`` and ``err``
#: ``(N+1,)``.
JOINT_RECORDS = ("q", "dq", "tau", "qdd", "fric", "dist")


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


_STAGE_CACHE: OrderedDict = OrderedDict()


def exogenous_signals(reference, disturbance, t: np.ndarray, dt: float, tab,
                      dist_out: np.ndarray | None = None) -> tuple:
    """Reference ``(q, q̇, q̈)`` and disturbance at every stage time of every step.

    Returns ``ref`` of shape ``(N+1, S, 3, n)`` and ``dist`` of shape ``(N+1, S, n)``. They
    depend on time only, so they are computed once per grid and kept in small caches (read-only
    arrays). The reference and the disturbance are cached separately: Monte Carlo draws that
    change the disturbance keep the reference (whose inverse kinematics is the costly part).

    ``dist_out`` (a C-ordered float64 array of ``dist``'s shape, e.g. a row of a batch's
    stacked input): where a disturbance not cached yet is sampled; ``dist`` is then a read-only
    view of it. A cached disturbance is returned as it is (``dist_out`` is left untouched).
    """
    grid = (len(t), float(dt), tab.name)
    if dist_out is not None and not (dist_out.ndim == 3
                                     and dist_out.shape[:2] == (len(t), tab.stages)
                                     and dist_out.dtype == np.float64
                                     and dist_out.flags.c_contiguous
                                     and dist_out.flags.writeable):
        # a reshape of anything else would be a copy, and the samples would be lost in it
        raise ValueError(f"dist_out must be a writable C-ordered float64 array of shape "
                         f"({len(t)}, {tab.stages}, n)")
    t_stage = None

    def stages():
        nonlocal t_stage
        if t_stage is None:  # (N+1)·S stage times, the same for every run on this grid
            t_stage = _cached(_STAGE_CACHE, tab, grid,
                              lambda: (t[:, None] + tab.c[None, :] * dt).ravel())
        return t_stage

    def make_ref():  # a reference of the user's own may write into its times: a copy
        qr, dqr, ddqr = reference.sample(stages().copy())
        n = qr.shape[1]
        return np.stack([qr, dqr, ddqr], axis=1).reshape(len(t), tab.stages, 3, n)

    def make_dist():
        # the plant's own evaluation path (sines, steps, offset; its sine cache behind it)
        sample = getattr(disturbance, "sample", None)
        if sample is not None and dist_out is not None:
            sample(stages(), key=grid, out=dist_out.reshape(-1, dist_out.shape[-1]))
            return dist_out[...]  # a view: its read-only flag leaves dist_out writable
        d = sample(stages(), key=grid) if sample is not None else disturbance(stages().copy())
        return np.ascontiguousarray(d.reshape(len(t), tab.stages, d.shape[-1]))

    ref = _cached(_REF_CACHE, reference, (id(reference),) + grid, make_ref)
    dist = _cached(_DIST_CACHE, disturbance, (id(disturbance),) + grid, make_dist)
    return ref, dist


def exogenous_shape(scenario) -> tuple[int, int, int]:
    """Shape ``(N+1, S, n)`` of the disturbance samples :func:`prepare` gives ``scenario``."""
    opt = scenario.sim
    return (int(round(opt.t_end / opt.dt)) + 1, TABLEAUX[opt.method].stages, scenario.plant.n)


_ROWS_CACHE: OrderedDict = OrderedDict()
_TASK_CACHE: OrderedDict = OrderedDict()


def reference_rows(ref: np.ndarray) -> np.ndarray:
    """``q_ref``, ``q̇_ref``, ``q̈_ref`` at the sample times of the reference samples ``ref``
    ``(N+1, S, 3, n)`` (:func:`exogenous_signals`): ``ref[:, 0, k]`` for ``k = 0, 1, 2`` as one
    C-ordered read-only ``(3, N+1, n)`` array, kept per samples array (gathering the strided
    rows costs more than copying contiguous ones)."""
    return _cached(_ROWS_CACHE, ref, (id(ref),),
                   lambda: np.ascontiguousarray(np.moveaxis(ref[:, 0], 1, 0)))


def task_reference(reference, t: np.ndarray, dt: float) -> np.ndarray:
    """``reference.task(t)`` on the grid ``t = arange(N+1)·dt`` of a prepared run, kept per
    reference and grid like the samples of :func:`exogenous_signals` (read-only)."""
    return _cached(_TASK_CACHE, reference, (id(reference), len(t), float(dt)),
                   lambda: np.asarray(reference.task(t), dtype=float))


def clear_exogenous_cache() -> None:
    """Forget the cached reference/disturbance samples (see :func:`exogenous_signals`)."""
    for cache in (_REF_CACHE, _DIST_CACHE, _ROWS_CACHE, _TASK_CACHE, _STAGE_CACHE):
        cache.clear()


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


def controller_deployment(scenario):
    """The ``[deployment]`` a sampled controller of ``scenario`` runs with: the scenario's, with
    ``[simulation] saturate`` folded into its torque limit (the actuator then clips, and the
    anti-windup sees it, in the simulator, in :class:`smcarm.Controller` and on MuJoCo alike)."""
    dep = scenario.deployment
    if not getattr(scenario.sim, "saturate", False):
        return dep
    n = scenario.plant.n
    cap = np.minimum(torque_cap(scenario), np.broadcast_to(
        np.asarray(dep.torque_limit, float), (n,)))
    return replace(dep, torque_limit=cap)


def task_labels(scenario) -> tuple[str, ...] | None:
    """The task-space coordinates a run of ``scenario`` reports (``x``, ``x_ref``, ``e_<label>``
    metrics): the model's labels when the reference is a task-space one and the model has a
    forward kinematics, else ``None`` (a joint-space run)."""
    model = scenario.plant.model
    if hasattr(scenario.reference, "task") and model.fk is not None:
        return tuple(model.task_labels)
    return None


def _exact_scale(model, nominal, scale: float) -> float:
    """``scale`` if ``nominal`` is exactly ``model.scaled(scale)``, else 0 (evaluate both)."""
    if not model.inertial_index or model.params.shape != nominal.params.shape:
        return 0.0
    expect = model.params.copy()
    expect[list(model.inertial_index)] *= scale
    return float(scale) if np.array_equal(expect, nominal.params) else 0.0


def error_weights(tab, estimate: bool = True) -> np.ndarray:
    """The loop's ``E``: ``b − b̂`` of ``tab``'s embedded pair (DP5), or empty (no estimate)
    when ``estimate`` is false or ``tab`` has none (``rk4``, ``euler``)."""
    w = tab.error_weights
    return np.empty(0) if not estimate or w is None else w


@dataclass(frozen=True, eq=False)
class PreparedRun:
    """Everything a closed loop of one scenario needs, built once by :func:`prepare`.

    Attributes
    ----------
    scenario : Scenario
    t : ndarray (N+1,)
        Sample times.
    hold : int
        Plant steps per control period (0: continuous controller).
    tableau : Tableau
        The Runge–Kutta method.
    ref, dist : ndarray (N+1, S, 3, n), (N+1, S, n)
        Reference ``(q, q̇, q̈)`` and disturbance at every stage (read-only).
    q0, dq0, z0 : ndarray
        Initial plant state and controller states.
    fric : ndarray
        The plant's friction coefficients (:meth:`smcarm.plant.terms.Friction.as_array`).
    nom_scale : float
        ``s`` when the nominal model is exactly ``s`` x the plant's (the loop reuses the plant's
        terms), else 0.
    deployment : Deployment
        The controller's (``[simulation] saturate`` folded in when sampled).
    dep_i, dep_f : ndarray
        ``deployment`` packed for the loop.
    noise : ndarray
        Sensor noise samples, one row per control instant.
    tau_cap : ndarray (n,)
        The continuous controller's torque clip (``inf``: none; sampled runs clip in the
        actuator, through ``deployment``).
    task : tuple of str or None
        Task-space labels (:func:`task_labels`), ``None`` for a joint-space run.
    """

    scenario: object
    t: np.ndarray
    hold: int
    tableau: Tableau
    ref: np.ndarray
    dist: np.ndarray
    q0: np.ndarray
    dq0: np.ndarray
    z0: np.ndarray
    fric: np.ndarray
    nom_scale: float
    deployment: object
    dep_i: np.ndarray
    dep_f: np.ndarray
    noise: np.ndarray
    tau_cap: np.ndarray
    task: tuple[str, ...] | None

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.q0.shape[0]

    @property
    def nsteps(self) -> int:
        """Number of steps ``N``."""
        return len(self.t) - 1

    @property
    def label(self) -> str:
        """``scenario/law``, for errors."""
        return f"{self.scenario.name}/{self.scenario.law.label}"

    def loop_args(self, rec: dict[str, np.ndarray], estimate: bool = True) -> tuple:
        """The five records :func:`smcarm.engine.template.loop` takes, writing into ``rec``
        (from :meth:`records`); ``estimate = False`` skips the local error estimate (its
        cost: benchmarks/bench_single_run.py)."""
        sc = self.scenario
        tab, n = self.tableau, self.n
        model = sc.plant.model
        plant = PlantRecord(self.q0, self.dq0, float(sc.sim.dt), self.nsteps, tab.A, tab.b,
                            tab.c, error_weights(tab, estimate), model.params, self.fric,
                            float(DIVERGENCE_BOUND[0]), float(DIVERGENCE_BOUND[1]))
        ctrl = ControlRecord(self.z0, law_parameters(sc.law, sc.nominal),
                             float(self.nom_scale), sc.gains,
                             int(sc.law.work_size(n)), sc.law.input_offsets(n), int(self.hold),
                             self.tau_cap)
        out = OutputRecord(*(rec[k] for k in OutputRecord._fields))
        return (plant, ctrl, ExogenousRecord(self.ref, self.dist),
                DeploymentRecord(self.dep_i, self.dep_f, self.noise), out)

    def records(self) -> dict[str, np.ndarray]:
        """Fresh NaN-filled records: ``q``, ``dq``, ``tau``, ``qdd``, ``fric``, ``dist``
        ``(N+1, n)``, ``z`` ``(N+1, nz)`` and ``err`` ``(N+1,)`` (a per-step error estimate;
        left NaN by a loop that does not estimate it)."""
        m = len(self.t)
        rec = {k: np.full((m, self.n), np.nan) for k in JOINT_RECORDS}
        rec["z"] = np.full((m, len(self.z0)), np.nan)
        rec["err"] = np.full(m, np.nan)
        return rec


def law_parameters(law, nominal) -> np.ndarray:
    """The nominal parameter vector the loop gives ``law``: the model's, and for a law with
    the ``"task"`` input its kinematic tree appended, then the tree's length (the model
    kernels read only their own leading entries; :func:`smcarm.engine.template.task_inputs`
    reads the tail).

    Raises
    ------
    ScenarioError
        A law with the ``"task"`` input on a model without a kinematic tree.
    """
    if "task" not in law.inputs:
        return nominal.params
    kin = getattr(nominal, "kinematics", None)
    if kin is None:
        raise ScenarioError(f"{law.label} tracks the end effector in task space, and model "
                            f"{nominal.name!r} has no end-effector kinematics",
                            field="laws")
    return np.concatenate([nominal.params, kin, [float(len(kin))]])


def acceleration_supply(law, dep_i: np.ndarray) -> np.ndarray:
    """``dep_i`` with the acceleration estimator switched off for a law that reads no ``q̈``
    (``law.reads_qdd`` false: its ``zdot`` never looks at it, so an estimate would be work for
    nothing); the packed options unchanged otherwise."""
    from smcarm.engine.deployment import ACCEL

    if law.reads_qdd or dep_i[ACCEL] == 0:
        return dep_i
    out = dep_i.copy()
    out[ACCEL] = 0
    return out


def check_law(law, gains: np.ndarray, period: float, nominal, q0, source=None) -> None:
    """A law's checks before its first closed loop: its kernels against its declaration
    (:func:`smcarm.engine.boundscheck.ensure_checked`, once per law digest), then the law's own
    ``validate`` of this run (``period``: 0 for a continuous controller; ``q0`` may be None).

    Raises
    ------
    ScenarioError
        One line naming the law's field (``laws.<key>``…).
    """
    from smcarm.engine.boundscheck import ensure_checked

    ensure_checked(law, source)
    if law.validate is not None:
        law.validate(law, gains, period, nominal, q0, source)


def prepare(scenario, dist_out: np.ndarray | None = None) -> PreparedRun:
    """Check ``scenario`` and assemble its run (see the module docstring).

    ``dist_out``: where to sample a disturbance that is not cached yet
    (:func:`exogenous_signals`; a batch passes rows of its stacked input, shape
    :func:`exogenous_shape`); ignored when its shape or layout differs.

    Raises
    ------
    ScenarioError
        A scenario that cannot run (timing, deployment without a sampled controller, memory,
        saturate without torque limits, a nominal model of another structure).
    """
    sc = scenario
    hold = sc.check()  # timing, deployment and memory, before anything is allocated
    opt = sc.sim
    tab = TABLEAUX[opt.method]
    steps = int(round(opt.t_end / opt.dt))  # a whole number: Scenario.check says so
    t = np.arange(steps + 1) * opt.dt
    n = sc.plant.n
    model, nominal = sc.plant.model, sc.nominal
    if model.mass_matrix_kernel is not nominal.mass_matrix_kernel:
        raise ScenarioError("the nominal model must be a re-parameterisation of the plant's",
                            field="nominal")
    dep = controller_deployment(sc) if hold else sc.deployment
    dep_i, dep_f = dep.pack(n, opt.control_period)
    dep_i = acceleration_supply(sc.law, dep_i)
    noise = dep.noise(n, steps // hold + 1 if hold else 1)
    if dist_out is not None and not (dist_out.shape == (steps + 1, tab.stages, n)
                                     and dist_out.dtype == np.float64
                                     and dist_out.flags.c_contiguous
                                     and dist_out.flags.writeable):
        dist_out = None
    ref, dist = exogenous_signals(sc.reference, sc.plant.disturbance, t, opt.dt, tab,
                                  dist_out)
    cap = torque_cap(sc)
    law_parameters(sc.law, nominal)  # a task-space law needs the model's kinematics
    q0 = ref[0, 0, 0] + sc.q0_offset
    check_law(sc.law, sc.gains, opt.control_period if hold else 0.0, nominal, q0, sc.source)
    return PreparedRun(
        scenario=sc, t=t, hold=hold, tableau=tab, ref=ref, dist=dist,
        q0=q0, dq0=ref[0, 0, 1] * 0.0 + sc.dq0,
        z0=sc.law.initial_state(n),
        # the plant's friction object gives the loops their coefficients
        fric=sc.plant.friction.as_array(),
        nom_scale=_exact_scale(model, nominal, sc.nominal_scale),
        deployment=controller_deployment(sc), dep_i=dep_i, dep_f=dep_f, noise=noise,
        tau_cap=cap if hold == 0 else np.full(n, np.inf), task=task_labels(sc))


def finish(prepared: PreparedRun, records: dict[str, np.ndarray]) -> Result:
    """The :class:`Result` of a finished run from its records (``q``, ``dq``, ``tau``, ``qdd``,
    ``z``, and ``err``, the local error estimate, where the plant gives one), with its status
    (:func:`~smcarm.analysis.metrics.run_status`: the scenario's lost thresholds, the model's limit
    columns). The reference is the records' ``q_ref``, ``dq_ref``,
    ``ddq_ref`` where given (a plant that samples it itself), else the prepared samples."""
    p = prepared
    q_ref, dq_ref, ddq_ref = (records.get(k) for k in ("q_ref", "dq_ref", "ddq_ref"))
    sc = p.scenario
    model = sc.plant.model
    x = x_ref = None
    if p.task is not None:
        x = model.fk(records["q"], model.params)
        x_ref = task_reference(sc.reference, p.t, sc.sim.dt).copy()
    rows = reference_rows(p.ref)  # a Result's arrays are its own: copies of the cached rows
    res = Result(t=p.t, q=records["q"], dq=records["dq"],
                 q_ref=rows[0].copy() if q_ref is None else q_ref,
                 dq_ref=rows[1].copy() if dq_ref is None else dq_ref,
                 ddq_ref=rows[2].copy() if ddq_ref is None else ddq_ref,
                 tau=records["tau"], qdd=records["qdd"], z=records["z"], x=x, x_ref=x_ref,
                 controller=sc.law.label, scenario=sc.name, window=sc.window,
                 task_labels=model.task_labels, lost=getattr(sc, "lost", None) or DEFAULT_LOST,
                 torque_limit=model.torque_limit, velocity_limit=model.velocity_limit,
                 err=records.get("err"), step_tol=getattr(sc, "step_tol", DEFAULT_STEP_TOL))
    res.status, res.status_detail = run_status(res)
    return res

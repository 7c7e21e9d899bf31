"""Performance measures of a run: Eq. (51) and the extras smcarm reports.

All measures are taken over the evaluation window ``t ∈ [t0, t1]`` (the scenario's; the paper's
is ``[1, 15] s``), sampled every simulation step, except ``tau_max`` which is the peak over the
whole run (it is the actuator requirement, start-up included).

* ``e_x``, ``e_y`` (task space) and ``e_1 … e_n`` (joints): RMS tracking errors, Eq. (51).
* ``ev_1 … ev_n``: RMS joint-velocity errors.
* ``tau_max``: ``max_t max_i |τ_i(t)|`` [N·m].
* ``tv_tau``: chattering measure, the total variation ``Σ_i Σ_k |τ_i(t_{k+1}) − τ_i(t_k)|`` of
  the torque over the window, summed over joints [N·m]. A smooth torque has a total variation of
  the order of its swing; a switching one adds twice its jump at every switch.
* ``tau_peak_ratio``, ``dq_peak_ratio``: the peak-to-limit ratios ``max_i max_t |τ_i(t)| /
  τ_max,i`` and the same for ``q̇`` against the model's velocity limits, over the whole run (NaN
  when the model has no such limits). Above 1 the run asked more of the actuators than they can
  give. Earlier versions named them ``tau_over`` and ``dq_over`` (:data:`RENAMED_COLUMNS`); a
  resumed campaign's ``runs.csv`` with those names is read under the new ones.
* ``step_err``: the integrator's mean local error estimate of the joint positions over the
  window (``Result.err``, DP5's embedded pair), divided by the largest window RMS joint error
  ``max_i e_i``: how large a step's error is against the error the run measures
  (docs/numerics.md). NaN without an estimate (``rk4``, ``euler``, the MuJoCo plant). Above
  ``[metrics] step_tol`` the metrics depend on the step.

Every run also gets a status (:func:`run_status`): ``ok``; ``lost`` when a window RMS tracking
error exceeds its threshold (``[metrics] lost_joint``, default 0.1 rad, ``lost_task``, default
0.05 m); ``diverged`` when the state stops being finite or passes the simulator's bound
(:class:`~smcarm.errors.SimulationDiverged`, raised by ``simulate``); ``error`` for a run that
failed otherwise (set by the callers that catch it). A run whose ``step_err`` exceeds its
``step_tol`` keeps its status and numbers, and its detail says ``step-dependent: …``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from smcarm._jit import cached_kernel

#: Default thresholds of the ``lost`` status: window RMS joint error [rad] and task-space error
#: [m]. 0.1 rad (5.7°) and 5 cm are 30-100x the worst errors of the shipped scenarios' controllers
#: that track, and well below what a lost controller shows (0.4 rad and more; docs/montecarlo.md).
DEFAULT_LOST = (0.1, 0.05)

#: Default ``[metrics] step_tol``: the ``step_err`` above which a run's metrics are flagged as
#: step-dependent. Calibrated against dt/2 re-runs of every shipped scenario and law
#: (benchmarks/calibrate_step.py, docs/numerics.md).
DEFAULT_STEP_TOL = 1e-6

#: The status values a run can have.
STATUSES = ("ok", "lost", "diverged", "error")


def window_mask(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Samples with ``t0 ≤ t ≤ t1`` (tolerant to round-off in the time grid)."""
    eps = 1e-9 * max(1.0, abs(t1))
    m = (t >= t0 - eps) & (t <= t1 + eps)
    if m.sum() < 2:
        raise ValueError(f"window [{t0}, {t1}] s holds fewer than two samples of the run")
    return m


def _rms(a: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(np.square(a), axis=0))


def window_rows(t: np.ndarray, t0: float, t1: float) -> slice | np.ndarray:
    """The samples of :func:`window_mask` as a slice when they are one run of rows (any
    increasing grid), else the mask itself: ``a[window_rows(...)]`` holds the values of
    ``a[window_mask(...)]`` without the copy of a boolean index."""
    m = window_mask(t, t0, t1)
    idx = np.flatnonzero(m)
    lo, hi = int(idx[0]), int(idx[-1]) + 1
    return slice(lo, hi) if hi - lo == len(idx) else m


@cached_kernel
def _rms_diff_kernel(a, b, lo, hi, out):
    """``out[j] = sqrt(mean((a[lo:hi, j] - b[lo:hi, j])**2))``, the squares summed row after
    row from the first: the order NumPy's ``mean(axis=0)`` sums a C-ordered ``(k, n)`` array
    in for ``n >= 2`` (an inner loop over the ``n`` columns), so the values are
    :func:`_rms`'s bit for bit (tests/test_analysis_metrics.py)."""
    n = a.shape[1]
    for j in range(n):
        out[j] = 0.0
    for i in range(lo, hi):
        for j in range(n):
            d = a[i, j] - b[i, j]
            out[j] += d * d
    c = hi - lo
    for j in range(n):
        out[j] = np.sqrt(out[j] / c)


def rms_diff(a: np.ndarray, b: np.ndarray, rows: slice | np.ndarray) -> np.ndarray:
    """``sqrt(mean((a[rows] - b[rows])**2, axis=0))`` per column, the RMS of Eq. (51).

    Equal, bit for bit, to the plain NumPy expression; for float64 arrays of two or more
    columns and a window of one run of rows (:func:`window_rows`) it is one compiled pass
    without the temporary arrays (NumPy reduces a two-column array one row at a time, which
    is most of the plain expression's cost). Other cases (one column: NumPy then sums
    pairwise) take the plain expression."""
    if (isinstance(rows, slice) and a.ndim == 2 and a.shape == b.shape and a.shape[1] >= 2
            and a.dtype == np.float64 and b.dtype == np.float64):
        lo, hi, _ = rows.indices(a.shape[0])
        if hi - lo >= 1:
            out = np.empty(a.shape[1])
            _rms_diff_kernel(a, b, lo, hi, out)
            return out
    return _rms(np.ascontiguousarray(a[rows]) - np.ascontiguousarray(b[rows]))


def _window(result, t0: float | None, t1: float | None) -> tuple[float, float]:
    """``[t0, t1]``, each bound defaulting to the run's own window (its scenario's)."""
    w0, w1 = getattr(result, "window", (1.0, 15.0))
    return (w0 if t0 is None else t0), (w1 if t1 is None else t1)


def rms_errors(result, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
    """RMS tracking errors of Eq. (51) over ``[t0, t1]`` (default: ``result.window``, the
    scenario's ``[metrics] window``).

    Returns
    -------
    dict
        ``e_x``, ``e_y`` (when the run has a task-space reference) then ``e_1 … e_n``, in m and
        rad.
    """
    t0, t1 = _window(result, t0, t1)
    return _rms_errors(result, window_rows(result.t, t0, t1))[0]


def _rms_errors(result, rows) -> tuple[dict[str, float], np.ndarray]:
    """:func:`rms_errors` over ``rows`` (:func:`window_rows`), and the joint RMS array."""
    out: dict[str, float] = {}
    if result.x is not None:
        ex = rms_diff(result.x_ref, result.x, rows)
        for lab, v in zip(result.task_labels, ex, strict=True):
            out[f"e_{lab}"] = float(v)
    ej = rms_diff(result.q_ref, result.q, rows)
    for i, v in enumerate(ej):
        out[f"e_{i + 1}"] = float(v)
    return out, ej


def metrics(result, t0: float | None = None, t1: float | None = None) -> dict[str, float]:
    """Every column of ``metrics.csv`` for one run (see module docstring), over ``[t0, t1]``
    (default: ``result.window``, the scenario's ``[metrics] window``): :func:`score` of the
    run as a batch of one."""
    return score(Runs.of(result), _window(result, t0, t1), status=False)[0].metrics


def total_variation(tau: np.ndarray, rows) -> float:
    """``tv_tau`` over ``rows``: the plain ``|diff(tau[mask])|.sum()`` (the window's rows as
    one C-ordered array, as a boolean index gives them, so the sum groups alike)."""
    return float(np.abs(np.diff(np.ascontiguousarray(tau[rows]), axis=0)).sum())


def step_error(result, t0: float | None = None, t1: float | None = None) -> float:
    """``step_err``: the mean local error estimate ``result.err`` [rad] over ``[t0, t1]``
    (default: the run's window) divided by the largest window RMS joint error; NaN when the run
    has no estimate.

    The mean, not the peak: a plant discontinuity (Coulomb friction at a velocity reversal)
    makes a few steps' estimates large without moving the metrics (docs/numerics.md)."""
    err = getattr(result, "err", None)
    if err is None:
        return float("nan")
    t0, t1 = _window(result, t0, t1)
    rows = window_rows(result.t, t0, t1)
    return _step_error(err, rows, lambda: rms_diff(result.q_ref, result.q, rows))


def _step_error(err, rows, ej) -> float:
    """:func:`step_error` over ``rows`` given the window RMS joint errors ``ej`` (an array,
    or a function computing it: only needed when there is an estimate)."""
    if err is None:
        return float("nan")
    est = np.ascontiguousarray(np.asarray(err)[rows])
    est = est[~np.isnan(est)]  # NaN is "no estimate" (t = 0, rk4, euler), not a failure
    if est.size == 0:
        return float("nan")
    local = float(np.mean(est))
    e = float(np.max(ej() if callable(ej) else ej))
    if e == 0.0:  # an exact run: any step error is infinitely large against it
        return 0.0 if local == 0.0 else float("inf")
    return local / e


def peak_ratios(values: np.ndarray, limit) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``max |values| / limit`` over the last two axes (time, joint) of ``values``, with the
    time index and the joint where it is reached, for each leading index (one run, or a batch
    of runs); NaN and ``-1`` without a limit."""
    lead = values.shape[:-2]
    if limit is None:
        return np.full(lead, np.nan), np.full(lead, -1), np.full(lead, -1)
    lim = np.broadcast_to(np.asarray(limit, float), values.shape[-1:])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.abs(values) / lim
    r = np.where(np.isfinite(lim), r, 0.0)  # an infinite limit is no limit
    flat = r.reshape(*lead, -1)
    at = np.argmax(flat, axis=-1)
    k, i = np.unravel_index(at, r.shape[-2:])
    return np.take_along_axis(flat, np.asarray(at)[..., None], -1)[..., 0], k, i


def _peak_ratio(values: np.ndarray, limit) -> tuple[float, int, int]:
    """:func:`peak_ratios` of one run."""
    r, k, i = peak_ratios(values, limit)
    return float(r), int(k), int(i)


def limit_phrase(what: str, ratio: float, joint: int, t: float) -> str:
    """``torque 3.59x its limit (joint 2, t = 0.012 s)`` (``joint`` counted from 0)."""
    return f"{what} {ratio:.3g}x its limit (joint {joint + 1}, t = {t:.4g} s)"


def limit_ratios(result) -> dict[str, float]:
    """``tau_peak_ratio`` and ``dq_peak_ratio`` (see the module docstring)."""
    return {"tau_peak_ratio": _peak_ratio(result.tau, getattr(result, "torque_limit", None))[0],
            "dq_peak_ratio": _peak_ratio(result.dq, getattr(result, "velocity_limit", None))[0]}


def limit_violations(result) -> str:
    """One phrase per limit the run exceeded (``""`` when none), e.g. ``torque 3.59x its limit
    (joint 2, t = 0.012 s)``."""
    parts = []
    for what, values, limit in (("torque", result.tau, getattr(result, "torque_limit", None)),
                                ("velocity", result.dq,
                                 getattr(result, "velocity_limit", None))):
        r, k, i = _peak_ratio(values, limit)
        if r > 1.0:
            parts.append(limit_phrase(what, r, i, result.t[k]))
    return "; ".join(parts)


def lost_status(err: dict[str, float], lost_joint: float, lost_task: float, t0: float,
                t1: float) -> tuple[str, str]:
    """``("lost", why)`` when an RMS error of ``err`` (joint ``e_i`` [rad], task ``e_x``… [m])
    exceeds its threshold over ``[t0, t1]``, else ``("ok", "")``; joint errors are checked
    first. NaN counts as over."""
    joint = {k: v for k, v in err.items() if k[2:].isdigit()}
    task = {k: v for k, v in err.items() if k not in joint}
    for group, limit, unit, key in ((joint, lost_joint, "rad", "lost_joint"),
                                    (task, lost_task, "m", "lost_task")):
        if not group:
            continue
        worst = max(group, key=group.get)
        if not group[worst] <= limit:
            return "lost", (f"RMS {worst} = {group[worst]:.3g} {unit} > {key} = {limit:g} "
                            f"{unit} over [{t0:g}, {t1:g}] s")
    return "ok", ""


def run_status(result) -> tuple[str, str]:
    """Status of a finished run and a one-line detail: :func:`score` of the run as a batch of
    one.

    ``diverged`` if ``q``, ``q̇`` or ``τ`` holds a non-finite value; ``lost`` if a window RMS
    error exceeds ``result.lost`` (joint space, then task space); else ``ok``. The window is
    ``result.window`` cut at the end of the run (the whole run if nothing of it is left). The
    detail names the worst error against its threshold and every limit the run exceeded.

    Returns
    -------
    status : str
        ``"ok"``, ``"lost"`` or ``"diverged"``.
    detail : str
        One line (empty for an ``ok`` run within its limits).
    """
    s = score(Runs.of(result), metrics=False)[0]
    return s.status, s.detail


@dataclass(frozen=True)
class Runs:
    """The records of ``B`` runs on one time grid that share their reference, window,
    thresholds and limits: what :func:`score` takes. One run is the batch of one
    (:meth:`of`); a batch of draws stacks its records (:func:`smcarm.engine.batch.finish_batch`).

    Attributes
    ----------
    t : ndarray (N+1,)
        Sample times.
    q, dq, tau : ndarray (B, N+1, n)
        Each run's records.
    err : ndarray (B, N+1) or None
        The local error estimate (NaN where none), or None without one.
    q_ref, dq_ref : ndarray (N+1, n)
        The reference, shared.
    x : ndarray (B, N+1, k) or None
        Each run's task-space position (None: a joint-space run).
    x_ref : ndarray (N+1, k) or None
        The task-space reference, shared.
    task_labels : tuple of str
        Names of the task-space coordinates (``e_<label>`` columns).
    window : (float, float)
        The scenario's ``[metrics] window``.
    lost : (float, float)
        The ``lost`` thresholds (joint [rad], task [m]).
    step_tol : float
        ``[metrics] step_tol``.
    torque_limit, velocity_limit : array_like or None
        The model's limits (None: no limit).
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    err: np.ndarray | None
    q_ref: np.ndarray
    dq_ref: np.ndarray
    x: np.ndarray | None = None
    x_ref: np.ndarray | None = None
    task_labels: tuple = ()
    window: tuple[float, float] = (1.0, 15.0)
    lost: tuple[float, float] = DEFAULT_LOST
    step_tol: float = DEFAULT_STEP_TOL
    torque_limit: object = None
    velocity_limit: object = None

    @classmethod
    def of(cls, result) -> Runs:
        """One run (a :class:`~smcarm.analysis.result.Result`, or anything with its
        attributes) as a batch of one: views of its arrays with a leading axis of length 1."""
        err = getattr(result, "err", None)
        x = getattr(result, "x", None)
        return cls(t=result.t, q=result.q[None], dq=result.dq[None], tau=result.tau[None],
                   err=None if err is None else np.asarray(err)[None],
                   q_ref=result.q_ref, dq_ref=result.dq_ref,
                   x=None if x is None else x[None], x_ref=getattr(result, "x_ref", None),
                   task_labels=tuple(getattr(result, "task_labels", None) or ()),
                   window=tuple(getattr(result, "window", (1.0, 15.0))),
                   lost=tuple(getattr(result, "lost", None) or DEFAULT_LOST),
                   step_tol=getattr(result, "step_tol", DEFAULT_STEP_TOL),
                   torque_limit=getattr(result, "torque_limit", None),
                   velocity_limit=getattr(result, "velocity_limit", None))


class Score(NamedTuple):
    """What :func:`score` gives one run: its status and detail (None when not asked for) and
    its ``metrics.csv`` columns (None when not asked for)."""

    status: str | None
    detail: str | None
    metrics: dict[str, float] | None


def status_window(t: np.ndarray, window: tuple[float, float]) -> tuple[float, float]:
    """The window a run's status is taken over: ``window`` cut at the run's end, or the whole
    run when less than two steps of it are left (a quick test run shorter than its window)."""
    t0, t1 = window
    t1 = min(t1, float(t[-1]))
    if not t1 - t0 >= 2 * (t[1] - t[0]):
        t0, t1 = float(t[0]), float(t[-1])
    return t0, t1


def _same_rows(a, b, m: int) -> bool:
    if isinstance(a, slice) and isinstance(b, slice):
        return a == b
    return np.array_equal(np.arange(m)[a], np.arange(m)[b])


def score(runs: Runs, window: tuple[float, float] | None = None, *, status: bool = True,
          metrics: bool = True) -> list[Score]:
    """Status and metrics of every run of ``runs``: the one implementation behind
    :func:`run_status`, :func:`metrics` and a batch's :func:`~smcarm.engine.batch.finish_batch`.

    Elementwise work (limit ratios, ``tau_max``) runs over all runs at once; every sum runs on
    one run's rows of a single run's shape (:func:`rms_diff`, :func:`total_variation`), so a run
    scores bit for bit alike alone or in a batch (NumPy's pairwise summation would group a sum
    over a view of a larger array differently).

    Parameters
    ----------
    runs : Runs
        The records, with a leading run axis.
    window : (float, float), optional
        The metrics window (default: ``runs.window``); the status takes
        :func:`status_window` of ``runs.window``.
    status, metrics : bool
        What to compute (the other field of each :class:`Score` is None).

    Raises
    ------
    ValueError
        The metrics window holds fewer than two samples.
    """
    t = runs.t
    m = ms = None
    if metrics:
        w0, w1 = runs.window if window is None else window
        m = window_rows(t, w0, w1)
        tau_max = np.max(np.abs(runs.tau), axis=(1, 2))
    if status:
        t0, t1 = status_window(t, runs.window)
        ms = window_rows(t, t0, t1)
    same = metrics and status and _same_rows(m, ms, len(t))
    tau_ratio, kt, it = peak_ratios(runs.tau, runs.torque_limit)
    dq_ratio, kv, iv = peak_ratios(runs.dq, runs.velocity_limit)
    err = runs.err

    def errors(j, rows):
        """``rms_errors`` of run ``j`` over ``rows``, and its joint RMS array."""
        out = {}
        if runs.x is not None:
            for lab, v in zip(runs.task_labels, rms_diff(runs.x_ref, runs.x[j], rows),
                              strict=True):
                out[f"e_{lab}"] = float(v)
        ej = rms_diff(runs.q_ref, runs.q[j], rows)
        for i, v in enumerate(ej):
            out[f"e_{i + 1}"] = float(v)
        return out, ej

    scores = []
    for j in range(runs.q.shape[0]):
        err_j = None if err is None else err[j]
        out = e_m = step_m = None
        if metrics:
            out, ej = errors(j, m)
            for i, v in enumerate(rms_diff(runs.dq_ref, runs.dq[j], m)):
                out[f"ev_{i + 1}"] = float(v)
            out["tau_max"] = float(tau_max[j])
            out["tv_tau"] = total_variation(runs.tau[j], m)
            out["tau_peak_ratio"] = float(tau_ratio[j])
            out["dq_peak_ratio"] = float(dq_ratio[j])
            step_m = _step_error(err_j, m, ej)
            out["step_err"] = step_m
            e_m = {k: v for k, v in out.items() if k.startswith("e_")}
        st = detail = None
        if status:
            st, detail = _status(runs, j, t, t0, t1, ms, errors, err_j, e_m, step_m, same,
                                 (tau_ratio, kt, it), (dq_ratio, kv, iv))
        scores.append(Score(st, detail, out))
    return scores


def _status(runs, j, t, t0, t1, rows, errors, err_j, e_m, step_m, same, tau_peak, dq_peak
            ) -> tuple[str, str]:
    """Status and detail of run ``j`` of :func:`score` (see :func:`run_status`); ``e_m`` and
    ``step_m``: its metrics-window errors, reused when the two windows hold the same rows."""
    for name in ("q", "dq", "tau"):
        a = getattr(runs, name)[j]
        if np.isfinite(a).all():  # the common case, without a per-row reduction
            continue
        bad = ~np.all(np.isfinite(a), axis=1)
        k = int(np.argmax(bad))
        return "diverged", f"non-finite {name} at t = {t[k]:.4g} s"
    if same:
        err, step = e_m, step_m
    else:
        err, ej = errors(j, rows)
        step = _step_error(err_j, rows, ej)
    lost_joint, lost_task = runs.lost
    status, detail = lost_status(err, lost_joint, lost_task, t0, t1)
    parts = []
    for what, (r, k, i) in (("torque", tau_peak), ("velocity", dq_peak)):
        if r[j] > 1.0:
            parts.append(limit_phrase(what, float(r[j]), int(i[j]), t[int(k[j])]))
    over = "; ".join(parts)
    if over:
        detail = f"{detail}; {over}" if detail else over
    phrase = step_phrase(step, runs.step_tol)
    if phrase:
        detail = f"{detail}; {phrase}" if detail else phrase
    return status, detail


def step_dependence(result, t0: float | None = None, t1: float | None = None) -> str:
    """``"step-dependent: …"`` when the run's ``step_err`` over ``[t0, t1]`` exceeds its
    ``step_tol`` (``result.step_tol``), else ``""`` (no estimate: ``""``)."""
    return step_phrase(step_error(result, t0, t1), getattr(result, "step_tol", DEFAULT_STEP_TOL))


def step_phrase(step_err: float, tol: float) -> str:
    """The ``step-dependent: …`` detail of a run whose ``step_err`` exceeds ``tol``, else
    ``""``."""
    if not step_err > tol:
        return ""
    return (f"step-dependent: step_err = {step_err:.3g} > step_tol = {tol:g}; its metrics "
            f"change with dt (check with smcarm run --check-step)")


def metric_columns(n: int, task_labels: tuple[str, ...] | None) -> list[str]:
    """Column names of the metrics in ``metrics.csv`` (after ``controller``, ``status``,
    ``status_detail``) and ``runs.csv``."""
    cols = [f"e_{lab}" for lab in (task_labels or ())]
    cols += [f"e_{i + 1}" for i in range(n)] + [f"ev_{i + 1}" for i in range(n)]
    return cols + ["tau_max", "tv_tau", "tau_peak_ratio", "dq_peak_ratio", "step_err"]


#: Metric columns that earlier smcarm versions wrote under another name: old name -> new name.
RENAMED_COLUMNS = {"tau_over": "tau_peak_ratio", "dq_over": "dq_peak_ratio"}

#: Metric columns that can be empty (NaN): when the model declares no limits, when the run has
#: no local error estimate.
OPTIONAL_COLUMNS = ("tau_peak_ratio", "dq_peak_ratio", "step_err")

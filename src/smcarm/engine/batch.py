"""Many prepared runs of one model kind and law in one compiled call.

A Monte Carlo chunk or a robust tuning trial runs the same closed loop on ``B`` draws that
differ only in a few arrays (initial state, true and nominal parameters, friction, the
disturbance samples, the sensor noise, ...). :func:`run_batch` stacks those arrays along a first
axis, allocates the stacked records once (NaN-filled) and calls the compiled
:func:`smcarm.engine.template.loop_batch`, which runs :func:`~smcarm.engine.template.loop` on
each draw with records of the same types as a single run's: every draw's records are those of
:func:`smcarm.engine.simulator.run_prepared`, bit for bit (tests/test_engine_batch.py).

Draws whose shared fields (step, tableau, reference, work size, deployment flags, array shapes)
differ are split into groups, one call each; a MuJoCo plant is not batched (its callers run it
one draw at a time).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from smcarm.engine.cache import call
from smcarm.engine.prepare import PreparedRun
from smcarm.engine.records import OutputRecord
from smcarm.errors import SimulationDiverged, SmcarmError

#: Per-draw fields of the loop's records, in the order ``loop_batch`` unpacks ``draws``:
#: (record index in ``loop_args``, field name).
PER_DRAW = ((0, "q0"), (0, "dq0"), (1, "z0"), (0, "p_true"), (0, "fric"), (1, "p_nom"),
            (1, "nom_scale"), (1, "gains"), (1, "tau_limit"), (2, "dist"), (3, "dep_f"),
            (3, "noise"))

#: Bytes of stacked arrays (records and per-draw inputs) one call may hold; a longer batch is
#: run in several calls (memory stays bounded whatever the chunk size). Small on purpose: a
#: Monte Carlo chunk is prepared, run and scored a few draws at a time (four 15-s draws of the
#: 2R arm), so each group's arrays reuse the memory the previous group freed: with 20-draw
#: calls a fresh process faulted in about 370 pages per draw, up to 8 ms of system time per
#: draw on this project's virtual machine (benchmarks/bench_montecarlo.py), with 4-draw
#: calls none.
BATCH_BYTES = 16 * 2**20


@dataclass
class BatchRecords:
    """The records of ``B`` runs.

    Attributes
    ----------
    rec : dict of ndarray
        ``q``, ``dq``, ``tau``, ``qdd``, ``fric``, ``dist`` ``(B, N+1, n)``, ``z``
        ``(B, N+1, nz)``, ``err`` ``(B, N+1)``: draw ``r``'s are ``rec[k][r]``, as
        :meth:`PreparedRun.records` lays out one run's (NaN where the loop wrote nothing).
    status : ndarray of int64 (B,)
        The loop's return value per draw: ``-1`` completed, ``k >= 0`` the first step whose
        state was non-finite or out of bounds.
    """

    rec: dict[str, np.ndarray]
    status: np.ndarray

    def __len__(self) -> int:
        return len(self.status)

    def records(self, r: int) -> dict[str, np.ndarray]:
        """Draw ``r``'s records (views)."""
        return {k: v[r] for k, v in self.rec.items()}

    def diverged(self, prepared: PreparedRun, r: int) -> SimulationDiverged | None:
        """The :class:`SimulationDiverged` that :func:`~smcarm.engine.simulator.run_prepared`
        raises for draw ``r`` (``prepared`` is its run), or None when it completed."""
        k = int(self.status[r])
        if k < 0:
            return None
        k = max(k - 1, 0)
        return SimulationDiverged(prepared.t[k], self.rec["q"][r, k], self.rec["dq"][r, k],
                                  label=prepared.label)


def _shared_key(p: PreparedRun, args: tuple) -> tuple:
    """What draws batched together must share: the scalar fields and shapes, and the identity
    of the shared arrays (checked for equality afterwards)."""
    per = {(i, f) for i, f in PER_DRAW}
    key = []
    for i, r in enumerate(args[:4]):
        for f, v in zip(r._fields, r, strict=True):
            if isinstance(v, np.ndarray):
                key.append((f, v.shape, v.dtype.str, v.flags.writeable))
            elif (i, f) not in per:
                key.append((f, v))
    return tuple(key)


def _same_shared(a: tuple, b: tuple) -> bool:
    per = {(i, f) for i, f in PER_DRAW}
    for i in range(4):
        for f, x, y in zip(a[i]._fields, a[i], b[i], strict=True):
            if (i, f) in per or not isinstance(x, np.ndarray):
                continue
            if x is not y and not np.array_equal(x, y):
                return False
    return True


def _stack(values: list[np.ndarray | float], like) -> np.ndarray:
    out = consecutive_rows(values)
    if out is None:
        out = np.ascontiguousarray(np.stack([np.asarray(v) for v in values]))
    if isinstance(like, np.ndarray) and not like.flags.writeable:
        out.flags.writeable = False  # the loop's type for this argument is read-only
    return out


def _address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


def consecutive_rows(values: Sequence) -> np.ndarray | None:
    """``np.stack(values)`` as a view, without a copy, when the values are consecutive rows
    ``base[lo], base[lo + 1], …`` of one C-ordered array (the disturbance samples a Monte
    Carlo batch writes straight into its stacked input: :func:`smcarm.engine.prepare.prepare`'s
    ``dist_out``); else None."""
    v0 = values[0]
    base = getattr(v0, "base", None)
    if not (isinstance(v0, np.ndarray) and isinstance(base, np.ndarray) and v0.nbytes
            and base.flags.c_contiguous and base.ndim == v0.ndim + 1
            and base.shape[1:] == v0.shape and base.dtype == v0.dtype):
        return None
    start, step = _address(v0), v0.nbytes
    lo, rem = divmod(start - _address(base), step)
    if rem or lo < 0 or lo + len(values) > base.shape[0]:
        return None
    for k, v in enumerate(values):
        if not (isinstance(v, np.ndarray) and v.base is base and v.shape == v0.shape
                and v.dtype == v0.dtype and v.flags.c_contiguous
                and _address(v) == start + k * step):
            return None
    return base[lo:lo + len(values)]


def per_draw_bytes(p: PreparedRun) -> int:
    """Bytes one draw of ``p``'s shape adds to a batch (records, disturbance, noise)."""
    m, n, nz = len(p.t), p.n, len(p.z0)
    return 8 * (m * (6 * n + nz + 1) + p.dist.size + p.noise.size)


def run_batch(prepared: Sequence[PreparedRun], estimate: bool = True) -> BatchRecords:
    """Run the closed loops of ``prepared`` (runs of one law) in as few compiled calls as
    their shared fields allow (see the module docstring).

    Parameters
    ----------
    prepared : sequence of PreparedRun
        From :func:`smcarm.engine.prepare.prepare`, all with the smcarm plant and one law.
    estimate : bool
        Record the local error estimate (``err``), as :func:`run_prepared` does by default.

    Returns
    -------
    BatchRecords
        The stacked records and the loop's status per draw, in the order of ``prepared``.

    Raises
    ------
    SmcarmError
        ``prepared`` is empty, mixes laws or robots, or holds a MuJoCo plant.
    """
    if not prepared:
        raise SmcarmError("run_batch needs at least one prepared run")
    p0 = prepared[0]
    law, model = p0.scenario.law, p0.scenario.plant.model
    for p in prepared:
        if getattr(p.scenario.plant, "engine", "smcarm") != "smcarm":
            raise SmcarmError(f"{p.label}: a {p.scenario.plant.engine} plant is not batched; "
                              "run it with simulate")
        if p.scenario.law is not law or (p.scenario.plant.model.mass_matrix_kernel
                                         is not model.mass_matrix_kernel):
            raise SmcarmError("run_batch takes runs of one law on one robot model")
    B = len(prepared)
    m, n, nz = len(p0.t), p0.n, len(p0.z0)
    rec = {k: np.full((B, m, n), np.nan) for k in ("q", "dq", "tau", "qdd", "fric", "dist")}
    rec["z"] = np.full((B, m, nz), np.nan)
    rec["err"] = np.full((B, m), np.nan)
    status = np.full(B, -2, dtype=np.int64)  # -2: not run (never left by a finished call)
    # the loop's arguments of each draw, written into throw-away one-run records (only their
    # types and the inputs are used)
    dummy = {k: v[0] for k, v in rec.items()}
    groups: dict[tuple, list[tuple[int, tuple]]] = {}
    for r, p in enumerate(prepared):
        if p.n != n or len(p.t) != m or len(p.z0) != nz:
            raise SmcarmError("run_batch takes runs of one grid and one state size")
        args = p.loop_args(dummy, estimate)
        members = groups.setdefault(_shared_key(p, args), [])
        if members and not _same_shared(members[0][1], args):
            members = groups.setdefault(_shared_key(p, args) + (r,), [])
        members.append((r, args))
    cap = max(1, BATCH_BYTES // max(1, per_draw_bytes(p0)))
    for members in groups.values():
        for s in range(0, len(members), cap):
            _call(law, model, members[s:s + cap], rec, status)
    return BatchRecords(rec, status)


def _call(law, model, members: list[tuple[int, tuple]], rec: dict, status: np.ndarray) -> None:
    rows = np.array([r for r, _ in members])
    first = members[0][1]
    draws = tuple(_stack([getattr(a[i], f) for _, a in members], getattr(first[i], f))
                  for i, f in PER_DRAW)
    contiguous = bool(np.all(np.diff(rows) == 1))
    lo, hi = int(rows[0]), int(rows[-1]) + 1
    if contiguous:  # write straight into the caller's records
        out = OutputRecord(*(rec[k][lo:hi] for k in OutputRecord._fields))
        st = status[lo:hi]
    else:
        out = OutputRecord(*(np.full((len(rows),) + rec[k].shape[1:], np.nan)
                             for k in OutputRecord._fields))
        st = np.full(len(rows), -2, dtype=np.int64)
    call("loop_batch", model.mass_matrix_kernel, model.bias_kernel, law, *first[:4], draws,
         out, st)
    if not contiguous:
        for k, v in zip(OutputRecord._fields, out, strict=True):
            rec[k][rows] = v
        status[rows] = st


@dataclass
class Outcome:
    """What one draw of a batch gave: the fields of a ``runs.csv`` row.

    Attributes
    ----------
    status : str
        ``ok``, ``lost`` or ``diverged`` (as :func:`~smcarm.analysis.metrics.run_status`
        or the loop's divergence say), or ``error``.
    detail : str
        The status detail (a diverged run: the :class:`SimulationDiverged` message; an error:
        ``Type: message``).
    metrics : dict or None
        Every ``metrics.csv`` column (:func:`~smcarm.analysis.metrics.metrics`) of a finished
        run, else None.
    diverged : SimulationDiverged or None
        The loop's divergence, as :func:`~smcarm.engine.simulator.simulate` raises it.
    error : Exception or None
        What finishing the run raised, as ``simulate`` then ``Result.metrics`` would have.
    """

    status: str
    detail: str
    metrics: dict | None = None
    diverged: SimulationDiverged | None = None
    error: Exception | None = None


def _exact(p: PreparedRun, rec: dict) -> Outcome:
    """The plain definition: :func:`finish`, then ``Result.metrics``."""
    from smcarm.engine.prepare import finish

    try:
        res = finish(p, rec)
        return Outcome(res.status, res.status_detail, res.metrics())
    except Exception as err:  # noqa: BLE001 - the caller decides what a failed run is
        return Outcome("error", f"{type(err).__name__}: {err}", error=err)


def _limits_equal(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return np.array_equal(np.asarray(a, float), np.asarray(b, float))


def _same_finish(p: PreparedRun, p0: PreparedRun) -> bool:
    """Whether ``p``'s status and metrics depend on the same shared inputs as ``p0``'s (grid,
    window, thresholds, reference, task space, limits): then one vectorised pass scores both."""
    a, b = p.scenario, p0.scenario
    ma, mb = a.plant.model, b.plant.model
    return (p.t is p0.t or np.array_equal(p.t, p0.t)) and a.window == b.window \
        and (getattr(a, "lost", None) or ()) == (getattr(b, "lost", None) or ()) \
        and getattr(a, "step_tol", None) == getattr(b, "step_tol", None) \
        and (p.ref is p0.ref or np.array_equal(p.ref, p0.ref)) \
        and a.reference is b.reference and p.task == p0.task and ma is mb \
        and _limits_equal(ma.torque_limit, mb.torque_limit) \
        and _limits_equal(ma.velocity_limit, mb.velocity_limit)


def finish_batch(prepared: Sequence[PreparedRun], batch: BatchRecords) -> list[Outcome]:
    """Status and metrics of every draw of ``batch`` (:func:`run_batch` of ``prepared``).

    Equal, bit for bit, to :func:`~smcarm.engine.prepare.finish` and ``Result.metrics`` of each
    draw (tests/test_engine_batch.py), computed in one vectorised pass over the draws that
    finished with finite records and share the first one's grid, window, reference and limits;
    any other draw (a non-finite value, its own window) takes that per-run path itself.
    """
    from smcarm.analysis.metrics import DEFAULT_LOST, DEFAULT_STEP_TOL

    B = len(batch)
    out: list[Outcome | None] = [None] * B
    done = []
    for r in range(B):
        div = batch.diverged(prepared[r], r)
        if div is not None:
            out[r] = Outcome("diverged", str(div), diverged=div)
        else:
            done.append(r)
    if not done:
        return out  # type: ignore[return-value]
    rec = batch.rec
    p0 = prepared[done[0]]
    sc = p0.scenario
    fast = [r for r in done if _same_finish(prepared[r], p0)]
    # draw by draw on its own rows (a fancy index would copy every draw's records first)
    fast = [r for r in fast if all(np.isfinite(rec[k][r]).all() for k in ("q", "dq", "tau"))]
    try:
        vec = _vector_finish(p0, rec, np.array(fast, dtype=np.int64),
                             getattr(sc, "lost", None) or DEFAULT_LOST,
                             getattr(sc, "step_tol", DEFAULT_STEP_TOL)) if fast else {}
    except ValueError:  # a window of fewer than two samples: the per-run path says so
        vec = {}
    for r in done:
        out[r] = vec.get(r) or _exact(prepared[r], batch.records(r))
    return out  # type: ignore[return-value]


def _vector_finish(p0: PreparedRun, rec: dict, idx: np.ndarray, lost, step_tol
                   ) -> dict[int, Outcome]:
    """Status and metrics of the draws ``idx`` (finished, finite, sharing ``p0``'s inputs):
    the operations of :func:`~smcarm.analysis.metrics.run_status` and
    :func:`~smcarm.analysis.metrics.metrics` without a :class:`Result` per draw.

    What is shared is computed once (window rows, the task-space reference); elementwise
    work (forward kinematics, limit ratios) and the maxima run over all draws at once. Every
    sum is the per-run path's own function on a draw's rows of a single run's shape
    (:func:`~smcarm.analysis.metrics.rms_diff`, ``total_variation``): NumPy's pairwise
    summation groups a sum over a view of a larger array differently, which changes last
    bits."""
    from smcarm.analysis.metrics import (
        _step_error,
        limit_phrase,
        lost_status,
        peak_ratios,
        rms_diff,
        step_phrase,
        total_variation,
        window_rows,
    )
    from smcarm.engine.prepare import reference_rows, task_reference

    sc = p0.scenario
    model = sc.plant.model
    t = p0.t
    n = p0.n
    take = (lambda a: a[idx[0]:idx[-1] + 1]) if np.all(np.diff(idx) == 1) else \
        (lambda a: a[idx])
    Q, DQ, TAU, ERR = (take(rec[k]) for k in ("q", "dq", "tau", "err"))
    q_ref, dq_ref = reference_rows(p0.ref)[:2]
    X = x_ref = None
    if p0.task is not None:
        X = model.fk(Q, model.params)  # row by row: the same values as one run's fk
        x_ref = task_reference(sc.reference, t, sc.sim.dt)
    labels = model.task_labels
    w0, w1 = sc.window
    m = window_rows(t, w0, w1)
    # run_status(): the window cut at the run's end (the whole run if nothing is left)
    t0, t1 = w0, min(w1, float(t[-1]))
    if not t1 - t0 >= 2 * (t[1] - t[0]):
        t0, t1 = float(t[0]), float(t[-1])
    ms = window_rows(t, t0, t1)
    same = m == ms if isinstance(m, slice) and isinstance(ms, slice) else \
        np.array_equal(np.arange(len(t))[m], np.arange(len(t))[ms])

    def errors(j, rows):
        """``rms_errors`` of draw ``j``: names and values in its order, and the joint part."""
        names, vals = [], []
        if X is not None:
            ex = rms_diff(x_ref, X[j], rows)
            names += [f"e_{lab}" for lab in labels]
            vals += [float(v) for v in ex]
        ej = rms_diff(q_ref, Q[j], rows)
        names += [f"e_{i + 1}" for i in range(n)]
        vals += [float(v) for v in ej]
        return names, vals, ej

    tau_max = np.max(np.abs(TAU), axis=(1, 2))
    tau_ratio, kt, it = peak_ratios(TAU, model.torque_limit)
    dq_ratio, kv, iv = peak_ratios(DQ, model.velocity_limit)
    lost_joint, lost_task = lost
    out = {}
    for j, r in enumerate(idx.tolist()):
        names, vals, ej = errors(j, m)
        ev = rms_diff(dq_ref, DQ[j], m)
        step_m = _step_error(ERR[j], m, ej)
        metrics = dict(zip(names, vals, strict=True))
        metrics.update({f"ev_{i + 1}": float(v) for i, v in enumerate(ev)})
        metrics["tau_max"] = float(tau_max[j])
        metrics["tv_tau"] = total_variation(TAU[j], m)
        metrics["tau_peak_ratio"] = float(tau_ratio[j])
        metrics["dq_peak_ratio"] = float(dq_ratio[j])
        metrics["step_err"] = step_m
        if same:
            s_names, s_vals, step_s = names, vals, step_m
        else:
            s_names, s_vals, ej_s = errors(j, ms)
            step_s = _step_error(ERR[j], ms, ej_s)
        status, detail = lost_status(dict(zip(s_names, s_vals, strict=True)), lost_joint,
                                     lost_task, t0, t1)
        parts = []
        for what, rr, kk, ii in (("torque", tau_ratio, kt, it), ("velocity", dq_ratio, kv, iv)):
            if rr[j] > 1.0:
                parts.append(limit_phrase(what, float(rr[j]), int(ii[j]), t[int(kk[j])]))
        over = "; ".join(parts)
        if over:
            detail = f"{detail}; {over}" if detail else over
        step = step_phrase(step_s, step_tol)
        if step:
            detail = f"{detail}; {step}" if detail else step
        out[r] = Outcome(status, detail, metrics)
    return out

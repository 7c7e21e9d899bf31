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

    One :func:`~smcarm.analysis.metrics.score` call over the stacked records of the draws that
    finished and share the first one's grid, window, reference and limits: the function that
    :func:`~smcarm.engine.prepare.finish` and ``Result.metrics`` run on a batch of one, so each
    draw's status and metrics are its own run's, bit for bit (tests/test_engine_batch.py). Any
    other draw (its own window or thresholds) takes that per-run path itself.
    """
    from smcarm.analysis.metrics import DEFAULT_LOST, DEFAULT_STEP_TOL, Runs, score
    from smcarm.engine.prepare import reference_rows, task_reference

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
    model = sc.plant.model
    idx = np.array([r for r in done if _same_finish(prepared[r], p0)], dtype=np.int64)
    # one run of rows: views of the records (a fancy index copies every draw's records)
    take = (lambda a: a[idx[0]:idx[-1] + 1]) if np.all(np.diff(idx) == 1) else \
        (lambda a: a[idx])
    Q = take(rec["q"])
    q_ref, dq_ref = reference_rows(p0.ref)[:2]
    runs = Runs(t=p0.t, q=Q, dq=take(rec["dq"]), tau=take(rec["tau"]), err=take(rec["err"]),
                q_ref=q_ref, dq_ref=dq_ref,
                # row by row: the same values as one run's fk
                x=None if p0.task is None else model.fk(Q, model.params),
                x_ref=None if p0.task is None else task_reference(sc.reference, p0.t,
                                                                  sc.sim.dt),
                task_labels=tuple(model.task_labels), window=sc.window,
                lost=getattr(sc, "lost", None) or DEFAULT_LOST,
                step_tol=getattr(sc, "step_tol", DEFAULT_STEP_TOL),
                torque_limit=model.torque_limit, velocity_limit=model.velocity_limit)
    try:
        scored = dict(zip(idx.tolist(), score(runs), strict=True))
    except ValueError:  # a window of fewer than two samples: the per-run path says so
        scored = {}
    for r in done:
        s = scored.get(r)
        out[r] = (Outcome(s.status, s.detail, s.metrics) if s is not None
                  else _exact(prepared[r], batch.records(r)))
    return out  # type: ignore[return-value]

"""One tuning trial: the scenario at trial gains, its run and its scores (objective, constraints,
status)."""

from __future__ import annotations

import hashlib
import itertools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from smcarm.errors import ScenarioError, SimulationDiverged
from smcarm.laws import get_law
from smcarm.studies.tuning.space import OBJECTIVES, parse_budget

#: Fraction of ``t_end`` simulated first to prune trials that already break the budget.
PREFIX = 0.2
#: The percentile of the draws' errors that is a robust trial's objective.
PERCENTILE = 95
#: Draws run first (in one batch) before the others, which run one at a time: enough for the
#: objective's lower bound.
FIRST_DRAWS = 2


def percentile_bound(known, n: int, q: float = PERCENTILE) -> float:
    """A lower bound on the ``q``-th percentile (NumPy's linear one) of ``n`` values of which
    ``known`` are known: it is at least the value ranked ``j = floor(q / 100 (n - 1))`` from
    the bottom, which is the ``(n - j)``-th largest, and the ``(n - j)``-th largest of all is at
    least the ``(n - j)``-th largest of any of them. ``-inf`` with fewer known values.

    With ``n = 8`` and ``q = 95``: the second largest of the draws run so far."""
    r = n - math.floor(q / 100.0 * (n - 1))
    if len(known) < r:
        return -math.inf
    return float(sorted(known)[-r])


def run_fields(res, model) -> tuple[str | None, np.ndarray | None]:
    """``(status, torque_limit)`` of a run: ``Result.status`` (``"ok"``/``"lost"``; ``None``
    without a run) and the robot's ``RobotModel.torque_limit`` (per joint, ``inf`` where none
    is given, or ``None``)."""
    lim = model.torque_limit
    status = None if res is None else str(res.status)
    return status, (None if lim is None else np.asarray(lim, dtype=float))


@dataclass
class Evaluation:
    """What one set of gains scored.

    Attributes
    ----------
    outcome : str
        ``ok`` (full run, budget met), ``over_budget``, ``lost``, ``diverged``, or one of these
        with ``prefix:`` in front when the prefix already decided it (the run was stopped there).
    value : float
        The objective (``nan`` when stopped early or diverged).
    constraints : list of float
        ``[torque, tv_tau, status]``, each met when ``≤ 0``.
    tv_tau : float
    metrics : dict
        Every ``metrics.csv`` column of the nominal (first) run, when it ran in full.
    seconds_prefix, seconds_full : float
        Wall time spent in the prefix and in the full runs.
    bound : float
        When the trial was stopped because it cannot reach the sampler's good group
        (outcome ``bound``): the lower bound of its objective that proved it (else NaN).
    """

    outcome: str
    value: float
    constraints: list[float]
    tv_tau: float = math.nan
    metrics: dict = field(default_factory=dict)
    seconds_prefix: float = 0.0
    seconds_full: float = 0.0
    bound: float = math.nan

    @property
    def feasible(self) -> bool:
        """All constraints met."""
        return all(c <= 0 for c in self.constraints)

    @property
    def stopped_early(self) -> bool:
        """The prefix decided the trial."""
        return self.outcome.startswith("prefix:")


class Problem:
    """One law on one scenario file, with its objective, budget and common draws.

    Parameters
    ----------
    path : path
        Scenario file.
    law : str
        Law key; the file must configure it.
    objective : {"e_joint", "e_task"}
    budget : mapping
        ``tau_max`` and/or ``tv_tau`` (see :func:`parse_budget`).
    robust : int, optional
        Number of draws of the file's ``[random]`` table to score (their 95th percentile).
    seed : int
        Seed of those draws.
    prune : bool
        Simulate a prefix first and stop trials it proves infeasible.
    batch : bool
        Run a trial's first :data:`FIRST_DRAWS` draws in one compiled call
        (:func:`smcarm.engine.batch.run_batch`; default), the others one at a time, each only
        while the trial can still matter. ``False`` runs them one by one through
        :func:`smcarm.simulate`; the evaluation is the same, bit for bit
        (tests/test_studies_tuning.py).
    """

    def __init__(self, path: str | Path, law: str, objective: str = "e_joint",
                 budget: Mapping | None = None, robust: int | None = None, seed: int = 0,
                 prune: bool = True, batch: bool = True):
        from smcarm.scenario import load_scenarios
        from smcarm.scenario.loader import _read_toml, laws_table

        self.path = Path(path)
        self.text = self.path.read_text(encoding="utf-8") if self.path.is_file() else ""
        doc = _read_toml(self.path, str(self.path))
        self.doc = doc
        self.law = get_law(law, "--law", str(law))
        ctrl = doc.get(laws_table(doc, str(self.path)), {})
        if self.law.key not in ctrl:
            raise ScenarioError(f"law {self.law.key!r} is not configured by {self.path}; it "
                                f"has {sorted(ctrl)}", "--law")
        if objective not in OBJECTIVES:
            raise ScenarioError(f"expected one of {list(OBJECTIVES)}, got {objective!r}",
                                "--objective")
        self.objective = objective
        self.budget = parse_budget(budget)
        self.base = next(sc for sc in load_scenarios(self.path) if sc.law.key == self.law.key)
        if objective == "e_task" and self.base.plant.model.fk is None:
            raise ScenarioError("this robot has no task-space position; use e_joint",
                                "--objective")
        self.robust = robust
        self.seed = int(seed)
        self.prune = prune
        self.batch = batch
        self.scenarios = [self.base]
        if robust is not None:
            self.scenarios = self._draws(int(robust))
        lim = self.budget.get("tau_max")
        if lim is None:
            _, lim = run_fields(None, self.base.plant.model)
        self.tau_limit = None if lim is None else np.broadcast_to(np.asarray(lim, float),
                                                                  (self.base.n,))

    def _draws(self, runs: int) -> list:
        from smcarm.scenario.random import apply_draw, draw, parse_random

        if runs < 1:
            raise ScenarioError(f"expected a number of draws >= 1, got {runs}", "--robust")
        dep = self.base.deployment
        noisy = bool(np.any(np.asarray(dep.noise_q) > 0) or np.any(np.asarray(dep.noise_dq) > 0))
        if "random" not in self.doc and not noisy:
            raise ScenarioError("--robust needs a [random] table or sensor noise in the "
                                "scenario", str(self.path), "random")
        n_sines = self.base.plant.disturbance.amplitude.shape[0]
        # sensor noise alone: the draws differ in their noise seeds only (draw r's seed is
        # Monte Carlo run r's, as everywhere)
        entries = (parse_random(self.doc["random"], self.base.n, n_sines, str(self.path))
                   if "random" in self.doc else [])
        out = []
        for r in range(runs):
            values, noise_seed = draw(entries, self.seed, r)
            out.append(apply_draw(self.base, values, noise_seed, {}))
        return out

    @property
    def digest(self) -> str:
        """Hash of the scenario text (a resumed study must tune the same file)."""
        return hashlib.sha1(self.text.encode()).hexdigest()[:16]

    def gains(self, values: Mapping[str, float]) -> dict:
        """The scenario's gains with ``values`` substituted (what a trial runs)."""
        return {**self.base.gains_input, **{k: float(v) for k, v in values.items()}}

    def error(self, res) -> float:
        """The objective of one run: RMS over joints (or task coordinates) of Eq. (51)."""
        return self._error(res.rms_errors(), res.task_labels, res.n)

    def _error(self, rms: Mapping[str, float], task_labels, n: int) -> float:
        """:meth:`error` from the run's window RMS errors (``e_<label>``, ``e_<joint>``)."""
        if self.objective == "e_task":
            vals = [rms[f"e_{lab}"] for lab in task_labels]
        else:
            vals = [rms[f"e_{i + 1}"] for i in range(n)]
        return float(np.sqrt(np.mean(np.square(vals))))

    def _constraints(self, peak: np.ndarray, tv: float, status: str) -> list[float]:
        c_tau = -1.0 if self.tau_limit is None else float(np.max(peak / self.tau_limit) - 1.0)
        tv_b = self.budget.get("tv_tau")
        c_tv = -1.0 if tv_b is None else float(tv / tv_b - 1.0)
        return [c_tau, c_tv, 0.0 if status == "ok" else 1.0]

    def _prefix(self, sc) -> tuple[list[float], str] | None:
        """Constraints of the first :data:`PREFIX` of ``sc``'s run; ``None`` if it proves
        nothing (all met so far)."""
        from smcarm.sim import simulate

        opt = sc.sim
        steps = max(2, int(round(PREFIX * opt.t_end / opt.dt)))
        t_pre = steps * opt.dt
        if t_pre >= opt.t_end:
            return None
        w0, w1 = sc.window
        # the full run's window cut at the prefix's end (run_status scores a prefix that misses
        # it whole): not with_sim, whose window must fit
        short = replace(sc, sim=replace(sc.sim, t_end=t_pre),
                        window=(min(w0, t_pre), min(w1, t_pre)))
        try:
            res = simulate(short)
        except SimulationDiverged:
            return [0.0, 0.0, 1.0], "diverged"
        status, _ = run_fields(res, sc.plant.model)
        peak = np.max(np.abs(res.tau), axis=0)
        m = (res.t >= w0 - 1e-9) & (res.t <= w1 + 1e-9)
        tv = float(np.abs(np.diff(res.tau[m], axis=0)).sum()) if m.sum() >= 2 else 0.0
        cons = self._constraints(peak, tv, status)
        if all(c <= 0 for c in cons):
            return None
        return cons, ("lost" if status != "ok" else "over_budget")

    def evaluate(self, values: Mapping[str, float], cutoff: float | None = None) -> Evaluation:
        """Run the trial ``values`` (gain name → value) and score it.

        ``cutoff``: stop the draws as soon as the objective's lower bound
        (:func:`percentile_bound` of the draws run so far) exceeds it; the outcome is then
        ``bound`` and the value NaN. With the value that a trial must beat to enter the TPE
        sampler's good group for the rest of the study (:func:`good_cutoff`), no later
        suggestion and no best trial changes (docs/tuning.md, "Exact early stopping")."""

        gains = self.gains(values)
        scs = [sc.with_gains(**gains) for sc in self.scenarios]
        t_pre = 0.0
        if self.prune:
            t0 = time.perf_counter()
            early = self._prefix(scs[0])
            t_pre = time.perf_counter() - t0
            if early is not None:
                return Evaluation(f"prefix:{early[1]}", math.nan, early[0], seconds_prefix=t_pre)
        t0 = time.perf_counter()
        errs, worst, first = [], None, {}
        tv_all = []
        outcome = "ok"
        runs = self._runs(scs)
        if len(scs) > FIRST_DRAWS:
            # the first draws in one batch, then one draw at a time (generators: nothing runs
            # until asked), each only while the trial can still matter: one over the budget
            # ends it (with or without a cutoff), and so does the bound; the evaluation is the
            # same, bit for bit, as all draws in one batch (a batch saves calls, not steps)
            runs = itertools.chain(self._runs(scs[:FIRST_DRAWS]),
                                   *(self._runs([sc]) for sc in scs[FIRST_DRAWS:]))
        for k, run in enumerate(runs):
            if run is None:  # diverged
                return Evaluation("diverged", math.nan, [0.0, 0.0, 1.0], metrics=first,
                                  seconds_prefix=t_pre, seconds_full=time.perf_counter() - t0)
            status, m, peak, err = run
            if k == 0:
                first = m
            cons = self._constraints(peak, m["tv_tau"], status)
            worst = cons if worst is None else [max(a, b) for a, b in zip(worst, cons,
                                                                           strict=True)]
            errs.append(err)
            tv_all.append(m["tv_tau"])
            if status != "ok":
                outcome = "lost"
            if any(c > 0 for c in cons):
                # one draw over budget already makes the trial infeasible; skip the others
                outcome = outcome if outcome == "lost" else "over_budget"
                if k < len(scs) - 1:
                    outcome = f"draw{k}:{outcome}"
                    break
            if cutoff is not None and outcome == "ok" and k < len(scs) - 1:
                lb = percentile_bound(errs, len(scs))
                if lb > cutoff:
                    return Evaluation("bound", math.nan, worst, math.nan, first, t_pre,
                                      time.perf_counter() - t0, lb)
        q = PERCENTILE if self.robust is not None else 50  # one run: the value itself
        value = float(np.percentile(errs, q))
        tv = float(np.percentile(tv_all, q))
        return Evaluation(outcome, value, worst, tv, first, t_pre, time.perf_counter() - t0)

    def _runs(self, scs):
        """Per draw, in order: ``(status, metrics, per-joint torque peak, objective)``, or
        None for a diverged run (after which nothing more is needed). The draws run in one
        compiled batch when there are several on the smcarm plant, else one by one."""
        from smcarm.sim import simulate

        model = scs[0].plant.model
        if self.batch and len(scs) > 1 and all(
                getattr(sc.plant, "engine", "smcarm") == "smcarm" for sc in scs):
            from smcarm.engine.batch import finish_batch, run_batch
            from smcarm.engine.prepare import prepare

            prepared = [prepare(sc) for sc in scs]
            batch = run_batch(prepared)
            tau = batch.rec["tau"]
            for k, o in enumerate(finish_batch(prepared, batch)):
                if o.diverged is not None:
                    yield None
                    return
                if o.error is not None:
                    raise o.error
                yield (o.status, o.metrics, np.max(np.abs(tau[k]), axis=0),
                       self._error(o.metrics, model.task_labels, prepared[k].n))
            return
        for sc in scs:
            try:
                res = simulate(sc)
            except SimulationDiverged:
                yield None
                return
            status, _ = run_fields(res, sc.plant.model)
            yield (status, res.metrics(), np.max(np.abs(res.tau), axis=0), self.error(res))

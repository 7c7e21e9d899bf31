"""One law on one track of a bench (:class:`LawTrack`): its tuning seeds, scoring runs and
checks, and the statistics it gives (docs/bench.md). :mod:`~smcarm.studies.bench.runner` makes
them; :mod:`~smcarm.studies.bench.results` writes and reads them back."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from smcarm.studies.bench.scoring import track_stats
from smcarm.studies.bench.stats import floored
from smcarm.studies.bench.suite import ROBUSTNESS


def _finished(row: dict) -> float:
    """1 for a scoring run that finished within both budgets (``ok`` or ``lost``), else 0."""
    return float(row["status"] in ("ok", "lost"))


#: The statuses of a scoring run: the run's own (``ok``, ``lost``, ``diverged``, ``error``)
#: and ``over_budget``: it finished but broke the torque or the chattering budget (rules 2 check
#: both budgets on every scoring run and count such a run as a failure).
OVER_BUDGET = "over_budget"


@dataclass
class LawTrack:
    """One law on one track: its tuning seeds, scoring runs and checks.

    Attributes
    ----------
    law, label, origin : str
    track : str
    reason : str
        Empty when the law met the budget with at least one tuning seed; else why not.
    seeds : list of dict
        Per tuning seed: ``seed``, ``feasible``, ``best_trial``, ``value`` (its tuning
        objective), ``gains``, ``file`` (the scoring scenario at its gains).
    rows : list of dict
        One per scoring run: ``seed``, ``draw``, ``status``, ``e_joint``, ``tau_ratio``,
        ``success`` and every metric of the run.
    rep_seed : int or None
        The tuning seed whose gains ``best.toml`` holds (the median of the seeds' medians).
    robustness : dict
        Per robustness condition: ``(successes, runs)`` over all its levels.
    levels : dict
        Per robustness condition: ``[(level, successes, runs), ...]``.
    start_rows : list of dict
        The scoring runs at the law's start gains (trial 0 of every study): what tuning bought.
    fraction_rows : dict
        Per fraction of the trial budget (:data:`BUDGET_FRACTIONS`): the scoring runs of each
        seed's best gains within that many trials.
    curves : dict
        Per tuning seed: the best feasible objective after each trial (NaN before the first
        feasible one), the anytime curve.
    dt_change : float
        Relative change of the error on draw 0 at ``dt/2`` (NaN when not run).
    seconds : float
    tuning_seeds : tuple of int
        The suite's tuning seeds: the replicates, each one whether it found gains or not.
    draws : int
        Scoring draws per tuning seed on the track.
    phases : dict
        Wall seconds per phase: ``tuning`` (every seed's study), ``scoring`` (the start gains,
        every seed's gains and the budget fractions on the scoring draws), ``step`` (the dt/2
        check) and ``robustness`` (every graded level). A timing: in no table.
    """

    law: str
    label: str
    origin: str
    track: str
    reason: str = ""
    seeds: list = field(default_factory=list)
    rows: list = field(default_factory=list)
    rep_seed: int | None = None
    robustness: dict = field(default_factory=dict)
    levels: dict = field(default_factory=dict)
    start_rows: list = field(default_factory=list)
    fraction_rows: dict = field(default_factory=dict)
    curves: dict = field(default_factory=dict)
    dt_change: float = math.nan
    seconds: float = 0.0
    tuning_seeds: tuple = ()
    draws: int = 1
    phases: dict = field(default_factory=dict)

    @property
    def failed(self) -> bool:
        """No tuning seed met the budget, or the law could not run the track."""
        return bool(self.reason)

    def values(self, key: str) -> np.ndarray:
        """``key`` over the scoring runs (NaN where a run did not finish)."""
        return np.array([float(r.get(key, math.nan)) for r in self.rows], dtype=float)

    def matrix(self, key: str | Callable[[dict], float], fill: float = math.nan,
               rows: Sequence[dict] | None = None,
               seeds: Sequence[int] | None = None) -> np.ndarray:
        """``key`` (a column, or a function of a row) over the scoring runs as a (tuning seeds
        x draws) array, ``fill`` for
        every run of a seed that found no gains meeting the budget (it has no runs). ``rows``
        and ``seeds``: other scoring runs than the tuned ones (the start gains: seed ``-1``; a
        fraction of the budget), default the tuned ones over the tuning seeds."""
        rows = self.rows if rows is None else rows
        seeds = tuple(self.tuning_seeds if seeds is None else seeds)
        m = np.full((len(seeds), self.draws), fill, dtype=float)
        row = {s: i for i, s in enumerate(seeds)}
        for r in rows:
            m[row[r["seed"]], r["draw"]] = (key(r) if callable(key)
                                            else float(r.get(key, math.nan)))
        return m

    def error_matrix(self, rows: Sequence[dict] | None = None,
                     seeds: Sequence[int] | None = None) -> np.ndarray:
        """The errors of the statistics (docs/bench.md): seeds x draws, floored at
        :data:`~smcarm.studies.bench.stats.ERROR_FLOOR`, ``inf`` for a run that did not
        finish or broke a budget and for every run of a seed without gains. ``rows`` and
        ``seeds``: other scoring runs than the tuned ones (the start gains: seed ``-1``; a
        fraction of the budget), default the tuned ones over the tuning seeds."""
        return floored(self.matrix("e_joint", math.inf, rows, seeds),
                       self.matrix(_finished, 0.0, rows, seeds) > 0)

    @property
    def robustness_score(self) -> float:
        """The mean success rate over every graded level of every robustness condition (NaN
        when none ran: a law that could not run the track scores 0 on the board)."""
        rates = [k / n for per in self.levels.values() for _, k, n in per if n]
        return float(np.mean(rates)) if rates else math.nan

    def summary(self) -> dict:
        """The scores of docs/bench.md: track scores with bootstrap 95 % intervals,
        percentiles, rates."""
        out = {"law": self.law, "label": self.label, "origin": self.origin, "track": self.track,
               "reason": self.reason,
               "seeds_ok": sum(s["feasible"] for s in self.seeds),
               "seeds": len(self.tuning_seeds), "runs": len(self.tuning_seeds) * self.draws,
               "rep_seed": self.rep_seed}
        out.update(track_stats(self.law, self.track, self.error_matrix(), self.matrix("tv_tau"),
                               self.matrix("success", 0.0) > 0))
        out["finished"] = int(sum(_finished(r) for r in self.rows))
        tr = self.values("tau_ratio")
        out["tau_peak_ratio"] = float(np.nanmax(tr)) if np.isfinite(tr).any() else math.nan
        tm = self.values("tau_max")
        out["tau_peak"] = float(np.nanmax(tm)) if np.isfinite(tm).any() else math.nan
        se = self.values("step_err")
        out["step_err"] = float(np.nanmedian(se)) if np.isfinite(se).any() else math.nan
        for c in ROBUSTNESS:
            k, n = self.robustness.get(c, (0, 0))
            out[f"success_{c}"] = k / n if n else math.nan
        out["robustness"] = self.robustness_score
        out["over_budget"] = sum(r["status"] == OVER_BUDGET for r in self.rows)
        start = self.error_matrix(self.start_rows, (-1,)) if self.start_rows else None
        out["e_start"] = (float(np.median(start)) if start is not None else math.nan)
        out["start_success"] = (sum(bool(r["success"]) for r in self.start_rows)
                                / len(self.start_rows) if self.start_rows else math.nan)
        out["dt_change"] = self.dt_change
        out["seconds"] = self.seconds
        return out

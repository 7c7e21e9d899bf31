"""What a tuning study leaves: the result object, trials.csv, the best trial, the Pareto front and
the figures."""

from __future__ import annotations

import csv
import io
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcarm.laws.base import ControlLaw
from smcarm.studies.tuning.objective import Problem
from smcarm.studies.tuning.space import Dim
from smcarm.studies.tuning.storage import (
    _CONSTRAINTS,
    _optuna,
    trial_info,
)


@dataclass
class TuneResult:
    """The outcome of :func:`tune`.

    Attributes
    ----------
    law : ControlLaw
    study : optuna.Study
    problem : Problem
    best_gains : dict or None
        The complete gains table of the best feasible trial (``None``: no trial met the budget).
    best_value : float or None
        Its objective.
    best_trial : int or None
        Its number.
    best_metrics : dict
        Its ``metrics.csv`` columns (nominal run).
    rows : list of dict
        One row per trial (the content of ``trials.csv``).
    seconds : float
        Wall time of the optimisation in this process.
    timing : dict
        Where that time went, in seconds: ``simulation_s`` (the runs), ``sampler_s`` (the
        sampler's work, in ``suggest_float``), ``objective_other_s`` (scoring and the trial's
        attributes), ``optuna_bookkeeping_s`` (Optuna's ask and tell on the in-memory copy),
        ``storage_write_s`` and ``storage_read_s`` (the study's storage), ``other_s`` (the
        rest: waiting for workers, the progress bar); and ``sampler_s_quarters``, the sampler's
        mean seconds per trial in each quarter of this process's trials (TPE's work grows
        with the study).
    """

    law: ControlLaw
    study: object
    problem: Problem
    best_gains: dict | None
    best_value: float | None
    best_trial: int | None
    best_metrics: dict
    rows: list[dict]
    seconds: float = 0.0
    timing: dict = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        """At least one trial met the budget."""
        return self.best_gains is not None

    def pruning_summary(self) -> dict[str, float]:
        """Measured effect of prefix pruning: trials stopped, time the prefixes cost, and time
        saved (for each stopped trial, the median full-run time of this study minus its
        prefix), all in seconds."""
        full = [r["seconds_full"] for r in self.rows if r["seconds_full"] > 0
                and not str(r["outcome"]).startswith("draw")]
        med = float(np.median(full)) if full else math.nan
        stopped = [r for r in self.rows if str(r["outcome"]).startswith("prefix:")]
        prefix_cost = sum(r["seconds_prefix"] for r in self.rows)
        saved = sum(med - r["seconds_prefix"] for r in stopped) if full else math.nan
        spent = sum(r["seconds_prefix"] + r["seconds_full"] for r in self.rows)
        return {"trials": len(self.rows), "stopped": len(stopped), "median_full_s": med,
                "prefix_s": prefix_cost, "saved_s": saved,
                "net_saved_s": saved - sum(r["seconds_prefix"] for r in self.rows
                                           if not str(r["outcome"]).startswith("prefix:")),
                "simulated_s": spent}

    # -- figures (Matplotlib's object API: no global state) --

    def plot_convergence(self, path=None, formats=None):
        """Objective of every trial and the best feasible value so far (written to ``path``,
        in each of ``formats``, else those of an enclosing
        :func:`~smcarm.outputs.folders.figure_options` block, else its suffix's)."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(7, 4), layout="constrained")
        ax = fig.add_subplot()
        xs, ys, feas = [], [], []
        for r in self.rows:
            if r["value"] != "" and math.isfinite(float(r["value"])):
                xs.append(r["number"])
                ys.append(float(r["value"]))
                feas.append(r["feasible"])
        xs, ys, feas = np.array(xs), np.array(ys), np.array(feas, bool)
        if len(xs):
            ax.scatter(xs[feas], ys[feas], s=12, color="tab:blue", label="feasible trial")
            ax.scatter(xs[~feas], ys[~feas], s=12, color="tab:gray", marker="x",
                       label="over budget / lost")
            best, cur = [], math.inf
            for y, f in zip(ys, feas, strict=True):
                cur = min(cur, y) if f else cur
                best.append(cur)
            ax.step(xs, best, where="post", color="tab:red", label="best feasible so far")
            ax.set_yscale("log")
            ax.legend(fontsize=8)
        ax.set_xlabel("trial")
        ax.set_ylabel(f"{self.problem.objective} [{objective_unit(self.problem.objective)}]")
        ax.set_title(f"{self.problem.base.name} / {self.law.label}: convergence")
        return _save(fig, path, formats)

    def importances(self) -> dict[str, float]:
        """Optuna's parameter importances (its default evaluator) on completed trials."""
        optuna = _optuna()
        target = (lambda t: t.values[0]) if self.problem_is_pareto else None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "too few trials": equal shares
                return optuna.importance.get_param_importances(self.study, target=target)
        except (RuntimeError, ValueError):  # no completed trial
            return {}

    @property
    def problem_is_pareto(self) -> bool:
        """The study has two objectives (error, tv_tau)."""
        return len(self.study.directions) > 1

    def plot_importance(self, path=None, formats=None):
        """Bar chart of :meth:`importances` (``path``, ``formats`` as
        :meth:`plot_convergence`)."""
        from matplotlib.figure import Figure

        imp = self.importances()
        fig = Figure(figsize=(6, 0.4 * max(3, len(imp)) + 1), layout="constrained")
        ax = fig.add_subplot()
        names = list(imp)[::-1]
        ax.barh(names, [imp[k] for k in names], color="tab:blue")
        if not imp:
            ax.text(0.5, 0.5, "too few completed trials", ha="center", transform=ax.transAxes)
        ax.set_xlabel("importance (Optuna, normalised)")
        ax.set_title(f"{self.problem.base.name} / {self.law.label}: parameter importance")
        return _save(fig, path, formats)

    def plot_pareto(self, path=None, formats=None):
        """Error against tv_tau of every completed trial, the Pareto front of feasible ones
        (``path``, ``formats`` as :meth:`plot_convergence`)."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6, 4.5), layout="constrained")
        ax = fig.add_subplot()
        pts = [(float(r["value"]), float(r["value_tv_tau"]), r["feasible"]) for r in self.rows
               if r.get("value_tv_tau", "") != "" and r["value"] != ""]
        if pts:
            a = np.array(pts)
            f = a[:, 2].astype(bool)
            ax.scatter(a[~f, 1], a[~f, 0], s=12, marker="x", color="tab:gray",
                       label="infeasible")
            ax.scatter(a[f, 1], a[f, 0], s=12, color="tab:blue", label="feasible")
            front = pareto_front(a[f, :2])
            if len(front):
                fr = a[f][front]
                o = np.argsort(fr[:, 1])
                ax.plot(fr[o, 1], fr[o, 0], "o-", color="tab:red", label="Pareto front")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.legend(fontsize=8)
        ax.set_xlabel("tv_tau [N·m]")
        ax.set_ylabel(self.problem.objective)
        ax.set_title(f"{self.problem.base.name} / {self.law.label}: error vs chattering")
        return _save(fig, path, formats)


def objective_unit(objective: str) -> str:
    """Unit of a study's objective: ``m`` for ``e_task``, ``rad`` for ``e_joint`` (the RMS
    joint error; m for a prismatic joint)."""
    return "m" if objective == "e_task" else "rad"


def pareto_front(points: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated rows of ``points`` (both columns minimised)."""
    pts = np.asarray(points, float)
    keep = []
    for i, p in enumerate(pts):
        dominated = np.any(np.all(pts <= p, axis=1) & np.any(pts < p, axis=1))
        if not dominated:
            keep.append(i)
    return np.array(keep, dtype=int)


def _save(fig, path, formats=None):
    """Write ``fig`` to ``path``: in each of ``formats``, else in those an enclosing
    :func:`~smcarm.outputs.folders.figure_options` block chose (``smcarm tune --format``), else
    in its suffix's format; at that block's resolution (default 110 dpi)."""
    if path is not None:
        from smcarm.outputs.folders import FIGURE_FORMATS, figure_formats, save_figure

        fmt = Path(path).suffix.lstrip(".").lower()
        formats = formats or figure_formats(chosen=True) or (
            (fmt,) if fmt in FIGURE_FORMATS else None)
        if formats:  # atomic, and listed in the output folder's manifest
            save_figure(fig, path, formats=tuple(formats))
        else:
            fig.savefig(path, dpi=110)
    return fig


def _rows(study, dims: Sequence[Dim]) -> list[dict]:
    rows = []
    for t in study.get_trials(deepcopy=False):
        info = trial_info(t)
        cons = info.get(_CONSTRAINTS)
        vals = t.values if t.values is not None else []
        m = info.get("metrics", {})
        row = {"number": t.number, "state": t.state.name, "outcome": info.get("outcome", ""),
               "worker": info.get("worker", ""), "process": info.get("process", ""),
            "value": vals[0] if vals else "",
            "feasible": bool(cons is not None and all(c <= 0 for c in cons))}
        if len(study.directions) > 1:
            row["value_tv_tau"] = vals[1] if len(vals) > 1 else ""
        for d in dims:
            row[d.name] = t.params.get(d.name, "")
        names = ("c_torque", "c_tv_tau", "c_status")
        for k, name in enumerate(names):
            row[name] = cons[k] if cons else ""
        for k in ("tau_max", "tv_tau"):
            row[k] = m.get(k, "")
        row["seconds_prefix"] = info.get("seconds_prefix", 0.0)
        row["seconds_full"] = info.get("seconds_full", 0.0)
        rows.append(row)
    return rows


def _csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(list(rows[0]))
        for r in rows:
            # repr: the shortest exact form, so trials.csv gives back the study's values
            w.writerow([repr(v) if isinstance(v, float) else v for v in r.values()])
    return buf.getvalue()


def _best(study, rows: list[dict]) -> int | None:
    """Number of the best feasible trial (lowest error; with two objectives, the lowest error
    on the feasible front)."""
    feas = [r for r in rows if r["state"] == "COMPLETE" and r["feasible"]]
    if not feas:
        return None
    return min(feas, key=lambda r: (float(r["value"]), r["number"]))["number"]

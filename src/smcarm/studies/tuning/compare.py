"""Every law of a scenario tuned with the same budget and trial count, against its scenario gains
(smcarm compare --tuned)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from smcarm.outputs.folders import (
    figure_options,
    output_folder,
    write_text_atomic,
)
from smcarm.studies.tuning.objective import Evaluation, Problem
from smcarm.studies.tuning.report import TuneResult, _csv, objective_unit
from smcarm.studies.tuning.space import parse_budget
from smcarm.studies.tuning.study import NoFeasibleTrial, _check_study_folder, tune
from smcarm.studies.tuning.tuned_toml import relocate_text, replace_laws

#: What :func:`compare_tuned` writes at the top of its folder (each law's study goes in its own
#: sub-folder).
COMPARE_FILES = ("compare.csv", "best.toml", "report.md")


def _full(problem: Problem) -> Evaluation:
    """The scenario's own gains scored like a trial (full run, no pruning)."""
    saved = problem.prune
    problem.prune = False
    try:
        return problem.evaluate({})
    finally:
        problem.prune = saved


def compare_tuned(scenario: str | Path, trials: int, seed: int = 0, out: str | Path = "compare",
                  budget: Mapping | str | None = None, objective: str = "e_joint",
                  workers: int = 1, robust: int | None = None, space: str | Path | None = None,
                  progress: bool = False, laws: Sequence[str] | None = None,
                  resume: bool = False, force: bool = False, storage: str | None = None,
                  pareto: bool = False, formats: Sequence[str] | None = None,
                  dpi: int | None = None) -> dict:
    """Tune every law of a scenario file with the same budget and trial count; write a report.

    Writes ``out/<law>/`` (one :func:`tune` output each), ``out/compare.csv`` (scenario gains and
    tuned gains of each law: objective, peak torque, tv_tau, status), ``out/report.md`` and
    ``out/best.toml`` (the scenario with every law that met the budget at its tuned gains).
    ``resume`` continues the studies of an earlier ``compare`` in ``out``; ``force`` starts them
    again there; ``storage`` and ``pareto`` are passed to each study (as :func:`tune`; one
    storage holds every law's study, each under its own name), and every study's figures are
    written in ``formats`` at ``dpi`` (default png at 110 dpi).

    Returns
    -------
    dict
        ``{"rows": table rows, "results": {law: TuneResult or None}}``.

    Raises
    ------
    NoFeasibleTrial
        No law met the budget (everything is written first).
    """
    from smcarm.scenario import resolve_path
    from smcarm.scenario.loader import _read_toml, laws_table

    path = resolve_path(str(scenario))
    doc = _read_toml(path, str(path))
    keys = list(laws or doc.get(laws_table(doc, str(path)), {}))
    bud = parse_budget(budget)
    outp = Path(out)
    _check_study_folder(outp, "compare", resume, force)
    with figure_options(formats, dpi), output_folder(
            outp, force=force, fresh=not resume, kind="compare",
            claims=COMPARE_FILES):
        results: dict[str, TuneResult | None] = {}
        rows = []
        for key in keys:
            problem = Problem(path, key, objective, bud, robust, seed)
            paper = _full(problem)
            try:
                res = tune(path, key, trials, seed, outp / key, workers=workers,
                           resume=resume, force=force, objective=objective, budget=bud,
                           robust=robust, space=space, progress=progress, storage=storage,
                           pareto=pareto)
            except NoFeasibleTrial as err:
                res = err.result
                results[key] = None
            else:
                results[key] = res
            for kind, ev_val, gains, m, ok in (
                    ("scenario", paper.value, problem.base.gains_input, paper.metrics,
                     paper.feasible),
                    ("tuned", res.best_value if res and res.feasible else math.nan,
                     res.best_gains if res and res.feasible else None,
                     res.best_metrics if res and res.feasible else {}, bool(res and res.feasible))):
                rows.append({"law": problem.law.key, "label": problem.law.label, "gains": kind,
                             objective: ev_val, "tau_max": m.get("tau_max", math.nan),
                             "tv_tau": m.get("tv_tau", math.nan),
                             "status": ("meets budget" if ok else
                                        (paper.outcome if kind == "scenario" else
                                         "no trial met the budget")),
                             "values": gains})
        write_text_atomic(outp / "compare.csv", _csv([{k: v for k, v in r.items() if k != "values"}
                                                       for r in rows]))
        tuned = {k: r.best_gains for k, r in results.items() if r is not None}
        if tuned:
            text = relocate_text(path.read_text(encoding="utf-8"), path.parent, outp)
            write_text_atomic(outp / "best.toml",
                              "# Tuned by smcarm compare --tuned (laws that met the budget)\n"
                              + replace_laws(text, tuned))
        _report(outp / "report.md", doc.get("name", path.stem), rows, bud, trials, seed, objective,
                robust)
        if not tuned:
            raise NoFeasibleTrial(f"no law met the budget on {path}; the studies are kept in "
                                  f"{outp}")
        return {"rows": rows, "results": results}


def _fmt(v) -> str:
    if isinstance(v, float):
        return "—" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def _report(path: Path, name: str, rows: list[dict], budget: dict, trials: int, seed: int,
            objective: str, robust: int | None) -> None:
    bud = ", ".join(f"{k} ≤ {v:g} N·m" for k, v in budget.items()) or "none (status only)"
    lines = [f"# {name}: every law tuned with the same effort", "",
             f"Budget: {bud}. Trials per law: {trials} (Optuna TPE, seed {seed}; trial 0 = the "
             f"scenario's gains). Objective: {objective}"
             + (f", 95th percentile over {robust} draws" if robust else "") + ".", "",
             f"| law | gains | {objective} [{objective_unit(objective)}] | tau_max [N·m] | "
             "tv_tau [N·m] | status |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['label']} | {r['gains']} | {_fmt(r[objective])} | "
                     f"{_fmt(r['tau_max'])} | {_fmt(r['tv_tau'])} | {r['status']} |")
    lines += ["", "## Gains", ""]
    for r in rows:
        if r["values"]:
            g = ", ".join(f"{k} = {_fmt(float(v)) if isinstance(v, int | float) else v}"
                          for k, v in r["values"].items())
            lines.append(f"- {r['label']} ({r['gains']}): {g}")
    write_text_atomic(path, "\n".join(lines) + "\n")

"""Several closed loops run side by side and what they produced: :class:`Comparison`,
:func:`compare`, the step-size and sampling checks, and the files every study writes of its runs
(time series, ``run.json`` with the resolved scenarios). The paper's study
(:mod:`smcarm.studies.compare`) and ``smcarm run`` (:mod:`smcarm.studies.run`) build on it."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from smcarm.analysis.metrics import metric_columns
from smcarm.analysis.result import Result
from smcarm.engine.prepare import task_labels
from smcarm.errors import ScenarioError, SimulationDiverged, SmcarmError
from smcarm.outputs.folders import (
    write_metrics_csv,
    write_run_json,
)
from smcarm.scenario.core import Scenario
from smcarm.sim import simulate


@dataclass
class Comparison:
    """Results of several controllers on one setting.

    Attributes
    ----------
    name : str
        Scenario name.
    results : list of Result
        Completed runs, in the scenario's order.
    metrics : list of dict
        ``Result.metrics()`` of each completed run.
    diverged : list of SimulationDiverged
        Runs that were stopped.
    failed : list of tuple
        ``(label, status, detail)`` of every run without a Result (``diverged``, ``error``).
    order : list of str
        Every controller label in the scenario's order (completed or not).
    keys : dict
        Label → registry key of each law run (:meth:`key_of`).
    half_dt, sampled : Comparison or None
        The same runs at dt/2 and with a sampled controller (``smcarm reproduce``; else None).
    """

    name: str
    results: list[Result] = field(default_factory=list)
    metrics: list[dict] = field(default_factory=list)
    diverged: list[SimulationDiverged] = field(default_factory=list)
    failed: list[tuple[str, str, str]] = field(default_factory=list)
    order: list[str] = field(default_factory=list)
    keys: dict[str, str] = field(default_factory=dict)
    metric_names: list[str] = field(default_factory=list)
    half_dt: Comparison | None = None
    sampled: Comparison | None = None

    @property
    def labels(self) -> list[str]:
        return [r.controller for r in self.results]

    def columns(self) -> list[str]:
        """Metric columns (from the scenarios, or from the first result)."""
        if self.metric_names:
            return list(self.metric_names)
        r = self.results[0]
        return metric_columns(r.n, r.task_labels if r.x is not None else None)

    def table(self) -> dict[str, dict[str, float]]:
        """Controller label → metrics (completed runs, ``ok`` or ``lost``)."""
        return dict(zip(self.labels, self.metrics, strict=True))

    def outcomes(self) -> list[tuple[str, str, str, dict | None]]:
        """``(label, status, detail, metrics or None)`` of every run, in the scenario's order."""
        done = {r.controller: (r.status, r.status_detail, m)
                for r, m in zip(self.results, self.metrics, strict=True)}
        done.update({lab: (st, det, None) for lab, st, det in self.failed})
        order = self.order or [*self.labels, *(f[0] for f in self.failed)]
        return [(lab, *done[lab]) for lab in order if lab in done]

    def key_of(self, label: str) -> str:
        """The registry key of the law labelled ``label``: the one :func:`compare` ran, else
        the registry's (:func:`~smcarm.laws.registry.law_of_label`), else ``label`` itself (a
        hand-built Comparison of a law smcarm does not know)."""
        if label in self.keys:
            return self.keys[label]
        from smcarm.laws.registry import law_of_label

        law = law_of_label(label)
        return law.key if law is not None else label

    def status_lines(self) -> list[str]:
        """One console line per run that is not a plain ``ok``: a warning for a lost run or a
        run over a limit, the reason for a diverged or failed one."""
        return [("warning: " if st in ("ok", "lost") else "") + f"{self.name}/{lab}: {st}"
                + (f": {det}" if det else "")
                for lab, st, det, _ in self.outcomes() if st != "ok" or det]

    @property
    def failed_runs(self) -> bool:
        """Whether a run diverged or failed (the CLI's exit status 3)."""
        return bool(self.failed)

    def write_csv(self, path: Path, columns: list[str] | None = None) -> None:
        """``metrics.csv``: ``law, label, status, status_detail`` then the metrics (``law`` the
        registry key, ``label`` the display name); a run that diverged or failed has its status
        and empty metrics."""
        rows = [{"status": st, "status_detail": det, **(m or {})}
                for _, st, det, m in self.outcomes()]
        cols = columns or self.columns()
        write_metrics_csv(path, rows, ["status", "status_detail", *cols],
                          [(self.key_of(o[0]), o[0]) for o in self.outcomes()])


def compare(scenarios: Sequence[Scenario], progress=None) -> Comparison:
    """Simulate every scenario; a diverging or failing run is recorded, not raised (a bad
    scenario, :class:`~smcarm.errors.ScenarioError`, still is).

    Parameters
    ----------
    scenarios : sequence of Scenario
    progress : tqdm-like, optional
        Updated once per finished run.
    """
    comp = Comparison(scenarios[0].name)
    sc0 = scenarios[0]
    comp.metric_names = metric_columns(sc0.n, task_labels(sc0))
    for sc in scenarios:
        if progress is not None:
            progress.set_description(f"{sc.name} {sc.law.label}")
        comp.order.append(sc.law.label)
        comp.keys[sc.law.label] = sc.law.key
        try:
            res = simulate(sc)
        except SimulationDiverged as err:
            comp.diverged.append(err)
            comp.failed.append((sc.law.label, "diverged",
                                str(err).removeprefix(f"{err.label}: ")))
        except ScenarioError:
            raise
        except Exception as err:  # noqa: BLE001 - a failed run is a row, not a crash
            msg = f"{type(err).__name__}: {err}".replace("\n", " ")
            comp.failed.append((sc.law.label, "error", msg))
        else:
            comp.results.append(res)
            comp.metrics.append(res.metrics())
        if progress is not None:
            progress.update(1)
    return comp


def half_step(sc: Scenario) -> Scenario:
    """``sc`` at half its step ``dt`` (a sampled controller keeps its period)."""
    return sc.with_sim(dt=sc.sim.dt / 2)


#: Control period of the sampled-mode variant :func:`reproduce` reports beside each table [s].
SAMPLED_PERIOD = 1e-3


def sampled(sc: Scenario, period: float = SAMPLED_PERIOD) -> Scenario:
    """``sc`` with its controller sampled every ``period`` (zero-order hold, ideal sensors)."""
    return sc.with_sim(control_period=period)


def step_ratios(comp: Comparison, half: Comparison) -> list[tuple[str, str, float, float]]:
    """``(controller, metric, value at dt, value at dt/2)`` for every metric of every run that
    finished at both steps, in ``comp``'s order (``step_err`` and the limit ratios excluded:
    they are not results of the law)."""
    other = half.table()
    skip = {"step_err", "tau_peak_ratio", "dq_peak_ratio"}
    rows = []
    for lab, m in comp.table().items():
        h = other.get(lab)
        if h is None:
            continue
        rows += [(lab, c, m[c], h[c]) for c in comp.columns() if c not in skip and c in h]
    return rows


def step_check_lines(comp: Comparison, half: Comparison) -> list[str]:
    """The lines ``smcarm run --check-step`` prints: per controller, its ``step_err`` and each
    metric at dt, at dt/2 and the ratio dt/2 / dt (1.000: independent of the step)."""
    lines = []
    steps = {r.controller: r.t[1] - r.t[0] for r in comp.results}
    errs = {lab: m.get("step_err", float("nan")) for lab, m in comp.table().items()}
    cur = None
    for lab, c, v, vh in step_ratios(comp, half):
        if lab != cur:
            cur = lab
            dt = steps[lab]
            lines.append(f"{comp.name}/{lab}: dt = {dt:g} s against dt/2 = {dt / 2:g} s, "
                         f"step_err = {errs[lab]:.3g}")
        ratio = vh / v if v else float("nan")
        lines.append(f"  {c:10s} {v:12.5g} {vh:12.5g}  ratio {ratio:.3f}")
    for lab, st, det, _ in half.outcomes():
        if st not in ("ok", "lost"):
            lines.append(f"{comp.name}/{lab}: at dt/2: {st}: {det}")
    return lines


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, file=sys.stderr, unit="run",
                bar_format="{desc:<24} {bar} {n_fmt}/{total_fmt} [{elapsed}<{remaining}]")


def _save_timeseries(out: Path, comp: Comparison, scenarios: Sequence[Scenario],
                     prefix: str = "") -> None:
    """Every finished run's time series as ``timeseries/<prefix><law key>.npz``
    (:meth:`Result.save`, docs/outputs.md)."""
    if not comp.results:
        return
    (out / "timeseries").mkdir(exist_ok=True)
    keys = {sc.law.label: sc.law.key for sc in scenarios}
    for res in comp.results:
        res.save(out / "timeseries" / f"{prefix}{keys.get(res.controller, res.controller)}.npz")


def write_provenance(out: Path, settings: dict[str, Sequence[Scenario]], command=None,
                     seeds: dict | None = None, **extra) -> None:
    """``run.json`` and the resolved scenarios: ``scenario.toml`` for one setting, else
    ``scenario_<key>.toml`` per setting (e.g. ``scenario_case1.toml``)."""
    from smcarm.outputs.folders import write_text_atomic
    from smcarm.scenario.writer import scenario_toml

    files = {}
    for key, scs in settings.items():
        name = "scenario.toml" if len(settings) == 1 else f"scenario_{key}.toml"
        try:
            text = scenario_toml(scs, folder=out)
        except SmcarmError as err:  # a model or reference the writer cannot express: say so,
            print(f"smcarm: warning: {name} not written: {err}", file=sys.stderr)  # run anyway
            continue
        write_text_atomic(out / name, text)
        files[key] = name
    dep_seeds = {f"{k}.deployment.seed": int(scs[0].deployment.seed)
                 for k, scs in settings.items() if scs and scs[0].deployment.active}
    write_run_json(out, command, {**dep_seeds, **(seeds or {})}, scenarios=files, **extra)


def _series(settings: dict[str, Sequence[Scenario]], prefix: str = "{key}_") -> list[str]:
    """``timeseries/`` names of every run of ``settings`` (as :func:`_save_timeseries`)."""
    return [f"timeseries/{prefix.format(key=key)}{sc.law.key}.npz"
            for key, scs in settings.items() for sc in scs]

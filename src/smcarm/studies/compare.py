"""Running several closed loops and writing what they produced: ``smcarm reproduce`` and
``smcarm run`` are thin wrappers around these functions."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcarm.analysis.metrics import metric_columns
from smcarm.analysis.result import Result
from smcarm.engine.prepare import task_labels
from smcarm.errors import ScenarioError, SimulationDiverged, SmcarmError
from smcarm.outputs.background import FigureWorker
from smcarm.outputs.folders import (
    figure_files,
    figure_options,
    figure_suffix,
    output_folder,
    write_metrics_csv,
    write_run_json,
)
from smcarm.scenario import paper_scenarios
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
    half_dt, sampled : Comparison or None
        The same runs at dt/2 and with a sampled controller (``smcarm reproduce``; else None).
    """

    name: str
    results: list[Result] = field(default_factory=list)
    metrics: list[dict] = field(default_factory=list)
    diverged: list[SimulationDiverged] = field(default_factory=list)
    failed: list[tuple[str, str, str]] = field(default_factory=list)
    order: list[str] = field(default_factory=list)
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
        """``metrics.csv``: ``controller, status, status_detail`` then the metrics; a run that
        diverged or failed has its status and empty metrics."""
        rows = [{"status": st, "status_detail": det, **(m or {})}
                for _, st, det, m in self.outcomes()]
        cols = columns or self.columns()
        write_metrics_csv(path, rows, ["status", "status_detail", *cols],
                          [o[0] for o in self.outcomes()])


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


#: The paper's two cases, in the order reproduce runs them.
PAPER_CASES = (1, 2)


def _draw_case(figs, comp: Comparison, case: int, out: Path, tag: str = ""):
    """Start drawing figures 3–10 / 11–18 of a case that has results, in the background where
    ``figs`` (a :class:`~smcarm.outputs.background.FigureWorker`) can, except the last case's
    (:data:`PAPER_CASES`), which this process draws while the worker finishes the earlier one;
    None without results."""
    from smcarm.outputs.figures import paper_figures

    if not comp.results:
        return None
    return figs.draw(paper_figures, comp.results, case, out, tag,
                     here=case == PAPER_CASES[-1])


def _warm_laws(figs, cases: dict) -> None:
    """Have the figure worker, idle until the first results, compile the laws' kernels while
    this process compiles the closed loop: in reverse order, as this process takes them in
    order, so that each is compiled once (the later of the two loads it from the cache)."""
    keys = list(dict.fromkeys(sc.law.key for scs in cases.values() for sc in scs))
    if len(keys) > 1:
        figs.draw(_compile_laws, keys[:0:-1])  # its answer is never waited for


def _compile_laws(keys: Sequence[str]) -> list:
    """Compile (or load) the kernels of the registered laws ``keys`` into the disk cache (in
    the figure worker); returns no figures. A law that fails is left to the caller, which
    meets the same failure and reports it."""
    from smcarm.engine.cache import law_addresses
    from smcarm.laws import get_law

    for k in keys:
        try:
            law_addresses(get_law(k))
        except Exception:  # noqa: BLE001 - the caller compiles it again and says why
            pass
    return []


def _paper_figures(drawings: dict, figs, bar) -> dict:
    """Write the figures :func:`_draw_case` started; ``{case: [paths]}`` (the report links the
    first of the --format files)."""
    figures = {}
    # those drawn here first: the worker's go on meanwhile
    for c, drawing in sorted(drawings.items(), key=lambda cd: cd[1] is None
                             or cd[1].ticket is not None):
        bar.set_description(f"figures case {c}")
        if drawing is not None:
            figures[c] = [p.with_suffix(figure_suffix()) for p in figs.write(drawing)]
        bar.update(1)
    return dict(sorted(figures.items()))


def _paper_tables(comps: dict, out: Path, suffix: str = "") -> None:
    """``table3{suffix}.csv`` (case 1) and ``table5{suffix}.csv`` (case 2)."""
    for c, comp in comps.items():
        if comp.results or comp.failed:
            comp.write_csv(out / f"table{3 if c == 1 else 5}{suffix}.csv")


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
            text = scenario_toml(scs)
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


def _paper_claims(settings: dict[str, Sequence[Scenario]], tables: Sequence[str],
                  series: dict[str, Sequence[Scenario]]) -> list[str]:
    """What ``reproduce`` writes: checked when the folder opens, so that a file of the user's
    under one of these names stops the command before any run (not at the write, after it)."""
    from smcarm.outputs.figures import paper_figure_stems

    return [*tables, "report.md", "run.json", *(f"scenario_{k}.toml" for k in settings),
            *_series(series), *figure_files(s for c in PAPER_CASES for s in paper_figure_stems(c))]


def reproduce(out_dir: str | Path, force: bool = False, progress: bool = True,
              formats: Sequence[str] | None = None, dpi: int | None = None,
              command: Sequence[str] | None = None) -> dict:
    """Run the paper's two cases and write tables, figures and a report.

    Writes ``table3.csv`` (case 1), ``table5.csv`` (case 2), the figures ``fig03…fig18`` (in
    ``formats``, default png, at ``dpi``), ``report.md``, ``run.json``, ``scenario_case1.toml``,
    ``scenario_case2.toml``, the time series ``timeseries/case<c>_<law>.npz`` and
    ``manifest.json`` into ``out_dir``. Beside each table, the same runs at dt/2
    (``table3_half_dt.csv``, ``table5_half_dt.csv``) and with a controller sampled every
    :data:`SAMPLED_PERIOD` (``table3_sampled.csv``, ``table5_sampled.csv``), in the report too.

    Returns
    -------
    dict
        ``{1: Comparison, 2: Comparison}`` (the paper's setting); the dt/2 and sampled runs are
        the ``half_dt`` and ``sampled`` attributes of each.
    """
    from smcarm.outputs.report import write_reproduce_report
    from smcarm.studies.paper import CASE1_RMS

    cases = {c: paper_scenarios(c) for c in PAPER_CASES}
    n_runs = 3 * sum(len(v) for v in cases.values())
    comps, halves, samples = {}, {}, {}
    settings = {f"case{c}": scs for c, scs in cases.items()}
    tables = [f"table{t}{s}.csv" for t in (3, 5) for s in ("", "_half_dt", "_sampled")]
    drawings = {}
    with FigureWorker() as figs, figure_options(formats, dpi), output_folder(
            out_dir, force, claims=_paper_claims(settings, tables, settings)) as out:
        _warm_laws(figs, cases)
        write_provenance(out, settings, command)
        with _progress(n_runs + 2, progress) as bar:
            for c, scs in cases.items():
                comps[c] = compare(scs, bar)
                drawings[c] = _draw_case(figs, comps[c], c, out)  # while the next runs go on
                _save_timeseries(out, comps[c], scs, f"case{c}_")
                halves[c] = compare([half_step(sc) for sc in scs], bar)
                samples[c] = compare([sampled(sc) for sc in scs], bar)
                comps[c].half_dt, comps[c].sampled = halves[c], samples[c]
            figures = _paper_figures(drawings, figs, bar)
        _paper_tables(comps, out)
        _paper_tables(halves, out, "_half_dt")
        _paper_tables(samples, out, "_sampled")
        write_reproduce_report(out / "report.md", comps, figures, halves, samples,
                               SAMPLED_PERIOD, paper=CASE1_RMS)
    return comps


#: The realistic deployment of ``smcarm reproduce --realistic`` (docs/deployment.md): a 1 kHz
#: controller with a one-sample computation delay, the plant integrated at 0.2 ms, a 17-bit encoder
#: plus Gaussian noise on q and dq, BIFTSMC's acceleration from Levant's differentiator, torque and
#: torque-rate limits with conditional-integration anti-windup.
REALISTIC_SIM = {"control_period": 1e-3, "dt": 2e-4}
REALISTIC_DEPLOYMENT = {
    "delay_samples": 1,
    "counts_per_rev": 2 ** 17,
    "noise_q": 1e-5,                     # rad
    "noise_dq": 1e-3,                    # rad/s
    "acceleration": "levant",
    "levant_L": 20.0,                    # rad/s^3, bound on the jerk along the paper's motion
    "torque_limit": [60.0, 20.0],        # N m
    "torque_rate_limit": [5000.0, 2000.0],  # N m / s
    "anti_windup": "conditional",
    "seed": 2024,
}


def realistic_scenario(sc: Scenario) -> Scenario:
    """``sc`` under the documented realistic deployment (see ``REALISTIC_DEPLOYMENT``)."""
    return sc.with_sim(**REALISTIC_SIM).with_deployment(**REALISTIC_DEPLOYMENT)


#: The laws ``smcarm reproduce --extended`` runs beside the paper's four, in this order.
EXTENDED_LAWS = ("asmc", "abiftsmc", "stsmc", "pid")

#: The gain rule of the extended study, as stated in report.md and docs/extensions.md.
EXTENDED_RULE = (
    "Gains of the added laws, by rule from each case's own Table 2 / Table 4 gains (for case 2 "
    "these are the gains of paper-case2-adaptive.toml): ASMC takes SMC's c and nu, starts at "
    "Xi0 = SMC's Xi, gamma = 100, sigma = 0.1 1/s, Xi_max = 5 Xi; ABIFTSMC takes every BIFTSMC "
    "gain, gamma = 10, sigma = 0.1 1/s, Lambda_max = 5 Lambda; STSMC takes SMC's c and the "
    "Levant (1998) gains k1 = 1.5 sqrt(L), k2 = 1.1 L with L = BIFTSMC's Lambda (the paper's "
    "bound on the lumped disturbance's derivative: 7 in case 1, 18 in case 2); PID is "
    "paper-case2-adaptive.toml's, per joint the closed loop placed at (s + 20)^3 with the "
    "largest M_ii along the reference.")


def rule_gains(scenarios: Sequence[Scenario], key: str) -> dict:
    """Gains of law ``key`` (one of :data:`EXTENDED_LAWS`) by the rule of
    :data:`EXTENDED_RULE`, from a scenario file that holds SMC and BIFTSMC."""
    from smcarm.laws.stsmc import levant_gains

    by = {sc.law.key: sc.gains_input for sc in scenarios}
    smc, bif = by["smc"], by["biftsmc"]
    xi_max, lam_max = (5.0 * float(max(np.atleast_1d(v))) for v in (smc["Xi"], bif["Lambda"]))
    if key == "asmc":
        return {"c": smc["c"], "Xi0": smc["Xi"], "gamma": 100.0, "sigma": 0.1,
                "Xi_max": xi_max, "nu": smc["nu"]}
    if key == "abiftsmc":
        return {**bif, "gamma": 10.0, "sigma": 0.1, "Lambda_max": lam_max}
    if key == "stsmc":
        k1, k2 = levant_gains(float(max(np.atleast_1d(bif["Lambda"]))))
        return {"c": smc["c"], "k1": k1, "k2": k2}
    if key == "pid":
        from smcarm.scenario import load_scenarios, shipped_path

        (pid,) = [sc for sc in load_scenarios(shipped_path("paper-case2-adaptive"))
                  if sc.law.key == "pid"]
        return dict(pid.gains_input)
    raise ValueError(f"no gain rule for {key!r}")


def extended_scenarios(scenarios: Sequence[Scenario],
                       laws: Sequence[str] = EXTENDED_LAWS) -> list[Scenario]:
    """``scenarios`` (a paper case: its four laws) followed by ``laws`` at :func:`rule_gains`,
    each on the setting of the file's SMC scenario."""
    from smcarm.laws import get_law

    base = next(sc for sc in scenarios if sc.law.key == "smc")
    out = list(scenarios)
    for key in laws:
        law, g = get_law(key), rule_gains(scenarios, key)
        out.append(base.with_law(law, **g))
    return out


def reproduce_realistic(out_dir: str | Path, force: bool = False, progress: bool = True,
                        formats: Sequence[str] | None = None, dpi: int | None = None,
                        command: Sequence[str] | None = None, extended: bool = False) -> dict:
    """Both paper cases, ideal and under the realistic deployment; tables, figures and a report.

    Writes ``table3.csv`` and ``table5.csv`` (realistic), ``table3_ideal.csv`` and
    ``table5_ideal.csv``, the paper's figures for the realistic runs, and ``report.md`` with the
    realistic/ideal ratio of every controller's RMS errors and chattering (``tv_tau``).
    ``extended`` adds :data:`EXTENDED_LAWS` beside the paper's four (``smcarm reproduce
    --extended``), gains by :data:`EXTENDED_RULE`.

    Returns
    -------
    dict
        ``{"ideal": {1: Comparison, 2: Comparison}, "realistic": {...}}``.
    """
    from smcarm.outputs.report import write_realistic_report

    cases = {c: paper_scenarios(c) for c in PAPER_CASES}
    if extended:
        cases = {c: extended_scenarios(scs) for c, scs in cases.items()}
    real = {c: [realistic_scenario(sc) for sc in scs] for c, scs in cases.items()}
    n_runs = 2 * sum(len(v) for v in cases.values())
    comps: dict = {"ideal": {}, "realistic": {}}
    settings = {**{f"case{c}": scs for c, scs in cases.items()},
                **{f"case{c}_realistic": scs for c, scs in real.items()}}
    tables = [f"table{t}{s}.csv" for t in (3, 5) for s in ("", "_ideal")]
    drawings = {}
    with FigureWorker() as figs, figure_options(formats, dpi), output_folder(
            out_dir, force, claims=_paper_claims(settings, tables, settings)) as out:
        write_provenance(out, settings, command)
        with _progress(n_runs + 2, progress) as bar:
            for c, scs in cases.items():
                comps["ideal"][c] = compare(scs, bar)
                comps["realistic"][c] = compare(real[c], bar)
                drawings[c] = _draw_case(figs, comps["realistic"][c], c, out,
                                         " (realistic deployment)")
                _save_timeseries(out, comps["ideal"][c], scs, f"case{c}_")
                _save_timeseries(out, comps["realistic"][c], real[c], f"case{c}_realistic_")
            figures = _paper_figures(drawings, figs, bar)
        _paper_tables(comps["realistic"], out)
        _paper_tables(comps["ideal"], out, "_ideal")
        write_realistic_report(out / "report.md", comps, figures, REALISTIC_SIM,
                               REALISTIC_DEPLOYMENT, notes=[EXTENDED_RULE] if extended else ())
    return comps


def run_file(scenarios: Sequence[Scenario], out_dir: str | Path, force: bool = False,
             progress: bool = True, formats: Sequence[str] | None = None,
             dpi: int | None = None, command: Sequence[str] | None = None) -> Comparison:
    """Run one scenario file's controllers and write what they produced into ``out_dir``.

    ``metrics.csv``, figures (``overview``, ``torque``, ``path``; in ``formats`` at ``dpi``),
    ``timeseries/<controller key>.npz`` (:meth:`Result.save`), ``report.md``, ``run.json``,
    ``scenario.toml`` (the resolved scenario) and ``manifest.json``.
    """
    from smcarm.outputs.figures import path_figure, plot_comparison, torque_figure
    from smcarm.outputs.report import write_run_report

    def claims():  # in the formats of figure_options
        return ["metrics.csv", "report.md", "run.json", "scenario.toml",
                *(f"timeseries/{sc.law.key}.npz" for sc in scenarios),
                *figure_files(["overview", "torque"]
                              + (["path"] if task_labels(scenarios[0]) else []))]

    with figure_options(formats, dpi), output_folder(out_dir, force, claims=claims()) as out:
        write_provenance(out, {"run": scenarios}, command)
        with _progress(len(scenarios), progress) as bar:
            comp = compare(scenarios, bar)
        figures = []
        comp.write_csv(out / "metrics.csv")  # every controller has a row, whatever its status
        _save_timeseries(out, comp, scenarios)
        if comp.results:
            plot_comparison(comp.results, out / "overview.png", title=comp.name)
            torque_figure(comp.results, f"{comp.name}: control inputs", out / "torque.png")
            figures = ["overview", "torque"]
            x = comp.results[0].x
            if x is not None and x.shape[1] == 2:
                path_figure(comp.results, f"{comp.name}: end-effector path", out / "path.png")
                figures.append("path")
            elif x is not None and x.shape[1] == 3:
                from smcarm.outputs.figures import path_figure_3d

                path_figure_3d(comp.results, f"{comp.name}: end-effector path",
                               out / "path.png")
                figures.append("path")
        write_run_report(out / "report.md", comp, [f"{f}{figure_suffix()}" for f in figures])
    return comp

"""The paper's study: ``smcarm reproduce`` (both cases of Section IV, with the step-size and
sampling checks, beside the published numbers) and ``--realistic`` (the same laws under a
realistic deployment, and the extended laws). The generic pieces live in
:mod:`smcarm.studies.comparison`, ``smcarm run`` in :mod:`smcarm.studies.run`; their names stay
importable from here."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from smcarm.outputs.background import FigureWorker
from smcarm.outputs.folders import (
    figure_files,
    figure_options,
    figure_suffix,
    output_folder,
)
from smcarm.scenario import paper_scenarios
from smcarm.scenario.core import Scenario
from smcarm.studies.comparison import (  # noqa: F401  (re-exported: the old import path)
    SAMPLED_PERIOD,
    Comparison,
    _progress,
    _save_timeseries,
    _series,
    compare,
    half_step,
    sampled,
    step_check_lines,
    step_ratios,
    write_provenance,
)
from smcarm.studies.run import run_file  # noqa: F401  (re-exported: the old import path)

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

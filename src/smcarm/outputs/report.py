"""Markdown reports: tables, figures, and the paper's published values beside ours."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from smcarm.outputs.folders import write_text_atomic


def _fmt(v: float) -> str:
    """Scientific notation for the tiny and huge values these tables hold ("-" for NaN, a
    limit the model does not declare)."""
    if v != v:
        return "-"
    if v != 0 and (abs(v) < 1e-2 or abs(v) >= 1e4):
        return f"{v:.3e}"
    return f"{v:.4g}"


def markdown_table(comp) -> str:
    """The comparison's metrics as a Markdown table, with every run's status (a run that
    diverged or failed has no metrics)."""
    cols = comp.columns()
    lines = ["| controller | status | " + " | ".join(cols) + " |",
             "|---" * (len(cols) + 2) + "|"]
    for lab, st, _, m in comp.outcomes():
        cells = [_fmt(m[c]) if m is not None else "-" for c in cols]
        lines.append(f"| {lab} | {st} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def status_notes(comp) -> list[str]:
    """Markdown lines for every run that is not a plain ``ok``: lost, diverged, failed, or over
    a torque or velocity limit."""
    out = []
    for lab, st, det, _ in comp.outcomes():
        if st != "ok" or det:
            out += [f"- **{lab}: {st}**" + (f": {det}" if det else ""), ""]
    return out


def paper_comparison_table(comp, paper: dict) -> str:
    """Case-1 RMS errors beside the paper's (``paper``: label → column → published value,
    :data:`smcarm.studies.paper.CASE1_RMS`), with the ratio smcarm / paper."""
    cols = ["e_x", "e_y", "e_1", "e_2"]
    head = "| controller | " + " | ".join(f"{c} smcarm | {c} paper | ratio" for c in cols) + " |"
    lines = [head, "|---" * (3 * len(cols) + 1) + "|"]
    for lab, m in comp.table().items():
        ref = paper.get(lab)
        if ref is None:
            continue
        cells = []
        for c in cols:
            cells += [_fmt(m[c]), _fmt(ref[c]), f"{m[c] / ref[c]:.2f}"]
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ordering_check(comp) -> str:
    """Whether BIFTSMC < NFTSMC < SMC < CTC holds on every RMS column."""
    order = ["BIFTSMC", "NFTSMC", "SMC", "CTC"]
    tab = comp.table()
    if not all(k in tab for k in order):
        return "ordering: not all four controllers completed"
    cols = [c for c in comp.columns() if c.startswith("e_")]
    bad = [c for c in cols if not all(tab[a][c] < tab[b][c] for a, b in zip(order, order[1:],
                                                                               strict=False))]
    return ("ordering BIFTSMC < NFTSMC < SMC < CTC holds on every RMS column"
            if not bad else f"ordering BIFTSMC < NFTSMC < SMC < CTC fails on {', '.join(bad)}")


def step_table(comp, half) -> str:
    """Every metric of ``half`` (the same runs at dt/2) with its ratio to ``comp``'s in
    brackets, and ``comp``'s ``step_err``: a ratio far from 1 is a number set by the step."""
    cols = [c for c in comp.columns()
            if c not in ("tau_peak_ratio", "dq_peak_ratio", "step_err")]
    lines = ["| controller | step_err at dt | " + " | ".join(f"{c} at dt/2 (ratio)" for c in cols)
             + " |", "|---" * (len(cols) + 2) + "|"]
    full, other = comp.table(), half.table()
    for lab, m in full.items():
        h = other.get(lab)
        if h is None:
            lines.append(f"| {lab} | {_fmt(m.get('step_err', float('nan')))} | "
                         + " | ".join("-" for _ in cols) + " |")
            continue
        cells = [f"{_fmt(h[c])} ({h[c] / m[c]:.2f})" if m[c] else _fmt(h[c]) for c in cols]
        lines.append(f"| {lab} | {_fmt(m.get('step_err', float('nan')))} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def step_sections(comp, half=None, samp=None, period: float = 1e-3) -> list[str]:
    """Markdown lines of :func:`write_reproduce_report` beside a case's table: the same runs at
    dt/2, and with a sampled controller (``control_period = period``)."""
    out = []
    if half is not None and comp.results:
        dt = comp.results[0].t[1] - comp.results[0].t[0]
        out += [f"### Case at dt/2 = {dt / 2 * 1e3:g} ms (ratio to dt = {dt * 1e3:g} ms)", "",
                "A ratio far from 1 is set by the step, not by the law; `step_err` is the run's "
                "mean local error estimate at dt against its largest RMS joint error, flagged "
                "above the scenario's step_tol (docs/numerics.md).", "",
                step_table(comp, half), ""]
    if samp is not None and (samp.results or samp.failed):
        out += [f"### Sampled controller (control_period = {period * 1e3:g} ms, zero-order "
                "hold, ideal sensors)", "", markdown_table(samp), ""]
        if samp.results:
            out += ["Sampled: " + ordering_check(samp), ""]
        out += [ln.replace("**", "**sampled ", 1) if ln else ln for ln in status_notes(samp)]
    return out


def write_reproduce_report(path: Path, comps: dict, figures: dict, halves: dict | None = None,
                           samples: dict | None = None, period: float = 1e-3,
                           paper: dict | None = None) -> None:
    """``report.md`` of ``smcarm reproduce``; ``halves`` and ``samples`` (case →
    Comparison): the same runs at dt/2 and with a sampled controller of ``period``, reported
    beside each case's table; ``paper``: the paper's case-1 RMS errors (the study passes
    :data:`smcarm.studies.paper.CASE1_RMS`; a report never imports studies/), shown beside
    case 1's when given."""
    out = ["# smcarm reproduction of the BIFTSMC paper", "",
           "Both cases of Section IV simulated with smcarm (fixed-step Dormand-Prince 5, "
           "1 ms, continuous-time controllers). RMS errors over t in [1, 15] s (Eq. (51)); "
           "`tau_max` is the peak |torque| over the run, `tv_tau` the total variation of the "
           "torque over the window (chattering). Units: m, rad, rad/s, N m. `status`: ok, "
           "lost (a window RMS error above the scenario's lost_joint / lost_task), diverged or "
           "error; `tau_peak_ratio` / `dq_peak_ratio` are the peaks over the robot's limits, "
           "as ratios ('-': none declared).", ""]
    for c, comp in comps.items():
        table = "table3.csv" if c == 1 else "table5.csv"
        out += [f"## Case {c} ({table})", ""]
        if comp.results or comp.failed:
            out += [markdown_table(comp), ""]
        if comp.results:
            out += [ordering_check(comp), ""]
        out += status_notes(comp)
        out += step_sections(comp, (halves or {}).get(c), (samples or {}).get(c), period)
        if c == 1 and comp.results and paper:
            out += ["### Case 1 against the paper (Table 3, from the text of Section IV.A)", "",
                    paper_comparison_table(comp, paper), ""]
        if c == 2:
            out += ["The paper's Table 5 did not survive the text extraction; the paper states "
                    "that CTC degrades badly, SMC and NFTSMC degrade and chatter more, and "
                    "BIFTSMC keeps its accuracy and stays smooth.", ""]
        for p in figures.get(c, []):
            out += [f"![{p.stem}]({p.name})", ""]
    write_text_atomic(Path(path), "\n".join(out))


def ratio_table(ideal, real, cols: list[str]) -> str:
    """Per controller: ``cols`` ideal and realistic, and the ratio realistic / ideal."""
    head = "| controller | " + " | ".join(f"{c} ideal | {c} realistic | ratio" for c in cols)
    lines = [head + " |", "|---" * (3 * len(cols) + 1) + "|"]
    tr = real.table()
    for lab, m in ideal.table().items():
        r = tr.get(lab)
        if r is None:
            lines.append(f"| {lab} | " + " | ".join(f"{_fmt(m[c])} | diverged | -" for c in cols)
                         + " |")
            continue
        cells = []
        for c in cols:
            cells += [_fmt(m[c]), _fmt(r[c]), f"{r[c] / m[c]:.3g}" if m[c] else "-"]
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_realistic_report(path: Path, comps: dict, figures: dict, sim: dict,
                           deployment: dict, notes: Sequence[str] = ()) -> None:
    """``report.md`` of ``smcarm reproduce --realistic``: ideal against realistic; ``notes``
    are paragraphs after the introduction (``--extended``: the gain rule of the added laws)."""
    setting = ", ".join(f"{k} = {v}" for k, v in {**sim, **deployment}.items())
    out = ["# smcarm: the paper's cases, ideal and under realistic deployment", "",
           "Ideal: the paper's setting (continuous-time controllers inside every DP5 stage, "
           "1 ms, true acceleration). Realistic (docs/deployment.md): " + setting + ". "
           "RMS errors over t in [1, 15] s (Eq. (51)); `tv_tau` is the total variation of the "
           "applied torque over the window (chattering), `tau_max` the peak |torque|. Ratio = "
           "realistic / ideal. Units: m, rad, N m.", ""]
    for note in notes:
        out += [note, ""]
    for c in (1, 2):
        ideal, real = comps["ideal"][c], comps["realistic"][c]
        table = "table3" if c == 1 else "table5"
        out += [f"## Case {c} ({table}.csv realistic, {table}_ideal.csv ideal)", ""]
        if ideal.results:
            errs = [c for c in ideal.columns() if c.startswith("e_")]
            out += ["RMS tracking errors:", "", ratio_table(ideal, real, errs), "",
                    "Torque peak and chattering:", "",
                    ratio_table(ideal, real, ["tau_max", "tv_tau"]), ""]
        if real.results:
            out += ["Realistic: " + ordering_check(real), ""]
        out += [ln.replace("**", "**ideal ", 1) if ln else ln for ln in status_notes(ideal)]
        out += [ln.replace("**", "**realistic ", 1) if ln else ln for ln in status_notes(real)]
        for p in figures.get(c, []):
            out += [f"![{p.stem}]({p.name})", ""]
    write_text_atomic(Path(path), "\n".join(out))


def write_run_report(path: Path, comp, figures: list[str]) -> None:
    """``report.md`` of ``smcarm run``: the metrics table, the stopped runs, the figures."""
    out = [f"# smcarm run: {comp.name}", "",
           "Metrics over the scenario's window (docs/scenarios.md); `tau_max` is the peak "
           "|torque|, `tv_tau` the total variation of the torque (chattering). Units: m, rad, "
           "N m. Time series: `timeseries/*.npz` (docs/outputs.md); the scenario as run: "
           "`scenario.toml`.", ""]
    if comp.results:
        out += ["Results (metrics.csv):", "", markdown_table(comp), ""]
    for d in comp.diverged:
        out += [f"- **diverged**: {d}", ""]
    out += [f"![{Path(f).stem}]({f})" for f in figures]
    write_text_atomic(Path(path), "\n".join(out) + "\n")

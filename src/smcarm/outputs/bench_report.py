"""The outputs of ``smcarm bench``: leaderboard tables (CSV, Markdown), the per-track figures as
SVG, and ``index.html``, a self-contained report (no script, font or image fetched from
anywhere: every figure is inline SVG with its text drawn as paths).
"""

from __future__ import annotations

import csv
import html
import io
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from smcarm.outputs.folders import write_text_atomic

_ROB_LABEL = {"model_error": "model error", "noise": "noise", "delay": "delay",
              "disturbance": "disturbance"}


@dataclass(frozen=True)
class ReportRules:
    """What a leaderboard states of its protocol, and the rules' own functions it formats with.
    The bench owns these (:mod:`smcarm.studies.bench.scoring`, :mod:`~smcarm.studies.bench.stats`,
    :mod:`~smcarm.studies.bench.suite`) and passes them in: a report receives its data as
    arguments and never imports studies/."""

    #: Name of the scoring rules, written in every row (``RULES``).
    name: str
    #: The rules in words (``RULE_TEXT``).
    text: Sequence[str]
    #: ``(rule, description)`` of each alternative ranking (``SENSITIVITY_RULES``).
    sensitivity: tuple[tuple[str, str], ...]
    #: The robustness conditions, one success column each (``ROBUSTNESS``).
    robustness: tuple[str, ...]
    #: Errors below it are ties [rad] (``ERROR_FLOOR``).
    error_floor: float
    #: Whether two intervals ``(low, high)`` share a point (``overlaps``).
    overlaps: Callable
    #: Rank bands from intervals (``rank_bands``) and a band as text (``band_text``).
    rank_bands: Callable
    band_text: Callable
    #: The start policy in words (``suite.start_gains``): trial 0 of every study.
    start: str = ""
    #: The sampler in words; each law's random start-up trials come with its ranking row.
    sampler: str = ""
    #: The acceleration estimate of the rules (``suite.ESTIMATOR``): its keys are read from
    #: each track's deployment, where a suite may override one.
    estimator: Mapping = field(default_factory=dict)


#: Font size of every text of the report's figures [pt]: shown at their natural size (no CSS
#: scaling), so 10 pt in the figure is 10 pt on the page.
FONT_PT = 10
_FONTS = {"font.size": FONT_PT, "axes.titlesize": FONT_PT, "axes.labelsize": FONT_PT,
          "xtick.labelsize": FONT_PT, "ytick.labelsize": FONT_PT, "legend.fontsize": FONT_PT}
#: Fewest points a box of quartiles is drawn from: with fewer the points stand alone.
MIN_BOX = 5


def _g(v, digits: int = 4) -> str:
    if v is None:
        return "–"
    if isinstance(v, str):
        return v
    if v == math.inf:
        return "∞"  # runs that did not finish
    if not math.isfinite(v):
        return "–"
    return f"{v:.{digits}g}"


def _pct(v) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{100 * v:.0f} %"


def svg_text(fig: Figure) -> str:
    """``fig`` as an inline ``<svg>`` element: no XML prolog, DOCTYPE, metadata block or
    namespace URIs (an HTML parser needs none). Text stays text (``svg.fonttype = "none"``),
    drawn in the reader's own sans-serif font (none is fetched): as glyph outlines, a figure
    was half as large again, and its words could not be searched or copied."""
    import matplotlib

    buf = io.StringIO()
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "smcarm-bench"}):
        fig.savefig(buf, format="svg", metadata={"Date": None})
    s = buf.getvalue()
    s = s[s.index("<svg"):]
    s = re.sub(r"<metadata>.*?</metadata>|<!--.*?-->", "", s, flags=re.S)
    s = re.sub(r'\s+xmlns(:\w+)?="[^"]*"', "", s, count=0)
    # Matplotlib names the one font it measured with on every piece of text: named once on the
    # root instead, with fonts of the same width class after it (not the browser's serif)
    s = re.sub(r";? ?font-family: [^;\"]*", "", s).replace(
        "<svg ", "<svg style=\"font-family: 'DejaVu Sans', Verdana, sans-serif\" ", 1)
    return s.strip()


def svg_file(svg: str) -> str:
    """The inline element ``svg`` (:func:`svg_text`) as an SVG file: a file is read as XML,
    which needs the namespaces an HTML parser does without."""
    return svg.replace("<svg ", '<svg xmlns="http://www.w3.org/2000/svg" '
                       'xmlns:xlink="http://www.w3.org/1999/xlink" ', 1) + "\n"


@dataclass(frozen=True)
class ReportStyle:
    """How one law is drawn in every figure of a bench report: one colour, one marker."""

    color: str
    marker: str | tuple


def report_styles(keys: Sequence[str]) -> dict[str, ReportStyle]:
    """One colour and one marker per law of a bench report, distinct for up to 20 laws.

    A law takes slot ``k % 20`` of :data:`~smcarm.outputs.figures.REPORT_PALETTE` and
    :data:`~smcarm.outputs.figures.REPORT_MARKERS`, ``k`` its fixed style index
    (:func:`~smcarm.outputs.figures.law_index`; a key that names no registered law follows the
    registered ones, in the order given), so a law looks the same in every bench. A slot already
    taken (20 laws apart) moves the later law to the next free one.
    """
    from smcarm.laws import REGISTRY
    from smcarm.outputs.figures import REPORT_MARKERS, REPORT_PALETTE, law_index

    n = len(REPORT_PALETTE)
    known = len([k for k in REGISTRY if "+" not in k])
    index = {}
    for i, k in enumerate(keys):
        j = law_index(k)[0]
        index[k] = j if j >= 0 else known + i
    used: set[int] = set()
    out = {}
    for k in sorted(keys, key=lambda k: (index[k], k)):  # the lower index keeps its slot
        slot = index[k] % n
        while slot in used and len(used) < n:
            slot = (slot + 1) % n
        used.add(slot)
        out[k] = ReportStyle(REPORT_PALETTE[slot], REPORT_MARKERS[slot])
    return out


def csv_text(rows: Sequence[dict], columns: Sequence[str]) -> str:
    """CSV text of ``rows`` (dicts) in ``columns``, every float exact (:func:`_exact`)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_exact(r.get(c)) for c in columns])
    return buf.getvalue()


def _exact(v) -> str:
    """A CSV cell written exactly: floats as ``repr`` (they read back as the same double)."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    if isinstance(v, tuple):
        return "/".join(str(x) for x in v)
    return str(v)


def _fig(w: float, h: float, left: float = 0.13, right: float = 0.97, bottom: float = 0.13,
         top: float = 0.88) -> Figure:
    # fixed margins: a constrained layout costs three times the drawing (text extents)
    fig = Figure(figsize=(w, h))
    fig.subplots_adjust(left=left, right=right, bottom=bottom, top=top)
    return fig


def _marker(st: ReportStyle, label: str, ms: float = 7.0) -> Line2D:
    """A legend entry that shows the law's marker shape alone (an error bar's lines would
    cross it)."""
    return Line2D([], [], ls="none", marker=st.marker, color=st.color, ms=ms, mew=1.5,
                  label=label)


def error_chattering_figure(track: str, summ: Mapping[str, dict], order: Sequence[str],
                            styles: Mapping[str, ReportStyle] | None = None,
                            window: float | None = None,
                            tv_rate: float | None = None) -> Figure:
    """Track score (IQM error) against median chattering per law, with their 95 % intervals.

    Parameters
    ----------
    track : str
        The track's name (the title).
    summ, order : mapping, sequence
        The track's summaries by law key, and the laws in rank order.
    styles : mapping, optional
        :func:`report_styles` of the report's laws (default: of ``order``).
    window : float, optional
        The metric window's length [s]: chattering is drawn per second (N·m/s), the unit of the
        budget; without it as ``tv_tau`` [N·m].
    tv_rate : float, optional
        The track's chattering budget [N·m/s], drawn as a vertical line (with ``window``).
    """
    keys = [k for k in order if not summ[k]["reason"] and math.isfinite(summ[k]["e_iqm"])]
    styles = styles or report_styles(list(order))
    # one legend row per law (and the budget) at 10 pt: the figure grows with the laws
    h = max(4.2, 0.24 * (len(keys) + 1) + 1.2)
    fig = _fig(9.0, h, left=0.1, right=0.7, bottom=0.55 / h + 0.06, top=1 - 0.6 / h)
    ax = fig.add_subplot()
    per = 1.0 / window if window else 1.0
    # an interval that reaches inf (failed seeds past the trimmed quarter) ends at the top
    edge = 3.0 * max([summ[k][c] for k in keys for c in ("e_iqm", "e_hi")
                      if math.isfinite(summ[k][c])], default=1.0)
    handles = []
    for k in keys:
        s, st = summ[k], styles[k]
        x, y = s["tv_median"] * per, s["e_iqm"]
        xerr = [[max(x - s["tv_lo"] * per, 0.0)], [max(s["tv_hi"] * per - x, 0.0)]]
        top = s["e_hi"] if math.isfinite(s["e_hi"]) else edge
        yerr = [[max(y - s["e_lo"], 0.0)], [max(top - y, 0.0)]]
        ax.errorbar([x], [y], xerr=xerr, yerr=yerr, fmt="none", ecolor=st.color, capsize=3,
                    zorder=2)
        ax.plot([x], [y], ls="none", marker=st.marker, color=st.color, ms=7, mew=1.5,
                zorder=3, gid=k)
        handles.append(_marker(st, s["label"]))
    if window and tv_rate is not None:
        handles.append(ax.axvline(tv_rate, color="0.2", ls="--", lw=1.2, zorder=1,
                                  label=f"budget tv_rate {tv_rate:g} N·m/s"))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.margins(0.12)  # no marker on the frame
    ax.set_xlabel("chattering tv_tau per second of the window, median [N·m/s]" if window
                  else "chattering tv_tau, median [N·m]")
    ax.set_ylabel("e_joint, IQM over seeds [rad]")
    failed = [summ[k]["label"] for k in order if summ[k]["reason"]]
    ax.set_title(f"{track}: error against chattering" + (
        f"\n(budget failures, not shown: {', '.join(failed)})" if failed else ""))
    ax.grid(True, which="major", alpha=0.3)
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0),
                  borderaxespad=0)
    return fig


def draws_figure(track: str, results: Mapping, order: Sequence[str],
                 styles: Mapping[str, ReportStyle] | None = None) -> Figure:
    """Per law, every scoring run's error as a point (jittered sideways) over a box of its
    quartiles, whiskers at 5 and 95 %; a law with fewer than :data:`MIN_BOX` runs shows its
    points alone (a box of four points would state quartiles it does not have)."""
    keys = [k for k in order if not results[k].failed]
    styles = styles or report_styles(list(order))
    w = max(6.4, 0.42 * len(keys) + 1.8)
    fig = _fig(w, 4.4, left=1.0 / w, right=1 - 0.25 / w, bottom=0.28, top=0.9)
    ax = fig.add_subplot()
    rng = np.random.default_rng(0)
    data = []
    for k in keys:
        v = results[k].values("e_joint")
        data.append(v[np.isfinite(v) & (v > 0)])
    pos = np.arange(1, len(keys) + 1)
    if keys:
        boxed = [i for i, d in enumerate(data) if d.size >= MIN_BOX]
        if boxed:
            ax.boxplot([data[i] for i in boxed], positions=pos[boxed], whis=(5, 95),
                       widths=0.5, showfliers=False,
                       medianprops={"color": "black", "gid": "median"})
        for p, d, k in zip(pos, data, keys, strict=True):
            st = styles[k]
            ax.plot(p + rng.uniform(-0.18, 0.18, d.size), d, ls="none", ms=5, mew=1.2,
                    marker=st.marker, color=st.color, alpha=0.8, zorder=3)
        ax.set_xticks(pos, [results[k].label for k in keys], rotation=30, ha="right")
        ax.set_xlim(0.4, len(keys) + 0.6)
        ax.set_yscale("log")
    ax.set_ylabel("e_joint [rad]")
    ax.set_title(f"{track}: error over the scoring runs (tuning seeds × draws); "
                 f"box from ≥ {MIN_BOX} runs")
    ax.grid(True, axis="y", alpha=0.3)
    return fig


def overall_figure(ranking: Sequence[dict], labels: Mapping[str, str],
                   styles: Mapping[str, ReportStyle] | None = None) -> Figure:
    """The overall score (IQM of the log replicates, as an error) with its 95 % interval, per
    law. An interval that ends at infinity (failed seeds or runs) runs to the right edge and
    ends in an arrow; laws scoring infinity are named in the title."""
    ok = [r for r in ranking if r["failed"] == 0 and math.isfinite(r["score"])]
    styles = styles or report_styles([r["law"] for r in ranking])
    h = max(2.0, 0.3 * len(ok) + 1.2)
    fig = _fig(8.0, h, left=0.2, bottom=0.75 / h, top=1 - 0.45 / h)
    ax = fig.add_subplot()
    finite = [v for r in ok for v in (r["score"], r["score_lo"], r["score_hi"])
              if math.isfinite(v)]
    edge = 3.0 * max(finite) if finite else 1.0  # where an infinite interval is drawn to end
    for i, r in enumerate(ok):
        st = styles[r["law"]]
        lo, hi = r["score_lo"], r["score_hi"]
        top = hi if math.isfinite(hi) else edge
        xerr = ([[max(r["score"] - lo, 0)], [max(top - r["score"], 0)]]
                if math.isfinite(lo) else None)
        # the marker apart from the bar: a marker tuple (a star polygon) is no format string
        ax.errorbar([r["score"]], [i], xerr=xerr, fmt="none", ecolor=st.color,
                    capsize=3 if math.isfinite(hi) else 0)
        ax.plot([r["score"]], [i], ls="none", marker=st.marker, color=st.color, ms=7, mew=1.5)
        if math.isfinite(lo) and not math.isfinite(hi):
            ax.plot([edge], [i], marker=">", color=st.color, ms=5)
    ax.set_yticks(range(len(ok)), [labels[r["law"]] for r in ok])
    ax.invert_yaxis()
    ax.set_xscale("log")
    ax.set_xlabel("overall score: IQM of the seeds' errors over tracks, log scale [rad]")
    inf = [labels[r["law"]] for r in ranking if r["failed"] == 0 and r["score"] == math.inf]
    ax.set_title("95 % intervals; an arrow: the interval reaches ∞" + (
        f"; score ∞, not shown: {', '.join(inf)}" if inf else ""))
    ax.grid(True, axis="x", alpha=0.3)
    return fig


def _overlap_text(ranking: Sequence[dict], labels: Mapping[str, str],
                  rules: ReportRules) -> dict[str, str]:
    overlaps = rules.overlaps
    out = {}
    for r in ranking:
        if not math.isfinite(r.get("score_lo", math.nan)):
            out[r["law"]] = ""
            continue
        others = [labels[o["law"]] for o in ranking if o is not r and o["failed"] == r["failed"]
                  and math.isfinite(o.get("score_lo", math.nan))
                  and overlaps((r["score_lo"], r["score_hi"]), (o["score_lo"], o["score_hi"]))]
        out[r["law"]] = " ".join(others)
    return out


def track_order(summ: Mapping[str, dict]) -> list[str]:
    """Laws of one track in rank order: by track score, budget failures last."""
    return sorted(summ, key=lambda k: (bool(summ[k]["reason"]),
                                       summ[k]["e_iqm"] if not math.isnan(
                                           summ[k]["e_iqm"]) else math.inf, k))


def track_bands(summ: Mapping[str, dict], order: Sequence[str],
                rules: ReportRules) -> dict[str, tuple[int, int]]:
    """Rank bands on one track (the rules' ``rank_bands``), budget failures after the
    others."""
    return rules.rank_bands(order, {k: summ[k]["e_lo"] for k in order},
                      {k: summ[k]["e_hi"] for k in order},
                      {k: int(bool(summ[k]["reason"])) for k in order},
                      {k: i + 1 for i, k in enumerate(order)})


def _n_track(s: Mapping) -> str:
    return f"n = {s['n_seeds']}×{s['n_draws']}"


def write_report(out: Path, res, summ: Mapping[str, Mapping[str, dict]],
                 rules: ReportRules) -> None:
    """Write ``leaderboard.csv``, ``leaderboard.md``, ``tracks.csv``, ``sensitivity.csv``,
    the per-track SVG figures and ``index.html`` of a finished bench
    (:func:`smcarm.studies.bench.runner.run_bench`, which passes the scoring ``rules``)."""
    RULES, SENSITIVITY_RULES, band_text = rules.name, rules.sensitivity, rules.band_text

    suite = res.suite
    names = [t.name for t in suite.tracks]
    folders = {t.name: t.folder for t in suite.tracks}
    labels = {k: next(iter(summ.values()))[k]["label"] for k in res.laws}
    over = _overlap_text(res.ranking, labels, rules)
    ident = {"suite": suite.title, "suite_version": suite.version, "rules": RULES}

    rows = []
    for r in res.ranking:
        k = r["law"]
        row = {"rank": r["rank"], "band": band_text(r["band"]), "law": k, "label": labels[k],
               "origin": next(iter(summ.values()))[k]["origin"], "score": r["score"],
               "score_lo": r.get("score_lo"), "score_hi": r.get("score_hi"), "n": r["n"],
               "overlaps": over[k], "tracks_failed": r["failed"],
               "failed_tracks": " ".join(t for t in names if summ[t][k]["reason"]),
               "start_score": r.get("start_score"), "robustness": r.get("robustness"),
               "robustness_rank": r.get("robustness_rank"), "signals": r.get("signals", ""),
               "startup_trials": r.get("startup_trials")}
        row.update({f"ratio:{t}": r["ratios"].get(t) for t in names})
        row.update(ident)
        rows.append(row)
    cols = list(rows[0]) if rows else []
    write_text_atomic(out / "leaderboard.csv", csv_text(rows, cols))

    trows = []
    for t in names:
        order = track_order(summ[t])
        bands = track_bands(summ[t], order, rules)
        for i, k in enumerate(order):
            s = dict(summ[t][k])
            s["rank_on_track"] = i + 1
            s["band_on_track"] = band_text(bands[k])
            s["moved"] = labels[k] in res.moved.get(t, [])
            s.update(ident)
            trows.append(s)
    tcols = ["track", "rank_on_track", "band_on_track", "law", "label", "origin", "e_iqm",
             "e_lo", "e_hi", "n_seeds", "n_draws", "e_p95", "tv_median", "tv_lo", "tv_hi",
             "tau_peak", "tau_peak_ratio", "success", "success_lo", "success_hi",
             *[f"success_{c}" for c in rules.robustness], "robustness", "e_start",
             "start_success", "over_budget", "step_err",
             "dt_change", "moved", "seeds_ok", "seeds", "runs", "finished", "rep_seed", "reason",
             "seconds", "suite", "suite_version", "rules"]
    write_text_atomic(out / "tracks.csv", csv_text(trows, tcols))

    sens = res.sensitivity
    srows = [{"law": k, "label": labels[k],
              **{rule: sens["ranks"][rule][k] for rule, _ in SENSITIVITY_RULES},
              "leave_one_track_out": f"{sens['loo'][k][0]}-{sens['loo'][k][1]}", **ident}
             for k in [r["law"] for r in res.ranking]]
    # the last row: each rule's ranking against the main rule's (scipy.stats.kendalltau)
    srows.append({"law": "kendall_tau", "label": "Kendall's tau against the main rule",
                  **{rule: sens["tau"][rule] for rule, _ in SENSITIVITY_RULES}, **ident})
    scols = ["law", "label", *[r for r, _ in SENSITIVITY_RULES], "leave_one_track_out",
             "suite", "suite_version", "rules"]
    write_text_atomic(out / "sensitivity.csv", csv_text(srows, scols))
    write_text_atomic(out / "probability_of_improvement.csv", csv_text(
        [{**r, **ident} for r in res.improvements],
        ["law_x", "law_y", "p_improvement", "p_lo", "p_hi", "tracks", "n_x", "n_y", *ident]))
    boards = getattr(res, "boards", None) or {}
    if boards:
        write_text_atomic(out / "budget.csv", csv_text(
            [{**r, **ident} for r in boards["budget"]],
            ["fraction", "trials", "law", "rank", "score", "kendall_tau", *ident]))
        rcols = list(boards["robustness"][0]) if boards["robustness"] else ["rank", "law"]
        write_text_atomic(out / "robustness.csv", csv_text(
            [{**r, **ident} for r in boards["robustness"]], [*rcols, *ident]))
        write_text_atomic(out / "robustness_levels.csv", csv_text(
            [{**r, **ident} for r in boards["levels"]],
            ["track", "law", "condition", "level", "successes", "runs", *ident]))
    write_text_atomic(out / "profiles.csv", csv_text(
        [{**r, **ident} for r in res.profiles],
        ["track", "law", "tau", "fraction", "runs", *ident]))

    # figures: written beside each track's data, and inlined in index.html
    figs: dict[str, list[tuple[str, str]]] = {}
    styles = report_styles(list(res.laws))  # one colour and marker per law, in every figure
    with matplotlib.rc_context(_FONTS):
        for track in suite.tracks:
            t = track.name
            order = track_order(summ[t])
            pair = [("error_vs_chattering", svg_text(error_chattering_figure(
                        t, summ[t], order, styles, track.window, track.tv_rate))),
                    ("draws", svg_text(draws_figure(t, res.results[t], order, styles)))]
            for name, svg in pair:
                write_text_atomic(out / folders[t] / f"{name}.svg", svg_file(svg))
            figs[t] = pair
        overall_svg = svg_text(overall_figure(res.ranking, labels, styles))

    md = _markdown(res, summ, labels, over, names, rules)
    write_text_atomic(out / "leaderboard.md", md)
    write_text_atomic(out / "index.html", _html(res, summ, labels, over, names, figs,
                                                overall_svg, rules))


def _budget(track) -> str:
    b = track.budget
    parts = [f"{k} ≤ {v:g} N·m" for k, v in b.items()]
    if "tau_max" not in b:
        parts.insert(0, "torque ≤ the robot's limits")
    return ", ".join(parts)


def _torque_text(track) -> str:
    """The torque a track's scoring runs are held to, as the runner's ``_limit`` picks it."""
    if track.torque_limit is not None:
        return f"the actuator limit {_nums(track.torque_limit)} N·m"
    if "tau_max" in track.budget:
        return f"tau_max {track.budget['tau_max']:g} N·m"
    return "the robot's torque limits"


def _nums(v) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(f"{x:g}" for x in v) + "]"
    return f"{v:g}"


def _grouped(tracks, text: Callable) -> str:
    """``text(track)`` of every track, tracks that share it named together (``every track``
    when all do)."""
    by: dict[str, list[str]] = {}
    for t in tracks:
        by.setdefault(text(t), []).append(t.name)
    if len(by) == 1:
        return f"{next(iter(by))} (every track)"
    return "; ".join(f"{v} ({', '.join(ts)})" for v, ts in by.items())


def protocol_sentences(res, rules: ReportRules) -> list[str]:
    """The protocol a leaderboard was made under, in sentences, every number read from the
    suite (``res.suite``), the ranking rows and the rules: start policy, sampler and start-up,
    trials, seeds, draws, held-out offset, information set, budgets, error floor, robustness
    levels and the rules' version."""
    suite = res.suite
    startup = {r["law"]: r.get("startup_trials") for r in res.ranking}
    known = sorted({v for v in startup.values() if v is not None})
    span = (f"{known[0]}" if len(known) == 1 else f"{known[0]}–{known[-1]}") if known else ""
    def est_text(track) -> str:  # the track's own deployment: a suite may override a key
        vals = {k: track.deployment.get(k, v) for k, v in rules.estimator.items()}
        return ", ".join(f"{k} = {_nums(v) if isinstance(v, int | float) else v}"
                         for k, v in vals.items())

    est = _grouped(suite.tracks, est_text) if rules.estimator else ""
    chat = _grouped(suite.tracks, lambda t: "none" if t.tv_rate is None
                    else f"{t.tv_rate:g} N·m/s")
    rob = "; ".join(f"{_ROB_LABEL.get(c, c)} at {_nums(list(lv))}"
                    for c, lv in suite.robustness.items())
    out = [f"Protocol: scoring rules {rules.name}."]
    if rules.start:
        out.append(f"Start policy, the same for every law: {rules.start}.")
    out.append(f"Tuning: {suite.trials} trials per study"
               + (f" with {rules.sampler}" if rules.sampler else "")
               + (f", after {span} random start-up trials (per law below)" if span else "")
               + f"; {len(suite.seeds)} tuning seeds {list(suite.seeds)}, each its own study; "
               f"{suite.tune_draws} draws per candidate on every track.")
    out.append(f"Scoring: {suite.draws} fresh draws per tuning seed (scoring seed "
               f"{suite.score_seed}), every run from a held-out initial offset ~ N(0, "
               f"{suite.heldout_offset:g}²) rad per joint; errors below {rules.error_floor:g} "
               "rad are ties; a failed run counts as ∞.")
    if est:
        out.append(f"Information: the acceleration estimate {est}; the signals each law "
                   "reads are in the signals column.")
    out.append("Budgets, checked on every scoring run (a run over either is a failure): "
               f"torque: {_grouped(suite.tracks, _torque_text)}; chattering per second of "
               f"the window (tv_rate): {chat}.")
    out.append(f"Robustness, graded: {rob}; {suite.robustness_draws} draw(s) per level.")
    return out


def _frac(f: float) -> str:
    return "all" if f == 1.0 else str(Fraction(f).limit_denominator(100))


def _trials_head(f: float, n: int, trials: int) -> str:
    """A budget column's head: ``1/4 (20 of 80 trials)``."""
    return f"{_frac(f)} ({n} of {trials} trials)"


def budget_table(res) -> tuple[list[tuple[float, int]], dict[str, dict[float, int]],
                               dict[float, float]]:
    """The budget-sensitivity board (``res.boards["budget"]``): the fractions of the trial
    budget with their trials, each law's rank at each, and Kendall's tau of each against the
    full budget's ranking."""
    rows = (getattr(res, "boards", None) or {}).get("budget", [])
    fr = sorted({(r["fraction"], r["trials"]) for r in rows})
    ranks: dict[str, dict[float, int]] = {}
    tau = {}
    for r in rows:
        ranks.setdefault(r["law"], {})[r["fraction"]] = r["rank"]
        tau[r["fraction"]] = r["kendall_tau"]
    return fr, ranks, tau


def _next_p(res) -> dict[str, str]:
    """Per law, the probability of improvement over the next law in rank, with its 95 %
    interval (empty for the last)."""
    p = {(r["law_x"], r["law_y"]): r for r in res.improvements}
    out = {}
    order = [r["law"] for r in res.ranking]
    for a, b in zip(order, order[1:] + [None], strict=True):
        r = p.get((a, b))
        out[a] = (f"{_g(r['p_improvement'], 2)} [{_g(r['p_lo'], 2)}, {_g(r['p_hi'], 2)}]"
                  if r else "–")
    return out


def _band(r: Mapping, rules: ReportRules) -> str:
    return rules.band_text(r["band"]).replace("-", "–")


#: The overall table's columns, in both leaderboard.md and index.html.
_OVERALL_COLS = ("rank", "band", "law", "score [rad]", "95 % interval", "n",
                 "P(better than next)", "overlaps with", "failed tracks", "start score [rad]",
                 "robustness", "robustness rank", "signals", "start-up trials")
_EXTRA_NOTE = ("Start score: the start gains (trial 0) scored the same way, what the tuning "
               "bought. Robustness: the mean success rate over every track, robustness "
               "condition and level (its rank: the robustness board). Signals: what the law "
               "reads. Start-up trials: random trials before the sampler models the study.")
_BUDGET_NOTE = ("Each seed's best gains within a fraction of the trials, scored on the same "
                "draws and ranked by the same rule; Kendall's tau of that ranking against the "
                "full budget's (1: the ranking no longer moves with the budget).")
_ROB_NOTE = ("The mean success rate over every robustness condition and graded level, per "
             "track, and over tracks (a law that cannot run a track scores 0 there).")


def _extra(r: Mapping) -> list[str]:
    """The protocol's cells of an overall row: start score, robustness, its rank, signals,
    start-up trials."""
    st = r.get("startup_trials")
    return [_g(r.get("start_score")), _pct(r.get("robustness")),
            str(r.get("robustness_rank") or "–"), r.get("signals") or "–",
            "–" if st is None else str(st)]


def wall_sentence(res) -> str:
    """The report's sentence on the board's wall time (``res``: a
    :class:`~smcarm.studies.bench.runner.BenchResult`).

    ``res.seconds`` is the time of the command that wrote the board. That is the board's time
    only for a bench that ran every pair itself: a merge ran none (its parts' benches did), an
    ``--against`` ran only the laws it added, and a resumed bench counts its last run alone.
    The sentence says which, with the time it stands for. It begins "Wall time" and has no
    other full stop, so that :func:`smcarm.outputs.board.without_wall_times` takes it out whole.
    """
    wall = res.wall
    own = f"{res.seconds:.0f} s"
    parts = wall.get("parts")
    if parts:
        total = sum(p.get("seconds") or 0.0 for p in parts)
        each = "; ".join(_part_time(p) for p in parts)
        return (f"Wall time {total:.0f} s, the sum of the {len(parts)} benches it was merged "
                f"from ({each}); the merge took {own}.")
    ag = wall.get("against")
    if ag:
        added, have = len(ag.get("added") or ()), len(ag.get("published") or ())
        board = ag.get("board_seconds")
        return (f"Wall time {own}, for the {added} law{'' if added == 1 else 's'} added "
                f"alone; the board's {have} law{' was' if have == 1 else 's were'} not run again"
                + (f" (their bench: {board:.0f} s)" if board is not None else "") + ".")
    if wall.get("resumed"):
        return (f"Wall time {own}, this run's alone: it resumed an earlier run, whose time is "
                "not counted.")
    return f"Wall time {own}."


def _part_time(part: Mapping) -> str:
    """One merged part in :func:`wall_sentence`: its scenarios, wall time and processes."""
    n = part.get("processes")
    return ("+".join(part.get("scenarios") or ["?"]) + f": {part.get('seconds') or 0.0:.0f} s"
            + (f" on {n} process{'' if n == 1 else 'es'}" if n else "")
            + (", resumed (its earlier runs not counted)" if part.get("resumed") else ""))


def _markdown(res, summ, labels, over, names, rules: ReportRules) -> str:
    RULES, SENSITIVITY_RULES, ERROR_FLOOR = rules.name, rules.sensitivity, rules.error_floor

    suite = res.suite
    L = [f"# smcarm bench: {suite.title} v{suite.version}, scoring rules {RULES}", "",
         f"{len(res.laws)} laws, {len(names)} tracks; per law and track {suite.trials} trials × "
         f"{len(suite.seeds)} tuning seeds {list(suite.seeds)}, scored on fresh draws (seed "
         f"{suite.score_seed}, {suite.draws} held-out draws on every track). "
         + wall_sentence(res), "",
         " ".join(protocol_sentences(res, rules)), "",
         "## Overall", "",
         "Score: the interquartile mean of the log errors of every (track, tuning seed) "
         f"replicate, as an error [rad]; errors below {ERROR_FLOOR:g} rad are ties; a failed "
         "run or seed counts as ∞. Interval: 95 % stratified bootstrap; n = replicates. Band: "
         "the ranks compatible with the intervals. P: the probability of improvement over the "
         "next law. Budget failures rank last. " + _EXTRA_NOTE, "",
         "| " + " | ".join(_OVERALL_COLS) + " |", "|---" * len(_OVERALL_COLS) + "|"]
    nxt = _next_p(res)
    for r in res.ranking:
        k = r["law"]
        L.append(f"| {r['rank']} | {_band(r, rules)} | {labels[k]} | {_g(r['score'])} | "
                 f"[{_g(r.get('score_lo'))}, {_g(r.get('score_hi'))}] | {r['n']} | {nxt[k]} | "
                 f"{over[k] or '–'} | {r['failed'] or '–'} | " + " | ".join(_extra(r)) + " |")
    L += ["", "## Sensitivity of the ranking to the rule", "",
          "| law | " + " | ".join(d for _, d in SENSITIVITY_RULES) + " | leave one track out |",
          "|---|" + "---|" * (len(SENSITIVITY_RULES) + 1)]
    sens = res.sensitivity
    for r in res.ranking:
        k = r["law"]
        lo, hi = sens["loo"][k]
        L.append(f"| {labels[k]} | " + " | ".join(str(sens["ranks"][rule][k])
                                                  for rule, _ in SENSITIVITY_RULES)
                 + f" | {lo}–{hi} |")
    L.append("")
    L.append("Kendall's tau against the rule: " + ", ".join(
        f"{d}: {_g(sens['tau'][rule], 2)}" for rule, d in SENSITIVITY_RULES[1:]) + ".")
    fr, branks, btau = budget_table(res)
    if fr:
        L += ["", "## Sensitivity of the ranking to the trial budget", "", _BUDGET_NOTE, "",
              "| law | " + " | ".join(_trials_head(f, n, suite.trials) for f, n in fr) + " |",
              "|---" * (len(fr) + 1) + "|"]
        for r in res.ranking:
            k = r["law"]
            L.append(f"| {labels[k]} | " + " | ".join(str(branks.get(k, {}).get(f, "–"))
                                                      for f, _ in fr) + " |")
        L.append("| Kendall's tau against all the trials | "
                 + " | ".join(_g(btau[f], 2) for f, _ in fr) + " |")
    rboard = (getattr(res, "boards", None) or {}).get("robustness", [])
    if rboard:
        L += ["", "## Robustness board", "", _ROB_NOTE, "",
              "| rank | law | robustness | " + " | ".join(names) + " |",
              "|---" * (len(names) + 3) + "|"]
        for r in rboard:
            L.append(f"| {r['rank']} | {labels[r['law']]} | {_pct(r['robustness'])} | "
                     + " | ".join(_pct(r.get(f"robustness:{t}")) for t in names) + " |")
    for t, track in zip(names, suite.tracks, strict=True):
        L += ["", f"## {t}", "", f"Scenario `{track.file.name}`, condition {track.condition}; "
              f"budget: {_budget(track)}; {suite.track_draws(track)} scoring draw(s) per "
              f"tuning seed." + (f" **Moves at dt/2**: {', '.join(res.moved[t])}."
                                 if res.moved.get(t) else " Stable at dt/2."), "",
              "| # | band | law | e_joint IQM [rad] | 95 % interval (seeds × draws) | p95 | "
              "peak torque / limit | tv_tau [N·m] | success | model error | noise | delay | "
              "disturbance | step_err | dt/2 change | seeds ok |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        order = track_order(summ[t])
        bands = track_bands(summ[t], order, rules)
        for i, k in enumerate(order):
            s = summ[t][k]
            if s["reason"]:
                L.append(f"| {i + 1} | {_band({'band': bands[k]}, rules)} | {s['label']} | budget "
                         f"failure: {s['reason']} |" + " |" * 12)
                continue
            L.append(f"| {i + 1} | {_band({'band': bands[k]}, rules)} | {s['label']} | "
                     f"{_g(s['e_iqm'])} | [{_g(s['e_lo'])}, {_g(s['e_hi'])}] {_n_track(s)} | "
                     f"{_g(s['e_p95'])} | {_g(s['tau_peak_ratio'], 3)} | "
                     f"{_g(s['tv_median'])} | {_pct(s['success'])} | "
                     + " | ".join(_pct(s[f"success_{c}"]) for c in _ROB_LABEL)
                     + f" | {_g(s['step_err'], 2)} | {_pct(s['dt_change'])} | "
                     f"{s['seeds_ok']}/{s['seeds']} |")
    return "\n".join(L) + "\n"


_LEFT = " class=\"l\""
# the figures at their natural size (no width, no max-width): 10 pt in a figure is 10 pt here
_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:1.5em auto;max-width:72em;
color:#111;background:#fff;padding:0 1em}
table{border-collapse:collapse;margin:0.6em 0 1.2em 0;font-size:0.86em}
th,td{border:1px solid #bbb;padding:0.25em 0.5em;text-align:right}
th{background:#eee}td.l,th.l{text-align:left}
tr.fail td{color:#888}
.figs{display:flex;flex-wrap:wrap;gap:1em}
figure{margin:0;display:inline-block;flex:none}figure svg{display:block}
.note{color:#444;font-size:0.9em}
code{background:#f4f4f4;padding:0 0.2em}
"""


def _html(res, summ, labels, over, names, figs, overall_svg, rules: ReportRules) -> str:
    RULES, SENSITIVITY_RULES, rule_text = rules.name, rules.sensitivity, rules.text

    e = html.escape
    suite = res.suite
    H = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
         f"<title>smcarm bench: {e(suite.title)} v{suite.version}</title>",
         f"<style>{_CSS}</style></head><body>",
         f"<h1>smcarm bench: {e(suite.title)} v{suite.version}</h1>",
         f"<p class=\"note\">Scoring rules {e(RULES)}. {len(res.laws)} laws, {len(names)} "
         f"tracks; {suite.trials} trials × {len(suite.seeds)} tuning seeds per law and track, "
         f"scored on fresh draws (seed {suite.score_seed}). {e(wall_sentence(res))}</p>",
         "<p id=\"protocol\">" + e(" ".join(protocol_sentences(res, rules))) + "</p>",
         "<h2 id=\"leaderboard\">Leaderboard</h2>",
         "<table id=\"leaderboard-table\"><tr>" + "".join(
             f"<th{_LEFT if c in ('law', 'overlaps with', 'signals') else ''}>{e(c)}</th>"
             for c in _OVERALL_COLS) + "</tr>"]
    nxt = _next_p(res)
    for r in res.ranking:
        k = r["law"]
        cls = " class=\"fail\"" if r["failed"] else ""
        H.append(f"<tr{cls}><td>{r['rank']}</td><td>{_band(r, rules)}</td>"
                 f"<td class=\"l\">{e(labels[k])}</td>"
                 f"<td>{_g(r['score'])}</td><td>[{_g(r.get('score_lo'))}, "
                 f"{_g(r.get('score_hi'))}]</td><td>{r['n']}</td><td>{nxt[k]}</td>"
                 f"<td class=\"l\">{e(over[k]) or '–'}</td>"
                 f"<td>{r['failed'] or '–'}</td>" + "".join(
                     f"<td{_LEFT if i == 3 else ''}>{e(x)}</td>"
                     for i, x in enumerate(_extra(r))) + "</tr>")
    H.append("</table>")
    H.append("<p class=\"note\">Score: the interquartile mean of the log errors of every "
             "(track, tuning seed) replicate, as an error; n = replicates; band = the ranks "
             "compatible with the intervals; P = the probability of improvement over the next "
             "law (every pair: probability_of_improvement.csv; performance profiles: "
             "profiles.csv). " + e(_EXTRA_NOTE) + "</p>")
    H.append(f"<figure class=\"fig\" id=\"fig-overall\">{overall_svg}</figure>")
    H += ["<h2>Sensitivity of the ranking to the rule</h2>", "<table><tr><th class=\"l\">law"
          "</th>" + "".join(f"<th>{e(d)}</th>" for _, d in SENSITIVITY_RULES)
          + "<th>leave one track out</th></tr>"]
    sens = res.sensitivity
    for r in res.ranking:
        k = r["law"]
        lo, hi = sens["loo"][k]
        H.append(f"<tr><td class=\"l\">{e(labels[k])}</td>" + "".join(
            f"<td>{sens['ranks'][rule][k]}</td>" for rule, _ in SENSITIVITY_RULES)
                 + f"<td>{lo}–{hi}</td></tr>")
    H.append("<tr><td class=\"l\">Kendall's tau against the rule</td>" + "".join(
        f"<td>{_g(sens['tau'][rule], 2)}</td>" for rule, _ in SENSITIVITY_RULES) + "<td></td>"
             "</tr>")
    H.append("</table>")
    fr, branks, btau = budget_table(res)
    if fr:
        H += ["<h2>Sensitivity of the ranking to the trial budget</h2>",
              f"<p class=\"note\">{e(_BUDGET_NOTE)}</p>",
              "<table id=\"budget-table\"><tr><th class=\"l\">law</th>" + "".join(
                  f"<th>{_trials_head(f, n, suite.trials)}</th>" for f, n in fr) + "</tr>"]
        for r in res.ranking:
            k = r["law"]
            H.append(f"<tr><td class=\"l\">{e(labels[k])}</td>" + "".join(
                f"<td>{branks.get(k, {}).get(f, '–')}</td>" for f, _ in fr) + "</tr>")
        H.append("<tr><td class=\"l\">Kendall's tau against all the trials</td>" + "".join(
            f"<td>{_g(btau[f], 2)}</td>" for f, _ in fr) + "</tr></table>")
    rboard = (getattr(res, "boards", None) or {}).get("robustness", [])
    if rboard:
        H += ["<h2>Robustness board</h2>", f"<p class=\"note\">{e(_ROB_NOTE)}</p>",
              "<table id=\"robustness-table\"><tr><th>rank</th><th class=\"l\">law</th>"
              "<th>robustness</th>" + "".join(f"<th>{e(t)}</th>" for t in names) + "</tr>"]
        for r in rboard:
            H.append(f"<tr><td>{r['rank']}</td><td class=\"l\">{e(labels[r['law']])}</td>"
                     f"<td>{_pct(r['robustness'])}</td>" + "".join(
                         f"<td>{_pct(r.get(f'robustness:{t}'))}</td>" for t in names)
                     + "</tr>")
        H.append("</table>")
    for t, track in zip(names, suite.tracks, strict=True):
        moved = res.moved.get(t)
        H += [f"<h2 id=\"track-{e(track.folder)}\">{e(t)}</h2>",
              f"<p class=\"note\">Scenario <code>{e(track.file.name)}</code>, condition "
              f"{e(track.condition)}; budget: {e(_budget(track))}; "
              f"{suite.track_draws(track)} scoring draw(s) per tuning seed. "
              + (f"<strong>Moves at dt/2: {e(', '.join(moved))}.</strong>" if moved
                 else "Stable at dt/2.") + "</p>",
              "<table><tr><th>#</th><th>band</th><th class=\"l\">law</th><th>e_joint IQM "
              "[rad]</th><th>95 % interval (seeds × draws)</th><th>p95</th>"
              "<th>peak torque / limit</th><th>tv_tau [N·m]</th><th>success</th>"
              + "".join(f"<th>{v}</th>" for v in _ROB_LABEL.values())
              + "<th>step_err</th><th>dt/2 change</th><th>seeds ok</th></tr>"]
        order = track_order(summ[t])
        bands = track_bands(summ[t], order, rules)
        for i, k in enumerate(order):
            s = summ[t][k]
            b = _band({"band": bands[k]}, rules)
            if s["reason"]:
                H.append(f"<tr class=\"fail\"><td>{i + 1}</td><td>{b}</td>"
                         f"<td class=\"l\">{e(s['label'])}"
                         f"</td><td class=\"l\" colspan=\"13\">budget failure: "
                         f"{e(s['reason'])}</td></tr>")
                continue
            H.append(f"<tr><td>{i + 1}</td><td>{b}</td><td class=\"l\">{e(s['label'])}</td>"
                     f"<td>{_g(s['e_iqm'])}</td><td>[{_g(s['e_lo'])}, {_g(s['e_hi'])}] "
                     f"{_n_track(s)}</td>"
                     f"<td>{_g(s['e_p95'])}</td><td>{_g(s['tau_peak_ratio'], 3)}</td>"
                     f"<td>{_g(s['tv_median'])}</td><td>{_pct(s['success'])}</td>"
                     + "".join(f"<td>{_pct(s[f'success_{c}'])}</td>" for c in _ROB_LABEL)
                     + f"<td>{_g(s['step_err'], 2)}</td><td>{_pct(s['dt_change'])}</td>"
                     f"<td>{s['seeds_ok']}/{s['seeds']}</td></tr>")
        H.append("</table><div class=\"figs\">")
        for name, svg in figs[t]:
            H.append(f"<figure class=\"fig\" id=\"fig-{e(track.folder)}-{name}\">{svg}</figure>")
        H.append("</div>")
    H += ["<h2>Scoring rules</h2>", "<ul>"] + [f"<li>{e(x)}</li>" for x in rule_text] + [
        "</ul>", "</body></html>"]
    return "\n".join(H) + "\n"

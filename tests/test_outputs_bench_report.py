"""The bench report built from a fabricated 20-law result (no law runs): the protocol stated
from the suite's numbers, one colour and one marker per law, figures at their natural size with
10 pt text, budget lines, no box from fewer than five points, and the page in a real browser."""

from __future__ import annotations

import dataclasses
import html
import json
import math
import re

import numpy as np
import pytest

from smcarm.laws import REGISTRY, get_law
from smcarm.outputs import bench_report as br
from smcarm.studies.bench import load_suite
from smcarm.studies.bench.runner import BUDGET_FRACTIONS, BenchResult, report_rules
from smcarm.studies.bench.scoring import (
    bootstrap_replicates,
    improvement_table,
    kendall_tau,
    overall_rank,
    profile_table,
    sensitivity,
    track_stats,
)
from smcarm.studies.bench.suite import ROBUSTNESS, with_tracks
from test_studies_bench import TINY, _chromium, assert_renders

#: Every built-in law, and six keys of no registered law (they take the style slots after the
#: registered ones): 20 laws.
BUILTIN = [k for k in REGISTRY if "+" not in k][:14]
KEYS = BUILTIN + [f"extra{i}" for i in range(20 - len(BUILTIN))]
FEW = {"pid", "extra2"}  # laws with fewer than five scoring runs on every track
FAILED = ("tdc", "arm/deployed")  # one budget failure


class _Runs:
    """What the report reads of a LawTrack: its label, whether it failed, its run values."""

    def __init__(self, label, errors, failed):
        self.label, self.failed, self._e = label, failed, errors

    def values(self, key):
        assert key == "e_joint"
        return self._e.ravel()


def _label(k):
    return get_law(k).label if k in REGISTRY else f"Extra {k[-1]}"


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A fabricated 20-law result on two tracks of the tiny suite, and its report folder."""
    d = tmp_path_factory.mktemp("report")
    (d / "tiny.toml").write_text(TINY)
    # two of its tracks: each one more adds two 20-law figures (half a second each)
    suite = with_tracks(load_suite(d / "tiny.toml"), ["arm/ideal", "arm/deployed"])
    names = [t.name for t in suite.tracks]
    rng = np.random.default_rng(5)
    mats, tvs, results, summ = {}, {}, {t: {} for t in names}, {t: {} for t in names}
    for i, k in enumerate(KEYS):
        mats[k], tvs[k] = {}, {}
        for t in names:
            shape = (2, 2) if k in FEW else (3, 3)  # 4 runs (points only) or 9 (a box)
            e = 1e-4 * (1 + i) * rng.lognormal(0, 0.3, shape)
            tv = 10.0 * (1 + i) * rng.lognormal(0, 0.2, shape)
            failed = (k, t) == FAILED
            if failed:
                e = np.full(shape, np.inf)
            mats[k][t], tvs[k][t] = e, tv
            results[t][k] = _Runs(_label(k), e, failed)
            s = {"law": k, "label": _label(k), "origin": "smcarm", "track": t,
                 "reason": "no tuning seed met the budget" if failed else "",
                 "seeds_ok": shape[0], "seeds": shape[0], "runs": e.size, "rep_seed": 0,
                 "finished": e.size, "tau_peak_ratio": 0.5, "tau_peak": 10.0,
                 "step_err": 1e-9, "robustness": 0.8, "over_budget": 0, "e_start": 1e-2,
                 "start_success": 1.0, "dt_change": 0.01, "seconds": 1.0}
            s.update(track_stats(k, t, e, tv, np.isfinite(e)))
            s.update({f"success_{c}": 0.75 for c in ROBUSTNESS})
            summ[t][k] = s
    failed = {k: [t for t in names if (k, t) == FAILED] for k in KEYS}
    boot = bootstrap_replicates(mats)
    ranking = overall_rank(mats, failed, names, boot)
    order = [r["law"] for r in ranking]
    p95 = {k: {t: summ[t][k]["e_p95"] for t in names if t not in failed[k]} for k in KEYS}
    tv = {k: {t: summ[t][k]["tv_median"] for t in names if t not in failed[k]} for k in KEYS}
    sens = sensitivity(mats, p95, tv, failed, names)
    full = {r["law"]: r["rank"] for r in ranking}
    budget = []
    for f in (*BUDGET_FRACTIONS, 1.0):
        rows = ranking if f == 1.0 else overall_rank(
            {k: {t: m * rng.lognormal(0, 0.5) for t, m in per.items()}
             for k, per in mats.items()}, failed, names, intervals=False)
        tau = kendall_tau({r["law"]: r["rank"] for r in rows}, full)
        budget += [{"fraction": f, "trials": math.ceil(f * suite.trials), "law": r["law"],
                    "rank": r["rank"], "score": r["score"], "kendall_tau": tau} for r in rows]
    rob = {k: float(rng.uniform(0.3, 1.0)) for k in KEYS}
    rboard = [{"rank": i + 1, "law": k, "robustness": rob[k],
               **{f"robustness:{t}": rob[k] for t in names}}
              for i, k in enumerate(sorted(KEYS, key=lambda k: -rob[k]))]
    for r in ranking:
        k = r["law"]
        r.update(start_score=10 * r["score"], robustness=rob[k],
                 robustness_rank=next(b["rank"] for b in rboard if b["law"] == k),
                 signals=get_law(k).describe_signals() if k in REGISTRY else "q, q̇",
                 startup_trials=4 + KEYS.index(k) % 3)
    res = BenchResult(suite, KEYS, results, ranking, sens, {t: 1.0 for t in names},
                      {t: [] for t in names}, 12.0, improvement_table(mats, order, names, boot),
                      profile_table(mats, order, names),
                      {"budget": budget, "robustness": rboard, "levels": []})
    out = d / "out"
    for t in suite.tracks:  # the bench writes each track's folder before its report
        (out / t.folder).mkdir(parents=True)
    br.write_report(out, res, summ, report_rules())
    return out, res, summ


def _protocol(text: str) -> str:
    m = re.search(r'<p id="protocol">(.*?)</p>', text, re.S)
    assert m, "index.html states no protocol paragraph"
    return html.unescape(m.group(1))


def test_the_protocol_is_stated_from_the_suite_and_rules(report):
    out, res, _ = report
    suite, rules = res.suite, report_rules()
    para = _protocol((out / "index.html").read_text())
    md = (out / "leaderboard.md").read_text()
    assert " ".join(br.protocol_sentences(res, rules)) in md  # the same paragraph in both
    for fact in (f"{suite.trials} trials", f"{len(suite.seeds)} tuning seeds "
                 f"{list(suite.seeds)}", f"{suite.draws} fresh draws",
                 f"scoring seed {suite.score_seed}", f"N(0, {suite.heldout_offset:g}²)",
                 f"below {rules.error_floor:g} rad", rules.name, rules.sampler, rules.start,
                 "acceleration = levant, levant_L = 20 (every track)",
                 "4–6 random start-up trials",
                 "the actuator limit [60, 20] N·m (arm/deployed)",
                 "tau_max 100 N·m (arm/ideal)",
                 f"{suite.tracks[0].tv_rate:g} N·m/s (every track)",
                 "model error at [0.9, 0.8, 0.7, 0.6, 0.5]", "delay at [1, 2, 3, 4, 6]"):
        assert fact in para, fact
    # read from the suite, not typed in: another held-out offset is another sentence
    other = dataclasses.replace(res, suite=dataclasses.replace(suite, heldout_offset=0.005))
    assert "N(0, 0.005²)" in " ".join(br.protocol_sentences(other, rules))
    # a track's own estimator (a suite's deployed override) is stated for that track
    t0 = dataclasses.replace(suite.tracks[1], deployment={**suite.tracks[1].deployment,
                                                          "levant_L": 50.0})
    other = dataclasses.replace(res, suite=dataclasses.replace(
        suite, tracks=(suite.tracks[0], t0)))
    assert ("levant_L = 20 (arm/ideal); acceleration = levant, levant_L = 50 (arm/deployed)"
            in " ".join(br.protocol_sentences(other, rules)))


def test_both_tables_show_the_protocol_columns_and_boards(report):
    out, res, _ = report
    text = (out / "index.html").read_text()
    md = (out / "leaderboard.md").read_text()
    for col in ("start score [rad]", "robustness", "robustness rank", "signals",
                "start-up trials"):
        assert f"<th>{col}</th>" in text or f'<th class="l">{col}</th>' in text, col
        assert f"| {col} |" in md, col
    rows = re.findall(r"<tr[ >].*?</tr>", text.split('id="leaderboard-table"')[1].split(
        "</table>")[0], re.S)
    assert len(rows) == 1 + 20
    top = res.ranking[0]
    assert f"<td class=\"l\">{html.escape(top['signals'])}</td>" in rows[1]
    for board in ("budget-table", "robustness-table"):
        body = text.split(f'id="{board}"')[1].split("</table>")[0]
        assert body.count("<tr>") == 1 + 20 + (board == "budget-table"), board
    # the budget board: Kendall's tau at 1/4 and 1/2 of the trials (and 1 at all of them)
    tau = {r["fraction"]: r["kendall_tau"] for r in res.boards["budget"]}
    for f, word in ((0.25, "1/4"), (0.5, "1/2"), (1.0, "all")):
        n = math.ceil(f * res.suite.trials)
        assert f"{word} ({n} of {res.suite.trials} trials)" in md, word
    line = next(x for x in md.splitlines() if x.startswith("| Kendall's tau against all"))
    assert line.split("|")[2:5] == [f" {br._g(tau[f], 2)} " for f in (0.25, 0.5, 1.0)]
    assert "## Robustness board" in md and "Sensitivity of the ranking to the trial" in md
    # Kendall's tau of the rules: the last row of sensitivity.csv and a row of index.html
    assert (out / "sensitivity.csv").read_text().splitlines()[-1].startswith("kendall_tau,")
    assert "<td class=\"l\">Kendall's tau against the rule</td>" in text


def _legend(svg: str) -> dict[str, tuple[str, str]]:
    """Each legend entry's label: (marker path, colour) of the marker drawn beside it."""
    defs = dict(re.findall(r'<path id="(m[0-9a-f]+)" d="([^"]*)"', svg))
    leg = svg[svg.index('<g id="legend_1">'):]
    out = {}
    for m in re.finditer(r'<use xlink:href="#(m[0-9a-f]+)"[^>]*style="[^"]*stroke: (#[0-9a-f]+)'
                         r'.*?<text[^>]*>(.*?)</text>', leg, re.S):
        out[html.unescape(m.group(3))] = (defs[m.group(1)], m.group(2))
    return out


def test_every_law_has_its_own_colour_and_marker_in_every_figure(report):
    out, res, summ = report
    legends = {t.folder: _legend((out / t.folder / "error_vs_chattering.svg").read_text())
               for t in res.suite.tracks}
    for folder, leg in legends.items():
        n = 20 - (folder == "arm-deployed")  # the budget failure is not drawn
        laws = {k: v for k, v in leg.items() if not k.startswith("budget")}
        assert len(laws) == n, folder
        assert len({d for d, _ in laws.values()}) == n  # 20 marker shapes
        assert len({c for _, c in laws.values()}) == n  # 20 colours
    assert legends["arm-ideal"]["Extra 0"] == legends["arm-deployed"]["Extra 0"]
    styles = br.report_styles(KEYS)
    assert len({(s.color, str(s.marker)) for s in styles.values()}) == 20
    assert len({s.color for s in styles.values()}) == 20
    assert len({str(s.marker) for s in styles.values()}) == 20
    # a law keeps its style whatever the other laws of the bench
    assert br.report_styles(["smc", "extra0"])["smc"] == styles["smc"]


def test_figure_text_is_ten_point(report):
    out, res, _ = report
    svgs = [(out / t.folder / f"{f}.svg").read_text() for t in res.suite.tracks
            for f in ("error_vs_chattering", "draws")]
    import xml.etree.ElementTree as ET

    for svg in svgs:
        # text as text, each string at its size in the figure's points (mathtext's exponents,
        # in tspans, are smaller by design), in one font family named on the root
        sizes = [float(s) for s in re.findall(r'<text style="font-size: ([\d.]+)px', svg)]
        assert len(sizes) > 20 and min(sizes) >= br.FONT_PT - 1e-9, sorted(sizes)[:3]
        root = ET.fromstring(svg)  # a file an SVG reader opens: XML, with its namespaces
        assert root.tag == "{http://www.w3.org/2000/svg}svg"
        assert "sans-serif" in root.get("style") and svg.count("font-family") == 1


def test_budget_line_and_points_in_the_unit_of_the_axis(report):
    _, res, summ = report
    track = res.suite.tracks[0]
    t = track.name
    order = br.track_order(summ[t])
    fig = br.error_chattering_figure(t, summ[t], order, br.report_styles(KEYS), track.window,
                                     track.tv_rate)
    ax = fig.axes[0]
    assert "[N·m/s]" in ax.get_xlabel()
    budget = [ln for ln in ax.lines if ln.get_label().startswith("budget")]
    assert len(budget) == 1 and list(budget[0].get_xdata()) == [track.tv_rate] * 2
    # a legend entry is the law's marker alone (no error-bar line through it)
    handles = ax.get_legend().legend_handles
    laws = [h for h in handles if not h.get_label().startswith("budget")]
    assert len(laws) == len(order) and all(h.get_linestyle() == "None" for h in laws)
    assert len({str(h.get_marker()) for h in laws}) == len(order)
    xs = {ln.get_gid(): float(ln.get_xdata()[0]) for ln in ax.lines if ln.get_gid()}
    assert sorted(xs) == sorted(order)  # every law drawn on this track (none failed here)
    want = [summ[t][k]["tv_median"] / track.window for k in sorted(xs)]
    xs = [xs[k] for k in sorted(xs)]
    assert np.allclose(xs, want, rtol=1e-12)


def test_no_box_from_fewer_than_five_points(report):
    _, res, summ = report
    t = res.suite.tracks[0].name
    order = br.track_order(summ[t])
    fig = br.draws_figure(t, res.results[t], order, br.report_styles(KEYS))
    ax = fig.axes[0]
    # a box's median is a segment at the box's position; points are the laws' markers
    medians = sorted(round(float(np.mean(ln.get_xdata()))) for ln in ax.lines
                     if ln.get_gid() == "median")
    boxed = [i + 1 for i, k in enumerate(order) if k not in FEW]
    assert medians == boxed and len(boxed) == 18


_MEASURE = """<script>
addEventListener("load", () => {
  const out = [...document.querySelectorAll("figure svg")].map(s => {
    const r = s.getBoundingClientRect();
    return {w: r.width, h: r.height, dw: s.getAttribute("width"),
            dh: s.getAttribute("height")};
  });
  const p = document.createElement("pre");
  p.id = "measure";
  p.textContent = JSON.stringify({svgs: out, height: document.body.scrollHeight});
  document.body.appendChild(p);
});
</script>"""
#: The browser window's height [px]: the whole 20-law page (about 8 600 px) at once.
_HEIGHT = 10000


@pytest.mark.skipif(_chromium() is None, reason="no browser: Debian's chromium is not "
                    "installed (apt-get install -y chromium) and none could be found on PATH")
def test_the_20_law_page_renders_at_natural_size(report, tmp_path):
    """In headless Chromium at 100 % zoom each figure's rendered size is its declared size
    (pt × 4/3 px: no CSS scaling, so 10 pt text is 13.3 px), and every figure is drawn."""
    out, _, _ = report
    text = (out / "index.html").read_text()
    assert "<script" not in text and _protocol(text).startswith("Protocol: scoring rules")
    # the measuring script goes into the test's copy only
    dom = assert_renders(text.replace("</body>", _MEASURE + "</body>", 1), tmp_path,
                         height=_HEIGHT, dump=True)
    m = re.search(r'<pre id="measure">(.*?)</pre>', dom, re.S)
    assert m, dom[-2000:]
    got = json.loads(html.unescape(m.group(1)))
    assert got["height"] <= _HEIGHT  # the screenshot held the whole page
    assert len(got["svgs"]) == text.count("<figure") == 5
    for s in got["svgs"]:
        assert s["dw"].endswith("pt") and s["dh"].endswith("pt")
        assert s["w"] == pytest.approx(float(s["dw"][:-2]) * 4 / 3, abs=1.0), s
        assert s["h"] == pytest.approx(float(s["dh"][:-2]) * 4 / 3, abs=1.0), s

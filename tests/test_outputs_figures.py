"""Figures as a reader sees them: distinct laws, honest log axes, labels, legends off the data."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import PathCollection
from matplotlib.figure import Figure

from smcarm.analysis.result import Result
from smcarm.laws import REGISTRY
from smcarm.outputs.figures import (
    PALETTE,
    error_figure,
    is_switching,
    law_styles,
    log_floor,
    metric_unit,
    montecarlo_figure,
    path_figure,
    path_figure_3d,
    plot_comparison,
    torque_figure,
)

FIVE = ["CTC", "SMC", "NFTSMC", "BIFTSMC", "PID"]  # PID: a law the registry does not know


def _result(label: str, err: float, n: int = 2, task: int = 2, seed: int = 0) -> Result:
    t = np.linspace(0.0, 15.0, 1501)
    rng = np.random.default_rng(seed)
    q_ref = np.tile(np.sin(t)[:, None], (1, n))
    q = q_ref + err * np.cos(3 * t)[:, None] * (1 + 0.1 * rng.standard_normal((len(t), n)))
    q[0] = q_ref[0]  # e(0) = 0, as in every shipped run
    x_ref = np.stack([np.cos(t), np.sin(t), 0.3 + 0 * t][:task], -1) if task else None
    x = x_ref + err * np.sin(2 * t)[:, None] if task else None
    tau = np.sign(np.sin(50 * t))[:, None] * np.ones(n)
    return Result(t=t, q=q, dq=np.gradient(q, t, axis=0), q_ref=q_ref,
                  dq_ref=np.gradient(q_ref, t, axis=0), ddq_ref=np.zeros_like(q), tau=tau,
                  qdd=np.zeros_like(q), z=np.zeros((len(t), 0)), x=x, x_ref=x_ref,
                  controller=label, scenario="syn",
                  task_labels=("x", "y", "z")[:task] if task else ("x", "y"))


def _results(labels, **kw) -> list[Result]:
    return [_result(lab, 10.0 ** -(k + 2), seed=k, **kw) for k, lab in enumerate(labels)]


def _data_lines(ax):
    """Lines that draw a law (not the desired path, not the legend)."""
    return [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 1]


# ---- styles ----------------------------------------------------------------------------------

def test_switching_is_a_property_of_the_law():
    assert REGISTRY["smc"].switching and REGISTRY["nftsmc"].switching
    assert not REGISTRY["ctc"].switching and not REGISTRY["biftsmc"].switching
    assert is_switching("SMC") and is_switching("nftsmc")
    assert not is_switching("CTC") and not is_switching("PID")


@pytest.mark.parametrize("n", [4, 5, 6, 7, 8, 15, 30])
def test_every_law_gets_its_own_colour_and_line_style(n):
    labels = [f"L{k}" for k in range(n)]
    switching = [k % 3 == 1 for k in range(n)]
    styles = law_styles(labels, switching)
    pairs = {(s.color, s.linestyle) for s in styles}
    assert len(pairs) == n
    assert len({s.color for s in styles}) == min(n, len(PALETTE))  # every colour in use


def test_a_law_looks_the_same_in_every_figure():
    """BIFTSMC's colour and line style do not depend on which laws share the figure."""
    figures = [["CTC", "SMC", "NFTSMC", "BIFTSMC"], ["BIFTSMC", "CTC", "PID"],
               ["SMC", "BIFTSMC"], ["ASMC", "ABIFTSMC", "STSMC", "PID", "PDG", "BIFTSMC"]]
    looks = set()
    for labels in figures:
        st = {s.label: s for s in law_styles(labels)}
        looks.add((st["BIFTSMC"].color, st["BIFTSMC"].linestyle))
    assert looks == {(PALETTE[3], "--")}
    plain, observed = law_styles(["BIFTSMC", "BIFTSMC+NDOB"])
    assert plain.color == observed.color and plain.linestyle != observed.linestyle


def test_switching_laws_lie_thin_and_translucent_under_smooth_ones():
    styles = {s.label: s for s in law_styles(["CTC", "SMC", "NFTSMC", "BIFTSMC"])}
    for sw in ("SMC", "NFTSMC"):
        for sm in ("CTC", "BIFTSMC"):
            assert styles[sw].zorder < styles[sm].zorder
            assert styles[sw].lw < styles[sm].lw
        assert styles[sw].alpha < 1.0
    # the later smooth law is drawn on top and broken, so a coinciding CTC still shows
    assert styles["BIFTSMC"].zorder > styles["CTC"].zorder
    assert styles["BIFTSMC"].linestyle != styles["CTC"].linestyle
    assert styles["SMC"].linestyle != styles["NFTSMC"].linestyle


def test_torque_figure_draws_five_laws_distinctly(tmp_path):
    res = _results(FIVE)
    fig = torque_figure(res, path=tmp_path / "tau.png")
    assert isinstance(fig, Figure)
    assert (tmp_path / "tau.png").stat().st_size > 20_000
    whole, zoom = fig.axes[0], fig.axes[1]
    for ax in (whole, zoom):
        lines = _data_lines(ax)
        assert len(lines) == len(FIVE)
        assert len({(ln.get_color(), ln.get_linestyle()) for ln in lines}) == len(FIVE)
    z = {ln.get_color(): ln.get_zorder() for ln in _data_lines(whole)}
    st = {s.label: s for s in law_styles(FIVE)}
    assert z[st["SMC"].color] < z[st["CTC"].color] and z[st["NFTSMC"].color] < z[st["PID"].color]
    # the legend names every law, above or below the panels, not on them
    assert not any(ax.get_legend() for ax in fig.axes)
    assert [t.get_text() for t in fig.legends[0].get_texts()] == FIVE


def test_torque_zoom_stays_inside_a_short_run():
    res = _results(["SMC", "BIFTSMC"])
    short = [Result(**{**r.__dict__, **{k: getattr(r, k)[:301] for k in (
        "t", "q", "dq", "q_ref", "dq_ref", "ddq_ref", "tau", "qdd", "z", "x", "x_ref")}})
             for r in res]  # 3 s
    zoom = torque_figure(short).axes[1]
    lo, hi = zoom.get_xlim()
    assert 0.0 < lo < hi < 3.0
    assert all(len(ln.get_xdata()) >= 5 for ln in _data_lines(zoom))
    assert "SMC" in torque_figure(short).axes[0].get_title()


# ---- log axes --------------------------------------------------------------------------------

def test_log_floor_is_a_decade_below_the_smallest_first_percentile():
    t = np.linspace(0.0, 10.0, 1001)
    a = np.abs(np.sin(t)) * 1e-6
    b = np.full_like(t, 3e-9)
    b[t < 1.0] = 0.0  # zeros and values outside the window are ignored
    b[0] = 1e-20
    p1 = min(np.percentile(a[(t >= 1) & (t <= 9)], 1), 3e-9)
    lo = log_floor([(t, a), (t, b)], (1.0, 9.0))
    assert lo == 10.0 ** (np.floor(np.log10(p1)) - 1)
    assert log_floor([(t, np.zeros_like(t))], (1.0, 9.0)) is None


def test_paper_error_axis_does_not_run_down_to_the_zero_at_t0(case1_results):
    res = list(case1_results.values())
    fig = error_figure(res, lambda r: r.x_ref[:, 0] - r.x[:, 0], "e_x", "m")
    ax_log = fig.axes[0]
    assert ax_log.get_yscale() == "log"
    bottom = ax_log.get_ylim()[0]
    assert bottom > 1e-13
    # …and still below the BIFTSMC error that the window holds
    r = case1_results["biftsmc"]
    w = (r.t >= r.window[0]) & (r.t <= r.window[1])
    assert bottom < np.percentile(np.abs(r.x_ref[w, 0] - r.x[w, 0]), 1)


def test_overview_log_axes_follow_the_data():
    res = _results(["CTC", "BIFTSMC"])
    fig = plot_comparison(res)
    for ax in fig.axes[0::3]:
        assert ax.get_yscale() == "log" and 1e-9 < ax.get_ylim()[0] < 1e-4


# ---- labels ----------------------------------------------------------------------------------

def _bottom_row(fig):
    axes = [a for a in fig.axes if a.get_visible()]
    rows = {}
    for a in axes:
        ss = a.get_subplotspec()
        rows.setdefault(ss.colspan.start, []).append((ss.rowspan.stop, a))
    return [max(col)[1] for col in rows.values()]


@pytest.mark.parametrize("make", [
    lambda: torque_figure(_results(FIVE)),
    lambda: torque_figure(_results(FIVE, n=7, task=0)),
    lambda: plot_comparison(_results(FIVE, n=3)),
    lambda: error_figure(_results(FIVE), lambda r: r.e[:, 0], "e1", "rad"),
    lambda: path_figure(_results(FIVE)),
    lambda: path_figure_3d(_results(FIVE, task=3)),
], ids=["torque", "torque-7", "overview", "error", "path", "path3d"])
def test_every_axis_is_labelled_with_units(make):
    fig = make()
    for ax in _bottom_row(fig):
        assert ax.get_xlabel().strip(), ax
        assert "[" in ax.get_xlabel()
    for ax in fig.axes:
        assert "[" in ax.get_ylabel() and "]" in ax.get_ylabel(), ax.get_ylabel()
        assert ax.get_legend() is None
    assert fig.legends


# ---- Monte Carlo -----------------------------------------------------------------------------

def _mc_data(rng):
    bimodal = np.concatenate([rng.lognormal(np.log(1e-4), 0.2, 30),
                              rng.lognormal(np.log(3e-2), 0.2, 10)])
    return {"CTC": {"e_x": rng.lognormal(np.log(1e-3), 0.2, 40),
                    "tau_max": rng.uniform(45, 55, 40)},
            "SMC": {"e_x": bimodal[:37], "tau_max": rng.uniform(45, 55, 37)},
            "BIFTSMC": {"e_x": rng.lognormal(np.log(1e-8), 0.2, 40),
                        "tau_max": rng.uniform(50, 58, 40)}}


def test_montecarlo_box_plot_draws_every_run_with_units_and_failures(tmp_path):
    data = _mc_data(np.random.default_rng(3))
    fig = montecarlo_figure(data, ["e_x", "tau_max"], tmp_path / "mc.png", title="camp",
                            counts={"CTC": {"ok": 40}, "SMC": {"ok": 30, "lost": 7, "diverged": 3},
                                    "BIFTSMC": {"ok": 40}})
    assert (tmp_path / "mc.png").stat().st_size > 10_000
    ax_e, ax_t = fig.axes[:2]
    for ax, m in ((ax_e, "e_x"), (ax_t, "tau_max")):
        pts = [c for c in ax.collections if isinstance(c, PathCollection)]
        assert sorted(len(c.get_offsets()) for c in pts) == sorted(len(v[m])
                                                                   for v in data.values())
        # the points are the values themselves, jittered sideways only
        got = np.sort(np.concatenate([np.asarray(c.get_offsets())[:, 1] for c in pts]))
        assert np.array_equal(got, np.sort(np.concatenate([v[m] for v in data.values()])))
        medians = [ln for ln in ax.get_lines() if ln.get_color() == "black"
                   and ln.get_linewidth() >= 2]
        assert len(medians) == 3
    assert "[m]" in ax_e.get_ylabel() and "[N·m]" in ax_t.get_ylabel()
    assert ax_e.get_yscale() == "log" and ax_t.get_yscale() == "linear"
    ticks = [t.get_text() for t in ax_e.get_xticklabels()]
    # one vocabulary (docs/status.md): the 7 lost runs are points, the 3 diverged are not
    assert ticks[0] == "CTC" and ticks[1] == "SMC\n(7 lost, 3 diverged)"
    assert "every ok and lost run" in fig.get_suptitle()
    assert "not shown: 3 diverged" in fig.get_suptitle() and "failed" not in fig.get_suptitle()


def test_metric_units():
    assert metric_unit("e_x") == "m" and metric_unit("e_3") == "rad"
    assert metric_unit("ev_2") == "rad/s" and metric_unit("tv_tau") == "N·m"
    assert metric_unit("tau_max") == "N·m"


def test_plots_leave_pyplot_and_the_backend_alone(tmp_path):
    # a user's backend (here svg, set as a notebook would) must survive drawing and saving
    code = ("import sys, numpy as np, matplotlib; import smcarm.outputs.figures as p; "
            "from tests.test_outputs_figures import _results; "
            f"p.torque_figure(_results(['CTC', 'SMC']), path={str(tmp_path / 't.png')!r}); "
            "print('matplotlib.pyplot' in sys.modules); print(matplotlib.get_backend())")
    env = {**os.environ, "MPLBACKEND": "svg"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=env, cwd=Path(__file__).parent.parent)
    assert out.stdout.split() == ["False", "svg"]
    assert (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"

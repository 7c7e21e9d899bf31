"""Reports and figures: the ordering verdict, the paper comparison, figures for n joints."""

from __future__ import annotations

import numpy as np
import pytest

from smcarm.analysis.result import Result
from smcarm.outputs.figures import plot_comparison, torque_figure
from smcarm.outputs.report import markdown_table, ordering_check, paper_comparison_table
from smcarm.studies.compare import Comparison
from smcarm.studies.paper import CASE1_RMS


def _result(label: str, err: float, n: int = 2, task: bool = True) -> Result:
    t = np.linspace(0.0, 15.0, 1501)
    q_ref = np.tile(np.sin(t)[:, None], (1, n))
    q = q_ref + err * np.cos(3 * t)[:, None]
    x_ref = np.stack([np.cos(t), np.sin(t)], -1) if task else None
    x = x_ref + err if task else None
    return Result(t=t, q=q, dq=np.gradient(q, t, axis=0), q_ref=q_ref,
                  dq_ref=np.gradient(q_ref, t, axis=0), ddq_ref=np.zeros_like(q),
                  tau=np.sign(np.sin(50 * t))[:, None] * np.ones(n), qdd=np.zeros_like(q),
                  z=np.zeros((len(t), 0)), x=x, x_ref=x_ref, controller=label, scenario="syn")


def _comparison(errs: dict) -> Comparison:
    c = Comparison("syn")
    for lab, e in errs.items():
        r = _result(lab, e)
        c.results.append(r)
        c.metrics.append(r.metrics())
    return c


def test_ordering_verdict_follows_the_numbers():
    good = _comparison({"CTC": 1e-3, "SMC": 1e-4, "NFTSMC": 1e-5, "BIFTSMC": 1e-8})
    assert "holds on every RMS column" in ordering_check(good)
    bad = _comparison({"CTC": 1e-3, "SMC": 1e-6, "NFTSMC": 1e-5, "BIFTSMC": 1e-8})
    verdict = ordering_check(bad)
    assert "fails on" in verdict and "e_1" in verdict


def test_paper_table_shows_ratio_against_published_values():
    c = _comparison({"CTC": 1e-3})
    table = paper_comparison_table(c, CASE1_RMS)
    ours = c.metrics[0]["e_x"]
    assert f"{ours / 7.6694e-4:.2f}" in table and "7.669e-04" in table


def test_figures_scale_to_seven_joints(tmp_path):
    res = [_result("SMC", 1e-4, n=7, task=False), _result("BIFTSMC", 1e-8, n=7, task=False)]
    fig = plot_comparison(res, tmp_path / "grid.png")
    assert len(fig.axes) == 21  # one row of three small panels per joint
    assert (tmp_path / "grid.png").stat().st_size > 20_000
    fig = torque_figure(res, path=tmp_path / "tau.png")
    assert sum(1 for a in fig.axes if a.get_ylabel().startswith("τ")) == 7


def test_table_shows_every_status_and_notes_the_failed_runs():
    from smcarm.outputs.report import status_notes

    c = _comparison({"CTC": 1e-3, "SMC": 0.5})
    c.results[1].status, c.results[1].status_detail = "lost", "RMS e_1 = 0.5 rad > lost_joint"
    c.failed.append(("NFTSMC", "diverged", "simulation diverged at t = 1 s"))
    table = markdown_table(c)
    assert "| controller | status |" in table
    assert "| CTC | ok |" in table and "| SMC | lost |" in table
    assert "| NFTSMC | diverged | - |" in table
    notes = "\n".join(status_notes(c))
    assert "SMC: lost" in notes and "NFTSMC: diverged" in notes and "CTC" not in notes


def test_metrics_csv_of_a_hand_built_comparison_names_laws_by_key(tmp_path):
    """A Comparison not built by compare() still writes ``law`` keys: found by label in the
    registry (TS-CTC → tsctc), the label itself for a law the registry does not know."""
    import csv

    c = _comparison({"TS-CTC": 1e-4, "BIFTSMC": 1e-8, "Mine": 1e-3})
    c.write_csv(tmp_path / "m.csv")
    with open(tmp_path / "m.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["law"], r["label"]) for r in rows] == [("tsctc", "TS-CTC"),
                                                      ("biftsmc", "BIFTSMC"), ("Mine", "Mine")]
    assert float(rows[1]["e_1"]) == pytest.approx(c.metrics[1]["e_1"], rel=1e-9)

"""Runs of several controllers (study.py): every run has a status row, and the console and the
report say which runs are lost, diverged, failed or over a limit."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from smcarm.cli import EXIT_DIVERGED, main
from smcarm.outputs.report import markdown_table
from smcarm.scenario import load_scenarios
from smcarm.studies.compare import compare
from test_cli import short_case1


def _vanishing_ctc(d):
    d["laws"]["ctc"] = {"kp": 1e-9, "kd": 1e-9}


def test_lost_run_is_a_lost_row_with_one_warning_line(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(short_case1(tmp_path, _vanishing_ctc)), "--out", str(out),
                 "--quiet"]) == 0
    lines = capsys.readouterr().err.strip().splitlines()
    err = [ln for ln in lines if "/CTC:" in ln]
    assert len(err) == 1 and "warning" in err[0] and "CTC: lost" in err[0]
    assert "lost_joint = 0.1 rad" in err[0]
    # the others' one line each: continuous-mode switching laws at 1 ms are step-dependent
    assert len(lines) == 4 and all("ok: step-dependent" in ln for ln in lines if ln not in err)
    rows = {r[0]: r for r in csv.reader((out / "metrics.csv").open())}
    assert rows["ctc"][2] == "lost" and "RMS e_" in rows["ctc"][3]
    assert float(rows["ctc"][rows["law"].index("e_1")]) > 0.1  # measured, still written
    assert all(rows[k][2] == "ok" for k in ("smc", "nftsmc", "biftsmc"))


def test_limit_violation_says_so_in_row_report_and_console(tmp_path, capsys):
    def limited(d):
        d["robot"]["torque_limit"] = [30.0, 10.0]
        d["laws"] = {"smc": d["laws"]["smc"]}

    out = tmp_path / "out"
    assert main(["run", str(short_case1(tmp_path, limited)), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "SMC: ok: torque" in err[0] and "x its limit" in err[0]
    rows = list(csv.reader((out / "metrics.csv").open()))
    r = dict(zip(rows[0], rows[1], strict=True))
    assert float(r["tau_peak_ratio"]) > 1 and "torque" in r["status_detail"]
    comp = compare(load_scenarios(short_case1(tmp_path, limited)))
    table = markdown_table(comp)
    assert "| SMC | ok |" in table and "tau_peak_ratio" in table


def test_compare_keeps_every_controller_in_order_with_its_status(tmp_path):
    def one_diverges(d):
        _vanishing_ctc(d)
        d["laws"]["biftsmc"]["Lambda"] = 1e-3
        d["plant"]["disturbance"]["sine"][0]["amplitude"] = [1e6, 1e6]

    comp = compare(load_scenarios(short_case1(tmp_path, one_diverges)))
    out = comp.outcomes()
    assert [o[0] for o in out] == ["CTC", "SMC", "NFTSMC", "BIFTSMC"]
    # a 1e6 N m push: the switching laws and CTC leave the bound; BIFTSMC stays inside it but
    # 100 rad off the reference
    assert all(o[1] == "diverged" and o[3] is None for o in out[:3])
    assert out[3][1] == "lost" and out[3][3]["e_2"] > 10
    table = markdown_table(comp)
    assert "| CTC | diverged | - |" in table and "| BIFTSMC | lost |" in table
    path = tmp_path / "m.csv"
    comp.write_csv(path)
    rows = list(csv.reader(path.open()))
    assert [r[:3] for r in rows[1:]] == [[comp.key_of(o[0]), o[0], o[1]] for o in out]
    assert [r[0] for r in rows[1:]] == ["ctc", "smc", "nftsmc", "biftsmc"]
    assert not any(np.isnan(float(x)) for r in rows[1:] for x in r[4:-2] if x)


def test_diverging_run_exit_status(tmp_path):
    def blow_up(d):
        d["plant"]["disturbance"]["sine"][0]["amplitude"] = [1e6, 1e6]

    assert main(["run", str(short_case1(tmp_path, blow_up)), "--out", str(tmp_path / "o"),
                 "--quiet"]) == EXIT_DIVERGED


def test_extended_scenarios_follow_the_stated_rule():
    """The added laws: case 2's are paper-case2-adaptive's gains (ASMC, ABIFTSMC, PID) and
    STSMC's Levant (1998) gains for L = Λ = 18; case 1's start from its own Ξ = Λ = 7; every
    added scenario is the SMC scenario's setting."""
    import math

    import smcarm
    from smcarm.scenario import shipped_path
    from smcarm.studies.compare import EXTENDED_LAWS, extended_scenarios

    adaptive = {sc.law.key: sc for sc in load_scenarios(shipped_path("paper-case2-adaptive"))}
    for case, lam in ((1, 7.0), (2, 18.0)):
        scs = extended_scenarios(smcarm.paper_scenarios(case))
        by = {sc.law.key: sc for sc in scs}
        assert list(by) == ["ctc", "smc", "nftsmc", "biftsmc", *EXTENDED_LAWS]
        st = by["stsmc"].gains_input
        assert st["k1"] == 1.5 * math.sqrt(lam) and st["k2"] == 1.1 * lam and st["c"] == 5
        assert by["asmc"].gains_input["Xi0"] == lam and by["asmc"].gains_input["Xi_max"] == 5 * lam
        assert by["abiftsmc"].gains_input["Lambda_max"] == 5 * lam
        for key in EXTENDED_LAWS:
            assert by[key].plant is by["smc"].plant and by[key].nominal is by["smc"].nominal
        if case == 2:
            for key in ("asmc", "abiftsmc", "pid"):
                np.testing.assert_array_equal(by[key].gains, adaptive[key].gains)


@pytest.mark.slow  # eight laws, both cases, ideal and realistic, 16 figures
def test_cli_reproduce_extended(tmp_path, monkeypatch):
    """`reproduce --extended` (cases shortened to 1.5 s here): all eight laws in the four tables
    and the report, with the gain rule stated, and the 16 figures."""
    import dataclasses

    import smcarm.studies.compare as study

    full = study.paper_scenarios
    monkeypatch.setattr(study, "paper_scenarios", lambda c: [
        dataclasses.replace(sc.with_sim(t_end=1.5), window=(0.5, 1.5)) for sc in full(c)])
    out = tmp_path / "ext"
    assert main(["reproduce", "--extended", "--out", str(out), "--quiet"]) == 0
    labels = ["CTC", "SMC", "NFTSMC", "BIFTSMC", "ASMC", "ABIFTSMC", "STSMC", "PID"]
    for f in ("table3.csv", "table5.csv", "table3_ideal.csv", "table5_ideal.csv"):
        rows = list(csv.DictReader((out / f).open()))
        assert [r["label"] for r in rows] == labels, f
        assert [r["law"] for r in rows] == [lab.lower() for lab in labels], f
        assert all(r["status"] in ("ok", "lost") for r in rows)
    assert len(list(out.glob("fig*.png"))) == 16
    text = (out / "report.md").read_text()
    assert "Levant (1998)" in text and text.count("| STSMC |") == 4

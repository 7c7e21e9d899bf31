"""Declared signals: the Controller asks for q̈ only from laws that read it; TDC's delay and
stability condition checked before a run."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import smcarm
from smcarm.cli import main
from smcarm.engine.prepare import prepare
from smcarm.errors import ScenarioError
from smcarm.laws import get_law, tdc
from smcarm.laws.base import LawWarning

ITSMC = {"k1": 400.0, "k2": 40.0, "alpha": 0.8, "Xi": 5.0, "nu": 0.1}


def _sampled(law, period=1e-3, **gains):
    return (smcarm.paper_scenario(1, "ctc").with_law(law, **gains)
            .with_sim(t_end=0.05, control_period=period))


def test_itsmc_runs_without_qdd_and_equals_a_run_with_it():
    sc = _sampled("itsmc", **ITSMC)
    a, b = smcarm.Controller.from_scenario(sc), smcarm.Controller.from_scenario(sc)
    assert not a.needs_acceleration
    rng = np.random.default_rng(1)
    q0 = np.array([0.1, -0.2])
    a.reset(q0)
    b.reset(q0)
    for k in range(20):
        q, dq, qdd = (rng.normal(0, 0.1, 2) for _ in range(3))
        ta = a.update(k * 1e-3, q, dq).copy()
        tb = b.update(k * 1e-3, q, dq, qdd=qdd)
        assert np.array_equal(ta, tb)
    assert np.array_equal(a.state.z, b.state.z) and np.any(a.state.z != 0.0)


def test_a_law_that_reads_qdd_still_needs_it():
    ctrl = smcarm.Controller.from_scenario(
        _sampled("tdc", mbar=0.4, kp=400.0, kd=40.0, L=1e-3))
    assert ctrl.needs_acceleration
    ctrl.reset()
    with pytest.raises(ValueError, match="TDC needs the joint acceleration"):
        ctrl.update(0.0, np.zeros(2), np.zeros(2))


def test_tdc_refuses_a_delay_shorter_than_the_control_period(tmp_path, capsys):
    sc = _sampled("tdc", period=3e-3, mbar=0.4, kp=400.0, kd=40.0)  # L: the default 1 ms
    with pytest.raises(ScenarioError) as err:
        smcarm.simulate(sc)
    msg = str(err.value)
    assert "\n" not in msg and "field 'laws.tdc.L'" in msg
    assert "expected the delay L >= the control period 0.003 s" in msg and "got 0.001 s" in msg
    with pytest.raises(ScenarioError, match="laws.tdc.L"):
        smcarm.Controller(sc.law, sc.gains, sc.nominal, 3e-3)
    with pytest.raises(ScenarioError, match="laws.tdc\\+eso.L|laws.tdc.L"):
        prepare(sc.with_law("tdc+eso", omega0=50.0, mbar=0.4, kp=400.0, kd=40.0))
    prepare(sc.with_gains(L=3e-3))                       # L = P: the previous sample
    prepare(sc.with_sim(control_period=0.0))             # continuous: L is a lag, any L > 0
    # the CLI: one line, exit 2
    text = smcarm.scenario.shipped_path("paper-case1").read_text()
    start = text.index("[laws")
    text = (text[:start].replace("t_end = 15.0", "t_end = 0.03")
            .replace("control_period = 0.0 ", "control_period = 0.003 ")
            .replace("window = [1.0, 15.0]", "window = [0.0, 0.03]")
            + '[laws.tdc]\nmbar = 0.4\nkp = 400.0\nkd = 40.0\n')
    f = tmp_path / "tdc.toml"
    f.write_text(text)
    assert main(["run", str(f), "--out", str(tmp_path / "out")]) == 2
    line = capsys.readouterr().err.strip()
    assert "\n" not in line and "laws.tdc.L" in line and str(f) in line


def test_tdc_warns_where_mbar_breaks_its_stability_condition():
    sc = _sampled("tdc", period=2e-3, mbar=0.4, kp=400.0, kd=40.0, L=2e-3)
    q0 = prepare(sc).q0
    M = sc.nominal.mass_matrix(q0)
    big = 2.5 * float(np.max(np.diag(M)))  # above 2 M in the matrix sense
    tdc._WARNED.discard("tdc")  # said once per process: this test's own
    with pytest.warns(LawWarning, match=r"0 < M̄ < 2 M̂\(q0\)"):
        prepare(sc.with_gains(mbar=big))
    with warnings.catch_warnings():  # once: a tuning study's trials are not flooded
        warnings.simplefilter("error", LawWarning)
        prepare(sc.with_gains(mbar=1.1 * big))
    tdc._WARNED.discard("tdc")
    safe = list(tdc.safe_mbar(sc.nominal.mass_matrix, [q0]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", LawWarning)
        prepare(sc.with_gains(mbar=safe))
        prepare(sc.with_gains(mbar=big).with_sim(control_period=0.0))  # continuous: no bound


def test_controllers_listing_shows_what_each_law_reads(capsys):
    assert main(["laws", "tdc"]) == 0
    out = capsys.readouterr().out
    assert "  reads: q, q̇, q̈\n" in out
    assert get_law("itsmc").describe_signals() in "q, q̇, M̂, ĥ"


def test_the_engine_estimates_qdd_only_for_a_law_that_reads_it():
    from smcarm.engine.deployment import ACCEL, ACCELERATION_MODES

    levant = ACCELERATION_MODES["levant"]
    for key, gains, reads in (("itsmc", ITSMC, False),
                              ("tdc", {"mbar": 0.4, "kp": 400.0, "kd": 40.0}, True)):
        sc = _sampled(key, **gains).with_deployment(acceleration="levant", levant_L=20.0)
        want = levant if reads else 0
        assert prepare(sc).dep_i[ACCEL] == want
        assert smcarm.Controller.from_scenario(sc)._dep_i[ACCEL] == want

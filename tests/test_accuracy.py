"""Accuracy is measured, not assumed: the loop's local error estimate, ``step_err`` and the
``step-dependent`` flag (docs/numerics.md).

The estimate is held to an independent NumPy computation: the closed loop's right-hand side
written from the model's own plain-NumPy functions and the law's formula, stepped by
``integrators.step_embedded`` from the states the loop recorded.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

import smcarm
from smcarm.analysis.metrics import DEFAULT_STEP_TOL, metric_columns, step_error
from smcarm.engine.integrators import DP5, step_embedded
from smcarm.engine.simulator import run_records as _run
from smcarm.errors import ScenarioError
from smcarm.scenario import scenarios_from_dict, shipped_path

STIFF = {"kp": 6600.0 ** 2 / 4, "kd": 6600.0}  # CTC's double pole at -3300 1/s: DP5's edge


def _plant_qdd(sc, t, q, dq, tau):
    """``M⁻¹ (τ − h − F(q̇) − τ_d(t))`` from the plant objects' plain NumPy functions."""
    model, plant = sc.plant.model, sc.plant
    rhs = tau - model.bias(q, dq) - plant.friction(dq[None])[0] - plant.disturbance(
        np.array([t]))[0]
    return np.linalg.solve(model.mass_matrix(q), rhs)


def _ref(sc, t):
    q, dq, ddq = sc.reference.sample(np.array([t]))
    return q[0], dq[0], ddq[0]


def _ctc_rhs(sc):
    """Continuous CTC on an exact nominal model, Eq. (42), as x' = f(t, x), x = [q, q̇]."""
    kp, kd = (sc.gains_input[k] for k in ("kp", "kd"))
    n = sc.n
    model = sc.plant.model

    def f(t, x):
        q, dq = x[:n], x[n:]
        qr, dqr, ddr = _ref(sc, t)
        tau = model.mass_matrix(q) @ (ddr - kp * (q - qr) - kd * (dq - dqr)) + model.bias(q, dq)
        return np.concatenate([dq, _plant_qdd(sc, t, q, dq, tau)])

    return f


def _estimates(sc, rec, t, rhs_at):
    """``max_i |q_i − q̂_i|`` of one DP5 step from each recorded sample, in NumPy."""
    n = sc.n
    out = np.full(len(t), np.nan)
    for k in range(len(t) - 1):
        x = np.concatenate([rec["q"][k], rec["dq"][k]])
        y, yhat = step_embedded(rhs_at(k), t[k], x, t[1] - t[0], DP5)
        out[k + 1] = np.abs(y[:n] - yhat[:n]).max()
    return out


def test_estimate_equals_numpy_dp5_pair_continuous(case1_scenarios):
    """CTC in continuous mode at dt = 10 ms (local errors far above round-off): T_err[k] is the
    embedded pair's estimate of step k−1 → k, as NumPy computes it from the recorded state."""
    sc = case1_scenarios["ctc"].with_sim(t_end=0.5, dt=0.01)
    rec, t, _ = _run(sc)
    assert np.isnan(rec["err"][0]) and np.all(np.isfinite(rec["err"][1:]))
    f = _ctc_rhs(sc)
    expect = _estimates(sc, rec, t, lambda k: f)
    assert expect[1:].min() > 1e-10  # measurable, not round-off
    np.testing.assert_allclose(rec["err"][1:], expect[1:], rtol=1e-6)


def test_estimate_equals_numpy_dp5_pair_sampled(case1_scenarios):
    """SMC sampled every step (20 ms, for local errors far above round-off): the torque is held
    over the step, and the estimate is the pair's over that smooth right-hand side, the FSAL
    stage included, before the next sample."""
    sc = case1_scenarios["smc"].with_sim(t_end=1.0, dt=0.02, control_period=0.02)
    rec, t, _ = _run(sc)
    n = sc.n

    def held(k):
        tau = rec["tau"][k]
        return lambda s, x: np.concatenate([x[n:], _plant_qdd(sc, s, x[:n], x[n:], tau)])

    expect = _estimates(sc, rec, t, held)
    assert expect[1:].min() > 1e-10
    np.testing.assert_allclose(rec["err"][1:], expect[1:], rtol=1e-6)


def test_estimate_leaves_every_other_record_bit_for_bit(case1_scenarios):
    """Computing the estimate changes no other record (continuous and sampled BIFTSMC)."""
    for sc in (case1_scenarios["biftsmc"].with_sim(t_end=1.0),
               case1_scenarios["biftsmc"].with_sim(t_end=1.0, control_period=0.001)):
        on, _, _ = _run(sc)
        off, _, _ = _run(sc, estimate=False)
        assert np.all(np.isnan(off["err"])) and np.isfinite(on["err"][1:]).all()
        for k in on:
            if k != "err":
                np.testing.assert_array_equal(on[k], off[k])


def test_no_embedded_pair_no_estimate(case1_scenarios):
    """RK4 and Euler have no embedded pair: err stays NaN, step_err is NaN, no flag."""
    for method in ("rk4", "euler"):
        r = smcarm.simulate(case1_scenarios["smc"].with_sim(t_end=2.0, method=method,
                                                           dt=1e-3 if method == "rk4" else 1e-4))
        assert np.all(np.isnan(r.err))
        assert np.isnan(r.metrics()["step_err"])
        assert "step-dependent" not in r.status_detail


def test_step_err_is_the_window_mean_over_the_largest_rms_error(case1_results):
    """step_err = mean over the window of err / max_i RMS e_i, by hand."""
    r = case1_results["smc"]
    m = (r.t >= 1.0 - 1e-9) & (r.t <= 15.0 + 1e-9)
    e = np.sqrt(np.mean((r.q[m] - r.q_ref[m]) ** 2, axis=0)).max()
    assert r.metrics()["step_err"] == pytest.approx(np.nanmean(r.err[m]) / e, rel=1e-12)
    assert "step_err" in metric_columns(2, ("x", "y"))


@pytest.mark.parametrize("key, flagged", [("ctc", False), ("smc", True), ("nftsmc", True),
                                          ("biftsmc", True)])
def test_continuous_switching_laws_are_flagged(case1_results, key, flagged):
    """Paper case 1 at 1 ms (continuous mode): SMC, NFTSMC and BIFTSMC (e_1 ratios at dt/2 of
    0.50, 0.32, 0.44) are step-dependent, CTC (1.00) is not; the status stays ok and the numbers
    stay."""
    r = case1_results[key]
    assert r.status == "ok"
    assert ("step-dependent: step_err = " in r.status_detail) is flagged
    assert (r.metrics()["step_err"] > DEFAULT_STEP_TOL) is flagged


@pytest.mark.parametrize("key", ["ctc", "smc", "nftsmc", "biftsmc"])
def test_sampled_runs_are_not_flagged(case1_scenarios, key):
    """A 1 kHz sampled controller holds its torque over a step: the estimate stays at the
    integrator's smooth level, far below step_tol, for every law."""
    r = smcarm.simulate(case1_scenarios[key].with_sim(t_end=3.0, control_period=0.001))
    assert "step-dependent" not in r.status_detail
    assert r.metrics()["step_err"] < DEFAULT_STEP_TOL / 10


def test_stiff_ctc_is_flagged_and_is_wrong(case1_scenarios):
    """CTC with kd = 6600 (kp = kd²/4) finishes ok at 1 ms, far from its 0.1 ms error; it is
    flagged. The same run at 0.1 ms is accurate."""
    sc = case1_scenarios["ctc"].with_gains(**STIFF).with_sim(t_end=3.0)
    coarse = smcarm.simulate(sc)
    fine = smcarm.simulate(sc.with_sim(dt=1e-4))
    assert coarse.status == "ok"
    assert coarse.metrics()["e_1"] > 10 * fine.metrics()["e_1"]
    assert "step-dependent" in coarse.status_detail
    assert "step-dependent" not in fine.status_detail


def _case1_doc(**metrics):
    d = tomllib.loads(shipped_path("paper-case1").read_text())
    d["simulation"]["t_end"] = 2.0
    d["metrics"].update(window=[1.0, 2.0], **metrics)
    d["laws"] = {"smc": d["laws"]["smc"]}
    return d


def test_step_tol_is_read_and_used():
    """[metrics] step_tol sets the threshold: a tolerance above SMC's step_err clears the flag."""
    (default,) = scenarios_from_dict(_case1_doc(), "<t>")
    assert default.step_tol == DEFAULT_STEP_TOL
    r = smcarm.simulate(default)
    assert "step-dependent" in r.status_detail
    (loose,) = scenarios_from_dict(_case1_doc(step_tol=10 * r.metrics()["step_err"]), "<t>")
    r2 = smcarm.simulate(loose)
    assert "step-dependent" not in r2.status_detail
    np.testing.assert_array_equal(r2.q, r.q)


def test_step_tol_survives_the_written_scenario():
    """A scenario written back (scenario.toml of a run folder) keeps its step_tol."""
    from smcarm.scenario.writer import scenario_toml

    (sc,) = scenarios_from_dict(_case1_doc(step_tol=3e-5), "<t>")
    (back,) = scenarios_from_dict(tomllib.loads(scenario_toml([sc])), "<t>")
    assert back.step_tol == 3e-5
    (plain,) = scenarios_from_dict(_case1_doc(), "<t>")
    assert "step_tol" not in scenario_toml([plain])


@pytest.mark.parametrize("value, words", [(0.0, "> 0"), (-1.0, "> 0"), ("a", "number"),
                                          (float("inf"), "finite")])
def test_step_tol_is_validated(value, words):
    with pytest.raises(ScenarioError, match="step_tol") as err:
        scenarios_from_dict(_case1_doc(step_tol=value), "<t>")
    assert words in str(err.value)


def test_step_error_without_estimate_is_nan(case1_results):
    """A result without the record (a loaded old file, MuJoCo) has step_err NaN."""
    import dataclasses

    r = dataclasses.replace(case1_results["ctc"], err=None)
    assert np.isnan(step_error(r))


def test_mujoco_runs_have_no_estimate():
    """The MuJoCo plant integrates itself: no estimate, step_err NaN, never flagged."""
    import dataclasses

    pytest.importorskip("pinocchio")
    pytest.importorskip("mujoco")
    (sc,) = [s for s in smcarm.load_scenarios("paper-case1-mujoco") if s.law.key == "ctc"]
    r = smcarm.simulate(dataclasses.replace(sc.with_sim(t_end=0.5), window=(0.1, 0.5)))
    assert r.err is None and np.isnan(r.metrics()["step_err"])
    assert "step-dependent" not in r.status_detail

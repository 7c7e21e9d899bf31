"""The closed-loop simulator (simulator.py): paper reproduction, sampled-data mode, divergence."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import smcarm
from smcarm.engine.simulator import DIVERGENCE_BOUND, time_grid
from smcarm.laws import biftsmc

CONTROLLERS = ("ctc", "smc", "nftsmc", "biftsmc")

#: Case-1 RMS values of the paper (Section IV.A prose; docs/paper-notes.md).
PAPER_CASE1 = {
    "ctc": {"e_x": 7.6694e-4, "e_y": 4.9986e-4, "e_1": 1.4204e-3, "e_2": 1.8633e-3},
    "smc": {"e_x": 1.2397e-4, "e_y": 9.1699e-5, "e_1": 2.7125e-4, "e_2": 2.8427e-4},
    "nftsmc": {"e_x": 1.2636e-5, "e_y": 8.1973e-6, "e_1": 2.3488e-5, "e_2": 3.1090e-5},
    "biftsmc": {"e_x": 1.3539e-8, "e_y": 1.1844e-8, "e_1": 3.8056e-8, "e_2": 3.9500e-8},
}
RMS_COLS = ("e_x", "e_y", "e_1", "e_2")


# ---- basic properties of a run --------------------------------------------------------------

def test_result_layout_and_initial_state(case1_scenarios, case1_results):
    """Arrays sampled every dt; the arm starts at rest on q_ref(0); x = fk(q); x_ref = circle."""
    for key, res in case1_results.items():
        sc = case1_scenarios[key]
        K = int(round(sc.sim.t_end / sc.sim.dt)) + 1
        np.testing.assert_allclose(res.t, np.arange(K) * sc.sim.dt, atol=1e-12)
        for name in ("q", "dq", "q_ref", "dq_ref", "ddq_ref", "tau", "qdd"):
            arr = getattr(res, name)
            assert arr.shape == (K, 2) and np.all(np.isfinite(arr)), name
        assert res.z.shape == (K, 3 * 2 if key == "biftsmc" else 0)
        np.testing.assert_array_equal(res.q[0], res.q_ref[0])
        np.testing.assert_array_equal(res.dq[0], [0.0, 0.0])
        np.testing.assert_allclose(res.x, sc.plant.model.fk(res.q, sc.plant.model.params),
                                   atol=1e-15)
        t = res.t
        np.testing.assert_allclose(
            res.x_ref, np.stack([0.3 + 0.05 * np.cos(t), 0.15 + 0.05 * np.sin(t)], -1),
            atol=1e-15)
        q_ref, dq_ref, ddq_ref = sc.reference.sample(t)
        np.testing.assert_array_equal(res.q_ref, q_ref)
        np.testing.assert_array_equal(res.ddq_ref, ddq_ref)


def test_recorded_qdd_and_tau_consistent_with_plant(case1_scenarios, case1_results):
    """result.qdd = Plant.acceleration(t, q, dq, tau) at recorded samples (every controller), and
    tau is the law's torque at the recorded state (CTC: Eq. (42) with the true M, h)."""
    for key, res in case1_results.items():
        sc = case1_scenarios[key]
        for k in range(0, len(res.t), 97):
            qdd = sc.plant.acceleration(res.t[k], res.q[k], res.dq[k], res.tau[k])
            np.testing.assert_allclose(res.qdd[k], qdd, rtol=1e-12, atol=1e-11)
    sc, res = case1_scenarios["ctc"], case1_results["ctc"]
    kp, kd = sc.gains
    m = sc.plant.model
    for k in range(0, len(res.t), 211):
        tau = (m.mass_matrix(res.q[k]) @ (res.ddq_ref[k] - kp * res.e[k] - kd * res.de[k])
               + m.bias(res.q[k], res.dq[k]))
        np.testing.assert_allclose(res.tau[k], tau, rtol=1e-12, atol=1e-11)


def test_deterministic_rerun(case1_scenarios, case1_results):
    """Same scenario, same arrays (no hidden state, exogenous cache included)."""
    again = smcarm.simulate(case1_scenarios["smc"])
    np.testing.assert_array_equal(again.q, case1_results["smc"].q)
    np.testing.assert_array_equal(again.tau, case1_results["smc"].tau)


def test_time_grid_requires_whole_steps():
    np.testing.assert_allclose(time_grid(0.5, 0.1), [0, 0.1, 0.2, 0.3, 0.4, 0.5], atol=1e-15)
    with pytest.raises(smcarm.ScenarioError, match="simulation.t_end"):
        time_grid(0.55, 0.1)
    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.0105)
    with pytest.raises(smcarm.ScenarioError, match="whole number of steps"):
        smcarm.simulate(sc)


def test_nominal_scale_changes_the_torque(case2_scenarios):
    """Case 2's controller uses 0.7 x M, h: at t = 0 CTC's torque is 0.7 x the exact-model one."""
    sc2 = case2_scenarios["ctc"].with_sim(t_end=0.01)
    sc1 = dataclasses.replace(sc2, nominal=sc2.plant.model, nominal_scale=1.0)
    tau2 = smcarm.simulate(sc2).tau[0]
    tau1 = smcarm.simulate(sc1).tau[0]
    np.testing.assert_allclose(tau2, 0.7 * tau1, rtol=1e-12)
    # a nominal that is not exactly plant.scaled(scale) is evaluated (not scaled) and agrees
    sc3 = dataclasses.replace(sc2, nominal_scale=0.5)
    np.testing.assert_allclose(smcarm.simulate(sc3).tau[0], tau2, rtol=1e-12)


# ---- paper reproduction ---------------------------------------------------------------------

@pytest.mark.parametrize("key", CONTROLLERS)
def test_case1_rms_within_factor_3_of_paper(case1_results, key):
    rms = case1_results[key].rms_errors()
    for col in RMS_COLS:
        ratio = rms[col] / PAPER_CASE1[key][col]
        assert 1 / 3 < ratio < 3, (key, col, rms[col], PAPER_CASE1[key][col])


@pytest.mark.parametrize("case", [1, 2])
def test_ordering_biftsmc_nftsmc_smc_ctc(case, case1_results, case2_results):
    """BIFTSMC < NFTSMC < SMC < CTC on every RMS column, in both cases."""
    res = case1_results if case == 1 else case2_results
    rms = {k: r.rms_errors() for k, r in res.items()}
    for col in RMS_COLS:
        vals = [rms[k][col] for k in ("biftsmc", "nftsmc", "smc", "ctc")]
        assert vals == sorted(vals) and len(set(vals)) == 4, (case, col, vals)


@pytest.mark.parametrize("case", [1, 2])
def test_biftsmc_torque_smooth(case, case1_results, case2_results):
    """Chattering: BIFTSMC's torque total variation is at least 20x below SMC's."""
    res = case1_results if case == 1 else case2_results
    tv = {k: r.metrics()["tv_tau"] for k, r in res.items()}
    assert 20 * tv["biftsmc"] < tv["smc"]


def test_case2_ctc_degrades(case1_results, case2_results):
    """The paper: with a 30 % model error CTC degrades badly; BIFTSMC keeps its accuracy."""
    e1 = case1_results["ctc"].rms_errors()
    e2 = case2_results["ctc"].rms_errors()
    assert max(e2["e_1"], e2["e_2"]) > 2 * max(e1["e_1"], e1["e_2"])
    b2 = case2_results["biftsmc"].rms_errors()
    assert max(b2[c] for c in RMS_COLS) < 1e-6


# ---- sampled-data mode ----------------------------------------------------------------------

@pytest.mark.parametrize("key", CONTROLLERS)
def test_sampled_mode_runs(case1_scenarios, case1_results, key):
    """control_period = 1 ms runs for every law and stays close to the continuous run."""
    res = smcarm.simulate(case1_scenarios[key].with_sim(control_period=1e-3))
    assert np.all(np.isfinite(res.q)) and np.all(np.isfinite(res.tau))
    cont = case1_results[key].rms_errors()
    samp = res.rms_errors()
    for col in RMS_COLS:
        assert samp[col] < 3 * cont[col] + 1e-9, (key, col)


def test_sampled_mode_converges_to_continuous():
    """CTC, dt = 1e-4: the zero-order-hold error is O(control_period): 1e-4 is ~10x closer to the
    continuous run than 1e-3, and small against the tracking error itself."""
    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=3.0, dt=1e-4)
    cont = smcarm.simulate(sc)
    diffs = [np.abs(smcarm.simulate(sc.with_sim(control_period=cp)).q - cont.q).max()
             for cp in (1e-3, 1e-4)]
    assert 7 < diffs[0] / diffs[1] < 13, diffs
    assert diffs[1] < 1e-2 * np.abs(cont.e).max()


def test_sampled_torque_is_piecewise_constant(case1_scenarios):
    """control_period = 5 dt: tau changes only at control instants (k % 5 == 0)."""
    for key in ("smc", "biftsmc"):
        res = smcarm.simulate(case1_scenarios[key].with_sim(t_end=2.0, dt=1e-3,
                                                             control_period=5e-3))
        k = np.arange(len(res.t))
        changed = np.any(res.tau[1:] != res.tau[:-1], axis=1)
        assert not changed[(k[1:] % 5) != 0].any()
        assert changed[(k[1:] % 5) == 0].mean() > 0.9
        sc = case1_scenarios[key]
        for j in range(0, len(res.t), 37):
            np.testing.assert_allclose(
                res.qdd[j], sc.plant.acceleration(res.t[j], res.q[j], res.dq[j], res.tau[j]),
                rtol=1e-12, atol=1e-11)


def test_sampled_biftsmc_states_are_euler_steps(case1_scenarios):
    """Sampled mode: at consecutive control instants z advances by one forward-Euler step of
    the control period, z⁺ = z + P·ż, ż from biftsmc.zdot at the instant with the recorded q̈."""
    sc = case1_scenarios["biftsmc"].with_sim(t_end=1.0, dt=1e-3, control_period=5e-3)
    res = smcarm.simulate(sc)
    P, w, out = 5e-3, np.empty(24), np.empty(6)
    for k in range(0, len(res.t) - 5, 5):
        biftsmc.zdot(res.t[k], res.e[k], res.de[k], res.ddq_ref[k], res.qdd[k], res.z[k],
                     sc.gains, w, out)
        np.testing.assert_allclose(res.z[k + 5], res.z[k] + P * out, rtol=1e-12, atol=1e-14)


def test_control_period_not_multiple_of_dt(case1_scenarios):
    sc = case1_scenarios["ctc"].with_sim(t_end=0.1, control_period=1.5e-3)
    with pytest.raises(smcarm.ScenarioError, match="simulation.control_period"):
        smcarm.simulate(sc)


# ---- divergence -----------------------------------------------------------------------------

def _unchecked_gains(sc, gains):
    """A copy of ``sc`` running ``gains`` that no scenario accepts (a Scenario refuses them):
    set on the copy behind the validation, as a corrupted array would reach the engine."""
    sc = dataclasses.replace(sc)
    object.__setattr__(sc, "gains", np.array(gains, float))
    return sc


def test_divergence_raises_with_last_good_state(case1_scenarios):
    """CTC with Kd = -200 (set behind the validation) is unstable."""
    sc = _unchecked_gains(case1_scenarios["ctc"], [[500.0, 500.0], [-200.0, -200.0]])
    with pytest.raises(smcarm.SimulationDiverged) as ei:
        smcarm.simulate(sc)
    err = ei.value
    assert "diverged at t =" in str(err)
    assert 0.0 < err.t < sc.sim.t_end
    assert np.all(np.isfinite(err.q)) and np.all(np.isfinite(err.dq))
    assert np.abs(err.q).max() <= DIVERGENCE_BOUND[0]
    assert np.abs(err.dq).max() <= DIVERGENCE_BOUND[1]
    assert f"{err.t:.4f}" in str(err)


def test_divergence_on_non_finite_torque(case1_scenarios):
    """A NaN gain makes the first step non-finite: diverged at t = 0 with the initial state."""
    sc = _unchecked_gains(case1_scenarios["ctc"], [[np.nan, 500.0], [50.0, 50.0]])
    with pytest.raises(smcarm.SimulationDiverged, match="diverged at t = 0.0000") as ei:
        smcarm.simulate(sc)
    np.testing.assert_array_equal(ei.value.q, sc.reference.sample([0.0])[0][0])


def _limited(sc, limit, saturate):
    import dataclasses

    model = dataclasses.replace(sc.plant.model, torque_limit=np.asarray(limit, float))
    plant = dataclasses.replace(sc.plant, model=model)
    nominal = dataclasses.replace(sc.nominal, torque_limit=model.torque_limit)
    return dataclasses.replace(sc, plant=plant, nominal=nominal).with_sim(saturate=saturate)


@pytest.mark.parametrize("key,period", [("smc", 0.0), ("biftsmc", 0.0), ("nftsmc", 2e-3)])
def test_saturate_clips_the_torque_in_both_loops(case1_scenarios, key, period):
    import dataclasses

    limit = [40.0, 8.0]
    base = case1_scenarios[key].with_sim(t_end=1.0, control_period=period)
    free = smcarm.simulate(_limited(base, limit, False))
    from smcarm.analysis.metrics import limit_ratios

    assert limit_ratios(free)["tau_peak_ratio"] > 1 and "torque" in free.status_detail
    sat = smcarm.simulate(_limited(base, limit, True))
    assert np.all(np.abs(sat.tau) <= np.asarray(limit))
    assert np.any(np.abs(sat.tau) == np.asarray(limit))  # the clip was active
    assert limit_ratios(sat)["tau_peak_ratio"] <= 1.0 and "torque" not in sat.status_detail
    assert not np.allclose(sat.q, free.q)
    # the Python-path loop clips the same way
    sc = _limited(base, limit, True)
    m = dataclasses.replace(sc.plant.model, compiled=False)
    py = dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, model=m),
                             nominal=dataclasses.replace(sc.nominal, compiled=False))
    np.testing.assert_allclose(smcarm.simulate(py).tau, sat.tau, rtol=0, atol=1e-12)


def test_saturate_off_leaves_the_run_bit_identical(case1_scenarios):
    base = case1_scenarios["smc"].with_sim(t_end=0.5)
    a = smcarm.simulate(base)
    b = smcarm.simulate(_limited(base, [1e-3, 1e-3], False))
    np.testing.assert_array_equal(a.tau, b.tau)


def test_saturate_without_limits_is_refused(case1_scenarios):
    with pytest.raises(smcarm.ScenarioError, match="simulation.saturate"):
        smcarm.simulate(case1_scenarios["ctc"].with_sim(t_end=0.1, saturate=True))

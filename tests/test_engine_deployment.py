"""Deployment conditions: sensors, actuators, acceleration estimators, anti-windup, loader."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

import smcarm
from smcarm.engine.deployment import Deployment, actuate, estimate_derivative, measure
from smcarm.studies.compare import realistic_scenario

SAMPLED = {"t_end": 2.0, "dt": 1e-3, "control_period": 1e-3}


# ---- estimators on known signals -------------------------------------------------------------

def _sin(P, t_end=10.0, noise=0.0, seed=1):
    t = np.arange(int(round(t_end / P)) + 1) * P
    f = np.sin(t) + noise * np.random.default_rng(seed).standard_normal(len(t))
    return t, f


@pytest.mark.parametrize("method,kw,tol", [("filtered_difference", {"cutoff_hz": 50.0}, 5e-3),
                                           ("levant", {"L": 2.0}, 1e-2)])
def test_estimator_tracks_derivative_of_sine(method, kw, tol):
    """Noise-free sin(t) at 1 kHz: after 1 s the estimate of d/dt sin = cos is within `tol`
    (filtered difference: lag T_f + P/2 ≈ 3.7 ms; Levant: O(L P))."""
    t, f = _sin(1e-3)
    err = np.abs(estimate_derivative(f, 1e-3, method, **kw) - np.cos(t))[t > 1.0]
    assert err.max() < tol, err.max()


def test_levant_is_exact_in_the_limit():
    """Levant's differentiator is exact up to its discretisation: error O(L P) shrinks ~10x
    from P = 1 ms to 0.1 ms (a linear filter's error would only follow its lag)."""
    errs = []
    for P in (1e-3, 1e-4):
        t, f = _sin(P, 6.0)
        errs.append(np.abs(estimate_derivative(f, P, "levant", L=2.0) - np.cos(t))[t > 2].max())
    assert errs[1] < errs[0] / 5, errs


def test_estimators_with_noise():
    """sin(t) + N(0, 1e-4²) at 1 kHz: both estimates stay bounded in error (RMS after 1 s),
    Levant's at the O(√(L ε)) level; the unfiltered difference would be ~0.14 RMS."""
    t, f = _sin(1e-3, noise=1e-4)
    raw = np.diff(f) / 1e-3 - np.cos(t[1:])
    rms = {}
    for method, kw in (("filtered_difference", {"cutoff_hz": 20.0}), ("levant", {"L": 2.0})):
        e = (estimate_derivative(f, 1e-3, method, **kw) - np.cos(t))[t > 1.0]
        rms[method] = float(np.sqrt(np.mean(e ** 2)))
    assert np.sqrt(np.mean(raw ** 2)) > 0.1
    assert rms["filtered_difference"] < 0.05, rms
    assert rms["levant"] < 0.05, rms


# ---- sensor and actuator kernels -------------------------------------------------------------

def test_measure_quantizes_and_adds_noise():
    dep = Deployment(counts_per_rev=1000)
    _, dep_f = dep.pack(2, 1e-3)
    noise = np.zeros((1, 2, 2))
    noise[0, 1] = [0.5, -0.5]
    qm, dqm = np.empty(2), np.empty(2)
    q = np.array([0.0031, -1.0])
    measure(q, np.array([1.0, 2.0]), noise, 0, dep_f, qm, dqm)
    d = 2 * math.pi / 1000
    np.testing.assert_allclose(qm, np.round(q / d) * d)
    np.testing.assert_allclose(dqm, [1.5, 1.5])


def test_noise_is_seeded():
    dep = Deployment(noise_q=1e-3, noise_dq=[1e-2, 2e-2], seed=5)
    a, b = dep.noise(2, 1000), dep.noise(2, 1000)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(a[:, 1].std(axis=0), [1e-2, 2e-2], rtol=0.1)
    assert not np.array_equal(a, Deployment(noise_q=1e-3, noise_dq=1e-2, seed=6).noise(2, 1000))


def test_drawn_noise_is_kept_once_and_handed_out_as_a_copy():
    """The memo of the drawn noise: each call equals a draw made here with NumPy, bit for bit,
    and belongs to its caller (writing into it changes no later call); another seed, length or
    level is drawn anew."""
    from smcarm.engine.deployment import _drawn_noise

    _drawn_noise.cache_clear()
    dep = Deployment(noise_q=[1e-3, 3e-3], noise_dq=2e-2, seed=11)
    want = np.random.default_rng(11).standard_normal((500, 2, 2))
    want[:, 0] *= [1e-3, 3e-3]
    want[:, 1] *= 2e-2
    a = dep.noise(2, 500)
    assert a.tobytes() == want.tobytes() and a.flags.writeable
    a[:] = np.nan  # the caller's own array
    b = dep.noise(2, 500)
    assert b.tobytes() == want.tobytes() and b is not a
    assert _drawn_noise.cache_info().hits == 1
    for other in (Deployment(noise_q=[1e-3, 3e-3], noise_dq=2e-2, seed=12).noise(2, 500),
                  Deployment(noise_q=[1e-3, 4e-3], noise_dq=2e-2, seed=11).noise(2, 500)):
        assert not np.array_equal(other, want)
    assert dep.noise(2, 400).tobytes() == np.random.default_rng(11).standard_normal(
        (400, 2, 2)).__imul__(np.array([[1e-3, 3e-3], [2e-2, 2e-2]])).tobytes()
    assert _drawn_noise.cache_info().hits == 1  # every other call drew


def test_actuate_saturation_rate_and_delay():
    dep = Deployment(delay_samples=1, torque_limit=[10.0, 1.0], torque_rate_limit=[1e3, 1e9])
    dep_i, dep_f = dep.pack(2, 1e-3)                      # rate 1 N m per sample on joint 1
    tau, pend, lim = np.zeros(2), np.zeros(2), np.zeros(2)
    applied = []
    for k, c in enumerate(([5.0, 5.0], [5.0, -5.0], [-50.0, 0.5], [0.0, 0.0])):
        actuate(np.array(c), pend, tau, lim, k == 0, dep_i, dep_f)
        applied.append(tau.copy())
    # k=0: no previous command, so u_0 itself (clipped), from the actuator at rest: joint 1 moves
    # 1 N m per sample towards 5 (then towards -10, the clipped -50); joint 2 is limited to 1 N m
    # in size only, and gets the previous sample's command from k=1 on
    np.testing.assert_allclose(applied, [[1, 1], [2, 1], [3, -1], [2, 0.5]])


def _steps_within_rate(tau, rate_per_sample):
    """Every change of the applied torque, the first one from the actuator at rest included."""
    steps = np.abs(np.diff(np.vstack([np.zeros(tau.shape[1]), tau]), axis=0))
    return bool(np.all(steps <= rate_per_sample * (1 + 1e-12)))


def test_rate_limit_holds_from_the_first_sample(case1_scenarios):
    """CTC on case 1 asks ~80 N m at t = 0; under a 1000 N m/s limit at 1 kHz the applied torque
    ramps from 0 (the actuator at rest) by at most 1 N m per sample, t = 0 included, in the
    simulator and in Controller.update alike (they share `actuate`)."""
    sc = case1_scenarios["ctc"].with_sim(t_end=0.3, dt=1e-3, control_period=1e-3)
    sc = sc.with_deployment(torque_rate_limit=1000.0)
    r = smcarm.simulate(sc)
    assert np.abs(r.tau[0]).max() <= 1.0 + 1e-12
    assert _steps_within_rate(r.tau, 1.0)
    assert np.abs(r.tau[100:, 0]).max() > 30.0          # it does get there
    ctrl = smcarm.Controller.from_scenario(sc)
    ctrl.reset(r.q[0])
    first = ctrl.update(0.0, r.q[0], r.dq[0], r.q_ref[0], r.dq_ref[0], r.ddq_ref[0])
    np.testing.assert_array_equal(first, r.tau[0])
    assert np.abs(first).max() <= 1.0 + 1e-12


# ---- velocity from the differenced position --------------------------------------------------

def _differenced(qm, P, cutoff_hz):
    """Independent reference: NumPy's difference through SciPy's first-order filter, 0 first."""
    from scipy.signal import lfilter

    raw = np.vstack([np.zeros(qm.shape[1]), np.diff(qm, axis=0) / P])
    if cutoff_hz == 0:
        return raw
    a = P / (P + 1.0 / (2 * np.pi * cutoff_hz))
    return lfilter([a], [1.0, -(1.0 - a)], raw, axis=0)


@pytest.mark.parametrize("cutoff", [0.0, 100.0])
def test_difference_velocity_on_a_known_signal(cutoff):
    """q(t) = sin 3t + 0.2 t through a 17-bit encoder with noise, sampled at 1 kHz: the kernel's
    velocity equals np.diff / P (filtered by scipy.signal.lfilter for a cut-off) to 1e-12, and
    the sensor mode leaves q̇ + noise untouched."""
    from smcarm.engine.deployment import difference_velocity

    P, N = 1e-3, 2001
    t = np.arange(N) * P
    q = np.stack([np.sin(3 * t) + 0.2 * t, -0.5 * np.sin(3 * t)], axis=1)
    dq = np.stack([3 * np.cos(3 * t) + 0.2, -1.5 * np.cos(3 * t)], axis=1)
    out = {}
    for mode in ("difference", "sensor"):
        dep = Deployment(counts_per_rev=2 ** 17, noise_q=1e-5, velocity=mode,
                         velocity_cutoff_hz=cutoff, noise_dq=0.0 if mode == "difference" else 1e-3,
                         seed=3)
        dep_i, dep_f = dep.pack(2, P)
        noise = dep.noise(2, N)
        qm, dqm = np.empty((N, 2)), np.empty((N, 2))
        vel = np.full((2, 2), np.nan)                     # the first sample must set it
        for k in range(N):
            measure(q[k], dq[k], noise, k, dep_f, qm[k], dqm[k])
            difference_velocity(qm[k], dqm[k], vel, k == 0, P, dep_i, dep_f)
        out[mode] = (qm, dqm, noise)
    qm, dqm, _ = out["difference"]
    d = 2 * np.pi / 2 ** 17
    assert np.all(np.abs(qm - q) < d / 2 + 6e-5)          # quantum plus noise
    ref = _differenced(qm, P, cutoff)
    assert np.abs(dqm - ref).max() <= 1e-12 * np.abs(ref).max()
    if cutoff == 0:                                        # 0.0479 rad/s per count at 1 kHz
        assert np.abs(dqm - dq)[1:].max() > 0.02
    qs, dqs, noise = out["sensor"]
    np.testing.assert_array_equal(dqs, dq + noise[:, 1])


@pytest.mark.parametrize("velocity", ["difference", "sensor"])
def test_closed_loop_uses_the_configured_velocity(case1_scenarios, velocity):
    """In the simulator's loop, CTC's recorded torque equals Eq. (42) evaluated in NumPy at the
    measured state rebuilt from the recorded q and q̇: the encoder and noise on q, and q̇ either
    the sensor's (q̇ + noise) or the difference of the measured position (filtered, 50 Hz)."""
    sc = case1_scenarios["ctc"].with_sim(t_end=0.3, dt=1e-3, control_period=1e-3)
    sc = sc.with_deployment(counts_per_rev=2 ** 17, noise_q=1e-5, velocity=velocity,
                            noise_dq=0.0 if velocity == "difference" else 1e-3,
                            velocity_cutoff_hz=50.0, seed=7)
    r = smcarm.simulate(sc)
    dep = sc.deployment
    noise = dep.noise(2, len(r.t))
    d = 2 * np.pi / dep.counts_per_rev
    qm = d * np.floor(r.q / d + 0.5) + noise[:, 0]
    dqm = _differenced(qm, 1e-3, 50.0) if velocity == "difference" else r.dq + noise[:, 1]
    kp = np.broadcast_to(np.asarray(sc.gains_input["kp"], float), (2,))
    kd = np.broadcast_to(np.asarray(sc.gains_input["kd"], float), (2,))
    model = sc.nominal
    tau = np.array([model.mass_matrix(qm[k]) @ (r.ddq_ref[k] - kp * (qm[k] - r.q_ref[k])
                                                 - kd * (dqm[k] - r.dq_ref[k]))
                    + model.bias(qm[k], dqm[k]) for k in range(len(r.t))])
    assert np.abs(r.tau - tau).max() <= 1e-9 * np.abs(tau).max()


# ---- the closed loop -------------------------------------------------------------------------

def test_default_deployment_changes_nothing(case1_scenarios):
    sc = case1_scenarios["biftsmc"].with_sim(**SAMPLED)
    a = smcarm.simulate(sc)
    b = smcarm.simulate(sc.with_deployment(anti_windup="none", seed=3))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau, b.tau)


def test_trivial_deployment_matches_ideal_sampled(case1_scenarios):
    """Active deployment path with nothing in it (a limit nobody reaches): the same loop."""
    sc = case1_scenarios["biftsmc"].with_sim(**SAMPLED)
    a = smcarm.simulate(sc)
    b = smcarm.simulate(sc.with_deployment(torque_limit=1e9))
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)


def test_limits_hold_in_closed_loop(case1_scenarios):
    sc = case1_scenarios["smc"].with_sim(**SAMPLED).with_deployment(
        torque_limit=[50.0, 5.0], torque_rate_limit=[2000.0, 500.0])
    r = smcarm.simulate(sc)
    assert np.all(np.abs(r.tau) <= [50.0, 5.0])
    assert np.all(np.abs(np.diff(r.tau[1:], axis=0)) <= np.array([2.0, 0.5]) + 1e-9)


def test_noise_run_is_deterministic(case2_scenarios):
    sc = case2_scenarios["biftsmc"].with_sim(**SAMPLED).with_deployment(
        noise_q=1e-5, noise_dq=1e-3, counts_per_rev=2 ** 17, acceleration="levant", seed=11)
    a, b = smcarm.simulate(sc), smcarm.simulate(sc)
    np.testing.assert_array_equal(a.q, b.q)
    c = smcarm.simulate(sc.with_deployment(seed=12))
    assert not np.array_equal(a.q, c.q)


def test_anti_windup_bounds_integral_states(case1_scenarios):
    """BIFTSMC under |τ1| ≤ 40 N m (gravity needs ~46 at times): unprotected, the integral states
    wind up to ~1e6 and tracking is lost; conditional integration keeps them bounded and the
    arm back on the path."""
    sc = case1_scenarios["biftsmc"].with_sim(t_end=4.0, dt=1e-3, control_period=1e-3)
    out = {}
    for aw in ("none", "conditional"):
        r = smcarm.simulate(sc.with_deployment(torque_limit=[40.0, 20.0], anti_windup=aw))
        out[aw] = (np.abs(r.z).max(), np.abs(r.e[-1]).max())
    assert out["none"][0] > 1e5 and out["none"][1] > 1.0, out
    assert out["conditional"][0] < 1e4 and out["conditional"][1] < 1e-6, out


@pytest.mark.parametrize("key", ["ctc", "smc", "nftsmc", "biftsmc"])
def test_realistic_setting_runs(case2_scenarios, key):
    sc = realistic_scenario(case2_scenarios[key]).with_sim(t_end=2.0)
    r = smcarm.simulate(sc)
    assert np.all(np.isfinite(r.q))
    assert np.all(np.abs(r.tau) <= [60.0, 20.0])


# ---- scenario files --------------------------------------------------------------------------

BASE = """
[reference]
center = [0.3, 0.15]
radius = 0.05
[simulation]
t_end = 1.0
control_period = {cp}
[metrics]
window = [0.5, 1.0]
[laws.biftsmc]
alpha1 = 10
alpha2 = 7
beta1 = 5
beta2 = 0.3
kappa = 0.8
Lambda = 7
nu = 0.1
xi1 = 40
xi2 = 40
xi3 = 40
[deployment]
"""


@pytest.mark.parametrize("body,field", [
    ('acceleration = "magic"', "deployment.acceleration"),
    ("delay_samples = 2", "deployment.delay_samples"),
    ("noise_q = -1.0", "deployment.noise_q"),
    ("torque_limit = [1.0, 2.0, 3.0]", "deployment.torque_limit"),
    ("torque_limit = 0", "deployment.torque_limit"),
    ("bogus = 1", "deployment.bogus"),
    ('anti_windup = "maybe"', "deployment.anti_windup"),
    ('velocity = "encoder"', "deployment.velocity"),
    ("velocity_cutoff_hz = -1", "deployment.velocity_cutoff_hz"),
    ('velocity = "difference"\nnoise_dq = 1e-3', "deployment.noise_dq"),
    ("seed = -2", "deployment.seed"),
])
def test_deployment_validation(tmp_path, body, field):
    p = tmp_path / "bad.toml"
    p.write_text(BASE.replace("{cp}", "0.001") + body + "\n")
    with pytest.raises(smcarm.ScenarioError) as ei:
        smcarm.load_scenarios(p)
    assert f"field '{field}'" in str(ei.value) and "bad.toml" in str(ei.value)


@pytest.mark.parametrize("options,field", [
    ({"delay_samples": 2}, "deployment.delay_samples"),
    ({"delay_samples": True}, "deployment.delay_samples"),
    ({"acceleration": "foo"}, "deployment.acceleration"),
    ({"velocity": "foo"}, "deployment.velocity"),
    ({"noise_q": float("nan")}, "deployment.noise_q"),
    ({"torque_rate_limit": [1.0, 2.0, 3.0]}, "deployment.torque_rate_limit"),
    ({"cutoff_hz": 0.0}, "deployment.cutoff_hz"),
    ({"levant_L": [1.0, -1.0]}, "deployment.levant_L"),
    ({"velocity": "difference", "noise_dq": 1e-3}, "deployment.noise_dq"),
    ({"bogus": 1}, "deployment.bogus"),
])
def test_every_entry_meets_the_same_checks(case1_scenarios, options, field):
    """Scenario.with_deployment and Deployment itself (what Controller takes) refuse a bad value
    with one line naming the field: delay 2 no longer runs as delay 1, an unknown mode is no
    bare KeyError."""
    sc = case1_scenarios["biftsmc"].with_sim(**SAMPLED)
    with pytest.raises(smcarm.ScenarioError) as ei:
        sc.with_deployment(**options)
    assert f"field '{field}'" in str(ei.value) and "\n" not in str(ei.value)
    if "bogus" not in options and "torque_rate_limit" not in options:
        with pytest.raises(smcarm.ScenarioError, match=field):
            Deployment(**options)


def test_deployment_needs_sampled_control(tmp_path):
    p = tmp_path / "cont.toml"
    p.write_text(BASE.replace("{cp}", "0.0") + "noise_q = 1e-5\n")
    with pytest.raises(smcarm.ScenarioError, match="control_period"):
        smcarm.load_scenarios(p)


def test_deployment_file_loads_and_cli_rejects_bad(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(BASE.replace("{cp}", "0.001") + 'acceleration = "levant"\nlevant_L = 30\n'
                    "torque_limit = [60, 20]\nseed = 4\n")
    (sc,) = smcarm.load_scenarios(good)
    assert sc.deployment.acceleration == "levant" and sc.deployment.seed == 4
    np.testing.assert_array_equal(sc.deployment.torque_limit, [60, 20])
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace("{cp}", "0.001") + "counts_per_rev = -4\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "run", str(bad), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, env=env)
    assert p.returncode == 2
    assert "deployment.counts_per_rev" in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_realistic_report(tmp_path, case2_scenarios):
    """The ideal-vs-realistic report has one row per controller with realistic / ideal ratios."""
    from smcarm.outputs.report import write_realistic_report
    from smcarm.studies.compare import REALISTIC_DEPLOYMENT, REALISTIC_SIM, compare

    scs = [case2_scenarios[k].with_sim(t_end=2.0) for k in ("ctc", "biftsmc")]
    scs = [s.__class__(**{**s.__dict__, "window": (0.5, 2.0)}) for s in scs]
    comps = {"ideal": {}, "realistic": {}}
    for c in (1, 2):
        comps["ideal"][c] = compare(scs)
        comps["realistic"][c] = compare([realistic_scenario(s) for s in scs])
    write_realistic_report(tmp_path / "report.md", comps, {}, REALISTIC_SIM, REALISTIC_DEPLOYMENT)
    text = (tmp_path / "report.md").read_text()
    assert "levant" in text and "| BIFTSMC |" in text and "tv_tau realistic" in text
    ideal = comps["ideal"][2].table()["BIFTSMC"]["e_1"]
    real = comps["realistic"][2].table()["BIFTSMC"]["e_1"]
    assert f"{real / ideal:.3g}" in text


def test_cli_reproduce_realistic(tmp_path):
    """`smcarm reproduce --realistic` writes both cases' tables (realistic and ideal), the 16
    figures and the comparison report."""
    out = tmp_path / "real"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "reproduce", "--realistic", "--out",
                        str(out), "--quiet"], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    for f in ("table3.csv", "table5.csv", "table3_ideal.csv", "table5_ideal.csv", "report.md",
              "fig10_case1_torque.png", "fig18_case2_torque.png"):
        assert (out / f).is_file(), f
    assert len(list(out.glob("fig*.png"))) == 16
    text = (out / "report.md").read_text()
    assert text.count("| BIFTSMC |") == 4 and "ordering" in text
    import csv

    real = {r["law"]: r for r in csv.DictReader(open(out / "table5.csv"))}
    ideal = {r["law"]: r for r in csv.DictReader(open(out / "table5_ideal.csv"))}
    assert float(real["biftsmc"]["e_1"]) > float(ideal["biftsmc"]["e_1"])
    assert float(real["biftsmc"]["tau_max"]) <= 60.0 + 1e-9

"""Adaptive-gain SMC (controllers/asmc.py): kernels against the written-out law, the closed-loop
identity of its surface, the adaptation's monotonicity and bounds, and case 2 at model scale 0.62
where the fixed-gain SMC loses tracking."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import smcarm
from smcarm.laws import asmc
from smcarm.scenario import shipped_path
from smcarm.studies.compare import realistic_scenario

N = 2
#: Xi0 = 18 (the paper's Ξ), γ = 100, σ = 0.1, Ξ_max = 90, as in paper-case2-adaptive.toml.
GAINS = {"c": 5.0, "Xi0": 18.0, "gamma": 100.0, "sigma": 0.1, "Xi_max": 90.0, "nu": 0.1}


def as_asmc(sc, **gains):
    """``sc`` (any law) run by ASMC with ``GAINS`` updated by ``gains``."""
    g = {**GAINS, **gains}
    return sc.with_law(asmc.LAW, **g)


def at_scale(sc, s):
    """``sc`` with the controller's model ``s`` × the true one (case 2: 0.7)."""
    return dataclasses.replace(sc, nominal=sc.plant.model.scaled(s), nominal_scale=s)


def _nominal(rng):
    A = rng.normal(size=(N, N))
    return A @ A.T + N * np.eye(N), rng.normal(size=N) * 5.0


def test_torque_formula_with_applied_gain_clipped(rng):
    """τ = M̂ (q̈_ref − c ė − (min(Ξ0 + z, Ξ_max) + ν) sgn(ė + c e)) + ĥ, per-joint gains."""
    g = asmc.LAW.pack({**GAINS, "c": [5.0, 3.0], "Xi0": [18.0, 2.0], "Xi_max": [30.0, 25.0]}, N)
    for _ in range(20):
        Mh, hh = _nominal(rng)
        e, de, ddr = rng.normal(size=(3, N))
        z = rng.uniform(0.0, 40.0, N)  # some above Ξ_max − Ξ0
        out = np.empty(N)
        asmc.torque(0.0, e, de, ddr, z, Mh, hh, g, np.full(N, np.nan), out)
        c = np.array([5.0, 3.0])
        xi = np.minimum(np.array([18.0, 2.0]) + z, [30.0, 25.0])
        expect = Mh @ (ddr - c * de - (xi + 0.1) * np.sign(de + c * e)) + hh
        np.testing.assert_allclose(out, expect, rtol=1e-13, atol=1e-12)


def test_zdot_formula_and_projection(rng):
    """Ξ̂̇ = γ|s| − σ(Ξ̂ − Ξ0), set to 0 when Ξ̂ ≥ Ξ_max and the rate is positive; a negative
    (leaking) rate above the bound is kept."""
    g = asmc.LAW.pack({**GAINS, "sigma": 2.0}, N)
    out = np.empty(N)
    for _ in range(20):
        e, de = rng.normal(size=(2, N))
        z = rng.uniform(0.0, 60.0, N)
        asmc.zdot(0.0, e, de, np.zeros(N), np.zeros(N), z, g, np.empty(N), out)
        rate = 100.0 * np.abs(de + 5.0 * e) - 2.0 * z
        np.testing.assert_allclose(out, rate, rtol=1e-14, atol=1e-12)  # below the bound
    e, de = np.array([0.1, 0.0]), np.array([0.0, 0.0])
    for z, expect in (([72.0, 80.0], [50.0 - 144.0, -160.0]),  # at / above Ξ_max = 90
                      ([71.99, 0.0], [50.0 - 143.98, 0.0])):
        asmc.zdot(0.0, e, de, np.zeros(N), np.zeros(N), np.array(z), g, np.empty(N), out)
        np.testing.assert_allclose(out, expect, rtol=1e-14)
    z = np.array([72.0, 72.0])  # positive rate at the bound: projected to 0
    asmc.zdot(0.0, np.array([1.0, -1.0]), de, np.zeros(N), np.zeros(N), z, g, np.empty(N), out)
    np.testing.assert_array_equal(out, [0.0, 0.0])


@pytest.fixture(scope="module")
def capped_run(case1_scenarios):
    """Case 1 (exact model) with a fast adaptation and Ξ_max = 25 reached mid-run (σ = 0)."""
    sc = as_asmc(case1_scenarios["smc"], gamma=1000.0, sigma=0.0, Xi_max=25.0)
    return sc, smcarm.simulate(sc)


def test_surface_identity_with_plant_acceleration(capped_run):
    """ṡ = −(Ξ̄ + ν) sgn(s) + D at every sample, with ṡ = q̈ − q̈_ref + c ė from the plant's q̈,
    D = q̈ − M̂⁻¹(τ − ĥ) computed independently from the plant, and Ξ̄ = min(Ξ0 + z, Ξ_max); the
    run reaches the bound, so the clipping is exercised."""
    sc, res = capped_run
    K = len(res.t)
    lhs = np.empty((K, N))
    rhs = np.empty((K, N))
    for k in range(K):
        qdd = sc.plant.acceleration(res.t[k], res.q[k], res.dq[k], res.tau[k])
        Mh = sc.nominal.mass_matrix(res.q[k])
        hh = sc.nominal.bias(res.q[k], res.dq[k])
        D = qdd - np.linalg.solve(Mh, res.tau[k] - hh)
        e, de = res.e[k], res.de[k]
        s = de + 5.0 * e
        lhs[k] = qdd - res.ddq_ref[k] + 5.0 * de
        rhs[k] = -(np.minimum(18.0 + res.z[k], 25.0) + 0.1) * np.sign(s) + D
    assert res.z.max() > 7.0  # above Ξ_max − Ξ0: the clip is active
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-11 * np.abs(rhs).max())


def test_state_overshoots_the_bound_by_at_most_one_step(capped_run):
    """The projected state passes Ξ_max by at most one step's growth h·γ·max|s|; measured
    1.4e-3 above Ξ_max − Ξ0 = 7."""
    sc, res = capped_run
    s = res.de + 5.0 * res.e
    assert 7.0 < res.z.max() <= 7.0 + sc.sim.dt * 1000.0 * np.abs(s).max()
    assert res.z.max() < 7.01


@pytest.mark.parametrize("key", ["smc", "biftsmc"])
def test_adaptive_gain_non_decreasing_without_leakage(case2_scenarios, key):
    """σ = 0: every rate γ|s| is ≥ 0, and RK4's weights are positive, so the gain never
    decreases from one step to the next (DP5 has a negative weight, −2187/6784, and can dip by
    round-off-size amounts where s crosses zero inside a step: measured −2e-4 on case 2)."""
    sc = as_asmc(case2_scenarios[key], sigma=0.0).with_sim(method="rk4")
    res = smcarm.simulate(sc)
    assert np.diff(res.z, axis=0).min() >= 0.0
    assert res.z[-1].min() > 1.0  # it did adapt (measured 8.1 and 9.1)


def test_leakage_bounds_the_gain_under_noise(case2_scenarios):
    """Under the realistic deployment (noise keeps s off zero), without leakage the gain keeps
    growing (measured +11.4 in 15 s); σ = 1 holds it below +2 (measured 1.5)."""
    sc = case2_scenarios["smc"]
    grow = smcarm.simulate(realistic_scenario(as_asmc(sc, sigma=0.0))).z
    leak = smcarm.simulate(realistic_scenario(as_asmc(sc, sigma=1.0))).z
    assert grow[-1].min() > 8.0
    assert leak.max() < 2.0
    assert leak.min() >= 0.0  # leakage towards Ξ0 never takes the gain below Ξ0


def test_keeps_tracking_where_fixed_smc_loses_it(case2_scenarios):
    """Case 2 with the controller's model at 0.62 × the true one: the fixed Ξ = 18 no longer
    bounds D and SMC loses joint 1 (measured e_1 = 0.366 rad); ASMC with the gains of
    paper-case2-adaptive keeps it (1.8e-3 rad), and so does ASMC started from Ξ0 = 0 (4.9e-3)."""
    fixed = smcarm.simulate(at_scale(case2_scenarios["smc"], 0.62)).metrics()
    adaptive = smcarm.simulate(at_scale(as_asmc(case2_scenarios["smc"]), 0.62)).metrics()
    from_zero = smcarm.simulate(at_scale(as_asmc(case2_scenarios["smc"], Xi0=0.0),
                                         0.62)).metrics()
    assert fixed["e_1"] > 0.2
    assert adaptive["e_1"] < 4e-3 and adaptive["e_2"] < 2e-3
    assert from_zero["e_1"] < 1e-2


def test_shipped_scenario_has_the_tested_gains():
    (sc,) = [s for s in smcarm.load_scenarios(shipped_path("paper-case2-adaptive"))
             if s.law.key == "asmc"]
    np.testing.assert_array_equal(sc.gains, asmc.LAW.pack(GAINS, N))

"""Adaptive BIFTSMC (controllers/abiftsmc.py): it is BIFTSMC with Λ̂ for Λ (kernels, a whole run
with the adaptation pinned), BIFTSMC's ϑ3 identities with Λ̂, and the adaptation's monotonicity and
bounds."""

from __future__ import annotations

import numpy as np
import pytest

import smcarm
from smcarm.laws import abiftsmc, biftsmc
from smcarm.scenario import shipped_path
from smcarm.studies.compare import realistic_scenario

N = 2
#: The adaptation of paper-case2-adaptive.toml; the BIFTSMC gains are the scenario's.
ADAPT = {"gamma": 10.0, "sigma": 0.1, "Lambda_max": 90.0}


def as_abif(sc, **gains):
    """``sc`` (a BIFTSMC scenario) run by ABIFTSMC with its gains plus ``ADAPT`` and ``gains``."""
    g = {**sc.gains_input, **ADAPT, **gains}
    law = abiftsmc.LAW
    return sc.with_law(law, **g)


def test_gain_rows_hold_biftsmc_gains_in_its_layout(case2_scenarios):
    """g[BIF:] of ABIFTSMC is exactly BIFTSMC's packed array (derived rows included)."""
    sc = case2_scenarios["biftsmc"]
    g = as_abif(sc).gains
    np.testing.assert_array_equal(g[abiftsmc.BIF:], sc.gains)
    np.testing.assert_array_equal(g[abiftsmc.LAMBDA_MAX], [90.0, 90.0])
    assert abiftsmc.LAW.rows[abiftsmc.BIF:] == biftsmc.LAW.rows


def _z4(rng):
    z = rng.normal(size=4 * N) * 0.1
    z[3 * N:] = rng.uniform(0.0, 100.0, N)  # Λ̂ − Λ0, some above Λ_max − Λ0 = 72
    return z


def test_torque_is_biftsmc_torque(rng, case2_scenarios):
    sc = case2_scenarios["biftsmc"]
    ga, gb = as_abif(sc).gains, sc.gains
    for _ in range(20):
        e, de, ddr = rng.normal(size=(3, N)) * 0.05
        z = _z4(rng)
        Mh, hh = sc.nominal.mass_matrix(e), sc.nominal.bias(e, de)
        ta, tb = np.empty(N), np.empty(N)
        abiftsmc.torque(0.0, e, de, ddr, z, Mh, hh, ga, np.full(5 * N, np.nan), ta)
        biftsmc.torque(0.0, e, de, ddr, z[:3 * N], Mh, hh, gb, np.full(5 * N, np.nan), tb)
        np.testing.assert_array_equal(ta, tb)


def test_zdot_is_biftsmc_with_adapted_lambda(rng, case2_scenarios):
    """Blocks 1-3 = BIFTSMC's zdot with Λ = min(Λ0 + z4, Λ_max); block 4 = γ|ϑ3| − σ z4,
    projected to 0 at the bound when positive."""
    sc = case2_scenarios["biftsmc"]
    ga = as_abif(sc, sigma=0.5).gains
    for _ in range(30):
        e, de, ddr, qdd = rng.normal(size=(4, N)) * 0.05
        z = _z4(rng)
        out = np.empty(4 * N)
        abiftsmc.zdot(0.0, e, de, ddr, qdd, z, ga, np.full(5 * N, np.nan), out)
        lam = np.minimum(18.0 + z[3 * N:], 90.0)
        gb = sc.with_gains(Lambda=list(lam)).gains
        ref = np.empty(3 * N)
        biftsmc.zdot(0.0, e, de, ddr, qdd, z[:3 * N], gb, np.full(5 * N, np.nan), ref)
        np.testing.assert_allclose(out[:3 * N], ref, rtol=1e-14, atol=1e-14)
        th3 = np.array([biftsmc.thetas(e[i], de[i], ddr[i], qdd[i], z[i], gb, i)[2]
                        for i in range(N)])
        rate = 10.0 * np.abs(th3) - 0.5 * z[3 * N:]
        rate[(18.0 + z[3 * N:] >= 90.0) & (rate > 0)] = 0.0
        np.testing.assert_allclose(out[3 * N:], rate, rtol=1e-13, atol=1e-13)


def test_memo_in_work_buffer_changes_nothing(rng, case2_scenarios):
    """zdot after torque (memo hit) equals zdot on a fresh buffer, and a stale memo is not used."""
    sc = as_abif(case2_scenarios["biftsmc"])
    for _ in range(10):
        e, de, ddr, qdd = rng.normal(size=(4, N)) * 0.1
        z = _z4(rng)
        Mh, hh = sc.nominal.mass_matrix(e), sc.nominal.bias(e, de)
        w = np.full(5 * N, np.nan)
        hit, miss = np.empty(4 * N), np.empty(4 * N)
        abiftsmc.torque(0.0, e, de, ddr, z, Mh, hh, sc.gains, w, np.empty(N))
        abiftsmc.zdot(0.0, e, de, ddr, qdd, z, sc.gains, w, hit)
        abiftsmc.zdot(0.0, e, de, ddr, qdd, z, sc.gains, np.full(5 * N, np.nan), miss)
        np.testing.assert_array_equal(hit, miss)
        abiftsmc.zdot(0.0, e + 1e-3, de, ddr, qdd, z, sc.gains, w, hit)
        abiftsmc.zdot(0.0, e + 1e-3, de, ddr, qdd, z, sc.gains, np.full(5 * N, np.nan), miss)
        np.testing.assert_array_equal(hit, miss)


def test_pinned_adaptation_is_biftsmc(case2_scenarios, case2_results):
    """Λ_max = Λ0 and σ = 0: the gain cannot move, and the whole run equals BIFTSMC's."""
    sc = as_abif(case2_scenarios["biftsmc"], Lambda_max=18.0, sigma=0.0)
    res, ref = smcarm.simulate(sc), case2_results["biftsmc"]
    np.testing.assert_array_equal(res.z[:, 3 * N:], 0.0)
    for name in ("q", "dq", "tau"):
        np.testing.assert_array_equal(getattr(res, name), getattr(ref, name), err_msg=name)
    np.testing.assert_array_equal(res.z[:, :3 * N], ref.z)


@pytest.fixture(scope="module")
def run1(case1_scenarios):
    """Case 1 (2 s) with σ = 0 (non-decreasing Λ̂) and the plant's signals per sample."""
    sc = as_abif(case1_scenarios["biftsmc"], sigma=0.0).with_sim(t_end=2.0)
    res = smcarm.simulate(sc)
    K = len(res.t)
    D, th3 = np.empty((K, N)), np.empty((K, N))
    for k in range(K):
        qdd = sc.plant.acceleration(res.t[k], res.q[k], res.dq[k], res.tau[k])
        Mh = sc.nominal.mass_matrix(res.q[k])
        D[k] = qdd - np.linalg.solve(Mh, res.tau[k] - sc.nominal.bias(res.q[k], res.dq[k]))
        for i in range(N):
            th3[k, i] = biftsmc.thetas(res.e[k, i], res.de[k, i], res.ddq_ref[k, i], qdd[i],
                                       res.z[k, i], sc.gains[abiftsmc.BIF:], i)[2]
    return sc, res, D, th3


def test_theta3_equals_lumped_disturbance_minus_integrals(run1):
    """BIFTSMC's identity (a), unchanged by the adaptation: ϑ3 = D − ∫(ξ3ϑ3+ϑ2) − u_sw."""
    _, res, D, th3 = run1
    I, usw = res.z[:, N:2 * N], res.z[:, 2 * N:3 * N]
    scale = max(np.abs(D).max(), np.abs(I).max(), np.abs(usw).max())
    np.testing.assert_allclose(th3, D - I - usw, rtol=0, atol=1e-12 * scale)


def test_switching_integral_uses_the_adapted_gain(run1):
    """On the start-up, where ϑ3 keeps its sign (checked), u_sw grows at (Λ̂ + ν) sgn ϑ3 with
    Λ̂ non-decreasing: Δu_sw equals the trapezoid of (Λ0 + z4 + ν) sgn ϑ3 within its bound
    (h/2)·TV, and differs from the fixed-Λ0 growth by more than that bound (Λ̂ moved)."""
    sc, res, _, th3 = run1
    h = sc.sim.dt
    ka, kb = 1, int(round(0.012 / h))
    sg = np.sign(th3[ka:kb + 1])
    assert np.all(sg == sg[0])
    lam0, nu = sc.gains[abiftsmc.LAMBDA], sc.gains[abiftsmc.NU]  # case 1: Λ0 = 7
    f = (lam0 + res.z[ka:kb + 1, 3 * N:] + nu) * sg[0]
    trap = (0.5 * (f[1:] + f[:-1]) * h).sum(0)
    bound = (0.5 * h * np.abs(np.diff(f, axis=0))).sum(0)
    du = res.z[kb, 2 * N:3 * N] - res.z[ka, 2 * N:3 * N]
    assert np.all(np.abs(du - trap) <= bound + 1e-12), (du, trap, bound)
    fixed = (lam0 + nu) * sg[0] * (kb - ka) * h
    assert np.all(np.abs(du - fixed) > 3 * bound)


def test_adaptive_gain_non_decreasing_without_leakage(case2_scenarios):
    """σ = 0 with RK4 (positive weights, every rate γ|ϑ3| ≥ 0): Λ̂ never decreases."""
    sc = as_abif(case2_scenarios["biftsmc"], sigma=0.0).with_sim(method="rk4")
    z4 = smcarm.simulate(sc).z[:, 3 * N:]
    assert np.diff(z4, axis=0).min() >= 0.0
    assert z4[-1].min() > 1.0  # measured 4.3 and 2.1


def test_bound_and_leakage_under_noise(case2_scenarios):
    """Realistic deployment (noisy estimated q̈ keeps ϑ3 off zero), γ = 10: without leakage Λ̂
    climbs (measured +69 and +59 in 15 s, towards Λ_max − Λ0 = 72); with Λ_max = 30 it stops
    there (overshoot below one step); σ = 1 holds it below +10 (measured 9.28, at t = 0.2 s,
    while the torque ramps up under the rate limit from rest), below +7 after the first second
    (measured 5.5) and it decays back towards zero (measured 2.0 and 2.2 at 15 s)."""
    sc = case2_scenarios["biftsmc"]
    grow = smcarm.simulate(realistic_scenario(as_abif(sc, sigma=0.0))).z[:, 3 * N:]
    capped = smcarm.simulate(realistic_scenario(as_abif(sc, sigma=0.0, Lambda_max=30.0)))
    leak = smcarm.simulate(realistic_scenario(as_abif(sc, sigma=1.0))).z[:, 3 * N:]
    assert grow[-1].min() > 40.0
    zc = capped.z[:, 3 * N:]
    assert 11.9 < zc.max() < 12.5 and np.all(zc[-1] > 11.9)
    leak_t = smcarm.simulate(realistic_scenario(as_abif(sc, sigma=1.0))).t
    assert leak.max() < 10.0 and leak.min() >= 0.0
    assert leak[leak_t > 1.0].max() < 7.0 and leak[-1].max() < 3.0


def test_shipped_scenario_has_the_tested_gains(case2_scenarios):
    (sc,) = [s for s in smcarm.load_scenarios(shipped_path("paper-case2-adaptive"))
             if s.law.key == "abiftsmc"]
    np.testing.assert_array_equal(sc.gains, as_abif(case2_scenarios["biftsmc"]).gains)

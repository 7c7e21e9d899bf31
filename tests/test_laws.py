"""Control-law kernels (controllers/*.py) against independent NumPy implementations of the
paper's equations, plus BIFTSMC's closed-loop identities along a simulated run."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import expit

import smcarm
from smcarm.errors import ScenarioError
from smcarm.laws import REGISTRY, biftsmc, ctc, get_law, nftsmc, smc

N = 2


@pytest.fixture(scope="module")
def bif_gains():
    """BIFTSMC gains of Table 2 as packed by the law (12 rows incl. derived φ)."""
    return smcarm.paper_scenario(1, "biftsmc").gains


def _nominal(rng):
    """Random symmetric positive definite M̂ and random ĥ."""
    A = rng.normal(size=(N, N))
    return A @ A.T + N * np.eye(N), rng.normal(size=N) * 5.0


def _call_torque(law, e, de, qdd_ref, z, Mh, hh, g, t=0.3):
    out = np.empty(N)
    law.torque(t, np.asarray(e, float), np.asarray(de, float), np.asarray(qdd_ref, float),
               np.asarray(z, float), Mh, hh, g, np.empty(8 * N + 8), out)
    return out


# ---- registry and packing -------------------------------------------------------------------

def test_registry_order_and_lookup():
    assert list(REGISTRY)[:9] == ["ctc", "smc", "nftsmc", "biftsmc", "asmc", "abiftsmc", "pid",
                                 "stsmc", "pdg"]
    assert get_law("BIFTSMC") is biftsmc.LAW
    with pytest.raises(ScenarioError, match="unknown controller"):
        get_law("pd")


def test_pack_scalar_list_and_defaults():
    g = nftsmc.LAW.pack({"a1": 10, "a2": [1.5, 2.0], "b1": 1.7, "b2": 5 / 3, "Xi": 7, "nu": 0.1},
                        N)
    np.testing.assert_array_equal(g[0], [10, 10])
    np.testing.assert_array_equal(g[1], [1.5, 2.0])
    np.testing.assert_array_equal(g[6], [0.0, 0.0])  # de_floor default
    with pytest.raises(ScenarioError, match="missing required gain"):
        ctc.LAW.pack({"kp": 1.0}, N)


# ---- CTC and SMC ----------------------------------------------------------------------------

def test_ctc_torque_formula(rng):
    """τ = M̂ (q̈_ref − Kp e − Kd ė) + ĥ, Eq. (42), with per-joint gains."""
    g = ctc.LAW.pack({"kp": [500.0, 300.0], "kd": [50.0, 20.0]}, N)
    for _ in range(20):
        Mh, hh = _nominal(rng)
        e, de, ddr = rng.normal(size=(3, N))
        expect = Mh @ (ddr - g[0] * e - g[1] * de) + hh
        np.testing.assert_allclose(_call_torque(ctc.LAW, e, de, ddr, [], Mh, hh, g), expect,
                                   rtol=1e-13, atol=1e-12)


def test_smc_torque_formula(rng):
    """τ = M̂ (q̈_ref − c ė − (Ξ+ν) sgn(ė + c e)) + ĥ, Eq. (43)."""
    g = smc.LAW.pack({"c": [5.0, 3.0], "Xi": 7.0, "nu": 0.1}, N)
    for _ in range(20):
        Mh, hh = _nominal(rng)
        e, de, ddr = rng.normal(size=(3, N))
        s = de + g[0] * e
        expect = Mh @ (ddr - g[0] * de - (g[1] + g[2]) * np.sign(s)) + hh
        np.testing.assert_allclose(_call_torque(smc.LAW, e, de, ddr, [], Mh, hh, g), expect,
                                   rtol=1e-13, atol=1e-12)
    # on the surface (s = 0) the switching term vanishes: sgn(0) = 0
    Mh, hh = _nominal(rng)
    e = np.array([0.5, -0.25])
    de = -g[0] * e
    np.testing.assert_allclose(_call_torque(smc.LAW, e, de, np.zeros(N), [], Mh, hh, g),
                               Mh @ (-g[0] * de) + hh, rtol=1e-13)


# ---- NFTSMC ---------------------------------------------------------------------------------

A1, A2, B1, B2 = 10.0, 1.5, 1.7, 5.0 / 3.0


def literal_phi_inv_gamma(e, de, floor=0.0):
    """Γ/φ of Eqs. (48)-(49) by literal division (|ė| floored at ``floor``)."""
    gamma = de + A1 * B1 * abs(e) ** (B1 - 1.0) * de
    phi = A2 * B2 * max(abs(de), floor) ** (B2 - 1.0)
    return gamma / phi


def test_phi_inv_gamma_equals_literal_away_from_zero(rng):
    for e, de in rng.normal(size=(50, 2)):
        np.testing.assert_allclose(nftsmc.phi_inv_gamma(e, de, A1, A2, B1, B2, 0.0),
                                   literal_phi_inv_gamma(e, de), rtol=1e-12)


def test_phi_inv_gamma_finite_and_continuous_at_zero():
    """0 at ė = 0, and → 0 like |ė|^(2−b2) as ė → 0 (both signs)."""
    for e in (0.0, 0.01, -0.3):
        assert nftsmc.phi_inv_gamma(e, 0.0, A1, A2, B1, B2, 0.0) == 0.0
        k = 1.0 + A1 * B1 * abs(e) ** (B1 - 1.0)
        for de in (1e-3, -1e-6, 1e-9, -1e-12):
            v = nftsmc.phi_inv_gamma(e, de, A1, A2, B1, B2, 0.0)
            np.testing.assert_allclose(v, literal_phi_inv_gamma(e, de), rtol=1e-12)
            np.testing.assert_allclose(abs(v), k * abs(de) ** (2 - B2) / (A2 * B2), rtol=1e-12)
            assert np.sign(v) == np.sign(de)
        assert abs(nftsmc.phi_inv_gamma(e, 1e-12, A1, A2, B1, B2, 0.0)) < 1e-3


def test_phi_inv_gamma_with_floor_is_floored_literal_division(rng):
    floor = 1e-3
    for e, de in [(0.1, 0.0), (0.1, 1e-5), (-0.2, -5e-4), (0.05, 0.5), (-1.0, -2.0)]:
        np.testing.assert_allclose(nftsmc.phi_inv_gamma(e, de, A1, A2, B1, B2, floor),
                                   literal_phi_inv_gamma(e, de, floor), rtol=1e-12, atol=0)


def test_nftsmc_torque_formula(rng):
    """τ = M̂ (q̈_ref − φ⁻¹Γ − (Ξ+ν) sgn(s)) + ĥ with s = e + a1 e^[b1] + a2 ė^[b2] (44)-(49);
    finite at ė = 0."""
    g = nftsmc.LAW.pack({"a1": A1, "a2": A2, "b1": B1, "b2": B2, "Xi": 7.0, "nu": 0.1}, N)
    sp = lambda x, b: np.abs(x) ** b * np.sign(x)  # noqa: E731
    for trial in range(20):
        Mh, hh = _nominal(rng)
        e, de, ddr = rng.normal(size=(3, N)) * 0.1
        if trial % 2:
            de[trial % N] = 0.0
        s = e + A1 * sp(e, B1) + A2 * sp(de, B2)
        pig = np.array([literal_phi_inv_gamma(a, b) if b != 0 else 0.0
                        for a, b in zip(e, de, strict=True)])
        expect = Mh @ (ddr - pig - 7.1 * np.sign(s)) + hh
        tau = _call_torque(nftsmc.LAW, e, de, ddr, [], Mh, hh, g)
        assert np.all(np.isfinite(tau))
        np.testing.assert_allclose(tau, expect, rtol=1e-12, atol=1e-12)


# ---- BIFTSMC: Eqs. (17), (19) ---------------------------------------------------------------

def _unpack(g, i=0):
    a1, a2, b1, b2, kap = g[0, i], g[1, i], g[2, i], g[3, i], g[4, i]
    return a1, a2, b1, b2, kap


def s_minus_de(e, g):
    """ṡ − ė = A1(e) e + A2(e)|e|^κ sgn(e) of Eq. (17), with scipy's expit and φ recomputed."""
    a1, a2, b1, b2, kap = _unpack(g)
    phi = (a2 / a1) ** (1.0 / (1.0 + kap))
    ae = np.abs(e)
    return (2 * a1 * expit(b1 * (ae - phi)) * e
            + 2 * a2 * expit(-b2 * (ae - phi)) * ae ** kap * np.sign(e))


def z_formula(e, de, g, floor):
    """Eq. (19) written out: d/dt of s_minus_de, with |e|^(κ−1) → max(|e|, floor)^(κ−1)."""
    a1, a2, b1, b2, kap = _unpack(g)
    phi = (a2 / a1) ** (1.0 / (1.0 + kap))
    ae = abs(e)
    s1, s2 = expit(b1 * (ae - phi)), expit(-b2 * (ae - phi))
    A1, A2 = 2 * a1 * s1, 2 * a2 * s2
    dA1, dA2 = 2 * a1 * b1 * s1 * (1 - s1), -2 * a2 * b2 * s2 * (1 - s2)
    return (A1 * de + dA1 * ae * de + A2 * kap * max(ae, floor) ** (kap - 1) * de
            + dA2 * ae ** kap * de)


def _surface(e, de, g, floor=None):
    a1, a2, b1, b2, kap = _unpack(g)
    fl = g[10, 0] if floor is None else floor
    return biftsmc.surface_terms(e, de, a1, a2, b1, b2, kap, fl, g[11, 0])


def test_derived_phi(bif_gains):
    np.testing.assert_allclose(bif_gains[11], (7.0 / 10.0) ** (1 / 1.8), rtol=1e-15)
    np.testing.assert_array_equal(bif_gains[10], [1e-6, 1e-6])


@pytest.mark.parametrize("offset", [0.05, 1.0, -1.0])
def test_z_is_time_derivative_of_surface_terms(bif_gains, offset):
    """Z of Eq. (19) = d/dt (ṡ − ė) along e(t) = 0.3 sin 2t + offset (central difference,
    h = 1e-6); offsets ±1 cross |e| = φ ≈ 0.82, offset 0.05 stays below it."""
    phi = bif_gains[11, 0]
    e_of = lambda t: 0.3 * np.sin(2 * t) + offset  # noqa: E731
    de_of = lambda t: 0.6 * np.cos(2 * t)  # noqa: E731
    t = np.linspace(0.0, 4.0, 401)
    t = t[np.abs(e_of(t)) > 0.02]  # floor inactive, away from the |e|^κ cusp
    h = 1e-6
    fd = (s_minus_de(e_of(t + h), bif_gains) - s_minus_de(e_of(t - h), bif_gains)) / (2 * h)
    out = np.array([_surface(e_of(tk), de_of(tk), bif_gains) for tk in t])
    np.testing.assert_allclose(out[:, 0] - de_of(t), s_minus_de(e_of(t), bif_gains),
                               rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(out[:, 1], fd, rtol=1e-6, atol=1e-7)
    above = np.abs(e_of(t)) > phi
    if offset == 0.05:
        assert not above.any()
    else:
        assert above.any() and (~above).any()


@pytest.mark.parametrize("e", [50.0, -50.0, 1e4, -1e4])
def test_surface_terms_finite_for_large_errors(bif_gains, e):
    """Overflow-free sigmoids: finite ṡ and Z for large |e|, equal to the expit formulas."""
    de = 0.7
    for beta in (None, 50.0):
        g = bif_gains.copy()
        if beta is not None:
            g[2], g[3] = beta, beta  # exp(β |e|) overflows a naive logistic
        sdot, Z = _surface(e, de, g)
        assert np.isfinite(sdot) and np.isfinite(Z)
        np.testing.assert_allclose(sdot, de + s_minus_de(e, g), rtol=1e-12)
        np.testing.assert_allclose(Z, z_formula(e, de, g, g[10, 0]), rtol=1e-12)


def test_floor_safeguard_at_zero_error(bif_gains):
    """At e = 0 (and below the floor), Z equals Eq. (19) with |e| → e_floor in |e|^(κ−1) only."""
    de = -0.4
    for floor in (1e-6, 1e-9):
        for e in (0.0, 1e-10, -5e-11):
            sdot, Z = _surface(e, de, bif_gains, floor)
            assert np.isfinite(Z)
            np.testing.assert_allclose(Z, z_formula(e, de, bif_gains, floor), rtol=1e-12)
            np.testing.assert_allclose(sdot, de + s_minus_de(e, bif_gains), rtol=1e-12)
    kap = bif_gains[4, 0]
    z6, z9 = _surface(0.0, de, bif_gains, 1e-6)[1], _surface(0.0, de, bif_gains, 1e-9)[1]
    assert abs(z9) > abs(z6) * 10 ** (3 * (1 - kap)) * 0.9  # grows like floor^(κ−1)


def _bif_torque_formula(e, de, ddr, z, Mh, hh, g):
    """Eqs. (22)-(24), (28), (33), (38)-(39) written out per joint."""
    v = np.empty(N)
    for i in range(N):
        gi = g[:, i:i + 1]
        sdot = de[i] + s_minus_de(e[i], gi)
        Z = z_formula(e[i], de[i], gi, g[10, i])
        s = z[i]
        theta2 = sdot + g[7, i] * s
        vs2 = -s - g[8, i] * theta2 - g[7, i] * sdot
        v[i] = -Z + ddr[i] + vs2 - z[N + i] - z[2 * N + i]
    return Mh @ v + hh


def test_biftsmc_torque_formula(rng, bif_gains):
    """Torque kernel = independent Eqs. (38)-(39), including e = 0 (finite, floored)."""
    for trial in range(20):
        Mh, hh = _nominal(rng)
        e, de, ddr = rng.normal(size=(3, N)) * 0.05
        if trial % 3 == 0:
            e[trial % N] = 0.0
        z = rng.normal(size=3 * N) * 0.1
        tau = _call_torque(biftsmc.LAW, e, de, ddr, z, Mh, hh, bif_gains)
        assert np.all(np.isfinite(tau))
        np.testing.assert_allclose(tau, _bif_torque_formula(e, de, ddr, z, Mh, hh, bif_gains),
                                   rtol=1e-11, atol=1e-11)


def test_biftsmc_zdot_formula(rng, bif_gains):
    """zdot = [ṡ, ξ3ϑ3 + ϑ2, (Λ+ν) sgn ϑ3] with ϑ3 = q̈ − q̈_ref + Z − ς2 (Eqs. (20), (24), (39),
    (40))."""
    g = bif_gains
    for _ in range(20):
        e, de, ddr, qdd = rng.normal(size=(4, N)) * 0.05
        z = rng.normal(size=3 * N) * 0.1
        out = np.empty(3 * N)
        biftsmc.zdot(0.0, e, de, ddr, qdd, z, g, np.empty(8 * N + 8), out)
        for i in range(N):
            gi = g[:, i:i + 1]
            sdot = de[i] + s_minus_de(e[i], gi)
            Z = z_formula(e[i], de[i], gi, g[10, i])
            theta2 = sdot + g[7, i] * z[i]
            vs2 = -z[i] - g[8, i] * theta2 - g[7, i] * sdot
            th3 = qdd[i] - ddr[i] + Z - vs2
            np.testing.assert_allclose(out[[i, N + i, 2 * N + i]],
                                       [sdot, g[9, i] * th3 + theta2, 7.1 * np.sign(th3)],
                                       rtol=1e-11, atol=1e-12)


def test_e_floor_changes_peak_not_accuracy(case1_scenarios, case1_results):
    """A smaller floor (1e-9 vs 1e-6) raises the start-up torque peak; RMS errors stay within 3x."""
    base = case1_results["biftsmc"].metrics()
    small = smcarm.simulate(case1_scenarios["biftsmc"].with_gains(e_floor=1e-9)).metrics()
    assert small["tau_max"] > 1.2 * base["tau_max"]
    for k in ("e_1", "e_2"):
        assert base[k] / 3 < small[k] < 3 * base[k]


# ---- BIFTSMC: closed-loop identities along the case-1 run -----------------------------------

def _bif_signals(sc, res):
    """Per sample: q̈ from Plant.acceleration, D = q̈ − M̂⁻¹(τ − ĥ), and (ṡ, ϑ2, ϑ3) from
    biftsmc.thetas with that q̈."""
    K = len(res.t)
    qdd = np.empty((K, N))
    D = np.empty((K, N))
    th = np.empty((3, K, N))
    e, de = res.e, res.de
    for k in range(K):
        qdd[k] = sc.plant.acceleration(res.t[k], res.q[k], res.dq[k], res.tau[k])
        Mh = sc.nominal.mass_matrix(res.q[k])
        hh = sc.nominal.bias(res.q[k], res.dq[k])
        D[k] = qdd[k] - np.linalg.solve(Mh, res.tau[k] - hh)
        for i in range(N):
            th[:, k, i] = biftsmc.thetas(e[k, i], de[k, i], res.ddq_ref[k, i], qdd[k, i],
                                         res.z[k, i], sc.gains, i)
    return qdd, D, th


@pytest.fixture(scope="module")
def bif_run(case1_scenarios, case1_results):
    sc, res = case1_scenarios["biftsmc"], case1_results["biftsmc"]
    return sc, res, *_bif_signals(sc, res)


def test_recorded_qdd_is_plant_acceleration(bif_run):
    _, res, qdd, _, _ = bif_run
    np.testing.assert_allclose(res.qdd, qdd, rtol=1e-12, atol=1e-12 * np.abs(qdd).max())


def test_theta3_equals_lumped_disturbance_minus_integrals(bif_run):
    """(a) ϑ3 = D − ∫(ξ3ϑ3+ϑ2) − u_sw at every sample."""
    _, res, _, D, th = bif_run
    I, usw = res.z[:, N:2 * N], res.z[:, 2 * N:]
    scale = max(np.abs(D).max(), np.abs(I).max(), np.abs(usw).max())
    np.testing.assert_allclose(th[2], D - I - usw, rtol=0, atol=1e-12 * scale)
    assert np.abs(th[2]).max() > 1e-3  # ϑ3 is not identically zero (start-up)


def _window_checks(t, x, f, windows):
    """For each window: |Δx − trapz(f)| and its bound.

    Where f is monotone between samples, ∫ over one step lies between h·f_k and h·f_{k+1}, so
    the trapezoid error is at most h·|f_{k+1} − f_k|/2; summed: (h/2)·TV(f) over the window.
    """
    out = []
    for a, b in windows:
        ka, kb = np.searchsorted(t, a - 1e-12), np.searchsorted(t, b - 1e-12)
        sl = slice(ka, kb + 1)
        h = np.diff(t[sl])[:, None]
        trap = (0.5 * (f[sl][1:] + f[sl][:-1]) * h).sum(0)
        bound = (0.5 * h * np.abs(np.diff(f[sl], axis=0))).sum(0)
        out.append((x[kb] - x[ka] - trap, bound))
    return out


def test_integral_states_match_their_integrands(bif_run):
    """s(tb) − s(ta) = ∫ṡ by trapezoids of ṡ from thetas: ṡ is continuous (a function of the
    state), so where it is monotone between samples the trapezoid error per step is at most
    h·|Δṡ|/2, i.e. (h/2)·TV(ṡ) per window. And u_sw grows at exactly (Λ+ν) sgn ϑ3 while ϑ3
    keeps its sign (the start-up, checked)."""
    sc, res, _, _, th = bif_run
    g = sc.gains
    windows = [(0.0, 1.0), (1.0, 15.0), (5.0, 6.0), (14.0, 15.0)]
    for err, bound in _window_checks(res.t, res.z[:, :N], th[0], windows):
        assert np.all(np.abs(err) <= bound), (err, bound)
    h = sc.sim.dt
    ka, kb = 1, int(round(0.012 / h))
    sg = np.sign(th[2][ka:kb + 1])
    assert np.all(sg == sg[0])
    usw = res.z[:, 2 * N:]
    np.testing.assert_allclose(usw[kb] - usw[ka], (g[5] + g[6]) * sg[0] * (kb - ka) * h,
                               rtol=1e-12)


def test_theta3_dynamics_smooth_startup_second_order(bif_run):
    """(b) ϑ3(tb) − ϑ3(ta) = −∫(ξ3ϑ3+ϑ2) − Δu_sw + ΔD on [0, 12 ms], where ϑ3 keeps its sign
    (checked) and the integrand is smooth: the trapezoid error is below T h² max|f''| / 12 (f''
    by second differences; a factor 2 for that estimate)."""
    sc, res, _, D, th = bif_run
    g = sc.gains
    h = sc.sim.dt
    kb = int(round(0.012 / h))
    assert np.all(np.sign(th[2][1:kb + 1]) == np.sign(th[2][1]))
    f = g[9] * th[2] + th[1]
    x = th[2] + res.z[:, 2 * N:] - D  # its derivative is −(ξ3ϑ3 + ϑ2)
    ((err, _),) = _window_checks(res.t, x, -f, [(0.0, 0.012)])
    fpp = np.abs(np.diff(f[:kb + 1], 2, axis=0)).max(0) / h ** 2
    assert np.all(np.abs(err) <= 2 * 0.012 * h ** 2 * fpp / 12), (err, fpp)


def test_theta3_dynamics_without_switching_second_order(case1_scenarios):
    """(b) over whole windows with the switching gain made negligible (Λ = ν = 1e-6, so no
    chattering and a smooth integrand): the trapezoid residual is within 2·T h² max|f''| / 12
    and falls ≈ 4× when dt halves (O(h²)), i.e. the identity holds exactly in the limit."""
    sc0 = case1_scenarios["biftsmc"].with_gains(Lambda=1e-6, nu=1e-6).with_sim(t_end=5.0)
    windows = [(0.0, 1.0), (1.0, 5.0), (4.0, 5.0)]
    worst = []
    for dt in (1e-3, 5e-4):
        sc = sc0.with_sim(dt=dt)
        res = smcarm.simulate(sc)
        _, D, th = _bif_signals(sc, res)
        f = sc.gains[9] * th[2] + th[1]
        x = th[2] + res.z[:, 2 * N:] - D
        errs = []
        for (a, b), (err, _) in zip(windows, _window_checks(res.t, x, -f, windows),
                                    strict=True):
            ka, kb = int(round(a / dt)), int(round(b / dt))
            fpp = np.abs(np.diff(f[ka:kb + 1], 2, axis=0)).max(0) / dt ** 2
            assert np.all(np.abs(err) <= 2 * (b - a) * dt ** 2 * fpp / 12), (a, b, err, fpp)
            errs.append(np.abs(err).max())
        worst.append(max(errs))
    assert 3.0 < worst[0] / worst[1] < 5.0, worst


def test_theta3_dynamics_residual_shrinks_with_dt(case1_scenarios):
    """With the paper's gains, in the sliding phase ϑ3 chatters (amplitude ∝ h) and the stages
    of a step see sgn ϑ3 flip, so the trapezoid residual of (b) is only O(h): halving dt must
    shrink it (observed ≈ 2×), so the identity holds in the limit there too."""
    sc0 = case1_scenarios["biftsmc"].with_sim(t_end=2.0)
    res_err = []
    for dt in (1e-3, 5e-4):
        sc = sc0.with_sim(dt=dt)
        res = smcarm.simulate(sc)
        _, D, th = _bif_signals(sc, res)
        f = sc.gains[9] * th[2] + th[1]
        ((err, _),) = _window_checks(res.t, th[2] + res.z[:, 2 * N:] - D, -f, [(0.5, 2.0)])
        res_err.append(np.abs(err).max())
    assert res_err[1] < 0.7 * res_err[0], res_err


def test_biftsmc_memo_in_work_buffer_changes_nothing():
    """zdot after torque (memo hit) equals zdot on a fresh NaN buffer (memo miss), and a
    buffer holding another stage's values is not reused."""
    from smcarm.laws import biftsmc

    sc = smcarm.paper_scenario(1, "biftsmc")
    g, n = sc.gains, 2
    rng = np.random.default_rng(3)
    for _ in range(20):
        e, de, ddr, qdd = (rng.normal(0, 0.1, n) for _ in range(4))
        z = rng.normal(0, 0.1, 3 * n)
        Mh, hh = sc.nominal.mass_matrix(e), sc.nominal.bias(e, de)
        w_hit = np.full(8 * n + 8, np.nan)
        tau, d_hit, d_miss, d_stale = (np.empty(k) for k in (n, 3 * n, 3 * n, 3 * n))
        biftsmc.torque(0.0, e, de, ddr, z, Mh, hh, g, w_hit, tau)
        biftsmc.zdot(0.0, e, de, ddr, qdd, z, g, w_hit, d_hit)
        biftsmc.zdot(0.0, e, de, ddr, qdd, z, g, np.full(8 * n + 8, np.nan), d_miss)
        np.testing.assert_array_equal(d_hit, d_miss)
        e2 = e + 1e-3  # w_hit now holds the memo of e, not e2
        biftsmc.zdot(0.0, e2, de, ddr, qdd, z, g, w_hit, d_stale)
        biftsmc.zdot(0.0, e2, de, ddr, qdd, z, g, np.full(8 * n + 8, np.nan), d_miss)
        np.testing.assert_array_equal(d_stale, d_miss)

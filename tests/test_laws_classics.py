"""The four classic laws beside the paper's (BL-SMC, TDC, ITSMC, Slotine–Li): each kernel against
its written-out equation, each closed loop against the error dynamics the law imposes, computed
independently from the plant, and one cheap run of each on every shipped robot, continuous and
sampled, with an observer, through the Python path, and in a Monte Carlo campaign."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

import smcarm
from smcarm.laws import blsmc, get_law, itsmc, slotine_li, tdc
from smcarm.plant.terms import Disturbance, Friction
from smcarm.scenario import shipped_path
from smcarm.studies.compare import REALISTIC_DEPLOYMENT, REALISTIC_SIM, realistic_scenario
from smcarm.studies.montecarlo import run_campaign

NEW = ("blsmc", "tdc", "itsmc", "slotine_li")
N = 2


def _nominal(rng, n=N):
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n), rng.normal(size=n) * 5.0


def _file(name):
    return {sc.law.key: sc for sc in smcarm.load_scenarios(shipped_path(name))}


def rule(key: str, scs: dict):
    """A scenario of the file ``scs`` (keyed by law) run by law ``key`` at gains by rule: the
    file's own SMC ``c``, ``Ξ``, ``ν`` for BL-SMC and ITSMC's switching; a closed loop at
    ``w = 20`` rad/s on the 2R arm, 10 rad/s on the URDF arms (TDC: 20 rad/s on all); TDC's
    ``M̄`` by :func:`smcarm.laws.tdc.safe_mbar` along the first second, ``L`` the control period
    (continuous: half the step); Slotine–Li's ``K_D = 2 w M_ii`` (largest ``M_ii`` along the
    first second)."""
    base = scs["smc"]
    src = base.gains_input
    q = base.reference.sample(np.linspace(0.0, 1.0, 21))[0]
    mass = _dynamics(base.plant.model).mass_matrix
    w = 20.0 if base.n == 2 else 10.0
    if key == "blsmc":
        g = {"c": src["c"], "Xi": src["Xi"], "nu": src["nu"], "phi": 0.05}
    elif key == "itsmc":
        g = {"k1": w * w, "k2": 2 * w, "alpha": 0.8, "Xi": src["Xi"], "nu": src["nu"]}
    elif key == "tdc":  # continuous: L = h/2 keeps h λ_max(M̄ M⁻¹) / L ≤ 2 (DP5: about 3.3)
        g = {"mbar": list(tdc.safe_mbar(mass, q)), "kp": 400.0, "kd": 40.0,
             "L": base.sim.control_period or 0.5 * base.sim.dt}
    else:
        m = np.max([np.diag(mass(qk)) for qk in q], axis=0)
        g = {"lam": w, "kd": list(2 * w * m)}
    return base.with_law(key, **g)


def _dynamics(model):
    """``model``, with Pinocchio's kernels for a URDF arm (its compiled ones would compile on
    first use from Python, seconds per process)."""
    from smcarm.robots.urdf import info, pinocchio_dynamics

    return pinocchio_dynamics(model) if info(model) is not None else model


def _clean(sc, q0_offset=None):
    """``sc`` without friction and disturbance (optionally started off the reference)."""
    n = sc.n
    plant = dataclasses.replace(
        sc.plant, friction=Friction(np.zeros(n), np.zeros(n), np.zeros(n)),
        disturbance=Disturbance(np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, n)),
                                np.zeros(n)))
    sc = dataclasses.replace(sc, plant=plant)
    if q0_offset is not None:
        sc = dataclasses.replace(sc, q0_offset=np.asarray(q0_offset, float))
    return sc


def _lumped(sc, res):
    """Per sample: the plant's q̈ and ``D = q̈ − M̂⁻¹(τ − ĥ)`` (Eq. (4)), from the plant."""
    qdd = np.array([sc.plant.acceleration(t, q, dq, tau)
                    for t, q, dq, tau in zip(res.t, res.q, res.dq, res.tau, strict=True)])
    D = np.array([a - np.linalg.solve(sc.nominal.mass_matrix(q), tau - sc.nominal.bias(q, dq))
                  for a, q, dq, tau in zip(qdd, res.q, res.dq, res.tau, strict=True)])
    return qdd, D


# ---- registry -------------------------------------------------------------------------------

def test_registered_after_the_others_with_tuning_ranges():
    keys = list(smcarm.laws.REGISTRY)
    assert keys[9:13] == list(NEW) and len([k for k in keys if "+" not in k]) >= 13
    for key in NEW:
        law = get_law(key)
        assert law.origin == "smcarm" and law.equations
        tuned = [p.name for p in law.params if p.tune is not None]
        assert tuned, key
    assert not get_law("blsmc").switching and get_law("itsmc").switching


# ---- kernels against their written-out equations ----------------------------------------------

def test_blsmc_torque(rng):
    """τ = M̂ (q̈_ref − c ė − (Ξ+ν) sat(s/φ)) + ĥ, inside and outside the layer."""
    c, phi = np.array([5.0, 3.0]), np.array([0.05, 0.2])
    g = blsmc.LAW.pack({"c": list(c), "Xi": 7.0, "nu": 0.1, "phi": list(phi)}, N)
    inside = outside = 0
    for _ in range(40):
        Mh, hh = _nominal(rng)
        e, de, ddr = rng.normal(size=(3, N)) * 0.1
        out = np.empty(N)
        blsmc.torque(0.0, e, de, ddr, np.empty(0), Mh, hh, g, np.full(N, np.nan), out)
        s = de + c * e
        inside += np.sum(np.abs(s) < phi)
        outside += np.sum(np.abs(s) > phi)
        want = Mh @ (ddr - c * de - 7.1 * np.clip(s / phi, -1, 1)) + hh
        np.testing.assert_allclose(out, want, rtol=1e-13, atol=1e-12)
    assert inside > 5 and outside > 5


def test_tdc_kernels(rng):
    """τ = τ_prev + M̄ (q̈_ref − K_d ė − K_p e − q̈_prev); ż = (x − z)/L; no use of M̂, ĥ."""
    mbar, kp, kd, L = np.array([0.3, 0.05]), np.array([400.0, 100.0]), 40.0, 2e-3
    g = tdc.LAW.pack({"mbar": list(mbar), "kp": list(kp), "kd": kd, "L": L}, N)
    for _ in range(20):
        e, de, ddr, qdd = rng.normal(size=(4, N))
        z = rng.normal(size=2 * N)
        out, dz = np.empty(N), np.empty(2 * N)
        tdc.torque(0.0, e, de, ddr, z, np.full((N, N), np.nan), np.full(N, np.nan), g,
                   np.empty(N), out)
        want = z[:N] + mbar * (ddr - kd * de - kp * e - z[N:])
        np.testing.assert_allclose(out, want, rtol=1e-14, atol=1e-13)
        tdc.zdot(0.0, e, de, ddr, qdd, z, g, np.empty(N), dz)
        np.testing.assert_allclose(dz, np.r_[want - z[:N], qdd - z[N:]] / L, rtol=1e-12)


def test_itsmc_kernels_and_exponents(rng):
    """α1 = α/(2−α); τ = M̂ (q̈_ref − k1 e^[α1] − k2 ė^[α2] − (Ξ+ν) sgn(ė + z)) + ĥ;
    ż = k1 e^[α1] + k2 ė^[α2]."""
    g = itsmc.LAW.pack({"k1": [100.0, 50.0], "k2": 20.0, "alpha": [0.8, 0.6], "Xi": 7.0,
                           "nu": 0.1}, N)
    a2 = np.array([0.8, 0.6])
    a1 = a2 / (2 - a2)
    np.testing.assert_allclose(g[itsmc.ALPHA1], a1)

    def sig(x, a):
        return np.sign(x) * np.abs(x) ** a

    for _ in range(20):
        Mh, hh = _nominal(rng)
        e, de, ddr, z = rng.normal(size=(4, N))
        out, dz = np.empty(N), np.empty(N)
        itsmc.torque(0.0, e, de, ddr, z, Mh, hh, g, np.empty(N), out)
        u = np.array([100.0, 50.0]) * sig(e, a1) + 20.0 * sig(de, a2)
        np.testing.assert_allclose(out, Mh @ (ddr - u - 7.1 * np.sign(de + z)) + hh,
                                   rtol=1e-13, atol=1e-12)
        itsmc.zdot(0.0, e, de, ddr, np.zeros(N), z, g, np.empty(N), dz)
        np.testing.assert_allclose(dz, u, rtol=1e-14)


def test_itsmc_has_no_singularity():
    """The safeguard: no negative exponent, no division. At ``e = ė = 0`` and at denormal
    errors the torque is finite, and it tends to its value at 0 as the errors shrink (with
    ``s`` held on one side), at the rate ``|e|^α1``; the exponent ``α`` must be in (0, 1)."""
    g = itsmc.LAW.pack({"k1": 100.0, "k2": 20.0, "alpha": 0.7, "Xi": 7.0, "nu": 0.1}, N)
    Mh, hh = np.eye(N), np.zeros(N)
    z = np.full(N, 1.0)  # s = ė + 1 > 0 for every error below

    def tau(x):
        out = np.empty(N)
        e = np.array([x, -x])
        itsmc.torque(0.0, e, e.copy(), np.zeros(N), z, Mh, hh, g, np.empty(N), out)
        return out

    t0 = tau(0.0)
    np.testing.assert_array_equal(t0, [-7.1, -7.1])
    for x in (1e-300, 5e-324, 1e-12, 1e-6):
        t = tau(x)
        assert np.all(np.isfinite(t))
        assert np.abs(t - t0).max() <= 2 * 120.0 * x ** (0.7 / 1.3)
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(smcarm.ScenarioError, match="alpha"):
            itsmc.LAW.pack({"k1": 1.0, "k2": 1.0, "alpha": bad, "Xi": 1.0, "nu": 0.1}, N)


def test_slotine_li_torque(rng):
    """τ = M̂ q̈_r + Ĉ q̇_r + Ĝ − K_D s with ĥ = Ĉ q̇ + Ĝ (q̇_r = q̇_ref − Λ e, s = ė + Λ e):
    ``Ĉ`` read from its input block, stored by columns."""
    lam, kd = np.array([10.0, 4.0]), np.array([5.0, 2.0])
    g = slotine_li.LAW.pack({"lam": list(lam), "kd": list(kd)}, N)
    inp = slotine_li.LAW.input_offsets(N)[3]
    for _ in range(20):
        Mh, G = _nominal(rng)
        C = rng.normal(size=(N, N))
        dq, dq_ref, q_err, ddr = rng.normal(size=(4, N))
        de = dq - dq_ref
        hh = C @ dq + G
        w = np.full(slotine_li.LAW.work_size(N), np.nan)
        w[inp:] = C.T.ravel()
        out = np.empty(N)
        slotine_li.torque(0.0, q_err, de, ddr, np.empty(0), Mh, hh, g, w, out)
        dq_r, ddq_r = dq_ref - lam * q_err, ddr - lam * de
        s = dq - dq_r
        np.testing.assert_allclose(out, Mh @ ddq_r + C @ dq_r + G - kd * s, rtol=1e-12,
                                   atol=1e-12)


# ---- closed-loop identities -----------------------------------------------------------------

def test_blsmc_surface_identity(case2_scenarios):
    """Case 2 (model 0.7 ×, friction, disturbance: D far from 0): ``ṡ = −(Ξ+ν) sat(s/φ) + D``
    at every sample, ``ṡ = q̈ − q̈_ref + c ė`` from the plant, with samples inside and outside
    the layer."""
    sc = rule("blsmc", case2_scenarios).with_sim(t_end=1.0)
    gi = sc.gains_input
    c, k, phi = np.asarray(gi["c"]), np.asarray(gi["Xi"]) + gi["nu"], gi["phi"]
    res = smcarm.simulate(sc)
    qdd, D = _lumped(sc, res)
    s = res.de + c * res.e
    lhs = qdd - res.ddq_ref + c * res.de
    rhs = -k * np.clip(s / phi, -1, 1) + D
    assert np.abs(D).max() > 1.0
    assert np.mean(np.abs(s) < phi) > 0.5 and np.any(np.abs(s) > phi)
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-11 * np.abs(rhs).max())


def test_itsmc_surface_identity(case2_scenarios):
    """Case 2: ``s = ė + ∫(k1 e^[α1] + k2 ė^[α2])`` obeys ``ṡ = −(Ξ+ν) sgn(s) + D`` (D from the
    plant), ``ṡ = q̈ − q̈_ref + k1 e^[α1] + k2 ė^[α2]``."""
    sc = rule("itsmc", case2_scenarios).with_sim(t_end=0.5)
    gi = sc.gains_input
    a2 = gi["alpha"]
    a1 = a2 / (2 - a2)
    k = np.asarray(gi["Xi"]) + gi["nu"]
    res = smcarm.simulate(sc)
    qdd, D = _lumped(sc, res)
    integrand = (gi["k1"] * np.sign(res.e) * np.abs(res.e) ** a1
                 + gi["k2"] * np.sign(res.de) * np.abs(res.de) ** a2)
    s = res.de + res.z
    lhs = qdd - res.ddq_ref + integrand
    rhs = -k * np.sign(s) + D
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-11 * np.abs(rhs).max())
    assert np.abs(D).max() > 1.0 and np.ptp(res.z) > 1e-2


def _double_integrator_itsmc(alpha, t_end=3.0, h=5e-4):
    """``ë = u`` under the ITSMC kernels (``M̂ = 1``, ``ĥ = 0``, no disturbance), RK4;
    ``e(0) = 1``, ``ė(0) = 0``. Returns ``t, e``."""
    g = itsmc.LAW.pack({"k1": 4.0, "k2": 4.0, "alpha": alpha, "Xi": 1e-9, "nu": 1e-9}, 1)
    Mh, hh, zero, w = np.eye(1), np.zeros(1), np.zeros(1), np.empty(1)
    tau, zd = np.empty(1), np.empty(1)

    def f(x):
        e, de, z = x[0:1], x[1:2], x[2:3]
        itsmc.torque(0.0, e, de, zero, z, Mh, hh, g, w, tau)
        itsmc.zdot(0.0, e, de, zero, zero, z, g, w, zd)
        return np.array([de[0], tau[0], zd[0]])

    x = np.array([1.0, 0.0, 0.0])
    K = int(round(t_end / h))
    e = np.empty(K + 1)
    e[0] = 1.0
    for k in range(K):
        a = f(x)
        b = f(x + 0.5 * h * a)
        c = f(x + 0.5 * h * b)
        d = f(x + h * c)
        x = x + h / 6.0 * (a + 2 * b + 2 * c + d)
        e[k + 1] = x[0]
    return h * np.arange(K + 1), e


def test_itsmc_reaches_zero_in_finite_time():
    """On the surface (``s(0) = 0``), ``ë = −k1 e^[α1] − k2 ė^[α2]`` with ``k1 = k2 = 4`` and
    ``e(0) = 1``: with ``α = 0.6`` the error is at the rounding floor (below 1e-12) at 3 s; the
    linear surface (``α → 1``, the double pole at −2) is still at ``(1 + 2t) e^(−2t) ≈ 1.7e-2``
    there. Measured: 2e-13 (α = 0.6), 1.7e-2 (α = 0.999), steps of 0.5 ms."""
    t, e = _double_integrator_itsmc(0.6)
    assert abs(e[-1]) < 1e-12 and np.abs(e[t <= 1.0]).max() > 0.4
    _, e1 = _double_integrator_itsmc(0.999)
    assert abs(e1[-1]) > 1e-2


def test_tdc_is_the_previous_sample_law(case2_scenarios):
    """Sampled every 2 ms with L = 2 ms, the plant's q̈: at every control instant ``k`` the
    states hold the previous instant's torque and plant acceleration (computed from the plant
    here), and ``τ_k = τ_{k−1} + M̄ (q̈_ref − K_d ė − K_p e − q̈_{k−1})``; the torque is held
    between instants."""
    base = case2_scenarios["smc"].with_sim(t_end=0.5, control_period=2e-3)
    sc = rule("tdc", {"smc": base})
    gi = sc.gains_input
    assert gi["L"] == 2e-3
    res = smcarm.simulate(sc)
    hold = 2
    ks = np.arange(0, len(res.t), hold)
    qdd, _ = _lumped(sc, res)
    mbar = np.asarray(gi["mbar"])
    np.testing.assert_array_equal(res.tau[ks[:-1] + 1], res.tau[ks[:-1]])
    prev, cur = ks[:-1], ks[1:]
    np.testing.assert_allclose(res.z[cur, :N], res.tau[prev], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(res.z[cur, N:], qdd[prev], rtol=0,
                               atol=1e-9 * np.abs(qdd).max())
    v = res.ddq_ref[cur] - gi["kd"] * res.de[cur] - gi["kp"] * res.e[cur]
    want = res.tau[prev] + mbar * (v - qdd[prev])
    np.testing.assert_allclose(res.tau[cur], want, rtol=0, atol=1e-9 * np.abs(want).max())
    assert np.abs(res.e[res.t > 0.25]).max() < 1e-3  # and it tracks, model-free


def test_tdc_uses_no_model(case1_scenarios, case2_scenarios):
    """Case 1 and case 2 differ only in the controller's model (exact, 0.7 ×): TDC, which reads
    neither ``M̂`` nor ``ĥ``, gives the same run bit for bit, where CTC does not."""
    runs = [smcarm.simulate(rule("tdc", scs).with_sim(t_end=0.2))
            for scs in (case1_scenarios, case2_scenarios)]
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    np.testing.assert_array_equal(runs[0].tau, runs[1].tau)
    ctc = [smcarm.simulate(scs["ctc"].with_sim(t_end=0.2))
           for scs in (case1_scenarios, case2_scenarios)]
    assert np.abs(ctc[0].tau - ctc[1].tau).max() > 1.0


def test_slotine_li_closed_loop_is_passive():
    """Exact model, no friction or disturbance, started 0.2 rad off: ``M ṡ + C s + K_D s = 0``
    at every sample, with ``M`` and ``C`` from the 2R arm's closed form (``model.
    coriolis_matrix``), so ``V = ½ sᵀ M s`` never increases and ``s`` decays."""
    base = _clean(smcarm.paper_scenario(1, "smc"), q0_offset=[0.2, -0.2])
    sc = rule("slotine_li", {"smc": base}).with_sim(t_end=1.0)
    gi = sc.gains_input
    lam, kd = gi["lam"], np.asarray(gi["kd"])
    res = smcarm.simulate(sc)
    model = sc.plant.model
    s = res.de + lam * res.e
    r, V = [], []
    for k in range(len(res.t)):
        q, dq = res.q[k], res.dq[k]
        M = model.mass_matrix(q)
        sd = sc.plant.acceleration(res.t[k], q, dq, res.tau[k]) - res.ddq_ref[k] + lam * res.de[k]
        r.append(M @ sd + model.coriolis_matrix(q, dq, model.params) @ s[k] + kd * s[k])
        V.append(0.5 * s[k] @ M @ s[k])
    r, V = np.array(r), np.array(V)
    assert V[0] > 1e-2
    np.testing.assert_allclose(r, 0.0, atol=1e-11 * np.abs(kd * s).max())
    assert np.all(np.diff(V) <= 1e-12 * V[0]) and V[-1] < 1e-6 * V[0]


def test_slotine_li_closed_loop_on_a_urdf_arm():
    """The same identity on the 2R arm loaded from URDF (the compiled RNEA's ``Ĉ`` in the
    loop), with ``M``, ``C`` and the plant's acceleration from Pinocchio (``crba``,
    ``computeCoriolisMatrix``, ``nonLinearEffects``)."""
    pytest.importorskip("pinocchio")
    from smcarm.robots.urdf import pinocchio_dynamics

    base = _clean(_file("paper-case1-urdf")["smc"], q0_offset=[0.2, -0.2])
    kd = np.array([2.0, 0.5])
    sc = base.with_law("slotine_li", lam=20.0, kd=list(kd)).with_sim(t_end=0.3)
    res = smcarm.simulate(sc)
    pm = pinocchio_dynamics(sc.plant.model)
    s = res.de + 20.0 * res.e
    r = []
    for k in range(len(res.t)):
        q, dq = res.q[k], res.dq[k]
        M = pm.mass_matrix(q)
        sd = np.linalg.solve(M, res.tau[k] - pm.bias(q, dq)) - res.ddq_ref[k] + 20.0 * res.de[k]
        r.append(M @ sd + pm.coriolis_matrix(q, dq, pm.params) @ s[k] + kd * s[k])
    assert np.abs(s[0]).max() > 1.0
    np.testing.assert_allclose(np.array(r), 0.0, atol=1e-10 * np.abs(kd * s).max())


# ---- every robot, both modes, observers, Python path, Monte Carlo ------------------------------

#: (scenario file, how it is run). Continuous on every shipped robot (the 2R arm in closed form
#: and from URDF, Panda, UR5, Kinova); sampled at 1 kHz under the realistic deployment (delay,
#: noise, encoder, Levant's q̈, torque and rate limits, anti-windup) on the 2R arm and UR5; with
#: an observer; the Python-path loop; MuJoCo as the plant with smcarm.Controller in the loop.
PATHS = [("paper-case1", "continuous"), ("paper-case1-urdf", "continuous"),
         ("panda-joint-sine", "continuous"), ("ur5-circle", "continuous"),
         ("kinova-joint-sine", "continuous"), ("paper-case2", "sampled"),
         ("ur5-circle", "sampled"), ("paper-case2", "observer"), ("paper-case1", "python"),
         ("paper-case1-mujoco", "mujoco")]
T_SMOKE = 0.2


def _observed(sc, i):
    """``sc``'s law with the NDOB (BL-SMC, ITSMC) or the ESO (TDC, Slotine–Li) fed forward."""
    kind, gain = (("ndob", {"l": 50.0}), ("eso", {"omega0": 50.0}))[i % 2 == 1]
    return sc.with_law(f"{sc.law.key}+{kind}", **gain, **sc.gains_input)


@pytest.mark.parametrize("name,how", PATHS)
@pytest.mark.parametrize("key", NEW)
def test_runs_everywhere(key, name, how):
    """0.2 s of each new law on each path: finite, status ok, and following the reference
    (largest error over [0.1, 0.2] s below 0.05 rad; TDC 0.1 rad: on Panda, whose coupled
    inertia holds the diagonal ``M̄`` to 1/30 of its smallest ``M_ii`` (``safe_mbar``), it
    measured 0.050, joint 5)."""
    if name != "paper-case1" and name != "paper-case2":
        pytest.importorskip("pinocchio")
    if how == "mujoco":
        pytest.importorskip("mujoco")
    sc = rule(key, _file(name))
    if how == "sampled":
        if sc.n == 2:
            sc = realistic_scenario(sc)
        else:  # the 2R arm's torque limits: the robot's own instead
            sc = sc.with_sim(**REALISTIC_SIM).with_deployment(**{
                **REALISTIC_DEPLOYMENT, "torque_limit": list(sc.plant.model.torque_limit),
                "torque_rate_limit": 1e4})
        sc = rule(key, {"smc": sc})  # TDC's L: the control period
        assert sc.deployment.active and sc.sim.control_period > 0
    elif how == "observer":
        sc = _observed(sc, NEW.index(key))
    elif how == "python":
        law = dataclasses.replace(sc.law, torque=sc.law.torque.py_func,
                                  zdot=getattr(sc.law.zdot, "py_func", sc.law.zdot))
        sc = dataclasses.replace(sc, law=law)
    res = smcarm.simulate(sc.with_sim(t_end=T_SMOKE))
    assert res.status == "ok", res.status_detail
    assert np.all(np.isfinite(res.tau)) and np.all(np.isfinite(res.z))
    late = res.t >= 0.1
    assert np.abs(res.e[late]).max() < (0.1 if key == "tdc" else 0.05), np.abs(res.e[late]).max()


def test_monte_carlo_campaign(tmp_path):
    """paper-case2-montecarlo with the four new laws in place of the paper's, 0.2 s, two draws:
    one row per law and draw, every status ok."""
    scs = _file("paper-case2-montecarlo")
    text = shipped_path("paper-case2-montecarlo").read_text()
    head, rest = text.split("[laws.ctc]")
    random = rest[rest.index("[random]"):]
    body = ""
    for key in NEW:
        g = rule(key, scs).gains_input
        body += f"[laws.{key}]\n" + "".join(
            f"{k} = {list(map(float, v)) if isinstance(v, list | tuple | np.ndarray) else v}\n"
            for k, v in g.items()) + "\n"
    text = (head + body + random).replace("t_end = 15.0", f"t_end = {T_SMOKE}").replace(
        "window = [1.0, 15.0]", f"window = [0.1, {T_SMOKE}]")
    f = tmp_path / "mc.toml"
    f.write_text(text)
    run_campaign(f, tmp_path / "out", runs=2, seed=1, progress=False, figures=False)
    with open(tmp_path / "out" / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["law"] for r in rows) == sorted(list(NEW) * 2)
    assert all(r["label"] == get_law(r["law"]).label for r in rows)
    for r in rows:
        assert r["status"] == "ok", r
        assert float(r["e_1"]) < 0.05, r


def test_bench_default_suite_starts_every_new_law():
    """``smcarm bench`` enters every registered law: on each scenario of its default suite, each
    new law has a valid start (trial 0: defaults, mid-range values and the suite's
    ``[start.<law>]`` for the untuned ``nu``)."""
    pytest.importorskip("pinocchio")
    from smcarm.scenario import scenarios_from_dict
    from smcarm.studies.bench.suite import load_suite, track_document

    suite = load_suite()
    ideal = [t for t in suite.tracks if t.name.endswith("/ideal")]
    assert len(ideal) == 5
    for key in NEW:
        law = get_law(key)
        for track in ideal:
            (sc,) = scenarios_from_dict(track_document(track, law, suite))
            assert sc.law.key == key and sc.gains.shape[1] == sc.n

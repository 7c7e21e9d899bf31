"""Task-space computed torque (TS-CTC, :mod:`smcarm.laws.tsctc`) and its law input ``"task"``:
the compiled end-effector kinematics against the 2R arm's closed form with finite differences and
against Pinocchio, the kernel against the damped least-squares formula written in NumPy, the
safeguard at a singular configuration, the closed-loop identity ``ë_x + K_d ė_x + K_p e_x = 0``
on an exact model (task quantities from the 2R arm's NumPy kinematics), and cheap runs on the
2R arm, UR5 and the redundant Panda, continuous and sampled."""

from __future__ import annotations

import dataclasses
import importlib

import numpy as np
import pytest

import smcarm
from smcarm.laws import get_law, tsctc
from smcarm.laws.base import T_AD, T_J, T_JDQ, T_M, T_VD, T_X, T_XD
from smcarm.plant.terms import Disturbance, Friction
from smcarm.robots import rbd
from smcarm.scenario import shipped_path

P2R = importlib.import_module("smcarm.robots.planar2r")
LAW = tsctc.LAW


def _kin(model, q, dq):
    """``x``, ``J`` (m × n) and ``J̇q̇`` from the compiled kernel, outputs NaN-filled first."""
    k = model.kinematics
    m, n = int(k[1]), model.n
    x, J, jdq = np.full(3, np.nan), np.full(3 * n, np.nan), np.full(3, np.nan)
    rbd.task_kinematics(np.asarray(q, float), np.asarray(dq, float), k, x, J, jdq,
                        np.full(rbd.KIN_SCRATCH * n, np.nan))
    return x[:m], J[:m * n].reshape(m, n), jdq[:m]


def _clean(sc, q0_offset):
    n = sc.n
    plant = dataclasses.replace(
        sc.plant, friction=Friction(np.zeros(n), np.zeros(n), np.zeros(n)),
        disturbance=Disturbance(np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, n)),
                                np.zeros(n)))
    return dataclasses.replace(sc, plant=plant, q0_offset=np.asarray(q0_offset, float))


def test_registered_with_tuning_ranges():
    law = get_law("tsctc")
    assert law is LAW and law.label == "TS-CTC" and law.inputs == ("dq", "task")
    tuned = {p.name for p in law.params if p.tune is not None}
    assert tuned == {"kp", "kd", "kn"}  # λ is the safeguard, not tuned
    assert law.pack({"kp": 100.0, "kd": 20.0, "lam": 0.0}, 2)[tsctc.LAM, 0] == 0.0
    with pytest.raises(smcarm.ScenarioError, match="lam"):
        law.pack({"kp": 100.0, "kd": 20.0, "lam": -1e-3}, 2)


def test_2r_kinematics_against_closed_form_and_finite_differences(rng):
    arm = smcarm.robots.planar2r()
    p = arm.params
    h = 1e-6
    for _ in range(10):
        q, dq = rng.uniform(-3, 3, 2), rng.normal(0, 2, 2)
        x, J, jdq = _kin(arm, q, dq)
        np.testing.assert_allclose(x, P2R.fk(q, p), atol=1e-15)
        np.testing.assert_allclose(J, P2R.jacobian(q, p), atol=1e-15)
        np.testing.assert_allclose(jdq, P2R.jacobian_dot(q, dq, p) @ dq, atol=1e-14)
        Jfd = np.stack([(P2R.fk(q + h * e, p) - P2R.fk(q - h * e, p)) / (2 * h)
                        for e in np.eye(2)], -1)
        np.testing.assert_allclose(J, Jfd, atol=1e-8)
        jfd = (P2R.jacobian(q + h * dq, p) - P2R.jacobian(q - h * dq, p)) / (2 * h) @ dq
        np.testing.assert_allclose(jdq, jfd, atol=1e-7 * max(1.0, np.abs(jfd).max()))


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_urdf_kinematics_against_pinocchio(name, rng):
    """``oMf`` (framesForwardKinematics), computeFrameJacobian (LOCAL_WORLD_ALIGNED) and
    getFrameClassicalAcceleration at ``q̈ = 0``, on the task axes."""
    pin = pytest.importorskip("pinocchio")
    from smcarm.robots.urdf import info, urdf_model

    model = urdf_model(name=name)
    be = info(model).backend
    pm, d = be.model, be.model.createData()
    LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for _ in range(5):
        q, dq = rng.uniform(-2, 2, model.n), rng.normal(0, 1.5, model.n)
        x, J, jdq = _kin(model, q, dq)
        qc = be.configuration(q)
        pin.framesForwardKinematics(pm, d, qc)
        Jp = pin.computeFrameJacobian(pm, d, qc, be.fid, LWA)[:3][be.axes]
        np.testing.assert_allclose(x, d.oMf[be.fid].translation[be.axes], atol=1e-12)
        np.testing.assert_allclose(J, Jp, atol=1e-12)
        pin.forwardKinematics(pm, d, qc, dq, np.zeros(model.n))
        acc = pin.getFrameClassicalAcceleration(pm, d, be.fid, LWA).linear[be.axes]
        np.testing.assert_allclose(jdq, acc, atol=1e-11 * max(1.0, np.abs(acc).max()))
        assert np.abs(J).max() > 0.1 and np.abs(acc).max() > 0.1  # not trivially zero


def _work(n, m, x, J, jdq, xd, vd, ad, dq):
    w = np.full(LAW.work_size(n), np.nan)
    T = LAW.input_offsets(n)[4]
    w[LAW.input_offsets(n)[1]:][:n] = dq
    w[T + T_M] = m
    w[T + T_X:T + T_X + m], w[T + T_JDQ:T + T_JDQ + m] = x, jdq
    w[T + T_XD:T + T_XD + m], w[T + T_VD:T + T_VD + m] = xd, vd
    w[T + T_AD:T + T_AD + m] = ad
    w[T + T_J:T + T_J + m * n] = J.ravel()
    return w


@pytest.mark.parametrize("n, m, lam", [(2, 2, 0.0), (2, 2, 0.05), (7, 3, 0.0), (7, 3, 0.02),
                                       (6, 1, 0.01)])
def test_kernel_is_the_damped_least_squares_law(rng, n, m, lam):
    """``τ = M̂ a + ĥ``, ``a = J⁺ r + (I − J⁺J)(−k_n ė)``, ``J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹``, in NumPy."""
    kp, kd, kn = rng.uniform(10, 100, 3), rng.uniform(1, 20, 3), rng.uniform(0, 5, n)
    g = LAW.pack({"kp": list(kp[:min(m, n)]) + [kp[-1]] * (n - min(m, n)),
                  "kd": list(kd[:min(m, n)]) + [kd[-1]] * (n - min(m, n)),
                  "kn": list(kn), "lam": lam}, n)
    for _ in range(10):
        A = rng.normal(size=(n, n))
        Mh, hh = A @ A.T + n * np.eye(n), rng.normal(0, 5, n)
        J = rng.normal(0, 0.5, (m, n))
        x, xd, vd, ad, jdq = rng.normal(size=(5, m))
        dq, de = rng.normal(size=(2, n))
        w = _work(n, m, x, J, jdq, xd, vd, ad, dq)
        out = np.full(n, np.nan)
        LAW.torque(0.0, np.zeros(n), de, np.zeros(n), np.empty(0), Mh, hh, g, w, out)
        r = ad - kd[:m] * (J @ dq - vd) - kp[:m] * (x - xd) - jdq
        Jp = J.T @ np.linalg.inv(J @ J.T + lam ** 2 * np.eye(m))
        a = Jp @ r + (np.eye(n) - Jp @ J) @ (-kn * de)
        np.testing.assert_allclose(out, Mh @ a + hh, rtol=1e-10, atol=1e-10)
        if lam == 0.0:  # the plain pseudo-inverse: the task acceleration is r exactly
            np.testing.assert_allclose(J @ a, r, atol=1e-10 * max(1.0, np.abs(r).max()))


def _accel(q, ad, de, lam):
    """The law's ``a`` (``M̂ = I``, ``ĥ = 0``) on the 2R arm at rest at ``q``, on the path."""
    arm = smcarm.robots.planar2r()
    dq = np.zeros(2)
    x, J, jdq = _kin(arm, q, dq)
    g = LAW.pack({"kp": 100.0, "kd": 20.0, "kn": 5.0, "lam": lam}, 2)
    w = _work(2, 2, x, J, jdq, x, np.zeros(2), ad, dq)
    a = np.full(2, np.nan)
    LAW.torque(0.0, np.zeros(2), de, np.zeros(2), np.empty(0), np.eye(2), np.zeros(2), g, w, a)
    return a, x, J


def test_damped_inverse_bounds_the_torque_at_a_singularity():
    """2R arm stretched out (``q2 = 0``, ``J`` of rank 1) and nearly so (``q2 = 10⁻³``), asked
    to accelerate along the arm (``r = ẍ_d``, 50 m/s²) and across it: with ``λ = 0.01`` m the
    acceleration is finite and within the documented ``‖a‖ ≤ ‖r‖/(2λ) + ‖k_n ė‖``; with
    ``λ = 0`` next to the singularity it is more than ten times that bound."""
    de = np.array([0.2, -0.1])
    lam = 0.01
    for q2 in (0.0, 1e-3):
        q = np.array([0.3, q2])
        _, x, J = _accel(q, np.zeros(2), de, lam)
        along = x / np.linalg.norm(x)
        for ad in (50.0 * along, 50.0 * np.array([-along[1], along[0]]) + 30.0 * along):
            a, _, _ = _accel(q, ad, de, lam)
            bound = np.linalg.norm(ad) / (2 * lam) + np.linalg.norm(5.0 * de)
            assert np.all(np.isfinite(a)) and np.linalg.norm(a) <= bound
            if q2 > 0.0:
                a0, _, _ = _accel(q, ad, de, 0.0)
                assert np.linalg.norm(a0) > 10 * bound   # the plain inverse: about ‖r‖/σ_min
    assert np.linalg.matrix_rank(_accel(np.array([0.3, 0.0]), np.zeros(2), de, lam)[2],
                                 tol=1e-12) == 1


def _task_of(p, q, dq, qdd):
    J = P2R.jacobian(q, p)
    Jd = P2R.jacobian_dot(q, dq, p)
    return (P2R.fk(q, p), np.einsum("kij,kj->ki", J, dq),
            np.einsum("kij,kj->ki", J, qdd) + np.einsum("kij,kj->ki", Jd, dq))


def test_closed_loop_task_error_identity_2r():
    """Exact model, no friction or disturbance, λ = 0, started off the path: at every sample
    ``ë_x + K_d ė_x + K_p e_x = 0``, with ``x, ẋ, ẍ`` of the plant's recorded state and of the
    reference from the 2R arm's NumPy kinematics (the plant's ``q̈``); sampled, at every
    control instant."""
    kp, kd = 400.0, 40.0
    base = _clean(smcarm.paper_scenario(1, "smc"), [0.05, -0.05])
    sc = base.with_law("tsctc", kp=kp, kd=kd, lam=0.0).with_sim(t_end=0.5)
    res = smcarm.simulate(sc)
    p = sc.plant.model.params
    x, dx, ddx = _task_of(p, res.q, res.dq, res.qdd)
    xr, dxr, ddxr = _task_of(p, res.q_ref, res.dq_ref, res.ddq_ref)
    ex, dex, ddex = x - xr, dx - dxr, ddx - ddxr
    resid = ddex + kd * dex + kp * ex
    assert np.abs(ex).max() > 5e-3 and np.abs(ddex).max() > 1.0
    np.testing.assert_allclose(resid, 0.0, atol=1e-10 * np.abs(ddex).max())
    assert np.abs(ex[-1]).max() < 1e-3 * np.abs(ex).max()
    # sampled every 2 ms, no sensor noise: the identity holds at every control instant
    res = smcarm.simulate(sc.with_sim(control_period=2e-3))
    ks = np.arange(0, len(res.t), 2)
    x, dx, ddx = _task_of(p, res.q[ks], res.dq[ks], res.qdd[ks])
    xr, dxr, ddxr = _task_of(p, res.q_ref[ks], res.dq_ref[ks], res.ddq_ref[ks])
    resid = (ddx - ddxr) + kd * (dx - dxr) + kp * (x - xr)
    np.testing.assert_allclose(resid, 0.0, atol=1e-10 * np.abs(ddx - ddxr).max())


@pytest.mark.parametrize("period", [0.0, 2e-3])
def test_runs_on_the_2r_arm(period):
    """The paper's case 2 (model 0.7 ×, friction, disturbance), continuous and sampled: the
    end effector stays on the circle (5 cm radius) to within 2 cm after 0.5 s (measured:
    13 mm, the model error's offset at ``K_p = 400``)."""
    sc = smcarm.paper_scenario(2, "smc").with_law("tsctc", kp=400.0, kd=40.0)
    res = smcarm.simulate(sc.with_sim(t_end=1.0, control_period=period))
    assert res.status == "ok"
    p = sc.plant.model.params
    ex = P2R.fk(res.q, p) - P2R.fk(res.q_ref, p)
    assert np.abs(ex[res.t > 0.5]).max() < 2e-2


@pytest.mark.parametrize("obs, gain", [("ndob", {"l": 50.0}), ("eso", {"omega0": 50.0})])
def test_runs_with_each_observer(obs, gain):
    """TS-CTC composed with each observer on case 2 (model 0.7 ×, friction, disturbance): the
    observer's estimate of the lumped disturbance takes the task error below the plain law's
    (measured at 0.5 s: e_x 1.0e-4 m with the NDOB, 2.4e-4 m with the ESO)."""
    base = smcarm.paper_scenario(2, "smc").with_law("tsctc", kp=400.0, kd=40.0)
    plain = smcarm.simulate(base.with_sim(t_end=0.5, window=(0.1, 0.5))).metrics()
    sc = base.with_law(f"tsctc+{obs}", **base.gains_input, **gain)
    res = smcarm.simulate(sc.with_sim(t_end=0.5, window=(0.1, 0.5)))
    assert res.status == "ok"
    m = res.metrics()
    assert m["e_x"] < 0.5 * plain["e_x"] and m["e_y"] < 0.5 * plain["e_y"]


def test_monte_carlo_campaign(tmp_path):
    """A two-draw campaign of paper-case2-montecarlo with TS-CTC in place of the paper's laws:
    one row per draw, each ok."""
    import csv

    from smcarm.studies.montecarlo import run_campaign

    text = shipped_path("paper-case2-montecarlo").read_text()
    head, rest = text.split("[laws.ctc]")
    text = (head + "[laws.tsctc]\nkp = 400.0\nkd = 40.0\n\n" + rest[rest.index("[random]"):])
    text = text.replace("t_end = 15.0", "t_end = 0.3").replace("window = [1.0, 15.0]",
                                                              "window = [0.1, 0.3]")
    f = tmp_path / "mc.toml"
    f.write_text(text)
    run_campaign(f, tmp_path / "out", runs=2, seed=1, progress=False, figures=False)
    with open(tmp_path / "out" / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["law"], r["label"]) for r in rows] == [("tsctc", "TS-CTC")] * 2
    assert all(r["status"] == "ok" and float(r["e_x"]) < 0.02 for r in rows), rows


@pytest.mark.parametrize("name", ["ur5-circle", "panda-joint-sine"])
def test_runs_on_urdf_arms(name):
    """UR5 on its circle (task-space reference) and the redundant Panda on a joint-space
    reference (the law tracks that reference's end-effector path), continuous and sampled,
    short runs with the scenario's model error, friction and disturbance: within 2 cm of the
    path over 0.1 s (measured: 0.21 cm on UR5, 1.0 cm on Panda, which starts at rest while its
    reference moves)."""
    pytest.importorskip("pinocchio")
    base = next(iter(smcarm.load_scenarios(shipped_path(name))))
    sc = base.with_law("tsctc", kp=400.0, kd=40.0, kn=10.0)
    for period in (0.0, 2e-3):
        res = smcarm.simulate(sc.with_sim(t_end=0.1, control_period=period))
        assert res.status == "ok" and np.all(np.isfinite(res.tau))
        kin = [np.array([_kin(sc.plant.model, q, np.zeros(sc.n))[0] for q in qs])
               for qs in (res.q, res.q_ref)]
        assert np.abs(kin[0] - kin[1]).max() < 0.02


def test_model_without_kinematics_is_refused():
    sc = smcarm.paper_scenario(1, "smc").with_law("tsctc", kp=400.0, kd=40.0)
    bare = dataclasses.replace(sc.nominal, kinematics=None)
    with pytest.raises(smcarm.ScenarioError, match="no end-effector kinematics"):
        smcarm.simulate(dataclasses.replace(sc, nominal=bare).with_sim(t_end=0.01))


def test_bench_default_suite_starts_it():
    """On each scenario of ``smcarm bench``'s default suite, TS-CTC starts by the rule of every
    law (rules 2: the geometric middle of each tuned gain's range) and its model has
    kinematics."""
    pytest.importorskip("pinocchio")
    from smcarm.engine.prepare import law_parameters
    from smcarm.scenario import scenarios_from_dict
    from smcarm.studies.bench.suite import load_suite, track_document

    suite = load_suite()
    for track in [t for t in suite.tracks if t.name.endswith("/ideal")]:
        (sc,) = scenarios_from_dict(track_document(track, LAW, suite))
        lo, hi = next(p.tune for p in LAW.params if p.name == "kp")
        assert sc.law.key == "tsctc" and sc.gains_input["kp"] == pytest.approx((lo * hi) ** 0.5)
        assert law_parameters(sc.law, sc.nominal).shape[0] > sc.nominal.params.shape[0]


@pytest.mark.slow  # 10 s warm, 15 s cold: the Python-path loop and the controller's compile
def test_python_path_and_real_loop_controller_agree_with_the_compiled_loop():
    """The URDF 2R arm with Pinocchio's kernels (the Python-path loop) gives the compiled loop's
    torques; ``smcarm.Controller`` gives the sampled loop's first torque."""
    pytest.importorskip("pinocchio")
    from smcarm.controller import Controller
    from smcarm.robots.urdf import pinocchio_dynamics

    sc = next(iter(smcarm.load_scenarios(shipped_path("paper-case1-urdf"))))
    sc = sc.with_law("tsctc", kp=400.0, kd=40.0).with_sim(t_end=0.02)
    res = smcarm.simulate(sc)
    slow = dataclasses.replace(
        sc, plant=dataclasses.replace(sc.plant, model=pinocchio_dynamics(sc.plant.model)),
        nominal=pinocchio_dynamics(sc.nominal))
    np.testing.assert_allclose(smcarm.simulate(slow).tau, res.tau, rtol=0,
                               atol=1e-12 * np.abs(res.tau).max())
    sampled = smcarm.simulate(sc.with_sim(control_period=1e-3))
    ctl = Controller(sc.law, sc.gains, sc.nominal, 1e-3)
    ctl.reset(sampled.q[0], 0.0)
    q, dq, ddq = sc.reference.sample(sampled.t[:1])
    tau = ctl.update(0.0, sampled.q[0], sampled.dq[0], q[0], dq[0], ddq[0])
    np.testing.assert_allclose(tau, sampled.tau[0], rtol=1e-12)


def test_task_input_declaration_and_check():
    """``"task"`` must be the last input (not with ``"coriolis"``), and ``smcarm controllers
    --check tsctc`` passes (n = 2, 6, 7, bounds checking, no allocation)."""
    from smcarm.laws.base import ControlLaw, no_states
    from smcarm.laws.check import check_law

    for bad in (("task", "q"), ("coriolis", "task"), ("task", "coriolis")):
        with pytest.raises(ValueError, match="must be the last"):
            ControlLaw("x", "X", (), (), LAW.torque, no_states, inputs=bad)
    report = check_law("tsctc", samples=3)
    assert report.ok, report.problems


_PRISMATIC_URDF = """<?xml version="1.0"?>
<robot name="rpr">
  <link name="base"/>
  <link name="l1"><inertial><mass value="1.0"/><origin xyz="0.1 0 0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="l2"><inertial><mass value="0.8"/><origin xyz="0 0.05 0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="l3"><inertial><mass value="0.5"/><origin xyz="0 0 0.1"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0 0" rpy="0.3 -0.2 0.5"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="10" velocity="5"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0 0.1 0.05" rpy="0 0.4 0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/></joint>
  <joint name="jt" type="fixed"><parent link="l3"/><child link="tool"/>
    <origin xyz="0.05 0.02 0.2" rpy="0.1 0.2 0.3"/></joint>
</robot>
"""


def test_prismatic_joint_kinematics_against_pinocchio(tmp_path, rng):
    """A revolute–prismatic–revolute arm with tilted joint frames and a fixed tool frame: the
    prismatic joint's terms (``ȯ += z q̇``, ``ö += 2 ω × z q̇``) against Pinocchio."""
    pin = pytest.importorskip("pinocchio")
    from smcarm.robots.urdf import info, urdf_model

    path = tmp_path / "rpr.urdf"
    path.write_text(_PRISMATIC_URDF)
    model = urdf_model(urdf=path, end_effector="tool", gravity=[0.0, 0.0, -9.81])
    be = info(model).backend
    pm, d = be.model, be.model.createData()
    LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for _ in range(5):
        q, dq = rng.uniform(-1, 1, 3), rng.normal(0, 2, 3)
        x, J, jdq = _kin(model, q, dq)
        pin.framesForwardKinematics(pm, d, q)
        np.testing.assert_allclose(x, d.oMf[be.fid].translation, atol=1e-12)
        np.testing.assert_allclose(J, pin.computeFrameJacobian(pm, d, q, be.fid, LWA)[:3],
                                   atol=1e-12)
        pin.forwardKinematics(pm, d, q, dq, np.zeros(3))
        acc = pin.getFrameClassicalAcceleration(pm, d, be.fid, LWA).linear
        np.testing.assert_allclose(jdq, acc, atol=1e-11 * max(1.0, np.abs(acc).max()))
        assert np.abs(jdq).max() > 0.1

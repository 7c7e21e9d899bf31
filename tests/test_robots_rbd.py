"""Compiled rigid-body dynamics (models/rbd.py) against Pinocchio's CRBA, nonLinearEffects and
ABA."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")
from smcarm.robots import rbd  # noqa: E402
from smcarm.robots.urdf import (  # noqa: E402
    example_robot_data_dir,
    info,
    scale_links,
    urdf_model,
)

ROBOTS = ("planar2r-urdf", "ur5", "panda", "kinova")


def _configuration(model, q):
    """Pinocchio's configuration of joint angles/positions ``q`` (cos, sin for unbounded)."""
    out = np.empty(model.nq)
    for j in range(1, model.njoints):
        jm = model.joints[j]
        if jm.nq == 2:
            out[jm.idx_q], out[jm.idx_q + 1] = np.cos(q[jm.idx_v]), np.sin(q[jm.idx_v])
        else:
            out[jm.idx_q] = q[jm.idx_v]
    return out


def _reference(model, data, q, dq):
    qp = _configuration(model, q)
    M = np.array(pin.crba(model, data, qp))
    M = np.triu(M) + np.triu(M, 1).T  # Pinocchio fills the upper triangle
    return M, np.array(pin.nonLinearEffects(model, data, qp, dq))


def _compiled(p, q, dq):
    n = len(q)
    M, b = np.full((n, n), np.nan), np.full(n, np.nan)  # every entry must be written
    rbd.mass_matrix(q, p, M)
    rbd.bias(q, dq, p, b)
    return M, b


def name_of(model) -> str:
    return f"{model.name} ({model.nv} joints)"


def _assert_matches(model, p, rng, states=25, spread=3.0):
    """M, the bias and the forward dynamics of the packed ``p`` against Pinocchio's CRBA,
    nonLinearEffects and ABA at random states."""
    data = model.createData()
    n = model.nv
    for _ in range(states):
        q, dq = rng.uniform(-spread, spread, n), rng.uniform(-spread, spread, n)
        M, b = _compiled(p, q, dq)
        Mr, br = _reference(model, data, q, dq)
        assert np.all(np.isfinite(M)) and np.all(np.isfinite(b))
        assert np.abs(M - Mr).max() <= 1e-12 * np.linalg.norm(Mr)
        assert np.abs(b - br).max() <= 1e-12 * max(np.linalg.norm(br), 1.0)
        np.testing.assert_array_equal(M, M.T)
        # forward dynamics (the articulated-body algorithm) against pin.aba, into NaN
        tau = rng.uniform(-spread, spread, n) * max(np.abs(br).max(), 1.0)
        qdd = np.full(n, np.nan)
        rbd.forward_dynamics(q, dq, tau, p, qdd)
        ref = np.array(pin.aba(model, data, _configuration(model, q), dq, tau))
        assert np.abs(qdd - ref).max() <= 1e-12 * max(np.linalg.norm(ref), 1.0), name_of(model)


@pytest.mark.parametrize("name", ROBOTS)
def test_kernels_equal_pinocchio(name, rng):
    """M and C q̇ + G equal pin.crba (symmetrised) and pin.nonLinearEffects to 1e-12 of their
    norm at random states, on the four shipped arms (Kinova: three continuous joints)."""
    m = urdf_model(name=name)
    assert m.compiled and m.mass_matrix_kernel is rbd.mass_matrix
    pm = info(m).backend.model
    if name == "kinova":
        assert pm.nq == 9 and pm.nv == 6  # the continuous joints are (cos, sin) in Pinocchio
    _assert_matches(pm, m.params, rng)


def _random_tree(rng):
    """A branched tree with every supported joint type, random placements and inertias."""
    model = pin.Model()
    axis = rng.normal(size=3)
    joints = [pin.JointModelRX(), pin.JointModelRY(), pin.JointModelRZ(),
              pin.JointModelPX(), pin.JointModelPY(), pin.JointModelPZ(),
              pin.JointModelRevoluteUnaligned(axis / np.linalg.norm(axis)),
              pin.JointModelPrismaticUnaligned(np.array([0.0, 0.6, 0.8])),
              pin.JointModelRUBX(), pin.JointModelRUBZ(),
              pin.JointModelRUBY()]
    # depth-first numbering (as the URDF parser makes it, and as Pinocchio's CRBA needs):
    # branches off joints 1 and 2, and a second chain from the base
    parents = [0, 1, 2, 3, 2, 5, 1, 7, 8, 0, 10]
    for k, (jm, parent) in enumerate(zip(joints, parents, strict=True)):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.3)
        jid = model.addJoint(parent, jm, placement, f"j{k}")
        L = rng.normal(size=(3, 3))
        inertia = pin.Inertia(rng.uniform(0.5, 3.0), rng.normal(size=3) * 0.2,
                              L @ L.T + 0.1 * np.eye(3))
        model.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
    model.gravity = pin.Motion(np.array([0.3, -0.2, -9.81]), np.zeros(3))
    return model


def test_branched_tree_with_every_joint_type(rng):
    """A branched tree of revolute, prismatic, unaligned and unbounded (continuous) joints
    equals Pinocchio."""
    model = _random_tree(rng)
    p = rbd.pack(model)
    assert p[0] == model.nv == 11
    roots = [i for i in range(11) if p[rbd.layout(11)[2] + rbd.N_JOINT * i] == -1.0]
    assert roots == [0, 9]                        # two chains hang from the base
    _assert_matches(model, p, rng)


def test_unsupported_joint_refused():
    model = pin.Model()
    model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    with pytest.raises(ValueError, match="ball"):
        rbd.pack(model)


def test_parameter_layout_and_gravity(rng):
    """The inertial entries are Pinocchio's dynamic parameters; gravity is in the vector."""
    m = urdf_model(name="ur5")
    pm = info(m).backend.model
    i0, g, s = rbd.layout(6)
    assert m.inertial_index == tuple(range(i0, g)) and len(m.params) == s + rbd.N_JOINT * 6
    for j in range(6):
        np.testing.assert_array_equal(m.params[i0 + 10 * j:i0 + 10 * (j + 1)],
                                      pm.inertias[j + 1].toDynamicParameters())
    np.testing.assert_array_equal(m.params[g:g + 3], [0.0, 0.0, -9.81])
    # zero gravity leaves only C q̇: bias at rest is zero
    p = m.params.copy()
    p[g:g + 3] = 0.0
    _, b = _compiled(p, rng.uniform(-2, 2, 6), np.zeros(6))
    np.testing.assert_array_equal(b, 0.0)


@pytest.mark.parametrize("name", ["ur5", "kinova"])
def test_scaled_parameters_scale_exactly(name, rng):
    m = urdf_model(name=name)
    s = m.scaled(0.7)
    for _ in range(5):
        q, dq = rng.uniform(-2, 2, m.n), rng.uniform(-2, 2, m.n)
        M, b = _compiled(m.params, q, dq)
        Ms, bs = _compiled(s.params, q, dq)
        np.testing.assert_allclose(Ms, 0.7 * M, rtol=1e-13, atol=1e-15 * np.abs(M).max())
        np.testing.assert_allclose(bs, 0.7 * b, rtol=1e-13, atol=1e-14 * np.abs(b).max())


def test_per_link_scaling_equals_pinocchio(rng):
    """scale_links on the vector equals Pinocchio with the same bodies' inertias scaled."""
    m = urdf_model(name="panda")
    scales = rng.uniform(0.5, 1.5, 7)
    scaled = scale_links(m, scales)
    pm = pin.Model(info(m).backend.model)
    for j in range(1, pm.njoints):
        pm.inertias[j] = pin.Inertia.FromDynamicParameters(
            scales[j - 1] * pm.inertias[j].toDynamicParameters())
    _assert_matches(pm, scaled.params, rng, states=20)
    M0, _ = _compiled(m.params, np.zeros(7), np.zeros(7))
    M1, _ = _compiled(scaled.params, np.zeros(7), np.zeros(7))
    assert not np.allclose(M0, M1)


# ---- branched trees from example-robot-data: every entry of M is written ---------------------

#: Branched robots of example-robot-data (its wheel's URDF files, read offline; no meshes): the
#: Allegro hand (four fingers on the palm) and Baxter (head and two arms on the torso, each arm
#: ending in a two-finger gripper).
BRANCHED = {"allegro": "allegro_hand_description/urdf/allegro_right_hand.urdf",
            "baxter": "baxter_description/urdf/baxter.urdf"}


def _erd(name):
    return urdf_model(urdf=example_robot_data_dir() / BRANCHED[name])


@pytest.mark.parametrize("name", sorted(BRANCHED))
def test_branched_robots_equal_pinocchio(name, rng):
    """On the Allegro hand (16 joints, 4 chains) and Baxter (19 joints, 3 chains, branching
    again at each gripper), M written into a NaN-filled buffer has every entry, the entries
    between bodies on different branches zero, and M and C q̇ + G equal pin.crba (upper
    triangle mirrored) and pin.nonLinearEffects to 1e-12 at random states."""
    m = _erd(name)
    pm = info(m).backend.model
    parents = [pm.parents[j] for j in range(1, pm.njoints)]
    assert parents.count(0) >= 3                   # several chains hang from the base
    _assert_matches(pm, m.params, rng, states=15)
    M, _ = _compiled(m.params, rng.uniform(-1, 1, m.n), np.zeros(m.n))

    def chain(j):                                  # j and its ancestors (Pinocchio numbering)
        out = set()
        while j > 0:
            out.add(j)
            j = pm.parents[j]
        return out

    apart = [(i, j) for i in range(m.n) for j in range(m.n)
             if i + 1 not in chain(j + 1) and j + 1 not in chain(i + 1)]
    assert len(apart) > m.n                        # many pairs on different branches
    assert all(M[i, j] == 0.0 for i, j in apart)


def test_kernels_overwrite_stale_buffers(rng):
    """A buffer holding an earlier matrix (as the loop's reused buffers do) is overwritten
    entirely: the random branched tree's M equals Pinocchio after a call into garbage."""
    model = _random_tree(rng)
    p = rbd.pack(model)
    q, dq = rng.uniform(-2, 2, 11), rng.uniform(-2, 2, 11)
    M = rng.normal(size=(11, 11)) * 1e3
    b = rng.normal(size=11) * 1e3
    rbd.mass_matrix(q, p, M)
    rbd.bias(q, dq, p, b)
    Mr, br = _reference(model, model.createData(), q, dq)
    assert np.abs(M - Mr).max() <= 1e-12 * np.linalg.norm(Mr)
    assert np.abs(b - br).max() <= 1e-12 * max(np.linalg.norm(br), 1.0)


def test_ctc_closed_loop_on_the_allegro_hand():
    """A CTC with the exact model on the Allegro hand: the error obeys ë + kd ė + kp e = 0, so
    from e(0) = 0, ė(0) = −A ω it is e(t) = −A ω t exp(−ω0 t) (critically damped, kp = ω0²,
    kd = 2 ω0). The simulated error equals that closed form to 1e-10 rad over 1 s (with M's
    cross-branch entries left as the buffers held them, the run diverged at t = 0)."""
    import smcarm
    from smcarm.scenario.loader import scenarios_from_dict

    n, amp, w0 = 16, 0.2, 20.0
    offset = [0.0, 0.7, 0.8, 0.7, 0.8, 0.5, 0.7, 0.8, 0.0, 0.7, 0.8, 0.7, 0.0, 0.7, 0.8, 0.7]
    doc = {"robot": {"urdf": str(example_robot_data_dir() / BRANCHED["allegro"])},
           "reference": {"type": "joint_sine", "offset": offset,
                         "sine": [{"amplitude": [amp] * n, "frequency": [1.0] * n}]},
           "simulation": {"t_end": 1.0, "dt": 1e-3},
           "laws": {"ctc": {"kp": w0 ** 2, "kd": 2 * w0}}}
    (sc,) = scenarios_from_dict(doc)
    # freed blocks of the loop's buffer sizes, full of 1e30: the loop's np.empty buffers then
    # start with garbage (a fresh process hands out zeroed pages, which hid the fault)
    junk = [np.full(k, 1e30) for k in range(200, 400)]
    del junk
    r = smcarm.simulate(sc)
    assert r.status == "ok"
    omega = 1.0                                    # joint_sine frequencies are in rad/s
    closed_form = -amp * omega * r.t * np.exp(-w0 * r.t)
    assert np.abs((r.q - r.q_ref) - closed_form[:, None]).max() < 1e-10


def test_wrong_length_is_refused_not_walked():
    """A 3-vector on the 6-joint UR5 raises ValueError from the compiled kernels (before, the
    CRBA's parent walk read parents from the wrong entries and never ended). Run in a child
    process with a timeout, so that a hang fails the test instead of stopping the suite."""
    code = textwrap.dedent("""
        import numpy as np
        from smcarm.robots import rbd
        from smcarm.robots.urdf import urdf_model
        p = urdf_model(name="ur5").params
        calls = {"mass_matrix": lambda q: rbd.mass_matrix(q, p, np.empty((len(q), len(q)))),
                 "bias": lambda q: rbd.bias(q, q, p, np.empty(len(q)))}
        for name, f in calls.items():
            for k in (1, 3, 5, 7):
                try:
                    f(np.full(k, 0.3))
                except ValueError as err:
                    assert "model's n" in str(err), err
                else:
                    raise SystemExit(f"{name} accepted {k} entries")
        print("refused")
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0 and p.stdout.strip() == "refused", p.stderr[-2000:]


def test_planar2r_kernels_refuse_other_lengths():
    """The closed-form 2R kernels refuse a 1- or 3-vector (before, a 1-vector read past its end
    and gave garbage torques)."""
    from smcarm.robots.planar2r import bias_kernel, mass_matrix_kernel, planar2r

    p = planar2r().params
    for k in (1, 3):
        q = np.full(k, 0.2)
        with pytest.raises(ValueError, match="2 entries"):
            mass_matrix_kernel(q, p, np.empty((2, 2)))
        with pytest.raises(ValueError, match="2 entries"):
            bias_kernel(q, q, p, np.empty(2))
    M = np.full((2, 2), np.nan)
    mass_matrix_kernel(np.array([0.1, 0.5]), p, M)
    assert np.all(np.isfinite(M))


def test_forward_dynamics_refuses_other_lengths():
    """The ABA kernel refuses a torque whose length is not the model's n."""
    p = urdf_model(name="ur5").params
    q = np.zeros(6)
    with pytest.raises(ValueError, match="model's n"):
        rbd.forward_dynamics(q, q, np.zeros(5), p, np.empty(6))


def test_robot_model_forward_dynamics_solves_the_plant_equation(rng):
    """``RobotModel.forward_dynamics`` (the registered kernel: ABA on a URDF arm, the closed
    form on the 2R arm) equals ``M⁻¹ (τ − h)`` by NumPy's solve."""
    from smcarm.robots.planar2r import planar2r

    for m in (urdf_model(name="panda"), planar2r()):
        for _ in range(5):
            q, dq, tau = (rng.uniform(-2, 2, m.n) for _ in range(3))
            ref = np.linalg.solve(m.mass_matrix(q), tau - m.bias(q, dq))
            got = m.forward_dynamics(q, dq, tau)
            assert np.abs(got - ref).max() <= 1e-12 * max(np.linalg.norm(ref), 1.0)

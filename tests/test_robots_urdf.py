"""URDF models through Pinocchio (models/urdf.py): closed-form agreement and model identities."""

from __future__ import annotations

import numpy as np
import pytest

import smcarm
from smcarm.robots.planar2r import planar2r

pin = pytest.importorskip("pinocchio")
from smcarm.robots.urdf import scale_links, urdf_model  # noqa: E402


@pytest.fixture(scope="module")
def robots():
    return {name: urdf_model(name=name) for name in ("ur5", "panda", "planar2r-urdf")}


def _state(rng, n, spread=2.0):
    return rng.uniform(-spread, spread, n), rng.uniform(-spread, spread, n)


def test_paper_arm_urdf_matches_closed_form(robots, rng):
    """M, C q̇ and G of the shipped URDF equal the closed form to 1e-10 at random states."""
    u, c = robots["planar2r-urdf"], planar2r()
    for _ in range(50):
        q, dq = _state(rng, 2, 3.0)
        np.testing.assert_allclose(u.mass_matrix(q), c.mass_matrix(q), atol=1e-10, rtol=0)
        np.testing.assert_allclose(u.gravity(q), c.gravity(q), atol=1e-10, rtol=0)
        cq = u.bias(q, dq) - u.gravity(q)
        np.testing.assert_allclose(cq, c.bias(q, dq) - c.gravity(q), atol=1e-10, rtol=0)
        np.testing.assert_allclose(u.fk(q), c.fk(q, c.params), atol=1e-12)
        np.testing.assert_allclose(u.jacobian(q), c.jacobian(q, c.params), atol=1e-12)
        np.testing.assert_allclose(u.jacobian_dot(q, dq), c.jacobian_dot(q, dq, c.params),
                                   atol=1e-12)


@pytest.mark.parametrize("name,n", [("ur5", 6), ("panda", 7)])
def test_identities(robots, rng, name, n):
    """M symmetric positive definite; Ṁ − 2C skew-symmetric with Ṁ by central differences;
    bias = C q̇ + G; Pinocchio's C agrees with the bias."""
    m = robots[name]
    assert m.n == n and m.task_labels == ("x", "y", "z") and m.compiled
    for _ in range(10):
        q, dq = _state(rng, n, 1.5)
        M = m.mass_matrix(q)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0
        h = 1e-6
        Mdot = (m.mass_matrix(q + h * dq) - m.mass_matrix(q - h * dq)) / (2 * h)
        C = m.coriolis_matrix(q, dq, m.params)
        S = Mdot - 2 * C
        np.testing.assert_allclose(S, -S.T, atol=1e-7 * max(1.0, np.abs(Mdot).max()))
        np.testing.assert_allclose(m.bias(q, dq), C @ dq + m.gravity(q), atol=1e-10)
        # the Jacobian is the derivative of fk, J̇ that of J
        Jfd = (m.fk(q + h * dq) - m.fk(q - h * dq)) / (2 * h)
        np.testing.assert_allclose(m.jacobian(q) @ dq, Jfd, atol=1e-8)
        Jd = (m.jacobian(q + h * dq) - m.jacobian(q - h * dq)) / (2 * h)
        np.testing.assert_allclose(m.jacobian_dot(q, dq), Jd, atol=1e-7)


def test_panda_fingers_locked(robots):
    assert robots["panda"].joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))


def test_scaling_is_linear(robots, rng):
    """Global scale multiplies M and the bias; per-link scaling changes each body alone."""
    m = robots["ur5"]
    q, dq = _state(rng, 6)
    s = m.scaled(0.7)
    np.testing.assert_allclose(s.mass_matrix(q), 0.7 * m.mass_matrix(q), rtol=1e-12,
                               atol=1e-14)
    np.testing.assert_allclose(s.bias(q, dq), 0.7 * m.bias(q, dq), rtol=1e-12, atol=1e-12)
    same = scale_links(m, np.full(6, 0.7))
    np.testing.assert_allclose(same.mass_matrix(q), s.mass_matrix(q), rtol=1e-12, atol=1e-14)
    last = scale_links(m, np.array([1, 1, 1, 1, 1, 2.0]))
    assert not np.allclose(last.mass_matrix(q), m.mass_matrix(q))
    # doubling the last body adds exactly that body's contribution once more
    half = scale_links(m, np.array([1, 1, 1, 1, 1, 1.5]))
    np.testing.assert_allclose(last.mass_matrix(q) - m.mass_matrix(q),
                               2 * (half.mass_matrix(q) - m.mass_matrix(q)), atol=1e-12)


def test_errors(tmp_path):
    with pytest.raises(smcarm.ScenarioError, match="robot.name.*unknown robot 'ur55'"):
        urdf_model(name="ur55")
    with pytest.raises(smcarm.ScenarioError, match="robot.urdf.*not found"):
        urdf_model(tmp_path / "none.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot>")
    with pytest.raises(smcarm.ScenarioError, match="robot.urdf.*invalid URDF"):
        urdf_model(bad)
    with pytest.raises(smcarm.ScenarioError, match="robot.joints.*no joint 'foo'"):
        urdf_model(name="ur5", joints=["foo"])
    with pytest.raises(smcarm.ScenarioError, match="robot.end_effector"):
        urdf_model(name="ur5", end_effector="nope")


def test_continuous_joints_map_to_pinocchio(rng):
    """Kinova: q is the angle of its continuous joints; fk and the Jacobian agree with
    Pinocchio at (cos q, sin q), J is fk's derivative, and the limits come from the URDF."""
    from smcarm.robots.urdf import info

    m = urdf_model(name="kinova")
    be = info(m).backend
    assert be.model.nq == 9 and m.n == 6
    assert list(be.continuous) == [True, False, False, True, False, True]
    q, dq = rng.uniform(-3, 3, 6), rng.uniform(-1, 1, 6)
    qp = be.configuration(q)
    np.testing.assert_allclose(qp[[0, 1]], [np.cos(q[0]), np.sin(q[0])])
    pin.forwardKinematics(be.model, be.kin, qp)
    pos = pin.updateFramePlacement(be.model, be.kin, be.fid).translation
    np.testing.assert_allclose(m.fk(q), pos, atol=1e-14)
    h = 1e-6
    np.testing.assert_allclose(m.jacobian(q) @ dq, (m.fk(q + h * dq) - m.fk(q - h * dq)) / (2 * h),
                               atol=1e-8)
    # q and q + 2 pi are the same configuration of a continuous joint
    q2 = q.copy()
    q2[3] += 2 * np.pi
    np.testing.assert_allclose(m.mass_matrix(q2), m.mass_matrix(q), atol=1e-12)
    np.testing.assert_array_equal(m.torque_limit, [40, 80, 40, 20, 20, 20])
    np.testing.assert_allclose(m.velocity_limit[:3], 0.628318530718)
    lo = info(m).lower
    assert np.isinf(lo[[0, 3, 5]]).all() and lo[1] == pytest.approx(0.820304748437)


def test_refused_joints_are_named(tmp_path):
    """A planar joint is refused with its name and type."""
    f = tmp_path / "planar.urdf"
    f.write_text("""<robot name="p">
  <link name="base"/>
  <link name="a"><inertial><mass value="1"/><origin xyz="0 0 0"/>
    <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <joint name="slider" type="planar"><parent link="base"/><child link="a"/>
    <axis xyz="0 0 1"/></joint>
</robot>""")
    with pytest.raises(smcarm.errors.ScenarioError, match="slider") as err:
        urdf_model(urdf=f)
    assert "JointModelPlanar" in str(err.value) and err.value.field == "robot.joints"


def test_limits_in_the_model(robots):
    np.testing.assert_array_equal(robots["panda"].torque_limit, [87, 87, 87, 87, 12, 12, 12])
    np.testing.assert_array_equal(robots["ur5"].velocity_limit, [3.15] * 3 + [3.2] * 3)


@pytest.mark.parametrize("name", ["ur5", "kinova"])
def test_fk_of_many_rows_is_pinocchio_row_by_row(robots, rng, name):
    """fk over rows (a run's records, by the compiled kinematic tree) equals Pinocchio called
    on each row's configuration to 1e-14 m, and its Pinocchio reference (``fk.pinocchio``)
    equals it bit for bit (without a continuous joint the configuration is the row itself,
    taken without a call)."""
    from smcarm.robots.urdf import info

    m = robots.get(name) or urdf_model(name=name)
    be = info(m).backend
    q = rng.uniform(-3, 3, (2, 40, m.n))
    want = np.empty((2, 40, 3))
    for k in np.ndindex(2, 40):
        pin.forwardKinematics(be.model, be.kin, be.configuration(q[k]))
        want[k] = pin.updateFramePlacement(be.model, be.kin, be.fid).translation
    assert m.fk.pinocchio(q).tobytes() == want.tobytes()
    got = m.fk(q)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)

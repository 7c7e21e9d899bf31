"""URDF models through Pinocchio (models/urdf.py): closed-form agreement and model identities."""

from __future__ import annotations

import numpy as np
import pytest

import smcarm
from smcarm.models.planar2r import planar2r

pin = pytest.importorskip("pinocchio")
from smcarm.models.urdf import scale_links, urdf_model  # noqa: E402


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

"""n-joint references: joint sines, quintic via points, 3-D paths through DLS inverse kinematics."""

from __future__ import annotations

import numpy as np
import pytest

import smcarm
from smcarm.scenario.references import Circle3D, IKReference, JointSine, Line3D, Quintic

T = np.linspace(0.3, 2.7, 2401)


def _fd_consistent(ref, atol, d=1e-5, knots=()):
    """Central differences over ±d around every sample (truncation O(d²), round-off O(ε/d));
    samples within d of a knot, where the third derivative jumps, are left out."""
    q, dq, ddq = ref.sample(T)
    qp, dqp, _ = ref.sample(T + d)
    qm, dqm, _ = ref.sample(T - d)
    ok = np.ones(len(T), bool)
    for tk in knots:
        ok &= np.abs(T - tk) > 1.5 * d
    np.testing.assert_allclose(((qp - qm) / (2 * d))[ok], dq[ok], rtol=0, atol=atol)
    np.testing.assert_allclose(((dqp - dqm) / (2 * d))[ok], ddq[ok], rtol=0, atol=atol)
    return q, dq, ddq


def test_joint_sine():
    r = JointSine(np.array([0.1, -0.2]), np.array([[0.5, 0.3]]), np.array([[1.0, 2.0]]),
                  np.array([[0.0, 0.4]]))
    q, _, _ = _fd_consistent(r, 1e-8)
    np.testing.assert_allclose(q[:, 1], -0.2 + 0.3 * np.sin(2 * T + 0.4))


def test_quintic_via_points():
    r = Quintic(np.array([0.5, 1.5, 2.5]), np.array([[0.0, 1.0], [1.0, 0.5], [0.5, 0.5]]))
    q, dq, ddq = _fd_consistent(r, 1e-7, knots=r.times)
    for tk, pk in zip(r.times, r.points, strict=True):
        np.testing.assert_allclose(r.sample(tk)[0][0], pk, atol=1e-14)
    np.testing.assert_array_equal(r.sample([0.0, 3.0])[1], 0.0)  # at rest outside
    with pytest.raises(smcarm.ScenarioError, match="increasing"):
        Quintic(np.array([1.0, 0.5]), np.zeros((2, 2)))


def test_paths_3d_derivatives():
    for p in (Circle3D(np.zeros(3), 0.1, np.array([1.0, 0.0, 1.0]), 1.3, 0.2),
              Line3D(np.zeros(3), np.array([0.1, 0.2, -0.1]), 0.7)):
        x, dx, ddx = p.position(T), p.velocity(T), p.acceleration(T)
        np.testing.assert_allclose(np.gradient(x, T, axis=0)[2:-2], dx[2:-2], atol=1e-6)
        np.testing.assert_allclose(np.gradient(dx, T, axis=0)[2:-2], ddx[2:-2], atol=1e-6)
    c = Circle3D(np.zeros(3), 0.1, np.array([1.0, 0.0, 1.0]))
    np.testing.assert_allclose(np.linalg.norm(c.position(T), axis=1), 0.1)
    np.testing.assert_allclose(c.position(T) @ np.array([1.0, 0.0, 1.0]), 0.0, atol=1e-15)


pin = pytest.importorskip("pinocchio")
from smcarm.robots.urdf import urdf_model  # noqa: E402

Q_UR5 = np.array([0.0, -1.2, 1.5, -1.9, -1.57, 0.0])


@pytest.fixture(scope="module")
def ur5():
    return urdf_model(name="ur5")


def test_ik_reference_on_ur5(ur5):
    """fk(q_ref) = x_ref, held joints stay at q_init, q̇_ref, q̈_ref match finite differences."""
    x0 = ur5.fk(Q_UR5)
    ref = IKReference(ur5, Circle3D(x0 - [0.1, 0, 0], 0.1, np.array([0, 0, 1.0])), Q_UR5)
    q, dq, ddq = _fd_consistent(ref, 1e-6)
    np.testing.assert_allclose(ur5.fk(q), ref.task(T), atol=1e-11)
    np.testing.assert_array_equal(q[:, 3:], np.broadcast_to(Q_UR5[3:], (len(T), 3)))
    # any order of times gives the same samples
    perm = np.random.default_rng(0).permutation(len(T))
    np.testing.assert_allclose(ref.sample(T[perm])[0], q[perm], atol=1e-10)


def test_ik_outside_workspace_names_time(ur5):
    ref = IKReference(ur5, Line3D(ur5.fk(Q_UR5), np.array([2.0, 0.0, 0.3]), 1.0), Q_UR5)
    with pytest.raises(smcarm.ScenarioError, match=r"did not converge at t = .* outside the "
                                                   r"workspace"):
        ref.sample(np.linspace(0.0, 3.0, 301))


def test_joint_limit_names_time_and_joint():
    from smcarm.scenario.references import LimitChecked

    panda = urdf_model(name="panda")
    r = LimitChecked(panda, JointSine(np.zeros(7), np.array([[0, 0, 0, 0.5, 0, 0, 0]]),
                                      np.ones((1, 7)), np.zeros((1, 7))))
    with pytest.raises(smcarm.ScenarioError, match=r"joint 4 \(panda_joint4\) at t = 0"):
        r.sample(np.linspace(0, 1, 11))

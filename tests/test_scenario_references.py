"""Kinematics of the 2R arm and joint references (references.py) against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from smcarm.errors import ScenarioError
from smcarm.robots.planar2r import fk, ik, jacobian, jacobian_dot, planar2r
from smcarm.scenario.references import MIN_JACOBIAN_RATIO, Circle, TaskSpaceReference, solve_batched


@pytest.fixture(scope="module")
def arm():
    return planar2r()


@pytest.fixture(scope="module")
def paper_ref(arm):
    """Eq. (50): X = 0.3 + 0.05 cos t, Y = 0.15 + 0.05 sin t, elbow down."""
    return TaskSpaceReference(arm, Circle(np.array([0.3, 0.15]), 0.05))


def _reachable_points(rng, k=200):
    r = rng.uniform(0.05, 0.59, k)
    a = rng.uniform(-np.pi, np.pi, k)
    return np.stack([r * np.cos(a), r * np.sin(a)], -1)


def test_fk_closed_form(arm):
    """fk at hand-picked poses (straight arm, right angle)."""
    p = arm.params
    np.testing.assert_allclose(fk([0.0, 0.0], p), [0.6, 0.0], atol=1e-15)
    np.testing.assert_allclose(fk([np.pi / 2, -np.pi / 2], p), [0.3, 0.3], atol=1e-15)


@pytest.mark.parametrize("branch, sign", [("down", 1.0), ("up", -1.0)])
def test_ik_fk_round_trip(arm, rng, branch, sign):
    """fk(ik(x)) = x; "down" gives q2 > 0, "up" q2 < 0; ik(fk(q)) = q on the branch."""
    p = arm.params
    x = _reachable_points(rng)
    q = ik(x, p, branch)
    assert np.all(sign * q[:, 1] > 0)
    np.testing.assert_allclose(fk(q, p), x, atol=1e-14)
    q_in = np.stack([rng.uniform(-3, 3, 100), sign * rng.uniform(0.1, 3.0, 100)], -1)
    q_out = ik(fk(q_in, p), p, branch)
    dq = np.angle(np.exp(1j * (q_out - q_in)))  # compare modulo 2 pi
    np.testing.assert_allclose(dq, 0.0, atol=1e-10)


def test_ik_rejects_unreachable_and_bad_branch(arm):
    with pytest.raises(ScenarioError, match="out of reach"):
        ik(np.array([[0.7, 0.0]]), arm.params)
    with pytest.raises(ScenarioError, match="reference.elbow"):
        ik(np.array([[0.3, 0.1]]), arm.params, "sideways")


def test_jacobian_vs_finite_differences(arm, rng):
    """J = ∂fk/∂q by central differences."""
    p, h = arm.params, 1e-6
    q = rng.uniform(-np.pi, np.pi, (30, 2))
    J = jacobian(q, p)
    for j, ej in enumerate(np.eye(2)):
        col = (fk(q + h * ej, p) - fk(q - h * ej, p)) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], col, atol=1e-9)


def test_jacobian_dot_vs_finite_differences(arm, rng):
    """J̇ = d/dt J(q + t dq) at t = 0, by central differences."""
    p, h = arm.params, 1e-6
    q = rng.uniform(-np.pi, np.pi, (30, 2))
    dq = rng.uniform(-2, 2, (30, 2))
    fd = (jacobian(q + h * dq, p) - jacobian(q - h * dq, p)) / (2 * h)
    np.testing.assert_allclose(jacobian_dot(q, dq, p), fd, atol=1e-8)


def test_reference_position_reproduces_circle(arm, paper_ref):
    """fk(q_ref(t)) is the circle of Eq. (50), written out here."""
    t = np.linspace(0.0, 15.0, 1501)
    q, _, _ = paper_ref.sample(t)
    x = np.stack([0.3 + 0.05 * np.cos(t), 0.15 + 0.05 * np.sin(t)], -1)
    np.testing.assert_allclose(fk(q, arm.params), x, atol=1e-14)
    np.testing.assert_allclose(paper_ref.task(t), x, atol=1e-15)
    assert np.all(q[:, 1] > 0)  # elbow down


def test_reference_derivatives_vs_time_differences(paper_ref):
    """q̇_ref and q̈_ref against central differences of q_ref and q̇_ref in time (h = 1e-5:
    truncation ~h² ≈ 1e-10, round-off ~1e-16/h ≈ 1e-11)."""
    t = np.linspace(0.0, 15.0, 301)
    h = 1e-5
    q, dq, ddq = paper_ref.sample(t)
    qp, dqp, _ = paper_ref.sample(t + h)
    qm, dqm, _ = paper_ref.sample(t - h)
    np.testing.assert_allclose(dq, (qp - qm) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(ddq, (dqp - dqm) / (2 * h), atol=1e-8)
    assert np.abs(ddq).max() > 0.01  # not a trivial reference


def test_reference_up_branch(arm):
    """The up-elbow reference also reproduces the circle and has q2 < 0."""
    ref = TaskSpaceReference(arm, Circle(np.array([0.3, 0.15]), 0.05), "up")
    t = np.linspace(0.0, 7.0, 71)
    q, _, _ = ref.sample(t)
    assert np.all(q[:, 1] < 0)
    np.testing.assert_allclose(fk(q, arm.params), ref.task(t), atol=1e-14)


def test_unreachable_circle_names_time(arm):
    """Centre (0.3, 0), radius 0.35, phase π: first out of reach at t = π (point (0.65, 0))."""
    ref = TaskSpaceReference(arm, Circle(np.array([0.3, 0.0]), 0.35, phase=np.pi))
    t = np.array([0.0, np.pi / 2, np.pi, 1.5 * np.pi])
    with pytest.raises(ScenarioError, match="out of reach") as ei:
        ref.sample(t)
    assert f"at t = {np.pi:.4g} s" in str(ei.value)
    assert ei.value.field == "reference"


def test_big_circle_unreachable(arm):
    ref = TaskSpaceReference(arm, Circle(np.array([0.3, 0.15]), 1.0))
    with pytest.raises(ScenarioError, match=r"at t = 0 s"):
        ref.sample(np.linspace(0.0, 1.0, 5))


def test_singular_path_detected(arm):
    """A circle that comes within 1e-13 m of the boundary |x| = 0.6 (q2 ≈ 1e-6, Hadamard ratio
    below MIN_JACOBIAN_RATIO) at t = π/2 is rejected as singular, naming that time."""
    ref = TaskSpaceReference(arm, Circle(np.array([0.3, 0.0]), 0.3 - 1e-13, phase=-np.pi / 2))
    t = np.array([0.0, np.pi / 4, np.pi / 2, np.pi])
    q = ik(ref.task(t), arm.params)  # reachable: the IK itself succeeds
    J = jacobian(q, arm.params)
    ratio = np.abs(np.linalg.det(J)) / np.prod(np.linalg.norm(J, axis=1), axis=-1)
    assert ratio[2] < MIN_JACOBIAN_RATIO < ratio[[0, 1, 3]].min()
    with pytest.raises(ScenarioError, match="singular") as ei:
        ref.sample(t)
    assert f"at t = {np.pi / 2:.4g} s" in str(ei.value)
    assert ei.value.field == "reference"


def test_solve_batched_matches_numpy(rng):
    """solve_batched equals numpy.linalg.solve on a stack of well-conditioned matrices."""
    for n in (2, 3, 6):
        J = rng.normal(size=(40, n, n)) + 3.0 * np.eye(n)
        b = rng.normal(size=(40, n))
        x, k = solve_batched(J, b, MIN_JACOBIAN_RATIO)
        assert k == -1
        np.testing.assert_allclose(x, np.linalg.solve(J, b[..., None])[..., 0], rtol=1e-12,
                                   atol=1e-12)


def test_solve_batched_singular_flag(rng):
    """The first matrix whose Hadamard ratio |det J| / Π‖J_:,j‖ is below the threshold is
    flagged: an exactly singular one, or a nearly singular one (ratio 1e-8 computed here)."""
    J = rng.normal(size=(10, 2, 2)) + 3.0 * np.eye(2)
    b = rng.normal(size=(10, 2))
    J[7] = [[1.0, 2.0], [2.0, 4.0]]                  # exactly singular
    _, k = solve_batched(J, b, 1e-6)
    assert k == 7
    J[4] = [[1.0, 1.0], [0.0, 1e-8]]                 # ratio = 1e-8 / (1 * sqrt(1 + 1e-16))
    ratio = abs(np.linalg.det(J[4])) / np.prod(np.linalg.norm(J[4], axis=0))
    assert ratio < 1e-6
    _, k = solve_batched(J, b, 1e-6)
    assert k == 4
    _, k = solve_batched(J[:7], b[:7], 1e-9)          # 1e-8 passes a 1e-9 threshold
    assert k == -1
    x, k = solve_batched(J[:7], b[:7], 0.0)
    np.testing.assert_allclose(x[4], np.linalg.solve(J[4], b[4]), rtol=1e-6)

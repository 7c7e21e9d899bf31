"""Dynamics of the planar 2R arm (models/planar2r.py) against independent computations."""

from __future__ import annotations

import numpy as np
import pytest

from smcarm.errors import ScenarioError
from smcarm.robots.planar2r import PAPER_2R_PARAMS, PARAM_NAMES, planar2r

P = PAPER_2R_PARAMS


@pytest.fixture(scope="module")
def arm():
    return planar2r()


def _states(rng, k=20):
    q = rng.uniform(-np.pi, np.pi, size=(k, 2))
    dq = rng.uniform(-3.0, 3.0, size=(k, 2))
    return q, dq


def potential(q):
    """Independent potential energy, gravity along -y (Table 1 parameters)."""
    q1, q2 = q
    return P["g"] * (P["m1"] * P["lc1"] * np.sin(q1)
                     + P["m2"] * (P["l1"] * np.sin(q1) + P["lc2"] * np.sin(q1 + q2)))


def kinetic(q, dq):
    """Independent kinetic energy from link COM velocities and COM inertias."""
    q1, q2 = q
    w1, w12 = dq[0], dq[0] + dq[1]
    v1 = P["lc1"] * w1 * np.array([-np.sin(q1), np.cos(q1)])
    v2 = (P["l1"] * w1 * np.array([-np.sin(q1), np.cos(q1)])
          + P["lc2"] * w12 * np.array([-np.sin(q1 + q2), np.cos(q1 + q2)]))
    return (0.5 * P["m1"] * v1 @ v1 + 0.5 * P["I1"] * w1 ** 2
            + 0.5 * P["m2"] * v2 @ v2 + 0.5 * P["I2"] * w12 ** 2)


def test_params_vector_is_table1(arm):
    """The parameter vector is Table 1 in PARAM_NAMES order."""
    np.testing.assert_array_equal(arm.params, [P[k] for k in PARAM_NAMES])


def test_mass_matrix_symmetric_positive_definite(arm, rng):
    """M(q) is symmetric with positive eigenvalues (numpy.linalg.eigvalsh)."""
    q, _ = _states(rng, 50)
    for qk in q:
        M = arm.mass_matrix(qk)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.0


def test_kinetic_energy_matches_link_velocities(arm, rng):
    """0.5 dqᵀ M dq equals the sum of link translational + rotational energies."""
    q, dq = _states(rng)
    for qk, dqk in zip(q, dq, strict=True):
        np.testing.assert_allclose(0.5 * dqk @ arm.mass_matrix(qk) @ dqk, kinetic(qk, dqk),
                                   rtol=1e-13)


def test_gravity_is_gradient_of_potential(arm, rng):
    """G(q) = ∂V/∂q by central differences of an independently written V(q)."""
    q, _ = _states(rng)
    h = 1e-6
    for qk in q:
        grad = np.array([(potential(qk + h * ei) - potential(qk - h * ei)) / (2 * h)
                         for ei in np.eye(2)])
        np.testing.assert_allclose(arm.gravity(qk), grad, rtol=0, atol=1e-7)


def test_gravity_is_bias_at_zero_velocity(arm, rng):
    q, _ = _states(rng, 5)
    for qk in q:
        np.testing.assert_array_equal(arm.gravity(qk), arm.bias(qk, np.zeros(2)))


def test_bias_is_coriolis_times_velocity_plus_gravity(arm, rng):
    """bias(q, dq) = C(q, dq) dq + G(q) with C = model.coriolis_matrix."""
    q, dq = _states(rng)
    for qk, dqk in zip(q, dq, strict=True):
        C = arm.coriolis_matrix(qk, dqk, arm.params)
        np.testing.assert_allclose(arm.bias(qk, dqk), C @ dqk + arm.gravity(qk),
                                   rtol=1e-13, atol=1e-12)


def test_coriolis_vector_from_lagrangian(arm, rng):
    """C dq = Ṁ dq − ½ ∂(dqᵀ M dq)/∂q (Euler-Lagrange), with Ṁ and ∂/∂q by central differences."""
    q, dq = _states(rng)
    h = 1e-6
    for qk, dqk in zip(q, dq, strict=True):
        Mdot = (arm.mass_matrix(qk + h * dqk) - arm.mass_matrix(qk - h * dqk)) / (2 * h)
        dT = np.array([(dqk @ arm.mass_matrix(qk + h * ei) @ dqk
                        - dqk @ arm.mass_matrix(qk - h * ei) @ dqk) / (2 * h)
                       for ei in np.eye(2)])
        expect = Mdot @ dqk - 0.5 * dT
        np.testing.assert_allclose(arm.bias(qk, dqk) - arm.gravity(qk), expect, atol=1e-7)


def test_mdot_minus_2c_skew_symmetric(arm, rng):
    """Ṁ − 2C is skew-symmetric; Ṁ by a central difference of M along dq."""
    q, dq = _states(rng)
    h = 1e-6
    largest = 0.0
    for qk, dqk in zip(q, dq, strict=True):
        Mdot = (arm.mass_matrix(qk + h * dqk) - arm.mass_matrix(qk - h * dqk)) / (2 * h)
        N = Mdot - 2.0 * arm.coriolis_matrix(qk, dqk, arm.params)
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-7)
        largest = max(largest, np.abs(N).max())
    assert largest > 0.1  # the check is not vacuous: N itself is far from zero


def test_scaled_model_scales_m_and_bias(arm, rng):
    """scaled(0.7): M and C dq + G are exactly 0.7 x (up to rounding)."""
    nom = arm.scaled(0.7)
    q, dq = _states(rng)
    for qk, dqk in zip(q, dq, strict=True):
        np.testing.assert_allclose(nom.mass_matrix(qk), 0.7 * arm.mass_matrix(qk), rtol=1e-14)
        np.testing.assert_allclose(nom.bias(qk, dqk), 0.7 * arm.bias(qk, dqk), rtol=1e-13,
                                   atol=1e-13)
    # geometry untouched
    for name in ("l1", "l2", "lc1", "lc2", "g"):
        i = PARAM_NAMES.index(name)
        assert nom.params[i] == arm.params[i]


def test_planar2r_overrides_and_validation():
    arm = planar2r(m2=2.0)
    assert arm.params[PARAM_NAMES.index("m2")] == 2.0
    with pytest.raises(ScenarioError, match="robot.m1"):
        planar2r(m1=-1.0)
    with pytest.raises(ScenarioError, match="unknown planar2r parameter"):
        planar2r(mass=1.0)


def test_forward_dynamics_is_the_pivoted_lu_solve(arm, rng):
    """The closed-form forward dynamics of the 2R arm is ``lu_solve(M, τ − h)`` to the last bit
    (the same operations), and ``M⁻¹ (τ − h)`` by NumPy to 1e-13, on both pivot branches."""
    from smcarm.linalg import lu_solve
    from smcarm.robots.planar2r import forward_dynamics_kernel, planar2r

    light = planar2r(m1=0.01, I1=1e-4, lc1=0.01, l1=0.1, lc2=0.3)  # pivots on row 2 near q2 = pi
    for model in (arm, light):
        for _ in range(20):
            q, dq, tau = (rng.uniform(-3, 3, 2) for _ in range(3))
            M, h = model.mass_matrix(q), model.bias(q, dq)
            ref = np.full(2, np.nan)
            assert lu_solve(M.copy(), tau - h, ref)
            out = np.full(2, np.nan)
            forward_dynamics_kernel(q, dq, tau, model.params, out)
            np.testing.assert_array_equal(out, ref)
            np.testing.assert_allclose(out, np.linalg.solve(M, tau - h), rtol=1e-13, atol=1e-13)
    M = light.mass_matrix(np.array([0.0, 3.0]))
    assert abs(M[1, 0]) > abs(M[0, 0])                 # the swap branch is reached (q2 near pi)

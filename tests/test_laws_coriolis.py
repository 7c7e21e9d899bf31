"""The ``coriolis`` law input: ``Ĉ(q, q̇)`` as the engine writes it for a law (from the model's
compiled bias kernel, by polarization; :func:`smcarm.engine.template.law_inputs`), against the
2R arm's closed-form Christoffel matrix and Pinocchio's ``computeCoriolisMatrix`` on the URDF
arms, and the identity that ``Ṁ − 2C`` is skew-symmetric (``Ṁ`` by central differences)."""

from __future__ import annotations

import numpy as np
import pytest

from smcarm.engine.cache import closed_loop
from smcarm.laws import slotine_li
from smcarm.laws.base import INPUTS, ControlLaw, input_size, no_states
from smcarm.robots.planar2r import coriolis_matrix as closed_form_2r
from smcarm.robots.planar2r import planar2r

LAW = slotine_li.LAW


def _written_coriolis(model, q, dq):
    """``Ĉ(q, q̇)`` as the engine's ``law_inputs`` writes it into the law's work buffer."""
    n = model.n
    mod = closed_loop(model.mass_matrix_kernel, model.bias_kernel, LAW)
    inp = LAW.input_offsets(n)
    w = np.full(LAW.work_size(n), np.nan)
    z = np.zeros(n)
    mod.law_inputs(np.asarray(q, float), np.asarray(dq, float), z, z, z, model.params, inp, w,
                   np.zeros(2 * n))
    off = inp[INPUTS.index("coriolis")]
    assert np.isnan(w[:off]).all()  # nothing else written
    return w[off:off + n * n].reshape(n, n).T  # stored by columns


def _urdf(name):
    pytest.importorskip("pinocchio")
    from smcarm.robots.urdf import urdf_model

    return urdf_model(name=name)


def test_layout_and_sizes():
    assert LAW.inputs == ("coriolis",) and input_size("coriolis", 3) == 9
    assert LAW.work_size(3) == 3 + 9
    assert list(LAW.input_offsets(3)) == [-1, -1, -1, 3, -1]
    with pytest.raises(ValueError, match="last"):
        ControlLaw("x", "X", (), (), LAW.torque, no_states, inputs=("coriolis", "q"))


def test_2r_equals_the_closed_form(rng):
    model = planar2r()
    for _ in range(10):
        q, dq = rng.normal(size=2), rng.normal(size=2) * 3.0
        C = _written_coriolis(model, q, dq)
        np.testing.assert_allclose(C, closed_form_2r(q, dq, model.params), rtol=0,
                                   atol=1e-13)
        # C q̇ + G is the bias
        np.testing.assert_allclose(C @ dq + model.gravity(q), model.bias(q, dq), atol=1e-13)


@pytest.mark.parametrize("name", ["panda", "ur5", "kinova"])
def test_urdf_equals_pinocchio(name, rng):
    """The compiled RNEA's ``Ĉ`` against ``pin.computeCoriolisMatrix`` (the model's
    ``coriolis_matrix``), relative to its largest entry."""
    model = _urdf(name)
    for _ in range(5):
        q, dq = rng.uniform(-2, 2, model.n), rng.normal(size=model.n) * 2.0
        C = _written_coriolis(model, q, dq)
        Cp = model.coriolis_matrix(q, dq, model.params)
        assert np.abs(Cp).max() > 0.05
        np.testing.assert_allclose(C, Cp, rtol=0, atol=1e-12 * np.abs(Cp).max())


@pytest.mark.parametrize("name", ["planar2r", "panda", "ur5"])
def test_mdot_minus_2c_is_skew_symmetric(name, rng):
    """``N = Ṁ − 2C`` with ``Ṁ = (M(q + ε q̇) − M(q − ε q̇)) / 2ε``: ``N + Nᵀ`` vanishes to the
    difference's accuracy, while ``N`` itself does not; another factorisation with the same
    ``C q̇`` (``C + a v vᵀ``, ``v ⊥ q̇``) fails it, so the test tells the Christoffel form apart."""
    model = planar2r() if name == "planar2r" else _urdf(name)
    mass = model.mass_matrix
    if name != "planar2r":  # Pinocchio's CRBA: independent, and no compile from Python
        from smcarm.robots.urdf import pinocchio_dynamics

        mass = pinocchio_dynamics(model).mass_matrix
    eps = 1e-6
    for _ in range(5):
        q, dq = rng.uniform(-2, 2, model.n), rng.normal(size=model.n) * 2.0
        Md = (mass(q + eps * dq) - mass(q - eps * dq)) / (2 * eps)
        C = _written_coriolis(model, q, dq)
        N = Md - 2.0 * C
        scale = np.abs(Md).max()
        assert np.abs(N).max() > 1e-3 * scale
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-7 * scale)
        v = rng.normal(size=model.n)
        v -= (v @ dq) / (dq @ dq) * dq
        v /= np.linalg.norm(v)
        C2 = C + 0.1 * scale * np.outer(v, v)  # N2 + N2ᵀ = −0.4 scale v vᵀ
        np.testing.assert_allclose(C2 @ dq, C @ dq, atol=1e-12 * scale)
        N2 = Md - 2.0 * C2
        assert np.abs(N2 + N2.T).max() > 1e-2 * scale

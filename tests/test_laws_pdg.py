"""PD with gravity compensation: the engine's gravity input, the law's equation, and the
Takegaki–Arimoto set-point result (exact gravity: the error goes to zero; PD alone keeps one)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import smcarm
from smcarm.laws import get_law
from smcarm.laws.base import ControlLaw, no_states
from smcarm.plant.terms import Disturbance, Friction

GAINS = {"kp": 400.0, "kd": 40.0}


def _pdg(sc, **gains):
    law = get_law("pdg")
    g = {**GAINS, **gains}
    return sc.with_law(law, **g)


def test_torque_is_pd_plus_the_nominal_gravity_at_every_sample():
    """Case 2 (nominal = 0.7 x true): the recorded torque is −Kp e − Kd ė + Ĝ(q) with Ĝ the
    nominal model's gravity, computed independently at the recorded q."""
    sc = _pdg(smcarm.paper_scenario(2, "ctc")).with_sim(t_end=1.0)
    res = smcarm.simulate(sc)
    e, de = res.q - res.q_ref, res.dq - res.dq_ref
    G = np.array([sc.nominal.gravity(q) for q in res.q])
    want = -GAINS["kp"] * e - GAINS["kd"] * de + G
    np.testing.assert_allclose(res.tau, want, rtol=0, atol=1e-10)
    G_true = np.array([sc.plant.model.gravity(q) for q in res.q])
    assert np.max(np.abs(G - G_true)) > 1.0  # the test can tell nominal from true gravity


def test_controller_update_gives_the_same_equation():
    sc = _pdg(smcarm.paper_scenario(2, "ctc")).with_sim(control_period=1e-3)
    ctrl = smcarm.Controller.from_scenario(sc)
    rng = np.random.default_rng(4)
    ctrl.reset()
    for k in range(5):
        q, dq, qr, dqr = (rng.normal(size=2) for _ in range(4))
        tau = ctrl.update(k * 1e-3, q, dq, qr, dqr, np.zeros(2))
        want = -GAINS["kp"] * (q - qr) - GAINS["kd"] * (dq - dqr) + sc.nominal.gravity(q)
        np.testing.assert_allclose(tau, want, rtol=0, atol=1e-12)


class _SetPoint:
    """A constant joint reference."""

    def __init__(self, q):
        self.q = np.asarray(q, float)

    def sample(self, t):
        t = np.asarray(t, float)
        z = np.zeros((t.size, self.q.size))
        return z + self.q, z.copy(), z.copy()


@pytest.mark.parametrize("law", ["pdg", "pid"])
def test_set_point_regulation(law):
    """Exact model, no friction or disturbance, start 0.3 rad off: PD+G converges (Takegaki and
    Arimoto 1981); PD without gravity compensation (PID with Ki = 0) keeps a gravity error."""
    base = smcarm.paper_scenario(1, "ctc")
    n = base.n
    plant = dataclasses.replace(
        base.plant, friction=Friction(np.zeros(n), np.zeros(n), np.zeros(n)),
        disturbance=Disturbance(np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, n)),
                                np.zeros(n)))
    sc = dataclasses.replace(base, plant=plant, reference=_SetPoint([0.4, 0.9]),
                             q0_offset=np.array([0.3, -0.3])).with_sim(t_end=10.0)
    if law == "pdg":
        sc = _pdg(sc)
    else:
        pid = get_law("pid")
        g = {**GAINS, "ki": 0.0}
        sc = sc.with_law(pid, **g)
    res = smcarm.simulate(sc)
    err = np.abs(res.q[-1] - [0.4, 0.9])
    if law == "pdg":
        assert err.max() < 1e-6, err
    else:
        G = sc.plant.model.gravity(res.q[-1])
        np.testing.assert_allclose(err, np.abs(G) / GAINS["kp"], rtol=1e-3)  # e = G / Kp
        assert err.max() > 1e-3


def test_declared_inputs_are_checked_and_sized():
    law = get_law("pdg")
    # no scratch of its own (work=()): w is the gravity input alone
    assert law.work_size(3) == 3 and list(law.input_offsets(3)) == [-1, -1, 0, -1, -1]
    with pytest.raises(ValueError, match="inputs"):
        ControlLaw("x", "X", (), (), law.torque, no_states, inputs=("tau",))


def test_python_path_equals_compiled():
    sc = _pdg(smcarm.paper_scenario(1, "ctc")).with_sim(t_end=0.3)
    py = dataclasses.replace(sc, law=dataclasses.replace(sc.law, torque=sc.law.torque.py_func))
    a, b = smcarm.simulate(sc), smcarm.simulate(py)
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.tau, a.tau, rtol=0, atol=1e-12)

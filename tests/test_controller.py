"""The real-loop Controller: an external loop that steps the plant and calls ``update`` equals
the simulator's sampled mode; lifecycle, checkpointing, errors."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import smcarm
from smcarm.engine.deployment import measure
from smcarm.engine.integrators import TABLEAUX
from smcarm.engine.simulator import exogenous_signals, time_grid
from smcarm.linalg import lu_solve
from smcarm.plant.terms import friction_kernel

LAWS = ["ctc", "smc", "nftsmc", "biftsmc"]
REALISTIC = dict(delay_samples=1, noise_q=1e-5, noise_dq=1e-3, counts_per_rev=2 ** 17,
                 acceleration="levant", levant_L=20.0, torque_limit=[60.0, 20.0],
                 torque_rate_limit=[5000.0, 2000.0])


def external_loop(sc):
    """A robot's loop written outside smcarm: the plant stepped by the scenario's Runge–Kutta
    method at dt (same operation order as the engine), the controller called every period with
    what the sensors give."""
    ctrl = smcarm.Controller.from_scenario(sc)
    h = sc.sim.dt
    tab = TABLEAUX[sc.sim.method]
    t = time_grid(sc.sim.t_end, h)
    hold = int(round(sc.sim.control_period / h))
    ref, dist = exogenous_signals(sc.reference, sc.plant.disturbance, t, h, tab)
    n, S = sc.n, tab.stages
    model, fric = sc.plant.model, sc.plant.friction.as_array()
    _, dep_f = sc.deployment.pack(n, sc.sim.control_period)
    noise = sc.deployment.noise(n, (len(t) - 1) // hold + 1)
    q = ref[0, 0, 0] + sc.q0_offset
    dq = ref[0, 0, 1] * 0.0 + sc.dq0
    ctrl.reset(q, 0.0)
    Q = np.empty((len(t), n))
    qm, dqm, fr, qdd = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    Kq, Kdq = np.zeros((S, n)), np.zeros((S, n))
    for k in range(len(t)):
        Q[k] = q
        if k == len(t) - 1:
            break
        if k % hold == 0:
            measure(q, dq, noise, k // hold, dep_f, qm, dqm)
            tau = ctrl.update(t[k], qm, dqm, ref[k, 0, 0].copy(), ref[k, 0, 1].copy(),
                              ref[k, 0, 2].copy()).copy()
        for j in range(S):
            qs, dqs = q.copy(), dq.copy()
            for l in range(j):
                qs += h * tab.A[j, l] * Kq[l]
                dqs += h * tab.A[j, l] * Kdq[l]
            friction_kernel(dqs, fric, fr)
            rhs = tau - model.bias(qs, dqs) - fr - dist[k, j]
            assert lu_solve(model.mass_matrix(qs), rhs, qdd)
            Kq[j], Kdq[j] = dqs, qdd
        aq, adq = np.zeros(n), np.zeros(n)
        for j in range(S):
            aq += tab.b[j] * Kq[j]
            adq += tab.b[j] * Kdq[j]
        q, dq = q + h * aq, dq + h * adq
    return Q


def _sampled(case, key, t_end=1.0, **deployment):
    sc = smcarm.paper_scenario(case, key).with_sim(t_end=t_end, control_period=1e-3,
                                                  dt=2e-4)
    return sc.with_deployment(**deployment) if deployment else sc


def _assert_same(sc):
    sim = smcarm.simulate(sc).q
    ext = external_loop(sc)
    scale = np.max(np.abs(sim))
    assert np.max(np.abs(ext - sim)) <= 1e-12 * scale


@pytest.mark.parametrize("key", ["ctc", "smc", "nftsmc"])
def test_update_reproduces_the_sampled_simulator_ideal(key):
    _assert_same(_sampled(2, key))


@pytest.mark.parametrize("key", LAWS)
def test_update_reproduces_the_sampled_simulator_realistic(key):
    """Delay, noise, encoder, Levant-estimated acceleration, torque and rate limits,
    anti-windup: the paper's realistic setting."""
    _assert_same(_sampled(1, key, **REALISTIC))


@pytest.mark.parametrize("key", ["ctc", "biftsmc"])
def test_update_reproduces_the_sampled_simulator_on_ur5(key):
    pytest.importorskip("pinocchio")
    from smcarm.scenario import shipped_path

    sc = [s for s in smcarm.load_scenarios(shipped_path("ur5-circle")) if s.law.key == key][0]
    sc = sc.with_sim(t_end=0.05, control_period=1e-3).with_deployment(
        acceleration="filtered_difference", torque_limit=150.0)
    _assert_same(sc)


def test_reset_forgets_states_and_checkpoints_round_trip():
    sc = _sampled(1, "biftsmc", acceleration="levant")
    ctrl = smcarm.Controller.from_scenario(sc)
    q, dq = np.array([0.1, 0.2]), np.array([0.0, 0.1])
    ctrl.reset(q)
    first = ctrl.update(0.0, q, dq).copy()
    for k in range(1, 5):
        ctrl.update(k * 1e-3, q, dq)
    saved = ctrl.get_state()
    clone = pickle.loads(pickle.dumps(ctrl))
    a = ctrl.update(5e-3, q, dq).copy()
    assert np.array_equal(clone.update(5e-3, q, dq), a)
    ctrl.set_state(saved)
    assert np.array_equal(ctrl.update(5e-3, q, dq), a)
    ctrl.reset(q)
    assert np.array_equal(ctrl.update(0.0, q, dq), first)


def test_a_law_with_states_needs_an_acceleration_or_an_estimator():
    sc = _sampled(1, "biftsmc")
    ctrl = smcarm.Controller.from_scenario(sc)
    ctrl.reset()
    with pytest.raises(ValueError, match="acceleration"):
        ctrl.update(0.0, np.zeros(2), np.zeros(2))
    tau = ctrl.update(0.0, np.zeros(2), np.zeros(2), qdd=np.zeros(2))
    assert np.all(np.isfinite(tau))


def test_continuous_scenarios_and_bad_periods_are_refused():
    with pytest.raises(smcarm.ScenarioError, match="control_period"):
        smcarm.Controller.from_scenario(smcarm.paper_scenario(1, "ctc"))
    sc = smcarm.paper_scenario(1, "ctc")
    with pytest.raises(smcarm.ScenarioError, match="period"):
        smcarm.Controller(sc.law, {"kp": 1.0, "kd": 1.0}, sc.nominal, 0.0)


@pytest.mark.parametrize("n,nz,nw", [(2, 6, 10), (6, 18, 30), (7, 0, 7)])
def test_controller_views_tile_the_buffer_exactly(n, nz, nw):
    """The views that controller_update works on cover the buffer once, without overlap."""
    from smcarm.engine import template

    buf = np.zeros(template.controller_buffer_size(n, nz, nw))
    views = template.controller_views(buf, n, nz, nw)
    seen = np.zeros(buf.size, dtype=int)
    for v in views:
        assert v.base is buf or v.base is not None and np.shares_memory(v, buf)
        idx = (v.__array_interface__["data"][0] - buf.__array_interface__["data"][0]) // 8
        seen[idx:idx + v.size] += 1
    assert sum(v.size for v in views) == buf.size and np.all(seen == 1)


def test_update_allocates_nothing():
    """The torque buffer is the same object every period and tracemalloc sees no growth."""
    import tracemalloc

    sc = _sampled(1, "biftsmc", acceleration="levant")
    ctrl = smcarm.Controller.from_scenario(sc)
    q, dq = np.array([0.1, 0.2]), np.zeros(2)
    r = [np.array([0.1, 0.2]), np.zeros(2), np.zeros(2)]
    ctrl.reset(q)
    out = ctrl.update(0.0, q, dq, *r)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for k in range(1, 200):
        assert ctrl.update(k * 1e-3, q, dq, *r) is out
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename")
                if "smcarm" in str(s.traceback))
    assert grown <= 0


# ---- lifecycle and checkpoints --------------------------------------------------------------

def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        a[k] == b[k] if isinstance(a[k], str) else np.array_equal(a[k], b[k], equal_nan=True)
        for k in a)


def test_lifecycle_configure_leaves_no_trace_and_the_first_update_loads_nothing(monkeypatch):
    """configure → activate → update → deactivate → cleanup, as ros2_control's; configure's
    dry instants change nothing, and after it no update reaches the engine's loader."""
    from smcarm import controller as mod

    sc = _sampled(1, "biftsmc", acceleration="levant")
    ctrl = smcarm.Controller.from_scenario(sc)
    q, dq = np.array([0.1, 0.2]), np.array([0.0, 0.1])
    assert ctrl.lifecycle == "unconfigured" and ctrl._fn is None
    with pytest.raises(ValueError, match="before reset.*unconfigured"):
        ctrl.update(0.0, q, dq)
    before, buf = ctrl.get_state(), ctrl._buf.copy()
    assert ctrl.configure() is ctrl and ctrl.lifecycle == "inactive"
    assert _same(ctrl.get_state(), {**before, "lifecycle": "inactive"})
    np.testing.assert_array_equal(ctrl._buf, buf)
    with pytest.raises(ValueError, match="before reset.*inactive"):
        ctrl.update(0.0, q, dq)

    def refuse(*args, **kw):
        raise AssertionError("the update loaded or compiled after configure")

    monkeypatch.setattr(mod, "call", refuse)
    monkeypatch.setattr(mod, "closed_loop", refuse)
    ctrl.activate(q)
    assert ctrl.lifecycle == "active"
    taus = [ctrl.update(k * 1e-3, q, dq).copy() for k in range(3)]
    ctrl.deactivate()
    assert ctrl.lifecycle == "inactive"
    with pytest.raises(ValueError, match="before reset.*inactive"):
        ctrl.update(3e-3, q, dq)
    monkeypatch.undo()
    ctrl.cleanup()
    assert ctrl.lifecycle == "unconfigured" and ctrl._fn is None
    ctrl.reset(q)  # activates, configuring again
    assert ctrl.lifecycle == "active"
    np.testing.assert_array_equal([ctrl.update(k * 1e-3, q, dq).copy() for k in range(3)], taus)


def test_checkpoints_and_pickles_carry_the_counts_and_the_lifecycle():
    import warnings

    sc = _sampled(1, "biftsmc", acceleration="levant")
    ctrl = smcarm.Controller.from_scenario(sc)
    q, dq = np.array([0.1, 0.2]), np.array([0.0, 0.1])
    ctrl.reset(q)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", smcarm.controller.MissedPeriodWarning)
        for t in (0.0, 1e-3, 4e-3, 5e-3):  # two periods missed
            ctrl.update(t, q, dq)
    assert ctrl.missed_periods == 2 and ctrl.state.warned
    saved = ctrl.get_state()
    assert saved["missed_periods"] == 2 and saved["lifecycle"] == "active"
    clone = pickle.loads(pickle.dumps(ctrl))
    assert clone.lifecycle == "active" and clone._fn is not None
    assert _same(clone.get_state(), saved)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # already said in this activation: not again
        a = ctrl.update(8e-3, q, dq).copy()
        np.testing.assert_array_equal(clone.update(8e-3, q, dq), a)
    assert ctrl.missed_periods == clone.missed_periods == 4
    fresh = smcarm.Controller.from_scenario(sc)
    fresh.set_state(saved)  # a checkpoint of an active loop activates (and configures)
    assert fresh.lifecycle == "active" and _same(fresh.get_state(), saved)
    np.testing.assert_array_equal(fresh.update(8e-3, q, dq), a)
    idle = pickle.loads(pickle.dumps(smcarm.Controller.from_scenario(sc)))
    assert idle.lifecycle == "unconfigured" and idle._fn is None
    # a bad checkpoint is refused whole, with one line
    now = fresh.get_state()
    for bad, word in (({**saved, "z": np.zeros(3)}, "z: expected shape"),
                      ({**saved, "missed_periods": -1}, "counts >= 0"),
                      ({**saved, "lifecycle": "running"}, "lifecycle"),
                      ({k: v for k, v in saved.items() if k != "t0"}, "missing t0")):
        with pytest.raises(ValueError, match=word) as err:
            fresh.set_state(bad)
        assert "\n" not in str(err.value)
        assert _same(fresh.get_state(), now)

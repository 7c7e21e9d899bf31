"""The real-loop Controller refuses bad input before the compiled call (and changes nothing
then), keeps one compiled specialization, samples its own reference without allocating, and
its compiled work allocates nothing beyond Numba's wrapping of the arguments."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import smcarm
from smcarm.engine import cache
from smcarm.scenario.references import JointSine, LimitChecked, Quintic

P = 1e-3
ARRAYS = ("q", "dq", "q_ref", "dq_ref", "qdd_ref", "qdd")


def _ctrl(key="biftsmc"):
    sc = smcarm.paper_scenario(1, key).with_sim(control_period=P, t_end=1.0)
    return smcarm.Controller.from_scenario(sc.with_deployment(acceleration="levant"))


def _good():
    return {"q": np.array([0.1, 0.2]), "dq": np.array([0.0, 0.1]),
            "q_ref": np.array([0.12, 0.18]), "dq_ref": np.array([0.01, 0.0]),
            "qdd_ref": np.array([0.0, -0.1]), "qdd": np.zeros(2)}


def _update(ctrl, t, a):
    return ctrl.update(t, a["q"], a["dq"], a["q_ref"], a["dq_ref"], a["qdd_ref"], qdd=a["qdd"])


def _same_state(a: dict, b: dict) -> bool:
    """Equal :meth:`Controller.get_state` dicts: arrays and numbers (NaN equal to NaN), the
    lifecycle state."""
    return a.keys() == b.keys() and all(
        a[k] == b[k] if isinstance(a[k], str) else np.array_equal(a[k], b[k], equal_nan=True)
        for k in a)


def _bad_values():
    """Every way an input array can be wrong, with a word its error message must contain."""
    ro = np.array([0.1, 0.2])
    ro.flags.writeable = False
    nan, inf = np.array([0.1, np.nan]), np.array([np.inf, 0.0])
    return [("1-vector", np.array([0.1]), "shape"), ("3-vector", np.zeros(3), "shape"),
            ("int", np.array([0, 1]), "int64"), ("float32", np.zeros(2, np.float32), "float32"),
            ("strided", np.zeros(4)[::2], "C-contiguous"), ("2-D", np.zeros((2, 1)), "shape"),
            ("list", [0.1, 0.2], "list"), ("read-only", ro, "read-only"),
            ("NaN", nan, "finite"), ("inf", inf, "finite")]


@pytest.mark.parametrize("name", ARRAYS)
def test_a_bad_array_is_refused_with_one_line_and_changes_nothing(name):
    ctrl = _ctrl()
    twin = _ctrl()
    good = _good()
    ctrl.reset(good["q"])
    twin.reset(good["q"])
    _update(ctrl, 0.0, good)
    _update(twin, 0.0, good)
    before = ctrl.get_state()
    for label, value, word in _bad_values():
        with pytest.raises(ValueError) as err:
            _update(ctrl, P, {**good, name: value})
        msg = str(err.value)
        assert "\n" not in msg and f"{name}" in msg and word in msg, (label, msg)
        assert _same_state(ctrl.get_state(), before), label
    # no recompile for another dtype or layout, and the next good call is the untouched one's
    assert len(ctrl._fn.signatures) == 1
    np.testing.assert_array_equal(_update(ctrl, P, good), _update(twin, P, good))


def test_update_before_reset_and_a_bad_reset_are_refused():
    ctrl = _ctrl()
    good = _good()
    with pytest.raises(ValueError, match="before reset"):
        _update(ctrl, 0.0, good)
    for q0 in (np.zeros(3), np.zeros(1), np.array([0.0, np.nan]), [0.0]):
        with pytest.raises(ValueError, match="q0: expected 2 finite numbers"):
            ctrl.reset(q0)
    with pytest.raises(ValueError, match="before reset"):  # a refused reset did not activate
        _update(ctrl, 0.0, good)
    with pytest.raises(ValueError, match="t0"):
        ctrl.reset(good["q"], t0=float("nan"))
    ctrl.reset([0.1, 0.2], t0=0.5)  # any sequence of n finite numbers
    with pytest.raises(ValueError, match="not before reset's t0"):
        _update(ctrl, 0.4, good)
    assert np.all(np.isfinite(_update(ctrl, 0.5, good)))


def _strict(key="biftsmc"):
    sc = smcarm.paper_scenario(1, key).with_sim(control_period=P, t_end=1.0)
    return smcarm.Controller.from_scenario(sc.with_deployment(acceleration="levant"),
                                           strict=True)


def test_strict_time_must_advance_by_one_period_within_the_jitter_tolerance():
    ctrl = _strict()
    good = _good()
    ctrl.reset(good["q"])
    _update(ctrl, 0.0, good)
    saved = ctrl.get_state()
    tol = ctrl.jitter * P
    assert ctrl.jitter == smcarm.controller.JITTER == 0.1
    for t in (0.0, -P, 2 * P, P + 1.01 * tol, P - 1.01 * tol):
        with pytest.raises(ValueError, match=r"expected the period 0.001 s within 10%"):
            _update(ctrl, t, good)
        assert _same_state(ctrl.get_state(), saved)
    for t, bad in ((np.nan, "nan"), (np.inf, "inf"), ("0.001", "str"), (None, "None"),
                   (np.zeros(1), "array")):
        with pytest.raises(ValueError, match="t: expected a finite time") as err:
            _update(ctrl, t, good)
        assert bad in str(err.value)
        assert _same_state(ctrl.get_state(), saved)
    _update(ctrl, P + 0.9 * tol, good)  # within the jitter: accepted
    _update(ctrl, 2 * P + 0.9 * tol, good)
    assert ctrl.missed_periods == 0
    with pytest.raises(smcarm.ScenarioError, match="jitter"):
        smcarm.Controller(ctrl.law, ctrl.gains, ctrl.nominal, P, jitter=1.5)
    for gap in (1.05, 0, math.inf, True, "20"):
        with pytest.raises(smcarm.ScenarioError, match="max_gap"):
            smcarm.Controller(ctrl.law, ctrl.gains, ctrl.nominal, P, max_gap=gap)
    with pytest.raises(smcarm.ScenarioError, match="strict"):
        smcarm.Controller(ctrl.law, ctrl.gains, ctrl.nominal, P, strict="yes")


def test_time_going_backwards_or_a_stall_is_refused_by_the_default_policy_too():
    ctrl = _ctrl()
    good = _good()
    ctrl.reset(good["q"])
    _update(ctrl, 0.0, good)
    _update(ctrl, P, good)
    saved = ctrl.get_state()
    gap = ctrl.max_gap * P
    assert ctrl.max_gap == smcarm.controller.MAX_GAP == 20
    for t, why in ((P, "backwards or repeated"), (0.5 * P, "backwards or repeated"),
                   (P + 1.01 * gap, "more than max_gap = 20 periods")):
        with pytest.raises(ValueError, match=why) as err:
            _update(ctrl, t, good)
        assert "\n" not in str(err.value)
        assert _same_state(ctrl.get_state(), saved)
    with pytest.warns(smcarm.controller.MissedPeriodWarning, match="19 missed periods"):
        _update(ctrl, P + 0.99 * gap, good)  # just within the bound: integrated over it
    assert ctrl.missed_periods == 19 and ctrl.off_period_updates == 1


def test_an_off_period_update_integrates_over_the_elapsed_interval():
    """An update ``dt`` after the first one (3 periods late, or early) against a controller
    whose period is ``dt``: the same states going into it (``dt ż`` over the interval), hence
    the same torque, the same estimator (run over ``dt``), the same ``ż``; then the update's
    own step is one period, ``P ż``, where the other's is ``dt ż``."""
    good = _good()
    for dt in (3 * P, 0.4 * P):
        late = _ctrl()
        wide = smcarm.Controller(late.law, late.gains, late.nominal, dt, late.deployment,
                                 jitter=0.0)
        for c in (late, wide):
            c.reset(good["q"])
            _update(c, 0.0, good)
        z_mid = wide.state.z.copy()
        scale = np.max(np.abs(z_mid))
        assert scale > 0
        with pytest.warns(smcarm.controller.MissedPeriodWarning):
            a = _update(late, dt, good).copy()
        np.testing.assert_allclose(a, _update(wide, dt, good), rtol=1e-12, atol=0)
        np.testing.assert_array_equal(late.state.estimator, wide.state.estimator)
        np.testing.assert_allclose(late.state.zdot, wide.state.zdot, rtol=1e-12,
                                   atol=1e-12 * np.max(np.abs(wide.state.zdot)))
        np.testing.assert_allclose(late.state.z, z_mid + P * wide.state.zdot, rtol=0,
                                   atol=1e-12 * scale)
        np.testing.assert_allclose(wide.state.z, z_mid + dt * wide.state.zdot, rtol=0,
                                   atol=1e-12 * scale)
        assert late.missed_periods == (2 if dt > P else 0) and late.off_period_updates == 1


def _plant_loop(ctrl, sc, drop, t_end):
    """A driver loop around the 2R plant (RK4 at dt, torque held between updates) that calls
    ``ctrl.update`` at every control instant except those in ``drop``, at the instant's time
    plus a seeded jitter within 2 % of the period. Returns the torques sent and the final
    tracking error."""
    from smcarm.linalg import lu_solve

    h = sc.sim.dt
    hold = int(round(P / h))
    model = sc.plant.model
    steps = int(round(t_end / h))
    rng = np.random.default_rng(3)
    ref = sc.reference
    q0 = ref.sample(np.array([0.0]))[0][0] + sc.q0_offset
    q, dq = q0.copy(), np.zeros(2)
    ctrl.reset(q, 0.0)
    tau, taus, qdd = np.zeros(2), [], np.empty(2)

    def f(q, dq):
        assert lu_solve(model.mass_matrix(q), tau - model.bias(q, dq), qdd)
        return dq, qdd.copy()

    for k in range(steps):
        if k % hold == 0 and k // hold not in drop:
            t = k * h + (0.0 if k == 0 else rng.uniform(-0.02, 0.02) * P)
            tau = ctrl.update(t, q.copy(), dq.copy()).copy()
            taus.append(tau)
        k1 = f(q, dq)
        k2 = f(q + 0.5 * h * k1[0], dq + 0.5 * h * k1[1])
        k3 = f(q + 0.5 * h * k2[0], dq + 0.5 * h * k2[1])
        k4 = f(q + h * k3[0], dq + h * k3[1])
        q = q + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        dq = dq + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    e = q - ref.sample(np.array([steps * h]))[0][0]
    return np.array(taus), e


def test_a_loop_that_drops_periods_at_random_goes_on_and_counts_them():
    """About one control instant in six dropped at random (seeded, up to three in a row):
    the default policy ends with a finite torque no larger than the undisturbed loop's, the
    tracking error of that loop, one warning, and the count of dropped instants; strict
    raises at the first one."""
    sc = smcarm.paper_scenario(1, "biftsmc").with_sim(control_period=P, dt=2.5e-4, t_end=1.0)
    sc = sc.with_deployment(acceleration="levant")
    t_end, K = 0.3, 300
    rng = np.random.default_rng(22)
    drop, k = set(), 5
    while k < K - 5:  # the last run of drops is followed by an update too
        run = int(rng.integers(1, 4))
        drop.update(range(k, k + run))
        k += run + int(rng.integers(3, 12))
    base_tau, base_e = _plant_loop(smcarm.Controller.from_scenario(sc), sc, set(), t_end)
    ctrl = smcarm.Controller.from_scenario(sc)
    with pytest.warns(smcarm.controller.MissedPeriodWarning) as seen:
        taus, e = _plant_loop(ctrl, sc, drop, t_end)
    assert len(seen) == 1
    assert ctrl.missed_periods == len(drop) and 30 < len(drop) < 80
    assert ctrl.off_period_updates == len({k for k in drop if k + 1 not in drop})
    assert np.all(np.isfinite(taus)) and len(taus) == K - len(drop)
    assert np.max(np.abs(taus)) <= np.max(np.abs(base_tau))
    assert np.max(np.abs(e)) < 2 * np.max(np.abs(base_e))  # 1.7e-6 rad against 1.2e-6
    strict = smcarm.Controller.from_scenario(sc, strict=True)
    with pytest.raises(ValueError, match="refused under strict=True"):
        _plant_loop(strict, sc, drop, t_end)
    # the last update it took was the instant before the first drop
    assert strict.state.t_last == pytest.approx((min(drop) - 1) * P, abs=0.03 * P)


# ---- never a non-finite torque ------------------------------------------------------------

def test_an_absurd_input_whose_torque_overflows_is_refused_and_changes_nothing():
    """q = ±1e308 passes every input check and used to give the torque [nan, nan]."""
    ctrl, twin = _ctrl(), _ctrl()
    good = _good()
    for c in (ctrl, twin):
        c.reset(good["q"])
        _update(c, 0.0, good)
    with pytest.warns(smcarm.controller.MissedPeriodWarning):
        _update(ctrl, 3 * P, good)  # a count and a warned flag that must stay as they are
        _update(twin, 3 * P, good)
    before = ctrl.get_state()
    buf = ctrl._buf.copy()
    for name, value in (("q", np.array([1e308, -1e308])), ("dq", np.array([0.0, 1e300]))):
        with pytest.raises(ValueError) as err:
            _update(ctrl, 6 * P, {**good, name: value})  # late again: counted if it passed
        msg = str(err.value)
        assert "\n" not in msg and msg.startswith(f"update(): {name}: expected magnitudes up "
                                                   f"to 1e+06") and "non-finite" in msg, msg
        assert _same_state(ctrl.get_state(), before)
        np.testing.assert_array_equal(ctrl._buf, buf)  # scratch and all
    assert ctrl.missed_periods == 2
    np.testing.assert_array_equal(_update(ctrl, 4 * P, good), _update(twin, 4 * P, good))


def test_a_non_finite_torque_from_moderate_inputs_is_refused_and_changes_nothing():
    """Gains near the largest float (a packed array is taken as it is) overflow the torque at
    ordinary inputs: the error names the law, the state is the last update's."""
    base = _ctrl("ctc")
    ctrl = smcarm.Controller(base.law, base.gains * 2e305, base.nominal, P, base.deployment)
    assert np.all(np.isfinite(ctrl.gains))
    good = {**_good(), "q": np.array([3.0, -3.0]), "q_ref": np.array([-3.0, 3.0])}
    ctrl.reset(good["q"])
    before = ctrl.get_state()
    with pytest.raises(ValueError, match=r"CTC gave a non-finite torque or state from finite "
                                         r"inputs at t = 0.0 s") as err:
        _update(ctrl, 0.0, good)
    assert "\n" not in str(err.value)
    assert _same_state(ctrl.get_state(), before) and ctrl.state.first
    assert np.all(ctrl.state.tau == 0.0)


def test_the_finiteness_check_tells_an_overflowing_sum_from_a_non_finite_number():
    """Finite torques whose sum overflows pass: the fast check's doubt is settled exactly."""
    law = smcarm.paper_scenario(1, "ctc").law
    ctrl = smcarm.Controller(law, {"kp": 1.0, "kd": 1.0}, smcarm.paper_scenario(1, "ctc")
                             .nominal, P)
    ctrl.reset()
    ctrl.state.tau[:] = 1.6e308
    assert not math.isfinite(sum(ctrl._rest_mv)) and ctrl._finite()
    ctrl.state.tau[1] = np.nan
    assert not ctrl._finite()


def test_a_short_vector_on_ur5_is_refused_instead_of_hanging():
    """The compiled RNEA's parent walk never ends on a 3-vector for a 6-joint arm."""
    pytest.importorskip("pinocchio")
    from smcarm.scenario import shipped_path

    sc = [s for s in smcarm.load_scenarios(shipped_path("ur5-circle")) if s.law.key == "ctc"][0]
    ctrl = smcarm.Controller.from_scenario(sc.with_sim(t_end=0.05, control_period=P))
    ctrl.reset(np.zeros(6))
    with pytest.raises(ValueError, match=r"q: expected a float64 array of shape \(6,\)"):
        ctrl.update(0.0, np.zeros(3), np.zeros(6), np.zeros(6), np.zeros(6), np.zeros(6))


def test_a_typing_error_from_bad_arguments_keeps_the_law_compiled():
    """engine.cache.call marks a law for the Python path only when its kernels fail alone."""
    ctrl = _ctrl("ctc")
    good = _good()
    ctrl.reset(good["q"])
    _update(ctrl, 0.0, good)
    m = ctrl.nominal
    q2 = np.zeros((2, 2))  # a 2-D q: Numba's TypingError inside controller_update
    args = (False, P, q2, good["dq"], good["q_ref"], good["dq_ref"], good["qdd_ref"],
            good["qdd"], m.params, ctrl.gains, ctrl._dep_i, ctrl._dep_f, P, ctrl._buf.copy(),
            ctrl._nz, ctrl._nw, ctrl._inp)
    with pytest.raises(Exception) as err:
        cache.call("controller_update", m.mass_matrix_kernel, m.bias_kernel, ctrl.law, *args)
    # Numba's typing error, or the first-class call's own check of its argument types
    assert (type(err.value).__module__.startswith("numba.core.errors")
            or "mismatch of argument types" in str(err.value))
    key = tuple(id(k) for k in (m.mass_matrix_kernel, m.bias_kernel, ctrl.law.torque,
                                ctrl.law.zdot))
    assert key not in cache._FAILED
    cl = cache.closed_loop(m.mass_matrix_kernel, m.bias_kernel, ctrl.law)
    assert cl.compiled and cache.is_compiled(cl.module.controller_update)


# ---- the controller's own reference -------------------------------------------------------

def _sine():
    return JointSine(np.array([0.1, -0.2]), np.array([[0.3, 0.2], [0.1, 0.05]]),
                     np.array([[1.0, 2.0], [3.0, 0.5]]), np.array([[0.0, 1.0], [0.3, 0.0]]))


def _quintic():
    return Quintic(np.array([0.5, 1.0, 2.5]), np.array([[0.0, 0.0], [1.0, -0.5], [0.2, 0.3]]))


def _into(ref, t, n=2):
    """sample_into at ``t`` into a NaN-filled flat buffer (as an array and as a memoryview),
    as a (3, n) array."""
    out = np.full(3 * n, np.nan)
    ref.sample_into(t, out)
    view = np.full(3 * n, np.nan)
    ref.sample_into(t, memoryview(view))
    np.testing.assert_array_equal(view, out)
    return out.reshape(3, n)


TIMES = (0.0, 0.37, 0.7, 1.0, 1.3, 2.6, 3.0, 5.1, 14.9)


@pytest.mark.parametrize("make", [_sine, _quintic, lambda: smcarm.paper_scenario(1, "ctc")
                                  .reference], ids=["joint_sine", "quintic", "circle_2r"])
def test_sample_into_equals_sample_and_the_derivatives_of_q(make):
    ref = make()
    h = 1e-5
    for t in TIMES:
        out = _into(ref, t)
        want = np.array([a[0] for a in ref.sample(np.array([t]))])
        scale = np.max(np.abs(want))
        np.testing.assert_allclose(out, want, rtol=0, atol=1e-14 * scale)
        # independent of sample: central differences of sample_into's own q and dq
        if t > h and all(abs(t - k) > 2 * h for k in (0.5, 1.0, 2.5)):  # quintic's knots
            fd_q = (_into(ref, t + h)[0] - _into(ref, t - h)[0]) / (2 * h)
            fd_dq = (_into(ref, t + h)[1] - _into(ref, t - h)[1]) / (2 * h)
            np.testing.assert_allclose(out[1], fd_q, rtol=0, atol=1e-7 * scale)
            np.testing.assert_allclose(out[2], fd_dq, rtol=0, atol=1e-6 * scale)


def test_sample_into_of_the_closed_forms():
    """The sinusoid's formula and the 2R circle's kinematics, written out here."""
    ref = _sine()
    t = 0.81
    A, W, F = ref.amplitude, ref.frequency, ref.phase
    out = _into(ref, t)
    np.testing.assert_allclose(out[0], ref.offset + (A * np.sin(W * t + F)).sum(0), atol=1e-15)
    np.testing.assert_allclose(out[1], (A * W * np.cos(W * t + F)).sum(0), atol=1e-15)
    np.testing.assert_allclose(out[2], -(A * W ** 2 * np.sin(W * t + F)).sum(0), atol=1e-15)
    circ = smcarm.paper_scenario(1, "ctc").reference
    l1, l2 = circ.model.params[:2]
    for t in (0.0, 2.2, 9.7):
        q, dq, ddq = _into(circ, t)
        x = [l1 * np.cos(q[0]) + l2 * np.cos(q[0] + q[1]),
             l1 * np.sin(q[0]) + l2 * np.sin(q[0] + q[1])]
        J = np.array([[-x[1], -l2 * np.sin(q[0] + q[1])], [x[0], l2 * np.cos(q[0] + q[1])]])
        np.testing.assert_allclose(x, [0.3 + 0.05 * np.cos(t), 0.15 + 0.05 * np.sin(t)],
                                   rtol=0, atol=1e-15)
        np.testing.assert_allclose(J @ dq, [-0.05 * np.sin(t), 0.05 * np.cos(t)], rtol=0,
                                   atol=1e-15)
        assert q[1] > 0  # elbow down


def test_limit_checked_sample_into_equals_sample_and_refuses_as_it():
    pytest.importorskip("pinocchio")
    from smcarm.scenario import shipped_path

    sc = smcarm.load_scenarios(shipped_path("panda-joint-sine"))[0]
    ref = sc.reference
    assert isinstance(ref, LimitChecked) and ref._bounds is not None
    for t in (0.0, 1.7, 9.3):
        want = np.array([a[0] for a in ref.sample(np.array([t]))])
        np.testing.assert_allclose(_into(ref, t, 7), want, rtol=0,
                                   atol=1e-14 * np.max(np.abs(want)))
    n = sc.n
    wide = LimitChecked(ref.model, JointSine(np.zeros(n), np.full((1, n), 10.0),
                                             np.ones((1, n)), np.zeros((1, n))))
    with pytest.raises(smcarm.ScenarioError) as by_sample:
        wide.sample(np.array([1.0]))
    with pytest.raises(smcarm.ScenarioError) as by_into:
        _into(wide, 1.0, n)
    assert str(by_into.value) == str(by_sample.value)
    assert "leaves the limits of joint 1" in str(by_into.value)


def test_own_reference_update_equals_the_passed_reference():
    a, b = _ctrl(), _ctrl()
    ref = a.reference
    q, dq = np.array([0.1, 0.2]), np.array([0.0, 0.1])
    a.reset(q)
    b.reset(q)
    for k in range(20):
        t = k * P
        r = [x[0].copy() for x in ref.sample(np.array([t]))]
        # sample_into's math.sin and NumPy's sin may differ in the last bit
        np.testing.assert_allclose(a.update(t, q, dq), b.update(t, q, dq, *r), rtol=1e-12,
                                   atol=0)


# ---- allocations counted by Numba's runtime ------------------------------------------------

_NRT_SCRIPT = textwrap.dedent("""
    import json, sys
    import numba
    numba.config.NRT_STATS = True
    import numpy as np
    from numba.core.runtime import rtsys
    import smcarm
    from smcarm.laws import get_law

    laws = json.loads(sys.argv[1])
    sc = smcarm.paper_scenario(1, "ctc").with_sim(control_period=1e-3)
    ref = sc.reference
    out = {}
    for key in laws:
        law = get_law(key)
        gains = {p.name: p.default if p.default is not None else
                 (p.tune[0] * p.tune[1]) ** 0.5 if p.tune else
                 0.5 * (p.lo + p.hi) if p.hi < np.inf else p.lo + 1.0 for p in law.params}
        ctrl = smcarm.Controller(law, gains, sc.nominal, 1e-3,
                                 sc.deployment.__class__(acceleration="levant"), ref)
        q, dq = np.array([0.1, 0.2]), np.array([0.0, 0.1])
        r = [x[0].copy() for x in ref.sample(np.array([0.0]))]
        ctrl.reset(q)
        ctrl.update(0.0, q, dq, *r)
        counts = []
        for own in (False, True):
            a = rtsys.get_allocation_stats()
            for k in range(1, 51):
                t = (k + (50 if own else 0)) * 1e-3
                ctrl.update(t, q, dq) if own else ctrl.update(t, q, dq, *r)
            b = rtsys.get_allocation_stats()
            counts.append((b.alloc - a.alloc) / 50)
        out[key] = counts
    print(json.dumps(out))
""")


def _nrt_keys(group: int) -> list[str]:
    """Every shipped law, and each observer on a law with and one without states (all laws with
    ``SMCARM_TEST_ALL_OBSERVED=1``: 39 compiles of the update, minutes from a cold cache), in
    three groups that parallel test workers can share."""
    from smcarm.laws import REGISTRY
    from smcarm.laws.observers import OBSERVERS

    base = sorted(k for k in REGISTRY if "+" not in k and REGISTRY[k].origin == "smcarm")
    assert len(base) == 14 and set(OBSERVERS) == {"ndob", "eso"}
    observed = (base if os.environ.get("SMCARM_TEST_ALL_OBSERVED") == "1"
                else ["ctc", "biftsmc"])
    keys = base + [f"{k}+{o}" for k in observed for o in OBSERVERS]
    return keys[group::3]


@pytest.mark.parametrize("group", [0, 1, 2])
def test_update_allocates_only_the_wrapping_of_its_array_arguments(group):
    """The NRT allocations per update are the 12 array arguments of the compiled call (Numba
    wraps each one), with the reference passed and with the controller's own reference (sampled
    in Python into its buffers), for every law of :func:`_nrt_keys`."""
    keys = _nrt_keys(group)
    env = dict(os.environ, NUMBA_NRT_STATS="1")
    run = subprocess.run([sys.executable, "-c", _NRT_SCRIPT, json.dumps(keys)], env=env,
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    counts = json.loads(run.stdout.strip().splitlines()[-1])
    n_args = 12  # q, dq, the reference (3), qdd, p_nom, gains, dep_i, dep_f, buf, inp
    assert counts == {k: [n_args, n_args] for k in keys}

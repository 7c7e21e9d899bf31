"""The real-loop Controller refuses bad input before the compiled call (and changes nothing
then), keeps one compiled specialization, samples its own reference without allocating, and
its compiled work allocates nothing beyond Numba's wrapping of the arguments."""

from __future__ import annotations

import json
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
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)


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


def test_time_must_advance_by_one_period_within_the_jitter_tolerance():
    ctrl = _ctrl()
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
    with pytest.raises(smcarm.ScenarioError, match="jitter"):
        smcarm.Controller(ctrl.law, ctrl.gains, ctrl.nominal, P, jitter=1.5)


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

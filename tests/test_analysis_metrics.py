"""Performance measures (metrics.py) on hand-built Results with hand-computed values."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import smcarm
from smcarm.analysis.metrics import metric_columns, window_mask


def _result(t, q, q_ref, tau=None, x=None, x_ref=None, dq=None, dq_ref=None):
    K = len(t)
    z2 = np.zeros((K, 2))
    return smcarm.Result(t=t, q=q, dq=z2 if dq is None else dq, q_ref=q_ref,
                         dq_ref=z2 if dq_ref is None else dq_ref, ddq_ref=z2,
                         tau=z2 if tau is None else tau, qdd=z2, z=np.zeros((K, 0)), x=x,
                         x_ref=x_ref, controller="X", scenario="synthetic")


@pytest.fixture
def grid():
    """t = 0, 0.1, ..., 20 s; the window [1, 15] is samples 10..150 inclusive (141 samples)."""
    t = np.linspace(0.0, 20.0, 201)
    return t, np.arange(10, 151)


def test_rms_errors_over_inclusive_window(grid, rng):
    t, idx = grid
    q_ref = rng.normal(size=(len(t), 2))
    err = rng.normal(size=(len(t), 2)) * [1e-3, 2e-3]
    x_ref = rng.normal(size=(len(t), 2))
    xerr = rng.normal(size=(len(t), 2)) * [1e-4, 3e-4]
    res = _result(t, q_ref + err, q_ref, x=x_ref + xerr, x_ref=x_ref)
    out = smcarm.rms_errors(res, 1.0, 15.0)
    assert list(out) == ["e_x", "e_y", "e_1", "e_2"]
    for j, lab in enumerate(("e_1", "e_2")):
        hand = np.sqrt(sum(err[k, j] ** 2 for k in idx) / len(idx))
        np.testing.assert_allclose(out[lab], hand, rtol=1e-13)
    for j, lab in enumerate(("e_x", "e_y")):
        hand = np.sqrt(sum(xerr[k, j] ** 2 for k in idx) / len(idx))
        np.testing.assert_allclose(out[lab], hand, rtol=1e-13)
    # the Result method uses the default window (1, 15)
    assert res.rms_errors() == out


def test_rms_constant_error_and_no_task_space(grid):
    """A constant error c has RMS |c|; without x only joint columns appear."""
    t, _ = grid
    q_ref = np.zeros((len(t), 2))
    res = _result(t, q_ref + [0.25, -0.5], q_ref)
    out = smcarm.rms_errors(res, 1.0, 15.0)
    assert out == pytest.approx({"e_1": 0.25, "e_2": 0.5}, rel=1e-14)


def test_window_excludes_outside_samples(grid):
    """Errors outside [1, 15] (here huge) do not count."""
    t, idx = grid
    q_ref = np.zeros((len(t), 2))
    q = np.full((len(t), 2), 1e3)
    q[idx] = 2e-3
    res = _result(t, q, q_ref)
    assert smcarm.rms_errors(res, 1.0, 15.0)["e_1"] == pytest.approx(2e-3, rel=1e-13)


def test_tv_tau_square_wave(grid):
    """Square wave ±1 switching every 5 samples on joint 1, ±3 every 10 on joint 2: the total
    variation over the window is (number of switches inside) × (jump)."""
    t, idx = grid
    k = np.arange(len(t))
    tau = np.stack([np.where((k // 5) % 2 == 0, 1.0, -1.0),
                    np.where((k // 10) % 2 == 0, 3.0, -3.0)], -1)
    res = _result(t, np.zeros((len(t), 2)), np.zeros((len(t), 2)), tau=tau)
    # switches between consecutive window samples (k-1, k), k = 11..150
    sw1 = sum(1 for kk in range(11, 151) if kk % 5 == 0)
    sw2 = sum(1 for kk in range(11, 151) if kk % 10 == 0)
    m = smcarm.metrics(res, 1.0, 15.0)
    assert m["tv_tau"] == pytest.approx(2.0 * sw1 + 6.0 * sw2, rel=1e-15)
    assert sw1 == 28 and sw2 == 14
    assert m["tau_max"] == 3.0


def test_metrics_columns_and_velocity_rms(grid, rng):
    t, idx = grid
    z = np.zeros((len(t), 2))
    dv = rng.normal(size=(len(t), 2))
    tau = rng.normal(size=(len(t), 2))
    tau[0] = [100.0, -200.0]  # outside the window, still counts for tau_max
    res = _result(t, z, z, tau=tau, dq=dv, dq_ref=z, x=z, x_ref=z)
    m = res.metrics()
    assert list(m) == metric_columns(2, ("x", "y"))
    np.testing.assert_allclose(m["ev_1"], np.sqrt(np.mean(dv[idx, 0] ** 2)), rtol=1e-13)
    assert m["tau_max"] == 200.0
    np.testing.assert_allclose(m["tv_tau"], np.abs(np.diff(tau[idx], axis=0)).sum(), rtol=1e-13)


def test_window_with_fewer_than_two_samples_raises(grid):
    t, _ = grid
    res = _result(t, np.zeros((len(t), 2)), np.zeros((len(t), 2)))
    for t0, t1 in [(1.0, 1.0), (1.01, 1.09), (30.0, 40.0)]:
        with pytest.raises(ValueError, match="fewer than two samples"):
            smcarm.rms_errors(res, t0, t1)
        with pytest.raises(ValueError):
            smcarm.metrics(res, t0, t1)
    assert window_mask(t, 1.0, 1.1).sum() == 2


def test_run_status_ok_lost_and_diverged_from_the_thresholds(grid):
    from dataclasses import replace

    from smcarm.analysis.metrics import run_status

    t, _ = grid
    q_ref = np.zeros((len(t), 2))
    q = q_ref.copy()
    q[:, 1] = 0.05  # RMS e_2 = 0.05 rad over the window
    res = _result(t, q, q_ref, x=np.zeros((len(t), 2)), x_ref=np.zeros((len(t), 2)))
    assert run_status(res) == ("ok", "")
    st, det = run_status(replace(res, lost=(0.04, 0.05)))
    assert st == "lost" and "e_2 = 0.05 rad > lost_joint = 0.04 rad" in det
    # the task-space threshold is its own
    x = np.zeros((len(t), 2))
    x[:, 0] = 0.2
    st, det = run_status(replace(res, x=x))
    assert st == "lost" and "e_x = 0.2 m > lost_task = 0.05 m" in det
    # an error outside the window does not count; a non-finite value anywhere diverges
    q2 = q_ref.copy()
    q2[t > 16] = 5.0
    assert run_status(replace(res, q=q2))[0] == "ok"
    q2[180, 0] = np.nan
    st, det = run_status(replace(res, q=q2))
    assert st == "diverged" and "t = 18" in det


def test_limit_ratios_and_violations(grid):
    from dataclasses import replace

    from smcarm.analysis.metrics import run_status

    t, _ = grid
    z = np.zeros((len(t), 2))
    tau = z.copy()
    tau[3] = [-30.0, 5.0]       # before the window: a limit holds over the whole run
    dq = z.copy()
    dq[50, 1] = 1.5
    res = _result(t, z, z, tau=tau, dq=dq)
    m = res.metrics()
    assert np.isnan(m["tau_peak_ratio"]) and np.isnan(m["dq_peak_ratio"])  # no limits declared
    lim = replace(res, torque_limit=np.array([20.0, 10.0]), velocity_limit=np.array([2.0, 1.0]))
    m = lim.metrics()
    assert m["tau_peak_ratio"] == 1.5 and m["dq_peak_ratio"] == 1.5
    st, det = run_status(lim)
    assert st == "ok"
    assert "torque 1.5x its limit (joint 1, t = 0.3 s)" in det
    assert "velocity 1.5x its limit (joint 2, t = 5 s)" in det
    within = replace(res, torque_limit=np.array([40.0, 10.0]), velocity_limit=np.array([2.0, 2.0]))
    assert within.metrics()["tau_peak_ratio"] == 0.75 and run_status(within) == ("ok", "")


def test_ctc_with_vanishing_gains_is_lost_not_ok():
    """The issue's case: kp = kd = 1e-9 over 3 s falls away from the reference (q2 ≈ −500 rad)
    without tripping the divergence bound; its status says lost."""
    sc = smcarm.paper_scenario(1, "ctc").with_gains(kp=1e-9, kd=1e-9).with_sim(t_end=3.0)
    sc = dataclasses.replace(sc, window=(1.0, 3.0))
    res = smcarm.simulate(sc)
    assert abs(res.q[-1, 1]) > 100
    assert res.status == "lost" and "lost_joint = 0.1 rad" in res.status_detail


def test_module_functions_use_the_runs_window(grid, rng):
    """``smcarm.metrics(result)`` and ``smcarm.rms_errors(result)`` score the run on its own
    window (the scenario's), like ``Result.metrics()``; explicit bounds still win."""
    import dataclasses

    t, _ = grid
    q_ref = rng.normal(size=(len(t), 2))
    res = dataclasses.replace(_result(t, q_ref + rng.normal(size=(len(t), 2)), q_ref),
                              window=(2.0, 18.0))
    def same(a, b):  # no limits here: tau_peak_ratio, dq_peak_ratio are NaN in both
        return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True)
                                             for k in a)

    assert same(smcarm.metrics(res), res.metrics())
    assert same(smcarm.metrics(res), smcarm.metrics(res, 2.0, 18.0))
    assert smcarm.rms_errors(res) == smcarm.rms_errors(res, 2.0, 18.0)
    assert not same(smcarm.metrics(res), smcarm.metrics(res, 1.0, 15.0))
    assert same(smcarm.metrics(res, t1=10.0), smcarm.metrics(res, 2.0, 10.0))


# The fast paths of metrics.py against the plain NumPy definitions, bit for bit.

def _plain_rms(a, b, mask):
    return np.sqrt(np.mean(np.square(a[mask] - b[mask]), axis=0))


def _bits(x):
    return np.asarray(x, dtype=float).tobytes()


@pytest.mark.parametrize("n", [1, 2, 3, 6, 7])
def test_rms_diff_equals_the_plain_expression_bit_for_bit(n, rng):
    """The compiled RMS sums in NumPy's order (row after row for n >= 2); one column falls
    back to NumPy (which then sums pairwise). Wide magnitudes make any other order show."""
    from smcarm.analysis.metrics import rms_diff, window_rows

    for M in (3, 9, 17, 130, 1001, 14001):
        t = np.arange(M) * 1e-3
        a = rng.normal(size=(M, n)) * np.exp(rng.uniform(-25, 25, (M, n)))
        b = rng.normal(size=(M, n)) * np.exp(rng.uniform(-25, 25, (M, n)))
        for t0, t1 in ((0.0, t[-1]), (t[1], t[-1]), (t[M // 3], t[M // 3 + 1])):
            rows = window_rows(t, t0, t1)
            assert isinstance(rows, slice)
            mask = window_mask(t, t0, t1)
            assert _bits(rms_diff(a, b, rows)) == _bits(_plain_rms(a, b, mask))
            assert _bits(rms_diff(a, b, mask)) == _bits(_plain_rms(a, b, mask))
    a[5, 0], b[7, -1] = np.nan, np.inf  # non-finite values propagate as in NumPy
    rows = window_rows(t, 0.0, t[-1])
    assert _bits(rms_diff(a, b, rows)) == _bits(_plain_rms(a, b, window_mask(t, 0.0, t[-1])))


def test_window_rows_are_the_masks_samples():
    from smcarm.analysis.metrics import window_rows

    t = np.arange(2001) * 0.005
    for t0, t1 in ((0.0, 10.0), (1.0, 3.0), (0.0049999, 0.0100001), (-1.0, 100.0)):
        rows = window_rows(t, t0, t1)
        assert isinstance(rows, slice)
        np.testing.assert_array_equal(t[rows], t[window_mask(t, t0, t1)])
    u = t.copy()
    u[[10, 500]] = u[[500, 10]]  # not increasing: the window is not one run of rows
    rows = window_rows(u, 0.0, 1.0)
    assert not isinstance(rows, slice)
    np.testing.assert_array_equal(rows, window_mask(u, 0.0, 1.0))


def _plain_metrics(r, t0, t1):
    """metrics() as boolean masks and NumPy reductions (its original form)."""
    from smcarm.analysis.metrics import limit_ratios

    m = window_mask(r.t, t0, t1)
    out = {}
    if r.x is not None:
        for lab, v in zip(r.task_labels, _plain_rms(r.x_ref, r.x, m), strict=True):
            out[f"e_{lab}"] = float(v)
    ej = _plain_rms(r.q_ref, r.q, m)
    out.update({f"e_{i + 1}": float(v) for i, v in enumerate(ej)})
    out.update({f"ev_{i + 1}": float(v) for i, v in enumerate(_plain_rms(r.dq_ref, r.dq, m))})
    out["tau_max"] = float(np.max(np.abs(r.tau)))
    out["tv_tau"] = float(np.abs(np.diff(r.tau[m], axis=0)).sum())
    out.update(limit_ratios(r))
    est = np.asarray(r.err)[m]
    est = est[~np.isnan(est)]
    local, e = float(np.mean(est)), float(np.max(ej))
    out["step_err"] = local / e
    return out


@pytest.mark.parametrize("law", ["biftsmc", "smc"])
def test_metrics_and_status_of_simulated_runs_equal_the_plain_definitions(law):
    """A run's metrics (task and joint space) and its status detail, with a step_tol low
    enough to flag it, equal the masks-and-NumPy computation bit for bit."""
    sc = smcarm.paper_scenario(1, law).with_sim(t_end=0.6)
    sc = dataclasses.replace(sc, window=(0.1, 0.6), step_tol=1e-30)
    r = smcarm.simulate(sc)
    for t0, t1 in ((0.1, 0.6), (0.0, 0.6), (0.2, 0.35)):
        got, want = r.metrics(t0, t1), _plain_metrics(r, t0, t1)
        assert list(got) == list(want)
        assert all(_bits(got[k]) == _bits(want[k]) for k in got), (got, want)
    want = _plain_metrics(r, 0.1, 0.6)
    assert r.status == "ok"
    assert r.status_detail == (f"step-dependent: step_err = {want['step_err']:.3g} > step_tol "
                               f"= 1e-30; its metrics change with dt (check with smcarm run "
                               f"--check-step)")


def test_a_results_reference_arrays_are_fresh_copies_of_the_samples():
    """finish() gives each Result its own writable q_ref, dq_ref, ddq_ref and x_ref, equal to
    the prepared samples and to the reference's task path."""
    from smcarm.engine.prepare import prepare

    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.05)
    a, b = smcarm.simulate(sc), smcarm.simulate(sc)
    p = prepare(sc)
    for k, name in enumerate(("q_ref", "dq_ref", "ddq_ref")):
        np.testing.assert_array_equal(getattr(a, name), p.ref[:, 0, k])
        assert getattr(a, name).flags.writeable and getattr(a, name).flags.c_contiguous
        assert not np.shares_memory(getattr(a, name), getattr(b, name))
    np.testing.assert_array_equal(a.x_ref, sc.reference.task(p.t))
    assert a.x_ref.flags.writeable and not np.shares_memory(a.x_ref, b.x_ref)
    a.q_ref[:] = 0.0  # a Result's arrays are its own
    assert smcarm.simulate(sc).q_ref.tobytes() == b.q_ref.tobytes()

"""The engine template run as plain Python (the fallback for laws Numba cannot compile) equals
the compiled loop; a law that fails to compile falls back with one notice line."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import smcarm
from smcarm.engine import cache


def _python_law(law):
    """The same law with its kernels as plain Python functions (what a NumPy prototype is)."""
    return dataclasses.replace(law, torque=law.torque.py_func, zdot=law.zdot.py_func)


def _compare(sc):
    a = smcarm.simulate(sc)
    b = smcarm.simulate(dataclasses.replace(sc, law=_python_law(sc.law)))
    for name in ("q", "dq", "tau", "qdd", "z"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-12,
                                   err_msg=name)
    return a


@pytest.mark.parametrize("case,key,period", [(1, "ctc", 0.0), (1, "smc", 0.0),
                                             (2, "biftsmc", 0.0), (2, "nftsmc", 0.005),
                                             (1, "biftsmc", 0.002)])
def test_python_path_equals_compiled(case, key, period):
    sc = smcarm.paper_scenario(case, key).with_sim(t_end=0.3, control_period=period)
    _compare(sc)


def test_python_path_evaluates_a_nominal_that_is_not_a_scaled_copy():
    """nominal_scale = 0: a nominal with one parameter changed is evaluated, not scaled."""
    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.3)
    p = sc.nominal.params.copy()
    p[2] *= 0.8
    sc = dataclasses.replace(sc, nominal=dataclasses.replace(sc.nominal, params=p))
    a = _compare(sc)
    b = smcarm.simulate(smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.3))
    assert np.max(np.abs(a.tau - b.tau)) > 1e-6


@pytest.mark.parametrize("key,options", [
    ("biftsmc", dict(noise_q=np.full(2, 1e-5), noise_dq=np.full(2, 1e-3), delay_samples=1,
                     counts_per_rev=2.0 ** 17, acceleration="levant",
                     torque_limit=np.array([60.0, 20.0]),
                     torque_rate_limit=np.array([5000.0, 2000.0]))),
    ("smc", dict(noise_q=np.full(2, 1e-5), acceleration="filtered_difference",
                 torque_limit=np.array([40.0, 15.0]))),
])
def test_python_path_equals_compiled_under_deployment(key, options):
    """Sensors, estimated acceleration, actuator limits and anti-windup, to round-off."""
    sc = smcarm.paper_scenario(2, key).with_sim(t_end=0.3, dt=2e-4, control_period=1e-3)
    a = _compare(sc.with_deployment(**options))
    assert np.ptp(a.tau[:, 1]) > 0  # the run did something


def _torque_with_scipy(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """CTC written with a SciPy call: Numba cannot compile this."""
    import scipy.linalg

    v = qdd_ref - g[0] * e - g[1] * de
    out[:] = scipy.linalg.blas.dgemv(1.0, Mh, v) + hh


def test_a_law_numba_cannot_compile_runs_on_the_python_path(capsys):
    from smcarm._jit import kernel

    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.2)
    bad = dataclasses.replace(sc.law, key="ctc_scipy", torque=kernel(_torque_with_scipy))
    res = smcarm.simulate(dataclasses.replace(sc, law=bad))
    ref = smcarm.simulate(sc)
    np.testing.assert_allclose(res.q, ref.q, rtol=0, atol=1e-12)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Numba could not compile it" in err
    smcarm.simulate(dataclasses.replace(sc, law=bad))  # the notice is said once
    assert capsys.readouterr().err == ""
    assert any("Numba could not compile" in why for why in cache._FAILED.values())


_SHARED_CASES = [("ctc", {}), ("smc", {}), ("biftsmc", {}), ("pdg", {"kp": 400.0, "kd": 40.0}),
                 ("ctc+ndob", {"kp": 500.0, "kd": 50.0, "l": 20.0})]


@pytest.mark.parametrize("cap", [np.inf, 5.0])
@pytest.mark.parametrize("key,gains", _SHARED_CASES)
def test_continuous_and_sampled_modes_give_one_law_evaluation(key, gains, cap):
    """The continuous loop writes the law's evaluation and the saturation in place (a call per
    stage costs its arguments' reference counting); the sampled mode calls ``control_torque``.
    At one state they must give the same torque, bit for bit: the continuous loop's first
    stage (a run of zero steps) against ``control_torque`` with an ideal actuator whose torque
    limit is the saturation cap."""
    from smcarm.engine.deployment import Deployment
    from smcarm.engine.prepare import prepare

    sc = smcarm.paper_scenario(1, "ctc")
    if key != "ctc":
        sc = sc.with_law(key, **gains) if gains else smcarm.paper_scenario(1, key)
    sc = dataclasses.replace(sc, q0_offset=np.array([0.1, -0.2]), dq0=np.array([0.3, 0.1]))
    if np.isfinite(cap):
        sc = sc.with_sim(t_end=0.01, saturate=True)
        sc = dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, model=dataclasses.replace(
            sc.plant.model, torque_limit=np.full(2, cap))))
    else:
        sc = sc.with_sim(t_end=0.01)
    p = prepare(sc)
    n = p.n
    rec = p.records()
    plant, ctrl, exo, dep, out = p.loop_args(rec)
    plant = plant._replace(nsteps=0)           # the first stage only
    ctrl = ctrl._replace(nom_scale=0.0)        # the nominal model evaluated, as when sampled
    m = sc.plant.model
    mod = cache.closed_loop(m.mass_matrix_kernel, m.bias_kernel, sc.law)
    assert mod.loop(plant, ctrl, exo, dep, out) == -1
    continuous = rec["tau"][0]
    assert np.all(np.isfinite(continuous))
    if np.isfinite(cap):
        assert np.max(np.abs(continuous)) == cap  # the cap is reached: the clip is tested

    dep_i, dep_f = Deployment(torque_limit=np.full(n, cap)).pack(n, sc.sim.dt)
    e = p.q0 - p.ref[0, 0, 0]
    de = p.dq0 - p.ref[0, 0, 1]
    ddr = p.ref[0, 0, 2].copy()
    nan = lambda *s: np.full(s, np.nan)  # noqa: E731
    tau, cmd, lim = nan(n), nan(n), nan(n)
    w = nan(sc.law.work_size(n))
    mod.control_torque(True, 0.0, p.q0.copy(), p.dq0.copy(), e, de, ddr, p.z0.copy(),
                       sc.nominal.params, sc.gains, w, dep_i, dep_f, nan(n, n), nan(n), cmd,
                       np.zeros(n), tau, lim, sc.law.input_offsets(n), np.zeros(2 * n))
    np.testing.assert_array_equal(tau, continuous)


@pytest.mark.parametrize("key,gains", [("slotine_li", dict(lam=20.0, kd=[50.0, 20.0])),
                                       ("tsctc", dict(kp=400.0, kd=40.0))])
def test_python_path_equals_compiled_for_laws_with_inputs(key, gains):
    """Laws that declare extra inputs (Ĉ; q̇ and the task kinematics): the loop's law_inputs,
    entered by address when compiled, is the Python function on the Python path."""
    sc = smcarm.paper_scenario(1, "ctc").with_law(key, **gains).with_sim(t_end=0.2)
    assert sc.law.inputs
    a = _compare(sc)
    assert np.ptp(a.tau) > 1.0

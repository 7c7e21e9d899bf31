"""The Python-path loop (_pyloop.py) equals the compiled loop on the closed-form 2R arm."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import smcarm


def _as_python(sc):
    m = dataclasses.replace(sc.plant.model, compiled=False)
    nom = dataclasses.replace(sc.nominal, compiled=False)
    return dataclasses.replace(sc, plant=dataclasses.replace(sc.plant, model=m), nominal=nom)


@pytest.mark.parametrize("case,key,period", [(1, "ctc", 0.0), (1, "smc", 0.0),
                                             (2, "biftsmc", 0.0), (2, "nftsmc", 0.005),
                                             (1, "biftsmc", 0.002)])
def test_python_loop_equals_compiled(case, key, period):
    sc = smcarm.paper_scenario(case, key).with_sim(t_end=2.0, control_period=period)
    a, b = smcarm.simulate(sc), smcarm.simulate(_as_python(sc))
    for name in ("q", "dq", "tau", "qdd", "z"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-12,
                                   err_msg=name)


def test_python_loop_evaluates_a_nominal_that_is_not_a_scaled_copy():
    """nominal_scale = 0 path: a nominal with one parameter changed differs from the scaled one
    and equals the compiled loop's result."""
    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=1.0)
    p = sc.nominal.params.copy()
    p[2] *= 0.8
    sc = dataclasses.replace(sc, nominal=dataclasses.replace(sc.nominal, params=p))
    a, b = smcarm.simulate(sc), smcarm.simulate(_as_python(sc))
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.tau, a.tau, rtol=0, atol=1e-12)


@pytest.mark.parametrize("key,options", [
    ("biftsmc", dict(noise_q=np.full(2, 1e-5), noise_dq=np.full(2, 1e-3), delay_samples=1,
                     counts_per_rev=2.0 ** 17, acceleration="levant",
                     torque_limit=np.array([60.0, 20.0]),
                     torque_rate_limit=np.array([5000.0, 2000.0]))),
    ("smc", dict(noise_q=np.full(2, 1e-5), acceleration="filtered_difference",
                 torque_limit=np.array([40.0, 15.0]))),
])
def test_python_loop_equals_compiled_under_deployment(key, options):
    """Sensors, estimated acceleration, actuator limits and anti-windup on the Python path are
    the compiled loop's, to round-off (same seeded noise)."""
    sc = smcarm.paper_scenario(2, key).with_sim(t_end=1.0, dt=2e-4, control_period=1e-3)
    sc = sc.with_deployment(**options)
    a, b = smcarm.simulate(sc), smcarm.simulate(_as_python(sc))
    assert np.ptp(a.tau[:, 0]) > 0  # the run did something
    for name in ("q", "dq", "tau", "qdd", "z"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-12,
                                   err_msg=name)

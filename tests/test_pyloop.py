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


def test_python_loop_refuses_deployment_options():
    """The Python path has no sensors/actuator models: asking for them is a named error."""
    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.5, control_period=1e-3)
    sc = sc.with_deployment(noise_q=np.full(2, 1e-5))
    smcarm.simulate(sc)  # the compiled loop supports it
    with pytest.raises(smcarm.ScenarioError, match="deployment"):
        smcarm.simulate(_as_python(sc))

"""What a Scenario derives from itself: with_law, with_sim's metric window, checks done once."""

from __future__ import annotations

import numpy as np
import pytest

import smcarm
from smcarm.errors import ScenarioError
from smcarm.scenario import core as scenario_mod


def test_with_law_packs_and_validates_the_gains():
    sc = smcarm.paper_scenario(1, "ctc")
    smc = sc.with_law("smc", c=5.0, Xi=7.0, nu=0.1)
    assert smc.law.key == "smc" and smc.gains_input == {"c": 5.0, "Xi": 7.0, "nu": 0.1}
    # the packed gains are the law's own packing of the same mapping
    np.testing.assert_array_equal(smc.gains, smc.law.pack({"c": 5.0, "Xi": 7.0, "nu": 0.1}, 2))
    assert smc.with_law(sc.law, kp=500, kd=50).law is sc.law
    with pytest.raises(ScenarioError, match="unknown controller"):
        sc.with_law("nope", k=1.0)
    with pytest.raises(ScenarioError):
        sc.with_law("smc", c=5.0)  # Xi missing


def test_with_sim_moves_a_default_window_with_the_duration():
    sc = smcarm.paper_scenario(1, "ctc")
    assert sc.window == (1.0, 15.0)  # the shipped window is the default at 15 s
    short = sc.with_sim(t_end=3.0)
    assert short.window == (0.2, 3.0)
    res = smcarm.simulate(short.with_sim(t_end=0.3))
    assert res.window == (pytest.approx(0.02), 0.3) and res.status == "ok"


def test_with_sim_refuses_an_explicit_window_that_no_longer_fits():
    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=5.0, window=(2.0, 5.0))
    assert sc.window == (2.0, 5.0)
    assert sc.with_sim(dt=5e-4).window == (2.0, 5.0)  # still fits: kept
    with pytest.raises(ScenarioError) as err:
        sc.with_sim(t_end=1.0)
    assert err.value.field == "metrics.window" and "\n" not in str(err.value)
    assert sc.with_sim(t_end=1.0, window=(0.5, 1.0)).window == (0.5, 1.0)


def test_a_hand_built_scenario_gets_the_default_window():
    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=3.0)
    fresh = smcarm.Scenario(name="x", plant=sc.plant, nominal=sc.nominal, nominal_scale=1.0,
                            reference=sc.reference, law=sc.law, gains=sc.gains,
                            sim=sc.sim)
    assert fresh.window == (0.2, 3.0)


def test_the_timing_checks_run_once(monkeypatch):
    """Loader, Scenario.check and the simulator used to check the timing each; now one check
    per distinct SimOptions serves them all."""
    calls = []
    real = scenario_mod._check_timing.__wrapped__

    def counting(sim):
        calls.append(sim)
        return real(sim)

    import functools

    monkeypatch.setattr(scenario_mod, "_check_timing", functools.lru_cache(maxsize=64)(counting))
    sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.05, dt=5e-4)
    smcarm.simulate(sc)
    smcarm.simulate(sc)
    assert calls.count(sc.sim) == 1

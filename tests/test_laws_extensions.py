"""The laws beyond the paper's four (ASMC, ABIFTSMC, PID, STSMC) in every setting smcarm has: the
registry, every shipped scenario, sampled control under the realistic deployment, the Python-path
loop, and a Monte Carlo campaign."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

import smcarm
from smcarm.laws import REGISTRY, get_law, stsmc
from smcarm.scenario import shipped_names, shipped_path
from smcarm.studies.compare import realistic_scenario
from smcarm.studies.montecarlo import run_campaign

NEW = ("asmc", "abiftsmc", "pid", "stsmc", "pdg")


def with_law(scenarios: dict, key: str):
    """A scenario of the same file run by law ``key``, gains by the rule of
    paper-case2-adaptive.toml applied to the file's own SMC / BIFTSMC gains."""
    law = get_law(key)
    if key == "asmc":
        base = scenarios["smc"]
        src = base.gains_input
        g = {"c": src["c"], "nu": src["nu"], "Xi0": src["Xi"],
             "Xi_max": 5.0 * float(np.max(src["Xi"])), "gamma": 100.0, "sigma": 0.1}
    elif key == "abiftsmc":
        base = scenarios["biftsmc"]
        g = {**base.gains_input, "gamma": 10.0, "sigma": 0.1,
             "Lambda_max": 5.0 * float(np.max(base.gains_input["Lambda"]))}
    elif key == "stsmc":  # SMC's c; Levant (1998) k1, k2 with L = the file's BIFTSMC Lambda
        base = scenarios["smc"]
        L = float(np.max(scenarios["biftsmc"].gains_input["Lambda"]))
        k1, k2 = stsmc.levant_gains(L)
        g = {"c": base.gains_input["c"], "k1": k1, "k2": k2}
    else:  # PID at (s + w)^3 with m_i the largest M_ii along the first second of the reference
        base = scenarios["smc"]
        q = base.reference.sample(np.linspace(0.0, 1.0, 21))[0]
        m = np.max([np.diag(base.plant.model.mass_matrix(qk)) for qk in q], axis=0)
        # w = 20 rad/s on the 2R arm; on the coupled URDF arms it puts the fastest closed-loop
        # mode at -3.2e3 1/s (Panda), at the edge of DP5's stability for a 1 ms step: halve it
        w = 20.0 if base.n == 2 else 10.0
        g = {"kp": list(3 * m * w ** 2), "kd": list(3 * m * w), "ki": list(m * w ** 3)}
        if key == "pdg":  # PD with gravity compensation: PID's rule without the integral
            g = {"kp": g["kp"], "kd": g["kd"]}
    return base.with_law(law, **g)


def _file(name):
    return {sc.law.key: sc for sc in smcarm.load_scenarios(shipped_path(name))}


def _as_python(sc):
    """The engine's Python path: the law's kernels as plain functions."""
    law = dataclasses.replace(sc.law, torque=sc.law.torque.py_func, zdot=sc.law.zdot.py_func)
    return dataclasses.replace(sc, law=law)


def test_registry_holds_the_new_laws():
    assert list(REGISTRY)[4:4 + len(NEW)] == list(NEW)
    for key in NEW:
        law = get_law(key)
        assert law.origin == "smcarm" and law.key == key
        assert all(p.tune is not None for p in law.params if p.name in
                   ("c", "Xi0", "gamma", "sigma", "kp", "ki", "kd", "k1", "k2"))


@pytest.mark.parametrize("name", [n for n in shipped_names() if n != "paper-case2-adaptive"])
@pytest.mark.parametrize("key", NEW)
def test_runs_on_every_shipped_scenario(name, key):
    """Each new law, with rule-based gains, follows every shipped scenario's reference for 1 s:
    the largest error over [0.5, 1] s stays below 1e-2 rad for the adaptive laws (measured at
    most 3.6e-3, ASMC on Panda), 0.1 rad for PID (measured 4.5e-2, Panda) and 0.3 rad for
    STSMC, whose integral v starts at 0 and moves towards −D at only k2 = 1.1 L per second, so
    that it is still converging at 1 s (measured 0.253, paper case 2; 0.079 Panda)."""
    scs = _file(name)
    if name in ("panda-joint-sine", "ur5-circle"):
        pytest.importorskip("pinocchio")
    sc = with_law(scs, key).with_sim(t_end=1.0)
    res = smcarm.simulate(sc)
    assert np.all(np.isfinite(res.tau)) and np.all(np.isfinite(res.z))
    late = res.t >= 0.5
    bound = {"pid": 0.1, "pdg": 0.1, "stsmc": 0.3}.get(key, 1e-2)
    assert np.abs(res.e[late]).max() < bound, np.abs(res.e[late]).max()


def test_shipped_adaptive_scenario_runs_all_five():
    scs = smcarm.load_scenarios(shipped_path("paper-case2-adaptive"))
    assert [sc.law.key for sc in scs] == ["smc", "asmc", "biftsmc", "abiftsmc", "pid"]
    assert all(sc.nominal_scale == 0.7 for sc in scs)


@pytest.mark.parametrize("key", NEW)
def test_sampled_under_realistic_deployment(case2_scenarios, key):
    """1 kHz, delay, noise, encoder, Levant's q̈, torque and rate limits, anti-windup: finite and
    tracking (RMS e over [0.5, 1] s below 1e-2 rad; measured at most 4e-3, ASMC; STSMC, still
    converging at 1 s as in test_runs_on_every_shipped_scenario, below 0.3 rad, measured
    0.19)."""
    sc = realistic_scenario(with_law(case2_scenarios, key)).with_sim(t_end=1.0)
    assert sc.deployment.active and sc.sim.control_period > 0
    res = smcarm.simulate(sc)
    assert np.all(np.isfinite(res.tau))
    assert np.abs(res.tau).max(0).max() <= 60.0 + 1e-9  # the torque limit held
    m = res.metrics(0.5, 1.0)
    assert max(m["e_1"], m["e_2"]) < (0.3 if key == "stsmc" else 1e-2), m


@pytest.mark.parametrize("key", NEW)
@pytest.mark.parametrize("case,period,deploy", [(1, 0.0, False), (2, 0.002, False),
                                                (2, 1e-3, True)])
def test_python_loop_equals_compiled(case1_scenarios, case2_scenarios, key, case, period,
                                     deploy):
    """The Python-path loop equals the compiled one to 1e-12 (continuous, sampled, and under
    the realistic deployment with the same seeded noise)."""
    scs = case1_scenarios if case == 1 else case2_scenarios
    sc = with_law(scs, key).with_sim(t_end=1.0, control_period=period)
    if deploy:
        sc = realistic_scenario(sc).with_sim(t_end=1.0)
    a, b = smcarm.simulate(sc), smcarm.simulate(_as_python(sc))
    assert a.z.shape[1] == 0 or np.ptp(a.z) > 0  # the law's states (if any) moved
    for name in ("q", "dq", "tau", "qdd", "z"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-12,
                                   err_msg=name)


def test_monte_carlo_campaign_with_the_new_laws(tmp_path):
    """paper-case2-adaptive with the model scale drawn: two draws, all five laws, one row each."""
    text = shipped_path("paper-case2-adaptive").read_text()
    text = text.replace("t_end = 15.0", "t_end = 1.0").replace("window = [1.0, 15.0]",
                                                              "window = [0.5, 1.0]")
    text += '\n[random]\n"nominal.scale" = { dist = "uniform", low = 0.6, high = 0.8 }\n'
    f = tmp_path / "mc.toml"
    f.write_text(text)
    run_campaign(f, tmp_path / "out", runs=2, seed=1, progress=False, figures=False)
    with open(tmp_path / "out" / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted({r["law"] for r in rows}) == sorted(["smc", "asmc", "biftsmc", "abiftsmc",
                                                       "pid"])
    assert len(rows) == 10
    for r in rows:
        if r["law"] == "smc":  # fixed-gain SMC may lose a draw (scale < 0.7)
            assert r["status"] in ("ok", "lost"), r
        else:
            assert r["status"] == "ok", r
            assert float(r["e_1"]) < 1e-2, r

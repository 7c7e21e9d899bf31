"""Independent-joint PID (controllers/pid.py): kernels, the recorded torque along a run, the
integral state against its integrand, and what the integral buys against gravity."""

from __future__ import annotations

import numpy as np
import pytest

import smcarm
from smcarm.laws import pid
from smcarm.scenario import shipped_path

N = 2


@pytest.fixture(scope="module")
def pid_scenario():
    """PID on case 2 with the gains of paper-case2-adaptive.toml (pole placement, 20 rad/s)."""
    (sc,) = [s for s in smcarm.load_scenarios(shipped_path("paper-case2-adaptive"))
             if s.law.key == "pid"]
    return sc


def test_torque_and_zdot_formulas(rng):
    g = pid.LAW.pack({"kp": [1600.0, 300.0], "ki": [1e4, 2e3], "kd": [80.0, 15.0]}, N)
    for _ in range(20):
        e, de, ddr, qdd, z = rng.normal(size=(5, N))
        Mh, hh = np.eye(N) * 7.0, rng.normal(size=N)  # the law ignores the model
        tau, dz = np.empty(N), np.empty(N)
        pid.torque(0.0, e, de, ddr, z, Mh, hh, g, np.empty(N), tau)
        pid.zdot(0.0, e, de, ddr, qdd, z, g, np.empty(N), dz)
        np.testing.assert_allclose(tau, -g[0] * e - g[1] * z - g[2] * de, rtol=1e-14)
        np.testing.assert_array_equal(dz, e)


def test_recorded_torque_and_integral_along_a_run(pid_scenario):
    """At every sample τ = −Kp e − Ki z − Kd ė; and z(tb) − z(ta) = ∫e by trapezoids within
    (h/2)·TV(e) (e is smooth), over the start-up and whole windows."""
    sc = pid_scenario
    res = smcarm.simulate(sc)
    g = sc.gains
    np.testing.assert_allclose(res.tau, -g[0] * res.e - g[1] * res.z - g[2] * res.de,
                               rtol=0, atol=1e-12 * np.abs(res.tau).max())
    h = sc.sim.dt
    for a, b in ((0.0, 0.5), (0.0, 15.0), (7.0, 9.0)):
        ka, kb = int(round(a / h)), int(round(b / h))
        e = res.e[ka:kb + 1]
        trap = (0.5 * (e[1:] + e[:-1]) * h).sum(0)
        bound = (0.5 * h * np.abs(np.diff(e, axis=0))).sum(0)
        assert np.all(np.abs(res.z[kb] - res.z[ka] - trap) <= bound), (a, b)
    # the integral carries gravity: Ki z ≈ −G at rest-like times (joint 1 holds ~ 50 N m)
    assert np.abs(g[1, 0] * res.z[-1, 0]) > 20.0


def test_integral_removes_most_of_the_error(pid_scenario):
    """Without the integral (Ki = 0, PD without gravity compensation) the error is set by
    gravity / Kp: measured e_1 = 2.4e-2 rad against 3.7e-4 with it."""
    with_i = smcarm.simulate(pid_scenario).metrics()
    pd = smcarm.simulate(pid_scenario.with_gains(ki=0.0)).metrics()
    assert with_i["e_1"] < 1e-3
    assert pd["e_1"] > 20 * with_i["e_1"]

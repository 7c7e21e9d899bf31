"""The compiled loop against an independent plain-NumPy loop of the same algorithm.

The plain loop is written here from the definitions only: DP5's tableau stepped by hand, CTC's
Eq. (42) at the stage state (continuous) or at each sample (sampled, zero-order hold), and the
plant's Eq. (1) from the model's ``M`` and bias, the friction and the disturbance objects, with
``numpy.linalg.solve``. It shares no code with the engine's loop, so it checks every plant
path the loop takes: the plant's ``M`` with an LU solve (continuous, nominal a scaled copy),
the closed-form 2R forward dynamics (sampled; continuous with a nominal that is not a scaled
copy) and the articulated-body algorithm (the 2R arm as a URDF tree, sampled).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import smcarm
from smcarm.engine.integrators import DP5
from smcarm.engine.simulator import run_records
from smcarm.scenario import load_scenarios, shipped_path

T_END = 0.05


def _plain_ctc(sc, period: float):
    """``q`` and ``tau`` at every sample of a CTC run of ``sc``, plain NumPy."""
    h = sc.sim.dt
    N = int(round(sc.sim.t_end / h))
    model, nom, plant = sc.plant.model, sc.nominal, sc.plant
    kp, kd = sc.gains[0], sc.gains[1]
    n = model.n
    hold = int(round(period / h)) if period else 0

    def ref(t):
        q, dq, ddq = sc.reference.sample(np.array([t]))
        return q[0], dq[0], ddq[0]

    def ctc(t, q, dq):
        qr, dqr, ddr = ref(t)
        return nom.mass_matrix(q) @ (ddr - kp * (q - qr) - kd * (dq - dqr)) + nom.bias(q, dq)

    def qdd(t, q, dq, tau):
        rhs = (tau - model.bias(q, dq) - plant.friction(dq[None])[0]
               - plant.disturbance(np.array([t]))[0])
        return np.linalg.solve(model.mass_matrix(q), rhs)

    q0, _, _ = ref(0.0)
    x = np.concatenate([q0 + sc.q0_offset, np.zeros(n) + sc.dq0])
    Q, TAU = np.empty((N + 1, n)), np.empty((N + 1, n))
    tau = None
    for k in range(N + 1):
        t = k * h
        if hold and k % hold == 0:
            tau = ctc(t, x[:n], x[n:])
        Q[k] = x[:n]
        TAU[k] = tau if hold else ctc(t, x[:n], x[n:])
        if k == N:
            break
        K = np.empty((DP5.stages, 2 * n))
        for j in range(DP5.stages):
            xs = x + h * (DP5.A[j, :j] @ K[:j]) if j else x
            ts = t + DP5.c[j] * h
            u = tau if hold else ctc(ts, xs[:n], xs[n:])
            K[j] = np.concatenate([xs[n:], qdd(ts, xs[:n], xs[n:], u)])
        x = x + h * (DP5.b @ K)
    return Q, TAU


def _urdf_case1():
    return next(s for s in load_scenarios(shipped_path("paper-case1-urdf"))
                if s.law.key == "ctc")


def _unscaled_nominal(sc):
    p = sc.nominal.params.copy()
    p[2] *= 0.8  # m1: the nominal is no longer a multiple of the plant
    return dataclasses.replace(sc, nominal=dataclasses.replace(sc.nominal, params=p))


CASES = {
    "2R continuous, nominal scaled (plant M + LU)": lambda: smcarm.paper_scenario(2, "ctc"),
    "2R continuous, nominal not scaled (2R forward dynamics)":
        lambda: _unscaled_nominal(smcarm.paper_scenario(1, "ctc")),
    "2R sampled (2R forward dynamics)":
        lambda: smcarm.paper_scenario(2, "ctc").with_sim(control_period=1e-3),
    "2R URDF tree sampled (ABA)": lambda: _urdf_case1().with_sim(control_period=2e-3),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_loop_equals_a_plain_numpy_loop(case):
    """q and τ of a 50-step run equal the plain loop's to 1e-12 of their largest value (τ of
    the ABA path to 1e-10, below)."""
    sc = CASES[case]().with_sim(t_end=T_END, window=(0.0, T_END))
    period = sc.sim.control_period
    rec, _, _ = run_records(sc)
    q, tau = _plain_ctc(sc, period)
    assert np.all(np.isfinite(rec["q"])) and np.all(np.isfinite(rec["tau"]))
    assert np.abs(rec["q"] - q).max() <= 1e-12 * np.abs(q).max()
    # τ = M̂ (q̈_r − K_p e − K_d ė) + ĥ: K_p = 500 (times M̂) turns the ABA's round-off against NumPy's
    # solve (1e-14 in q, measured 6e-14) into 7e-12 of τ; the closed-form paths agree to 3e-16
    tol = 1e-10 if "ABA" in case else 1e-12
    assert np.abs(rec["tau"] - tau).max() <= tol * np.abs(tau).max()
    assert np.ptp(tau[:, 0]) > 1e-3  # the run did something


@pytest.mark.slow  # one cold compile in a subprocess (about 8 s CPU), shared with the heal test
def test_compile_notice_once_on_a_terminal(ctc_cold_compile):
    """A first compile says so once (a one-time cost and its estimate); the next process,
    loading the cached loop, says nothing; without a terminal nothing is said. The two
    processes are conftest's ``ctc_cold_compile`` (the first into an empty cache folder)."""
    cache, (first, again) = ctc_cold_compile
    assert first.returncode == 0, first.stderr
    lines = first.stderr.strip().splitlines()
    assert len(lines) == 1 and "one-time cost of about" in lines[0] and "planar2r" in lines[0]
    assert (cache / "compile-seconds.json").is_file()
    assert again.returncode == 0 and again.stderr == "", again.stderr


def test_unrolled_2x2_solve_is_lu_solve_to_the_bit(rng):
    """The loop's unrolled 2 × 2 solve gives lu_solve's bits (both pivot orders) and refuses a
    singular or non-finite matrix as it does."""
    from numba import njit

    from smcarm.linalg import lu_solve, solve2

    @njit
    def call(A, b, out):  # solve2 is inlined into compiled callers only
        return solve2(A, b, out)

    for _ in range(200):
        A, b = rng.normal(size=(2, 2)), rng.normal(size=2)
        ref, out = np.full(2, np.nan), np.full(2, np.nan)
        assert lu_solve(A.copy(), b.copy(), ref) and call(A, b, out)
        np.testing.assert_array_equal(out, ref)
    for bad in (np.zeros((2, 2)), np.array([[1.0, 2.0], [2.0, 4.0]]),
                np.array([[np.nan, 1.0], [0.0, 1.0]])):
        assert not lu_solve(bad.copy(), np.ones(2), np.empty(2))
        assert not call(bad, np.ones(2), np.empty(2))

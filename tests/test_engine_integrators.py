"""Order of accuracy of the Runge–Kutta tableaux (integrators.py) and of the closed-loop simulator.

Observed order = log2(e(h) / e(h/2)) of the global error against a known (or much finer) solution.
"""

from __future__ import annotations

import numpy as np
import pytest

import smcarm
from smcarm.engine.integrators import DP5, EULER, RK4, TABLEAUX, step, step_embedded

NOMINAL = {"dp5": 5, "rk4": 4, "euler": 1}


def f(t, y):
    """y0' = -y0 + sin t;  (y1, y2)' = (y2, -y1) (harmonic oscillator)."""
    return np.array([-y[0] + np.sin(t), y[2], -y[1]])


def exact(t, y0):
    """Closed-form solution of ``f`` from y(0) = y0."""
    c = y0[0] + 0.5
    return np.array([c * np.exp(-t) + 0.5 * (np.sin(t) - np.cos(t)),
                     y0[1] * np.cos(t) + y0[2] * np.sin(t),
                     -y0[1] * np.sin(t) + y0[2] * np.cos(t)])


def global_error(tab, h, T=2.0):
    y0 = np.array([1.0, 0.5, -0.3])
    y, t = y0.copy(), 0.0
    for _ in range(int(round(T / h))):
        y = step(f, t, y, h, tab)
        t += h
    return np.abs(y - exact(T, y0)).max()


def test_tableaux_consistent():
    """Row sums of A equal c, weights sum to 1 (necessary conditions of any RK method)."""
    for tab in TABLEAUX.values():
        np.testing.assert_allclose(tab.A.sum(1), tab.c, atol=1e-14)
        np.testing.assert_allclose(tab.b.sum(), 1.0, atol=1e-14)
        assert np.all(np.triu(tab.A) == 0)
    assert DP5.stages == 6 and RK4.stages == 4 and EULER.stages == 1


@pytest.mark.parametrize("tab, hs", [(DP5, (0.2, 0.1, 0.05)), (RK4, (0.1, 0.05, 0.025)),
                                     (EULER, (0.01, 0.005, 0.0025))],
                         ids=["dp5", "rk4", "euler"])
def test_step_observed_order(tab, hs):
    """Halving h divides the global error at T = 2 by ~2^order (order within ±0.3)."""
    errs = [global_error(tab, h) for h in hs]
    assert min(errs) > 1e-13  # well above round-off
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    np.testing.assert_allclose(orders, NOMINAL[tab.name], atol=0.3)


def embedded_global_error(h, T=2.0):
    """Global error at ``T`` of DP5's embedded solution propagated on its own."""
    y0 = np.array([1.0, 0.5, -0.3])
    y, t = y0.copy(), 0.0
    for _ in range(int(round(T / h))):
        y = step_embedded(f, t, y, h, DP5)[1]
        t += h
    return np.abs(y - exact(T, y0)).max()


def test_dp5_embedded_weights():
    """Dormand–Prince 1980: b̂ sums to 1 over seven stages; b − b̂ sums to 0; the other tableaux
    have no embedded pair."""
    assert DP5.bhat.shape == (7,)
    np.testing.assert_allclose(DP5.bhat.sum(), 1.0, atol=1e-14)
    np.testing.assert_allclose(DP5.error_weights.sum(), 0.0, atol=1e-15)
    assert RK4.error_weights is None and EULER.error_weights is None
    with pytest.raises(ValueError, match="no embedded pair"):
        step_embedded(f, 0.0, np.ones(3), 0.1, RK4)


def test_dp5_embedded_is_fourth_order():
    """The embedded solution alone converges at order 4 (dt, dt/2, dt/4 against the closed form),
    and the step's error estimate ``y_new − y_hat`` shrinks as h^5 (the local error of a
    fourth-order method)."""
    hs = (0.2, 0.1, 0.05)
    errs = np.array([embedded_global_error(h) for h in hs])
    assert errs.min() > 1e-12
    np.testing.assert_allclose(np.log2(errs[:-1] / errs[1:]), 4.0, atol=0.3)
    y0 = np.array([1.0, 0.5, -0.3])
    est = []
    for h in hs:
        y_new, y_hat = step_embedded(f, 0.3, y0, h, DP5)
        np.testing.assert_array_equal(y_new, step(f, 0.3, y0, h, DP5))
        est.append(np.abs(y_new - y_hat).max())
    est = np.array(est)
    np.testing.assert_allclose(np.log2(est[:-1] / est[1:]), 5.0, atol=0.3)


@pytest.fixture(scope="module")
def ctc_short():
    """Paper case 1 with CTC over 0.5 s (smooth closed loop: no sgn terms, no Coulomb)."""
    return smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.5)


def _closed_loop_errors(sc, method, ref_method, dts, dt_ref=1.25e-4):
    ref = smcarm.simulate(sc.with_sim(dt=dt_ref, method=ref_method))
    errs = []
    for dt in dts:
        r = smcarm.simulate(sc.with_sim(dt=dt, method=method))
        stride = int(round(dt / dt_ref))
        np.testing.assert_allclose(r.t, ref.t[::stride], atol=1e-12)
        errs.append(max(np.abs(r.q - ref.q[::stride]).max(),
                        np.abs(r.dq - ref.dq[::stride]).max()))
    return np.array(errs)


@pytest.mark.parametrize("method, ref_method, dts, lo, hi", [
    ("dp5", "dp5", (4e-3, 2e-3, 1e-3), 4.5, 5.5),
    ("rk4", "rk4", (4e-3, 2e-3, 1e-3), 3.7, 4.3),
    ("euler", "dp5", (2e-3, 1e-3, 5e-4), 0.7, 1.3),
])
def test_closed_loop_observed_order(ctc_short, method, ref_method, dts, lo, hi):
    """The compiled simulator converges at the tableau's order on a smooth closed loop, against a
    run at dt = 1.25e-4 (whose own error is ≥ 2^(4·3) times smaller than the smallest one here)."""
    errs = _closed_loop_errors(ctc_short, method, ref_method, dts)
    assert errs.min() > 1e-12  # far above round-off
    orders = np.log2(errs[:-1] / errs[1:])
    assert np.all((orders > lo) & (orders < hi)), orders

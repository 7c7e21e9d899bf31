"""Wall time of a 15-s UR5 run at 1 ms (DP5) per controller, against a plain NumPy/Pinocchio loop.

For each controller of ``ur5-circle``: ``smcarm.simulate`` with the reference already sampled
(shared by the four controllers of a file), the time spent in the two dynamics calls (Pinocchio's
CRBA and RNEA-based nonLinearEffects, replayed at the same number of stages) and the rest. Then a
plain loop (the same DP5, the CTC law and the plant written in NumPy with ``np.linalg.solve``,
Pinocchio for the dynamics), timed in the same process, and the one-off sampling of the IK
reference. Run: ``python benchmarks/bench_urdf.py``.
"""

from __future__ import annotations

import time

import numpy as np

import smcarm
from smcarm.integrators import DP5
from smcarm.scenarios import load_scenarios, shipped_path
from smcarm.simulator import clear_signal_cache, exogenous_signals, time_grid

TARGET = 2.0


def dynamics_time(model, q, dq, stages):
    """Seconds for ``stages`` evaluations of both model kernels at recorded states."""
    M, h = np.empty((model.n, model.n)), np.empty(model.n)
    p = model.params
    idx = np.arange(stages) % len(q)
    t0 = time.perf_counter()
    for k in idx:
        model.mass_matrix_kernel(q[k], p, M)
        model.bias_kernel(q[k], dq[k], p, h)
    return time.perf_counter() - t0


def plain_loop(sc, ref, dist):
    """DP5 + CTC + plant in plain NumPy/Pinocchio (nominal = plant's M, h evaluated anew)."""
    m, nom = sc.plant.model, sc.nominal
    kp, kd = sc.gains
    fr = sc.plant.friction
    h = sc.sim.dt
    N = ref.shape[0] - 1
    x = np.concatenate([ref[0, 0, 0], np.zeros(m.n)])
    n = m.n
    for k in range(N):
        K = np.empty((6, 2 * n))
        for j in range(6):
            xs = x + h * (DP5.A[j, :j] @ K[:j]) if j else x
            q, dq = xs[:n], xs[n:]
            e, de = q - ref[k, j, 0], dq - ref[k, j, 1]
            tau = nom.mass_matrix(q) @ (ref[k, j, 2] - kp * e - kd * de) + nom.bias(q, dq)
            qdd = np.linalg.solve(m.mass_matrix(q), tau - m.bias(q, dq) - fr(dq) - dist[k, j])
            K[j] = np.concatenate([dq, qdd])
        x = x + h * (DP5.b @ K)
    return x


def main():
    scs = load_scenarios(shipped_path("ur5-circle"))
    sc0 = scs[0]
    t = time_grid(sc0.sim.t_end, sc0.sim.dt)
    clear_signal_cache()
    t0 = time.perf_counter()
    ref, dist = exogenous_signals(sc0.reference, sc0.plant.disturbance, t, sc0.sim.dt, DP5)
    t_ref = time.perf_counter() - t0
    stages = 6 * (len(t) - 1) + 1
    print(f"UR5 ur5-circle, 15 s at 1 ms, DP5 ({stages} stages); reference IK sampled once "
          f"per file: {t_ref:.2f} s")
    print(f"{'controller':10s} {'wall [s]':>9s} {'dynamics':>9s} {'rest':>7s} {'share dyn':>9s}"
          f"  target <= {TARGET:g} s")
    walls = {}
    for sc in scs:
        smcarm.simulate(sc.with_sim(t_end=0.01))  # compile the law's helper
        t0 = time.perf_counter()
        res = smcarm.simulate(sc)
        wall = time.perf_counter() - t0
        calls = 2 if sc.nominal.params is sc.plant.model.params else 4  # per-link error: both
        dyn = dynamics_time(sc.plant.model, res.q, res.dq, stages) * calls / 2
        walls[sc.law.label] = wall
        print(f"{sc.law.label:10s} {wall:9.3f} {dyn:9.3f} {wall - dyn:7.3f} "
              f"{100 * dyn / wall:8.0f}%  {'met' if wall <= TARGET else 'NOT met'}")
    t0 = time.perf_counter()
    plain_loop(scs[0], ref, dist)
    t_plain = time.perf_counter() - t0
    print(f"plain NumPy/Pinocchio loop (CTC, same DP5): {t_plain:.3f} s = "
          f"{t_plain / walls['CTC']:.1f}x smcarm's CTC run")


if __name__ == "__main__":
    main()

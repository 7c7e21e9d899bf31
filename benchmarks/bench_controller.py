"""Microseconds per ``Controller.update`` called from Python, against real-loop budgets.

The budgets are a robot's control period: Franka FCI runs at 1 kHz (1 ms), UR RTDE at 500 Hz
(2 ms). Targets (issue 8): ≤ 5 µs for the paper's 2R arm, ≤ 20 µs for UR5. Printed beside the
baseline of the same run: an empty Python call and a bare call of the compiled function with the
same arguments (the part of ``update`` that is Numba's own dispatch).

Usage: ``python benchmarks/bench_controller.py [--n 20000]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import smcarm


def per_call(fn, n: int) -> float:
    """Best of 5 means of ``n`` calls, in µs."""
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def bench(sc, n: int) -> dict:
    ctrl = smcarm.Controller.from_scenario(sc)
    m = sc.n
    q, dq = np.full(m, 0.1), np.zeros(m)
    ref = [np.full(m, 0.1), np.zeros(m), np.zeros(m)]
    qdd = np.zeros(m)
    ctrl.reset(q)
    ctrl.update(0.0, q, dq, *ref, qdd=qdd)  # compile or load
    out = {"update": per_call(lambda: ctrl.update(0.001, q, dq, *ref, qdd=qdd), n)}
    args = (False, 0.001, q, dq, *ref, qdd, ctrl.nominal.params, ctrl.gains, ctrl._dep_i,
            ctrl._dep_f, ctrl.period, ctrl._buf, ctrl._nz, ctrl._nw, ctrl._inp)
    out["compiled call"] = per_call(lambda: ctrl._fn(*args), n)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="calls per timing")
    a = ap.parse_args()
    empty = per_call(lambda: None, a.n)
    print(f"empty Python call: {empty:.2f} µs")
    cases = [("paper 2R, BIFTSMC", smcarm.paper_scenario(1, "biftsmc"), 5.0),
             ("paper 2R, CTC", smcarm.paper_scenario(1, "ctc"), 5.0)]
    try:
        from smcarm.scenarios import shipped_path

        ur5 = {s.law.key: s for s in smcarm.load_scenarios(shipped_path("ur5-circle"))}
        cases += [("UR5, BIFTSMC", ur5["biftsmc"], 20.0), ("UR5, CTC", ur5["ctc"], 20.0)]
    except smcarm.ScenarioError as err:  # Pinocchio not installed
        print(f"UR5 skipped: {err}")
    print(f"{'case':22s} {'update [µs]':>12s} {'compiled call':>14s} {'target':>8s} "
          f"{'met':>4s} {'of 1 ms (FCI)':>14s} {'of 2 ms (RTDE)':>15s}")
    for name, sc, target in cases:
        sc = sc.with_sim(control_period=1e-3).with_deployment(acceleration="levant")
        r = bench(sc, a.n)
        u = r["update"]
        print(f"{name:22s} {u:12.2f} {r['compiled call']:14.2f} {target:8.1f} "
              f"{'yes' if u <= target else 'no':>4s} {u / 10:13.2f}% {u / 20:14.2f}%")


if __name__ == "__main__":
    main()

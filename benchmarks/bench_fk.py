"""A URDF arm's task kinematics over a run's record: compiled against Pinocchio, same run.

For UR5 (``ur5-circle``) and Panda (``panda-joint-sine``): ``fk`` over 15 000 random
configurations by the compiled kinematic tree (the model's ``fk``,
:func:`smcarm.robots.rbd.positions`) and by Pinocchio row by row (``fk.pinocchio``, the
reference), with their largest difference; then, for UR5, whose reference is a task-space
circle, a warm 15-s run of the shipped scenario (CTC, sampled at 1 kHz), whose finish computes
the task error with ``fk``, with the compiled ``fk`` and with Pinocchio's swapped in (best of 5
each; Panda's joint-space run calls no ``fk``).

Run: ``python benchmarks/bench_fk.py``.
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

import smcarm
from smcarm.scenario import load_scenarios


def _best(f, reps: int = 5) -> float:
    f()
    best = 1e9
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    print(f"load average {os.getloadavg()}")
    for name in ("ur5-circle", "panda-joint-sine"):
        sc = next(s for s in load_scenarios(name) if s.law.key == "ctc")
        m = sc.plant.model
        q = np.random.default_rng(0).uniform(-3, 3, (15000, m.n))
        diff = float(np.max(np.abs(m.fk(q) - m.fk.pinocchio(q))))
        t_c, t_p = _best(lambda: m.fk(q)), _best(lambda: m.fk.pinocchio(q))  # noqa: B023
        line = (f"{name}: fk of 15000 rows compiled {1e3 * t_c:.1f} ms, Pinocchio "
                f"{1e3 * t_p:.1f} ms ({t_p / t_c:.1f}x; max difference {diff:.1e} m)")
        if name == "ur5-circle":
            slow = dataclasses.replace(sc, plant=dataclasses.replace(
                sc.plant, model=dataclasses.replace(m, fk=m.fk.pinocchio)))
            r_c = _best(lambda: smcarm.simulate(sc))  # noqa: B023
            r_p = _best(lambda: smcarm.simulate(slow))  # noqa: B023
            line += f"; a 15-s run {r_c:.3f} s against {r_p:.3f} s ({r_p / r_c:.2f}x)"
        print(line)


if __name__ == "__main__":
    main()

"""Cross-engine table of docs/mujoco.md: every law on paper-case1 and ur5-circle, smcarm's plant
(sampled at the same control period) beside MuJoCo's (RK4 and implicitfast).

Run: ``python benchmarks/mujoco_cross_engine.py [t_end]`` (default 5 s, for a small machine).
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np

import smcarm
from smcarm.metrics import metrics
from smcarm.scenarios.loader import load_scenarios, shipped_path


def rms_error(m: dict, labels) -> float:
    """RMS of the end effector's position error over the window [m] (Eq. (51)'s per-axis RMS
    combined: ``sqrt(e_x² + e_y² (+ e_z²))``)."""
    return float(np.sqrt(sum(m[f"e_{a}"] ** 2 for a in labels)))


def main(t_end: float = 5.0) -> None:
    print("| scenario | law | plant | RMS error [m] | vs smcarm | tau_max [N m] | tv_tau [N m] | "
          "wall [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for name in ("paper-case1-mujoco", "ur5-circle-mujoco"):
        for sc in load_scenarios(shipped_path(name)):
            sc = replace(sc.with_sim(t_end=t_end), window=(1.0, t_end))
            base = None
            for engine, integ in (("smcarm", "RK4"), ("mujoco", "RK4"),
                                  ("mujoco", "implicitfast")):
                run = replace(sc, plant=replace(sc.plant, engine=engine, integrator=integ))
                t0 = time.perf_counter()
                r = smcarm.simulate(run)
                wall = time.perf_counter() - t0
                m = metrics(r, 1.0, t_end)
                e = rms_error(m, r.task_labels)
                base = e if base is None else base
                label = "smcarm dp5" if engine == "smcarm" else f"MuJoCo {integ}"
                print(f"| {name.removesuffix('-mujoco')} | {sc.law.label} | {label} | {e:.3e} "
                      f"| {e / base - 1:+.2%} | {m['tau_max']:.4g} | {m['tv_tau']:.4g} | "
                      f"{wall:.1f} |", flush=True)


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 5.0)

"""Cross-engine table of docs/mujoco.md: every law on paper-case1 and ur5-circle, smcarm's plant
(sampled at the same control period) beside MuJoCo's (RK4 and implicitfast).

Run: ``python benchmarks/mujoco_cross_engine.py [t_end]`` (default 5 s, for a small machine).
Also Panda (panda-joint-sine.toml on MuJoCo) and BIFTSMC's error from the paper's continuous
setting down to MuJoCo with an acceleration estimator.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace

import numpy as np

import smcarm
from smcarm.analysis.metrics import metrics
from smcarm.scenario.loader import load_scenarios, shipped_path


def rms_error(m: dict, labels) -> float:
    """RMS of the end effector's position error over the window [m] (Eq. (51)'s per-axis RMS
    combined: ``sqrt(e_x² + e_y² (+ e_z²))``)."""
    return float(np.sqrt(sum(m[f"e_{a}"] ** 2 for a in labels)))


def _scenarios(name: str, t_end: float):
    """The scenario's laws shortened to ``t_end``; Panda from panda-joint-sine.toml with the
    MuJoCo settings of the two shipped files (1 ms control period, filtered difference)."""
    if name == "panda-joint-sine":
        scs = [replace(s.with_sim(control_period=1e-3)
                       .with_deployment(acceleration="filtered_difference"),
                       plant=replace(s.plant, engine="mujoco"))
               for s in load_scenarios(shipped_path(name))]
    else:
        scs = load_scenarios(shipped_path(name))
    return [replace(sc.with_sim(t_end=t_end), window=(1.0, t_end)) for sc in scs]


def biftsmc_ladder(t_end: float) -> None:
    """What is left of BIFTSMC's ~1e-8 on case 1: continuous, sampled, estimated, MuJoCo."""
    print("\n| BIFTSMC, paper-case1 (URDF arm) | RMS error [m] |\n|---|---|")
    sc = next(s for s in _scenarios("paper-case1-mujoco", t_end) if s.law.key == "biftsmc")
    smc_plant = replace(sc.plant, engine="smcarm")
    runs = [
        ("smcarm dp5, continuous controller (the paper's setting)",
         replace(sc, plant=smc_plant).with_sim(control_period=0.0)
         .with_deployment(acceleration="plant")),
        ("smcarm dp5, sampled 1 ms, plant q̈", replace(sc, plant=smc_plant)
         .with_deployment(acceleration="plant")),
        ("MuJoCo RK4, sampled 1 ms, plant q̈", sc.with_deployment(acceleration="plant")),
        ("smcarm dp5, sampled 1 ms, Levant", replace(sc, plant=smc_plant)
         .with_deployment(acceleration="levant")),
        ("MuJoCo RK4, sampled 1 ms, Levant", sc.with_deployment(acceleration="levant")),
        ("smcarm dp5, sampled 1 ms, filtered difference", replace(sc, plant=smc_plant)
         .with_deployment(acceleration="filtered_difference")),
        ("MuJoCo RK4, sampled 1 ms, filtered difference",
         sc.with_deployment(acceleration="filtered_difference")),
    ]
    for label, run in runs:
        m = metrics(smcarm.simulate(run), 1.0, t_end)
        print(f"| {label} | {rms_error(m, ('x', 'y')):.3e} |", flush=True)


def coulomb_check(t_end: float = 3.0) -> None:
    """UR5 with and without the Coulomb terms: MuJoCo's error and tv_tau relative to smcarm's."""
    print("\n| ur5-circle, MuJoCo RK4 vs smcarm dp5 | law | RMS error | tv_tau |")
    print("|---|---|---|---|")
    for key in ("ctc", "smc"):
        sc = next(s for s in _scenarios("ur5-circle-mujoco", t_end) if s.law.key == key)
        no_coulomb = replace(sc.plant.friction, coulomb=0.0 * sc.plant.friction.coulomb)
        for label, fr in (("friction as in the file", sc.plant.friction),
                          ("Coulomb terms removed", no_coulomb)):
            out = []
            for engine in ("smcarm", "mujoco"):
                r = smcarm.simulate(replace(sc, plant=replace(sc.plant, engine=engine,
                                                              friction=fr)))
                m = metrics(r, 1.0, t_end)
                out.append((rms_error(m, r.task_labels), m["tv_tau"]))
            print(f"| {label} | {sc.law.label} | {out[1][0] / out[0][0] - 1:+.3%} | "
                  f"{out[1][1] / out[0][1] - 1:+.3%} |", flush=True)


def main(t_end: float = 5.0) -> None:
    print("| scenario | law | plant | RMS error [m; Panda rad] | vs smcarm | tau_max [N m] | "
          "tv_tau [N m] | wall [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for name in ("paper-case1-mujoco", "ur5-circle-mujoco", "panda-joint-sine"):
        for sc in _scenarios(name, t_end):
            base = None
            for engine, integ in (("smcarm", "RK4"), ("mujoco", "RK4"),
                                  ("mujoco", "implicitfast")):
                run = replace(sc, plant=replace(sc.plant, engine=engine, integrator=integ))
                t0 = time.perf_counter()
                r = smcarm.simulate(run)
                wall = time.perf_counter() - t0
                m = metrics(r, 1.0, t_end)
                e = (rms_error(m, r.task_labels) if r.x is not None  # joint space: rad
                     else float(np.sqrt(sum(m[f"e_{i + 1}"] ** 2 for i in range(sc.n)))))
                base = e if base is None else base
                label = "smcarm dp5" if engine == "smcarm" else f"MuJoCo {integ}"
                print(f"| {name.removesuffix('-mujoco')} | {sc.law.label} | {label} | {e:.3e} "
                      f"| {e / base - 1:+.2%} | {m['tau_max']:.4g} | {m['tv_tau']:.4g} | "
                      f"{wall:.1f} |", flush=True)


if __name__ == "__main__":
    T = float(sys.argv[1]) if len(sys.argv) > 1 else 5.0
    main(T)
    biftsmc_ladder(T)
    coulomb_check(3.0)

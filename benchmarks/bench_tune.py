"""Time a 200-trial Optuna study of one law on paper case 1 and Optuna's share of it.

For each storage (``memory``, the default ``sqlite`` file, Optuna's ``journal`` file) it runs
``smcarm.studies.tuning.tune`` with the same seed and budget and prints: wall time of the study,
time
spent simulating (prefix and full runs, timed inside the objective), Optuna's overhead per trial
(wall minus simulation, per trial) as a share of a trial, and a single warm ``smcarm.simulate``
of the same scenario beside it. It also prints what prefix pruning saved, measured per stopped
trial, and the simulation time of the same study with pruning off.

Run: ``python benchmarks/bench_tune.py [--trials 200] [--law biftsmc] [--storages memory,sqlite]``.
Targets (issue 10): 200 trials in <= 30 s on the 2-core machine, overhead <= 10 % of a trial.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import smcarm
from smcarm.studies.tuning import tune

BUDGET = {"tau_max": 100.0, "tv_tau": 1000.0}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--law", default="biftsmc")
    ap.add_argument("--storages", default="memory,sqlite,journal")
    ap.add_argument("--no-prune-run", action="store_true", help="skip the run without pruning")
    a = ap.parse_args()
    sc = smcarm.paper_scenario(1, a.law)
    smcarm.simulate(sc)  # compile / load the loop
    smcarm.simulate(sc.with_sim(t_end=3.0))
    reps = []
    for _ in range(5):
        t0 = time.perf_counter()
        smcarm.simulate(sc)
        reps.append(time.perf_counter() - t0)
    one = min(reps)
    print(f"single smcarm.simulate (paper case 1, {sc.law.label}, 15 s, warm, best of 5): "
          f"{one * 1e3:.1f} ms")
    with tempfile.TemporaryDirectory() as tmp:
        runs = [(s, True) for s in a.storages.split(",")]
        if not a.no_prune_run:
            runs.append(("memory", False))
        for kind, prune in runs:
            out = Path(tmp) / f"{kind}-{prune}"
            url = {"memory": "memory", "sqlite": None,
                   "journal": f"journal:{Path(tmp) / (kind + '.log')}"}[kind]
            t0 = time.perf_counter()
            res = tune("paper-case1", a.law, a.trials, seed=0, out=out, storage=url,
                       budget=BUDGET, prune=prune)
            wall = time.perf_counter() - t0
            ps = res.pruning_summary()
            sim = ps["simulated_s"]
            per_trial = wall / a.trials
            over = (res.seconds - sim) / a.trials
            print(f"\n[{kind}, pruning {'on' if prune else 'off'}] {a.trials} trials: "
                  f"{wall:.1f} s wall (optimisation {res.seconds:.1f} s, simulation "
                  f"{sim:.1f} s, outputs {wall - res.seconds:.1f} s)")
            print(f"  per trial {per_trial * 1e3:.1f} ms; Optuna + storage overhead "
                  f"{over * 1e3:.1f} ms = {over / per_trial:.0%} of a trial; single simulate "
                  f"{one * 1e3:.1f} ms")
            print(f"  best {res.best_value!r} at trial {res.best_trial}")
            if prune:
                print(f"  pruning: {ps['stopped']} of {ps['trials']} trials stopped after the "
                      f"prefix; saved {ps['saved_s']:.2f} s of full runs, prefixes of the "
                      f"other trials cost {ps['saved_s'] - ps['net_saved_s']:.2f} s, net "
                      f"{ps['net_saved_s']:.2f} s")


if __name__ == "__main__":
    main()

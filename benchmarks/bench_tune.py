"""Time a 200-trial Optuna study of one law on paper case 1, and where its time goes.

Two ways of running the same study (same seed, budget, trial 0 and sampler) are timed in one
process, so that their ratio means something on a loaded machine:

* **baseline**: Optuna's ``study.optimize`` straight on the storage, as smcarm ran studies
  before (every ``suggest_float``, constraint and attribute is a storage call, and the sampler
  reads the history from the storage);
* **smcarm**: :func:`smcarm.studies.tuning.tune`, whose sampler works on an in-memory copy of the
  study and writes each finished trial to the storage in one call.

For each storage (``memory``, Optuna's ``journal`` file, the default, and ``sqlite``) it prints
the wall time, the simulation time (prefix and full runs, timed inside the objective) and the
rest per trial: the sampler, scoring, Optuna's bookkeeping, storage writes and reads. It also
prints the study's best value (the two ways must agree), the figure-writing time and the load
average.

Run: ``python benchmarks/bench_tune.py [--trials 200] [--law biftsmc] [--storages ...]
[--no-baseline] [--workers 1,2,4]``. Targets (issue 16): 200 trials <= 20 s on SQLite, overhead
<= 15 % of a trial.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import smcarm
from smcarm.studies.tuning import tune
from smcarm.studies.tuning.objective import Problem
from smcarm.studies.tuning.space import search_space
from smcarm.studies.tuning.storage import _optuna, _sampler, open_storage
from smcarm.studies.tuning.study import _Objective

BUDGET = {"tau_max": 100.0, "tv_tau": 1000.0}


def _url(kind: str, tmp: str, tag: str) -> str | None:
    return {"memory": "memory", "sqlite": f"sqlite:///{Path(tmp) / (tag + '.db')}",
            "journal": None}[kind]  # journal: tune's default, study.journal in its folder


def baseline(kind: str, tmp: str, law: str, trials: int) -> dict:
    """The study run by Optuna directly on the storage (the earlier way)."""
    optuna = _optuna()
    url = _url(kind, tmp, "base") or f"journal:{Path(tmp) / 'base.journal'}"
    problem = Problem(smcarm.scenario.resolve_path("paper-case1"), law, "e_joint", BUDGET,
                      None, 0, True)
    dims, fixed = search_space(problem.law, None)
    study = optuna.create_study(storage=open_storage(url), sampler=_sampler(0))
    start = {d.name: min(max(float(problem.base.gains_input.get(d.name, d.low)), d.low), d.high)
             for d in dims if isinstance(problem.base.gains_input.get(d.name), int | float)}
    study.enqueue_trial(start)
    obj = _Objective(problem, dims, fixed, False)
    t0 = time.perf_counter()
    study.optimize(obj, n_trials=trials, catch=())
    wall = time.perf_counter() - t0
    best = min((t.values[0] for t in study.trials if t.values
                and all(c <= 0 for c in t.user_attrs["smcarm"]["constraints"])), default=None)
    return {"wall": wall, "sim": obj.seconds, "best": best}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--law", default="biftsmc")
    ap.add_argument("--storages", default="memory,journal,sqlite")
    ap.add_argument("--no-baseline", action="store_true", help="skip the baseline runs")
    ap.add_argument("--workers", default="", help="also time the default storage with these "
                    "worker counts, e.g. 1,2,4")
    a = ap.parse_args()
    sc = smcarm.paper_scenario(1, a.law)
    smcarm.simulate(sc)  # compile / load the loop
    reps = []
    for _ in range(5):
        t0 = time.perf_counter()
        smcarm.simulate(sc)
        reps.append(time.perf_counter() - t0)
    one = min(reps)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"single smcarm.simulate (paper case 1, {sc.law.label}, 15 s, warm, best of 5): "
          f"{one * 1e3:.1f} ms")
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in a.storages.split(","):
            out = Path(tmp) / kind
            t0 = time.perf_counter()
            res = tune("paper-case1", a.law, a.trials, seed=0, out=out,
                       storage=_url(kind, tmp, kind), budget=BUDGET)
            wall = time.perf_counter() - t0
            tm, n = res.timing, a.trials
            over = res.seconds - tm["simulation_s"]
            results[kind] = wall
            print(f"\n[{kind}{' (default)' if kind == 'journal' else ''}] {n} trials: "
                  f"{wall:.1f} s wall, of which optimisation {res.seconds:.1f} s and figures and "
                  f"files {wall - res.seconds:.1f} s")
            print(f"  per trial {res.seconds / n * 1e3:.1f} ms: simulation "
                  f"{tm['simulation_s'] / n * 1e3:.1f}, sampler {tm['sampler_s'] / n * 1e3:.1f}"
                  f", scoring and attributes {tm['objective_other_s'] / n * 1e3:.1f}, Optuna "
                  f"bookkeeping {tm['optuna_bookkeeping_s'] / n * 1e3:.1f}, storage writes "
                  f"{tm['storage_write_s'] / n * 1e3:.1f}, storage reads "
                  f"{tm['storage_read_s'] / n * 1e3:.1f}, other {tm['other_s'] / n * 1e3:.1f}")
            print("  sampler per trial in each quarter of the study: " + ", ".join(
                f"{x * 1e3:.1f}" for x in tm["sampler_s_quarters"]) + " ms")
            print(f"  overhead (all but simulation) {over / n * 1e3:.1f} ms = "
                  f"{over / res.seconds:.0%} of a trial (target <= 15 %); best "
                  f"{res.best_value!r} at trial {res.best_trial}")
            if not a.no_baseline and kind != "memory":
                b = baseline(kind, tmp, a.law, n)
                bo = b["wall"] - b["sim"]
                print(f"  baseline (Optuna on the storage): {b['wall']:.1f} s optimisation, "
                      f"overhead {bo / n * 1e3:.1f} ms = {bo / b['wall']:.0%} of a trial; "
                      f"smcarm {b['wall'] / res.seconds:.1f}x faster; best {b['best']!r}")
        for w in [int(x) for x in a.workers.split(",") if x]:
            t0 = time.perf_counter()
            res = tune("paper-case1", a.law, a.trials, seed=0, out=Path(tmp) / f"w{w}",
                       budget=BUDGET, workers=w)
            wall = time.perf_counter() - t0
            print(f"\n[journal, {w} worker(s)] {a.trials} trials: {wall:.1f} s wall "
                  f"({a.trials / wall:.1f} trials/s, start-up and figures included)")
    if "sqlite" in results:
        met = "met" if results["sqlite"] <= 20 else "NOT met"
        print(f"\ntarget 200 trials <= 20 s on SQLite: {results['sqlite']:.1f} s, {met}")
    print(f"load average after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()

"""The drawn sensor noise kept per process: a tuning study with it and without it, in one run.

A study runs the same draws in every trial, so the same noise seeds: since this release
:meth:`smcarm.engine.deployment.Deployment.noise` draws each seed's noise once per process
(``_drawn_noise``, a memo of 32 arrays) and hands out copies. For each (track, law) given,
``smcarm bench``'s own study of seed 0 on that track (benchmarks/_seed0.py) runs once untimed
(the compiled loops load), then once drawing
the noise anew for every run, as before, and once with the memo, alternately ``--repeat``
times; it prints the CPU time (``process_time``: comparable on a loaded machine) and the wall
time of each, their ratio, the memo's hits, and whether both suggested the same gains trial
after trial and ended with the same values and outcomes (they must: the noise is the same
array, bit for bit).

Run: ``python benchmarks/bench_noise_memo.py [--pairs 2r-case1/deployed:biftsmc,...]
[--repeat 2]``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import smcarm.engine.deployment as deployment
from _seed0 import pairs, seed0_study  # benchmarks/_seed0.py, beside this file
from smcarm.studies.tuning import trial_info


def _study(suite, track, key: str, folder: Path, memo: bool):
    saved = deployment._drawn_noise
    saved.cache_clear()
    if not memo:
        deployment._drawn_noise = saved.__wrapped__  # drawn anew for every run
    try:
        c0 = time.process_time()
        seconds, res, st_trials = seed0_study(suite, track, key, folder)
        cpu = time.process_time() - c0
    finally:
        deployment._drawn_noise = saved
    trials = [(t.params, t.value, trial_info(t).get("outcome")) for t in st_trials]
    return cpu, seconds, res, trials, saved.cache_info().hits


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", default="2r-case1/deployed:biftsmc,ur5-circle/deployed:stsmc")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}")
    for suite, track, key, folder in pairs(args.pairs):
        runs = {False: [], True: []}
        # untimed first: loading the compiled loops and kernels is not the noise's cost
        _study(suite, track, key, folder / "warm", True)
        for i in range(args.repeat):
            for memo in (False, True):
                runs[memo].append(_study(suite, track, key, folder / f"{i}-{memo}", memo))
        ref = runs[False][0]
        same = all(r[3] == ref[3] and all(r[2][k] == ref[2][k]
                                          for k in ("value", "best_trial", "curve"))
                   for rs in runs.values() for r in rs)
        cpu = {m: min(r[0] for r in rs) for m, rs in runs.items()}
        wall = {m: min(r[1] for r in rs) for m, rs in runs.items()}
        print(f"{track.name} {key}, seed 0, {len(ref[3])} trials, best of {args.repeat}: "
              f"noise drawn every run {cpu[False]:.2f} s CPU ({wall[False]:.2f} s wall), "
              f"drawn once per seed {cpu[True]:.2f} s CPU ({wall[True]:.2f} s wall): "
              f"{cpu[False] / cpu[True]:.3f}x CPU; memo hits {runs[True][0][4]}; "
              f"same trials and results: {same}", flush=True)
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()

"""A robust trial's draws run lazily: how many run in the first batch, against every draw of a
trial in one compiled call, in the same run.

For each (track, law) given, one tuning study of the bench (``smcarm bench``'s own study of
seed 0 on that track of the default suite: its trials, draws, budget and exact stop) runs once
per value of :data:`smcarm.studies.tuning.objective.FIRST_DRAWS`: all of the suite's draws
(every draw of a trial in one batch, whether or not a draw breaks the budget first), and the
given smaller values, where the first draws run in one batch and the others one at a time, each
only while the trial can still matter (a draw over the budget ends it); and as smcarm 0.3.0 ran
it, lazily only once the exact stop had a cutoff (before that, every draw in one batch). It
prints each wall
time, its ratio to the one batch, the trials' outcomes, and whether every variant suggested the
same gains trial after trial and ended with the same values and outcomes (it must: the
evaluation is the same, bit for bit). Run: ``python benchmarks/bench_lazy_draws.py
[--pairs ur5-circle/deployed:stsmc,...] [--first 1,2]``.
"""

from __future__ import annotations

import argparse
import os
from collections import Counter
from pathlib import Path

import smcarm.studies.tuning.objective as objective
from _seed0 import pairs, seed0_study  # benchmarks/_seed0.py, beside this file
from smcarm.studies.tuning import trial_info


def _study(suite, track, key: str, folder: Path, first: int | None):
    """One study; ``first=None``: as smcarm 0.3.0 ran it, lazily only once the exact stop has
    a cutoff (every draw in one batch before)."""
    saved, evaluate = objective.FIRST_DRAWS, objective.Problem.evaluate

    def before(self, values, cutoff=None):
        objective.FIRST_DRAWS = saved if cutoff is not None else suite.tune_draws
        return evaluate(self, values, cutoff)

    if first is None:
        objective.Problem.evaluate = before
    else:
        objective.FIRST_DRAWS = first
    try:
        seconds, res, st_trials = seed0_study(suite, track, key, folder)
    finally:
        objective.FIRST_DRAWS, objective.Problem.evaluate = saved, evaluate
    trials = [(t.params, t.value, trial_info(t).get("outcome")) for t in st_trials]
    return seconds, res, trials


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", default="ur5-circle/deployed:stsmc,2r-case2/montecarlo:biftsmc")
    ap.add_argument("--first", default="1,2")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}")
    for suite, track, key, folder in pairs(args.pairs):
        name = track.name
        variants = [suite.tune_draws, None, *(int(x) for x in args.first.split(","))]
        out = {f: _study(suite, track, key, folder / f"{f}", f) for f in variants}
        s0, r0, t0 = out[suite.tune_draws]
        outcomes = Counter(o.split(":")[-1] if o else "?" for _, _, o in t0)
        print(f"{name} {key}, seed 0, {len(t0)} trials ({dict(outcomes)}): every draw of a "
              f"trial in one batch {s0:.1f} s", flush=True)
        for f in variants[1:]:
            s, r, t = out[f]
            same = t == t0 and all(r[k] == r0[k] for k in ("value", "best_trial", "curve"))
            what = ("0.3.0: lazily only with a cutoff" if f is None else
                    f"first {f} in a batch, then one at a time")
            print(f"  {what}: {s:.1f} s ({s0 / s:.2f}x); same trials and results: {same}",
                  flush=True)
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()

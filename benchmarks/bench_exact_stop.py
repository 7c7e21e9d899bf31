"""The exact early stop of tuning, against the same study without it, in the same run.

For each (track, law) given, one tuning study of the bench (``smcarm bench``'s own study of
seed 0 on that track of the default suite: its trials, its draws, its budget) runs twice: as the
bench runs it, where a trial stops once it cannot enter TPE's good group
(:func:`smcarm.studies.tuning.study.good_cutoff`), and with the stop switched off. It prints
both wall times and their ratio, how many trials stopped, and whether the two studies suggested
the same gains trial after trial and ended with the same best trial, value, anytime curve and
budget-fraction gains (they must: docs/tuning.md, "Exact early stopping").

Run: ``python benchmarks/bench_exact_stop.py [--pairs 2r-case2/montecarlo:biftsmc,...]``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import smcarm.studies.tuning.study as study_module
from _seed0 import pairs, seed0_study  # benchmarks/_seed0.py, beside this file
from smcarm.studies.tuning import trial_info


def _study(suite, track, key: str, folder: Path, stop: bool):
    saved = study_module.good_cutoff
    if not stop:
        study_module.good_cutoff = lambda trials, total: None
    try:
        return seed0_study(suite, track, key, folder)
    finally:
        study_module.good_cutoff = saved


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", default="2r-case2/montecarlo:biftsmc,ur5-circle/ideal:ctc")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}")
    for suite, track, key, folder in pairs(args.pairs):
        name = track.name
        s_on, r_on, t_on = _study(suite, track, key, folder / "on", True)
        s_off, r_off, t_off = _study(suite, track, key, folder / "off", False)
        same = ([t.params for t in t_on] == [t.params for t in t_off]
                and [r_on[k] for k in ("value", "best_trial", "curve", "at")]
                == [r_off[k] for k in ("value", "best_trial", "curve", "at")])
        stopped = sum(trial_info(t).get("outcome") == "bound" for t in t_on)
        print(f"{name} {key}, seed 0, {len(t_on)} trials: with the stop {s_on:.1f} s, "
              f"without {s_off:.1f} s ({s_off / s_on:.2f}x); {stopped} trials stopped; "
              f"same suggestions and results: {same}", flush=True)
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()

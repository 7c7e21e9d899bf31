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
import tempfile
import time
from pathlib import Path

import optuna

import smcarm.studies.tuning.study as study_module
from smcarm.laws import get_law
from smcarm.studies.bench import load_suite
from smcarm.studies.bench.runner import _track_document, _tune_one
from smcarm.studies.bench.suite import with_tracks
from smcarm.studies.tuning import open_storage, trial_info


def _study(suite, track, key: str, folder: Path, stop: bool):
    law = get_law(key)
    doc = _track_document(track, law, suite)
    folder.mkdir(parents=True)
    url = f"journal:{folder / 'j.journal'}"
    saved = study_module.good_cutoff
    if not stop:
        study_module.good_cutoff = lambda trials, total: None
    try:
        t0 = time.perf_counter()
        res = _tune_one(suite, track, law, doc, 0, folder, url, False, 1)
        seconds = time.perf_counter() - t0
    finally:
        study_module.good_cutoff = saved
    st = optuna.load_study(study_name=f"{suite.name}/{track.name}/{key}/seed0",
                           storage=open_storage(url))
    return seconds, res, st.trials


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", default="2r-case2/montecarlo:biftsmc,ur5-circle/ideal:ctc")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}")
    base = load_suite(None)
    with tempfile.TemporaryDirectory() as d:
        for i, pair in enumerate(args.pairs.split(",")):
            name, key = pair.split(":")
            suite = with_tracks(base, [name])
            track = suite.tracks[0]
            s_on, r_on, t_on = _study(suite, track, key, Path(d) / f"{i}-on", True)
            s_off, r_off, t_off = _study(suite, track, key, Path(d) / f"{i}-off", False)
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

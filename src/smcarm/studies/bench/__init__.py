"""``smcarm bench``: a leaderboard of tuned laws on real arms, that anyone can reproduce and any
plugin law can enter (docs/bench.md).

* **Suite** (:func:`load_suite`): a versioned TOML file of scenarios, each run under conditions
  (ideal, deployed, Monte Carlo); a scenario under one condition is a *track*. Every track runs a
  sampled controller (control period, zero-order hold).
* **Tuning**: every law gets the same budget on every track (trials, tuning seeds, torque and
  chattering budget, the robust objective over the same draws), through ``smcarm tune``'s
  machinery (:func:`smcarm.studies.tuning.tune`), its studies in one Optuna storage.
* **Scoring** (:mod:`smcarm.studies.bench.scoring`, statistics in
  :mod:`smcarm.studies.bench.stats`): on fresh draws, the tuning seeds as replicates, IQM
  scores with stratified-bootstrap 95 % intervals, rank bands, the probability of improvement,
  performance profiles and the rank's sensitivity to the rule; versioned rules.
* **Outputs**: ``leaderboard.csv``, ``leaderboard.md``, ``index.html``, ``run.json`` and one
  folder per track with every law's ``best.toml`` (:mod:`smcarm.outputs.bench_report`).
* **A published board** (:mod:`smcarm.studies.bench.published`): checked against its own
  ``best.toml`` files (:func:`verify_board`), and new laws ranked against it without running
  its laws again (:func:`bench_against`); the boards of a suite's parts (``--scenarios``)
  joined into the whole one's (:func:`merge_boards`).
"""

from smcarm.studies.bench.published import (
    VerifyResult,
    bench_against,
    merge_boards,
    verify_board,
)
from smcarm.studies.bench.results import load_results
from smcarm.studies.bench.runner import (
    BENCH_FILES,
    BenchResult,
    LawTrack,
    default_laws,
    run_bench,
    score_run,
    scoring_draws,
)
from smcarm.studies.bench.scoring import (
    RULES,
    RULES_VERSION,
    SCORES_VERSION,
    overall_rank,
    track_stats,
)
from smcarm.studies.bench.suite import CONDITIONS, ROBUSTNESS, Suite, Track, load_suite

__all__ = ["BENCH_FILES", "CONDITIONS", "ROBUSTNESS", "RULES", "RULES_VERSION", "SCORES_VERSION",
           "BenchResult", "LawTrack", "Suite", "Track", "VerifyResult", "bench_against",
           "default_laws", "load_results", "load_suite", "merge_boards", "overall_rank",
           "run_bench", "score_run", "scoring_draws", "track_stats", "verify_board"]

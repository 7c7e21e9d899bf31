"""Estimate the wall time of a full ``smcarm bench`` suite from measured per-track run times.

For every track of the suite and every law given, it times one warm run of the track's scoring
scenario (the law at its start gains; the first run compiles or loads the loop and is not
counted), and the Optuna + storage overhead of a trial (a small study with a dummy-fast
objective on the journal storage the bench uses). Then, per track and law:

    T = S * trials * (overhead + t_run * (PREFIX + d_tune))       (tuning, no trial pruned)
      + S * d_score * t_run                                       (scoring)
      + n_rob * robustness_draws * t_run + 2 * t_run              (robustness, dt/2)

with ``d_tune`` = the suite's tuning draws on Monte Carlo tracks (else 1), ``d_score`` the scoring
draws on stochastic tracks (else 1). Pruned trials cost less, so this is an upper estimate of
the simulation part. A law's ``t_run`` is the mean over the laws measured when the suite has
more laws than were timed (``--scale-laws N``). A baseline (paper case 1, CTC, 15 s continuous,
one run) is timed in the same process so that numbers from loaded machines compare.

Run: ``python benchmarks/bench_suite_time.py [--laws ctc,biftsmc] [--scale-laws 14]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import smcarm
from smcarm.laws import get_law
from smcarm.scenario import load_scenarios
from smcarm.scenario.writer import dumps
from smcarm.studies.bench import load_suite
from smcarm.studies.bench.runner import scoring_draws
from smcarm.studies.bench.suite import ROBUSTNESS, track_document
from smcarm.studies.tuning import PREFIX


def _time(sc, reps: int = 1) -> float:
    smcarm.simulate(sc)  # compile or load
    t0 = time.perf_counter()
    for _ in range(reps):
        smcarm.simulate(sc)
    return (time.perf_counter() - t0) / reps


def _overhead(n: int = 20) -> float:
    import optuna

    from smcarm.studies.tuning import open_storage

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    with tempfile.TemporaryDirectory() as d:
        st = open_storage(f"journal:{d}/j.journal")
        study = optuna.create_study(storage=st, sampler=optuna.samplers.TPESampler(seed=0))

        def obj(trial):
            x = [trial.suggest_float(f"x{i}", 1e-2, 1e2, log=True) for i in range(4)]
            trial.set_user_attr("smcarm", {"constraints": [-1.0, -1.0, 0.0]})
            return sum(x)

        t0 = time.perf_counter()
        study.optimize(obj, n_trials=n)
        return (time.perf_counter() - t0) / n


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default=None)
    ap.add_argument("--laws", default="ctc,biftsmc")
    ap.add_argument("--scale-laws", type=int, default=None,
                    help="estimate for this many laws (default: the laws timed)")
    args = ap.parse_args()
    suite = load_suite(args.suite)
    laws = [get_law(k) for k in args.laws.split(",")]
    n_laws = args.scale_laws or len(laws)
    print(f"load average {os.getloadavg()}")
    base = next(s for s in load_scenarios("paper-case1") if s.law.key == "ctc")
    print(f"baseline: paper-case1 CTC, 15 s continuous at 1 ms: {_time(base, 3):.3f} s")
    ov = _overhead()
    print(f"Optuna + journal storage per trial: {ov * 1e3:.0f} ms")
    total = 0.0
    n_rob = len(suite.robustness)
    print("| track | t_run per law [s] | estimate per law [s] |")
    print("|---|---|---|")
    with tempfile.TemporaryDirectory() as d:
        for track in suite.tracks:
            runs = []
            for law in laws:
                doc = track_document(track, law, suite)
                p = Path(d) / f"{track.folder}-{law.key}.toml"
                p.write_text(dumps(doc))
                sc = load_scenarios(p)[0]
                sc = scoring_draws(sc, track, suite.score_seed, 1, track.random, str(p))[0]
                runs.append(_time(sc))
            t_run = sum(runs) / len(runs)
            d_tune = suite.tune_draws if track.random is not None else 1
            d_score = suite.track_draws(track)
            S = len(suite.seeds)
            per_law = (S * suite.trials * (ov + t_run * (PREFIX + d_tune))
                       + S * d_score * t_run + n_rob * suite.robustness_draws * t_run
                       + 2 * t_run)
            total += n_laws * per_law
            print(f"| {track.name} | {t_run:.3f} | {per_law:.0f} |")
    assert set(suite.robustness) <= set(ROBUSTNESS)
    print(f"estimated full suite, {n_laws} laws: {total:.0f} s = {total / 3600:.1f} h "
          f"(one process; load average {os.getloadavg()})")


if __name__ == "__main__":
    main()

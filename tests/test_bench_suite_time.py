"""benchmarks/bench_suite_time.py: its projection onto more machines deals the measured pairs
as a list scheduler does (checked against the best order, found by brute force), and the table
in docs/bench.md is the one it computes from the committed board."""

from __future__ import annotations

import itertools
import random
import re
from pathlib import Path

import pytest

from conftest import benchmark_module

ROOT = Path(__file__).resolve().parents[1]
BOARD = ROOT / "leaderboards" / "smcarm-default-v3"


@pytest.fixture(scope="module")
def bench():
    return benchmark_module("bench_suite_time")


def _best(jobs: list[float], procs: int) -> float:
    """The shortest wall time of any assignment of the jobs to the processes."""
    return min(max(sum(j for j, p in zip(jobs, who, strict=True) if p == k)
                   for k in range(procs))
               for who in itertools.product(range(procs), repeat=len(jobs)))


def test_longest_first_is_within_graham_s_bound_of_the_best_order(bench):
    rng = random.Random(3)
    for _ in range(40):
        procs = rng.choice([1, 2, 3])
        jobs = [rng.uniform(1, 100) for _ in range(rng.randint(1, 7))]
        got, best = bench.makespan(jobs, procs), _best(jobs, procs)
        assert best - 1e-9 <= got <= (4 / 3 - 1 / (3 * procs)) * best + 1e-9
        assert got >= max(max(jobs), sum(jobs) / procs) - 1e-9
    assert bench.makespan([3, 3, 2, 2, 2], 2) == 7  # LPT's textbook miss: the best is 6
    assert _best([3, 3, 2, 2, 2], 2) == 6


def test_the_docs_table_is_the_projection_of_the_committed_board(bench, capsys):
    from smcarm.studies.bench import load_suite

    suite = load_suite(str(BOARD / "suite.toml"))
    pairs, procs = bench.measured(suite, [BOARD])
    assert len(pairs) == len(suite.tracks) * 14 and procs == 2
    capsys.readouterr()
    bench.project(pairs, procs, [1, 2, 5, 10])
    rows = [ln for ln in capsys.readouterr().out.splitlines() if re.match(r"\| \d+ \|", ln)]
    text = (ROOT / "docs" / "bench.md").read_text()
    section = text[text.index("## On more machines"):text.index("## Check a board")]
    assert len(rows) == 4
    for ln in rows:
        assert ln in section, ln
    total = f"{sum(pairs):,.0f}".replace(",", " ")
    assert (f"{len(pairs)} pairs, {total} s of pair time, the longest {max(pairs):.0f} s"
            in " ".join(section.split()))


def _row(number: int, outcome: str, value: float | None = None, pre: float = 0.1,
         full: float = 1.0) -> dict:
    return {"number": str(number), "outcome": outcome, "feasible": str(outcome == "ok"),
            "value": "" if value is None else repr(value), "seconds_prefix": repr(pre),
            "seconds_full": repr(full)}


def test_trials_are_split_by_whether_they_entered_the_good_group(bench):
    # 20 trials: tpe_gamma(20) = 2, so from the third feasible trial on a trial improves only
    # if it beats the second best so far; rows out of order are taken by number
    rows = [_row(0, "ok", 5.0), _row(1, "prefix:lost", pre=0.2, full=0.0), _row(2, "ok", 7.0),
            _row(3, "ok", 6.0), _row(4, "ok", 9.0), _row(5, "bound", full=0.5),
            _row(6, "draw3:over_budget"), _row(7, "ok", 7.0), _row(8, "ok", 5.5),
            _row(9, "ok", 5.9)]
    got = bench.trial_kinds(list(reversed(rows)), 20)
    assert [k for k, _ in got] == ["improving", "prefix", "improving", "improving",
                                   "complete, out", "bound", "other", "complete, out",
                                   "improving", "complete, out"]
    # trial 7's 7.0 entered nothing: the second best so far is 6.0; trial 9's 5.9 neither (5.5)
    assert got[1][1] == 0.2 and got[5][1] == 0.6 and got[0][1] == 1.1


def test_the_trial_time_table_reads_a_bench_folder(bench, tmp_path, capsys):
    import csv
    import json

    b = tmp_path / "bench"
    study = b / "track-ideal" / "ctc" / "tune-seed0"
    study.mkdir(parents=True)
    (b / "run.json").write_text(json.dumps({"suite": {"trials": 10}}))
    rows = [_row(0, "ok", 1.0, 0.0, 3.0), _row(1, "prefix:diverged", pre=1.0, full=0.0)]
    with open(study / "trials.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    sec = bench.trial_time([b])[str(b)]
    assert dict(sec) == {"improving": 3.0, "prefix": 1.0}
    out = capsys.readouterr().out
    assert f"| {b} | 1 | 2 | 1 / 3 / 75 % | 0 / 0 / 0 % | 0 / 0 / 0 % | 1 / 1 / 25 % |" in out


def test_the_docs_budget_claim_is_the_committed_board_s():
    """docs/bench.md's reason not to tune less: the ranking at half and a quarter of the trials
    against all of them, from the board's budget.csv."""
    import csv

    with open(BOARD / "budget.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    rank = {f: {int(r["rank"]): r["law"] for r in rows if r["fraction"] == f}
            for f in ("0.25", "0.5", "1.0")}
    tau = {f: float(next(r["kendall_tau"] for r in rows if r["fraction"] == f))
           for f in ("0.25", "0.5")}
    trials = {f: next(r["trials"] for r in rows if r["fraction"] == f) for f in ("0.25", "0.5")}
    moved = [k for k in rank["1.0"] if rank["0.5"][k] != rank["1.0"][k]]
    text = " ".join((ROOT / "docs" / "bench.md").read_text().split())
    assert (f"Kendall's tau {tau['0.5']:.2f} at {trials['0.5']} trials, {tau['0.25']:.2f} at "
            f"{trials['0.25']}; ranks {min(moved)} to {max(moved)} change places") in text

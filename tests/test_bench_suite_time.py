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

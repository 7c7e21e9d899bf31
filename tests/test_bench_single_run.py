"""benchmarks/bench_single_run.py: its C floor is compiled and timed in the run that prints a
ratio to it, and says so when it cannot be (no literal floor stands in)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import smcarm
from conftest import benchmark_module

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    return benchmark_module("bench_single_run")


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="no C compiler")
def test_the_c_floor_runs_the_engines_loop_in_this_run(bench):
    seconds, last = bench.c_floor("ctc", repeat=1)
    assert 0 < seconds < 10
    res = smcarm.simulate(smcarm.paper_scenario(1, "ctc"))
    want = np.concatenate([res.q[-1], res.dq[-1], res.tau[-1]])
    # the same algorithm, operation for operation (no FMA contraction at -O2)
    np.testing.assert_allclose(last, want, rtol=1e-12, atol=1e-12)


def test_without_a_compiler_the_floor_is_unavailable_not_a_literal(bench, monkeypatch,
                                                                    tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))  # nothing to run there
    monkeypatch.setenv("CC", "no-such-cc")
    assert bench.c_floor("ctc") == "no C compiler found (cc, gcc or $CC)"

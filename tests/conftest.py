"""Shared fixtures: the paper's scenarios and cached closed-loop runs.

A 15 s run costs 0.05-2 s (the first one per law includes loading Numba's compiled code), so the
paper runs are done once per test session and shared.
"""

from __future__ import annotations

import numpy as np
import pytest

import smcarm


def _by_key(scenarios):
    return {sc.law.key: sc for sc in scenarios}


@pytest.fixture(scope="session")
def case1_scenarios():
    """Paper case 1 (exact model), one Scenario per controller, keyed by law."""
    return _by_key(smcarm.paper_scenarios(1))


@pytest.fixture(scope="session")
def case2_scenarios():
    """Paper case 2 (controller model = 0.7 x true), keyed by law."""
    return _by_key(smcarm.paper_scenarios(2))


@pytest.fixture(scope="session")
def case1_results(case1_scenarios):
    """Full 15 s runs of case 1, keyed by law."""
    return {k: smcarm.simulate(sc) for k, sc in case1_scenarios.items()}


@pytest.fixture(scope="session")
def case2_results(case2_scenarios):
    """Full 15 s runs of case 2, keyed by law."""
    return {k: smcarm.simulate(sc) for k, sc in case2_scenarios.items()}


@pytest.fixture
def rng():
    """A fixed-seed generator, so that random-state tests are reproducible."""
    return np.random.default_rng(20240611)


def same_metrics(a: dict, b: dict) -> bool:
    """Two metrics dicts hold the same keys and bit-identical values, NaN equal to NaN (the
    limit ratios ``tau_over``, ``dq_over`` are NaN for a model without limits)."""
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)

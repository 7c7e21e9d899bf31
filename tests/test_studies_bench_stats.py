"""The bench's statistics (rules smcarm-bench-rules/2) against computations written here
independently: the stratified two-stage bootstrap, IQM, probability of improvement,
performance profiles, rank bands, the error floor, failures inside the intervals, and each
law's own random stream."""

from __future__ import annotations

import hashlib
import math
import statistics

import numpy as np
import pytest
from scipy.stats import kendalltau, trim_mean

from smcarm.studies.bench.runner import LawTrack
from smcarm.studies.bench.scoring import (
    RULES,
    SENSITIVITY_RULES,
    improvement_table,
    overall_rank,
    profile_table,
    sensitivity,
    track_stats,
)
from smcarm.studies.bench.stats import (
    BOOTSTRAP,
    ERROR_FLOOR,
    PROFILE_TAUS,
    floored,
    geo_iqm,
    iqm,
    performance_profile,
    probability_of_improvement,
    rank_bands,
)

INF = math.inf


def _key(name: str) -> int:
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")


def _pct(sorted_values, q):
    """The q-quantile of sorted values, no interpolation (the inverted CDF)."""
    return sorted_values[max(math.ceil(q * len(sorted_values)) - 1, 0)]


def _by_hand(law, track, m, B=BOOTSTRAP):
    """The two-stage bootstrap of one law on one track, written as loops: B resamples of the
    seeds, each drawn seed's runs resampled; a seed's median, the 25 % trimmed mean of the
    logs over the seeds."""
    ss = np.random.SeedSequence(20260, spawn_key=(_key(law), _key(track)))
    g = np.random.default_rng(ss)
    s, d = len(m), len(m[0])
    seeds = g.integers(0, s, size=(B, s))
    runs = g.integers(0, d, size=(B, s, d))
    out = []
    for b in range(B):
        logs = []
        for j in range(s):
            row = sorted(m[seeds[b, j]][runs[b, j, i]] for i in range(d))
            med = row[d // 2] if d % 2 else (row[d // 2 - 1] + row[d // 2]) / 2
            logs.append(math.log(med))
        logs.sort()
        k = int(0.25 * s)
        mid = logs[k:s - k]
        out.append(math.exp(sum(mid) / len(mid)))
    return out


def test_rules_version_is_2():
    assert RULES == "smcarm-bench-rules/2"


def test_stratified_bootstrap_against_a_hand_rolled_one():
    rng = np.random.default_rng(3)
    m = rng.lognormal(-11, 1.0, size=(5, 3))  # 5 tuning seeds x 3 draws
    st = track_stats("ctc", "arm/deployed", m, np.ones_like(m), np.ones(m.shape, bool))
    boot = sorted(_by_hand("ctc", "arm/deployed", m.tolist()))
    assert st["e_lo"] == pytest.approx(_pct(boot, 0.025), rel=1e-12)
    assert st["e_hi"] == pytest.approx(_pct(boot, 0.975), rel=1e-12)
    meds = np.sort(np.median(m, axis=1))
    assert st["e_iqm"] == pytest.approx(math.exp(np.mean(np.log(meds[1:4]))), rel=1e-12)
    assert (st["n_seeds"], st["n_draws"]) == (5, 3)
    # same seed, same numbers; another law's stream, other numbers
    assert track_stats("ctc", "arm/deployed", m, m, m > 0) == pytest.approx(
        track_stats("ctc", "arm/deployed", m, m, m > 0))
    other = track_stats("pdg", "arm/deployed", m, m, m > 0)
    assert (other["e_lo"], other["e_hi"]) != (st["e_lo"], st["e_hi"])


def test_overall_interval_is_stratified_by_track_from_the_same_streams():
    """The overall score's resamples are the tracks' own, pooled: recomputed by hand."""
    rng = np.random.default_rng(4)
    mats = {"a": {"t1": rng.lognormal(-10, 1, (4, 2)), "t2": rng.lognormal(-9, 1, (4, 1))}}
    row = overall_rank(mats, {}, ["t1", "t2"])[0]
    logs = {}
    for t, m in mats["a"].items():
        ss = np.random.SeedSequence(20260, spawn_key=(_key("a"), _key(t)))
        g = np.random.default_rng(ss)
        s, d = m.shape
        seeds, runs = g.integers(0, s, (BOOTSTRAP, s)), g.integers(0, d, (BOOTSTRAP, s, d))
        ml, sl, rl = m.tolist(), seeds.tolist(), runs.tolist()
        logs[t] = [[math.log(statistics.median([ml[sl[b][j]][rl[b][j][i]] for i in range(d)]))
                    for j in range(s)] for b in range(BOOTSTRAP)]
    scores = []
    for b in range(BOOTSTRAP):  # 8 replicates: the 25 % trimmed mean drops 2 at each end
        x = sorted(logs["t1"][b] + logs["t2"][b])[2:6]
        scores.append(math.exp(sum(x) / 4))
    scores.sort()
    assert row["score_lo"] == pytest.approx(_pct(scores, 0.025), rel=1e-12)
    assert row["score_hi"] == pytest.approx(_pct(scores, 0.975), rel=1e-12)
    assert row["n"] == 8  # replicates: 4 seeds x 2 tracks, not 12 runs


def test_iqm_against_a_direct_computation():
    assert iqm(np.arange(1.0, 9.0)) == 4.5  # 1..8 without 1, 2 and 7, 8
    rng = np.random.default_rng(1)
    for n in (1, 2, 3, 4, 5, 7, 15, 40):
        x = rng.normal(size=n)
        assert iqm(x) == pytest.approx(trim_mean(x, 0.25), rel=1e-13, abs=1e-15)
    x = rng.lognormal(size=(6, 9))
    assert geo_iqm(x, axis=1) == pytest.approx(np.exp(trim_mean(np.log(x), 0.25, axis=1)))
    # an infinite error is trimmed when it is in the top quarter, and counts when it is not
    assert iqm([1.0, 2.0, 3.0, INF]) == 2.5
    assert iqm([1.0, 2.0, INF, INF]) == INF


def test_diverged_runs_and_failed_seeds_are_inside_the_intervals():
    ok = np.array([[1e-5], [2e-5], [3e-5], [4e-5], [5e-5]])
    bad = ok.copy()
    bad[2:] = INF  # 3 of 5 runs diverged (or seeds without gains)
    s_ok = track_stats("x", "t", ok, ok, ok > 0)
    s_bad = track_stats("x", "t", bad, bad, np.isfinite(bad))
    assert s_bad["e_iqm"] == INF and s_bad["e_hi"] == INF  # not the interval [1, 1]
    assert s_bad["e_lo"] >= s_ok["e_lo"]
    assert s_bad["success"] == 0.4 and s_bad["success_lo"] < 0.4 < s_bad["success_hi"]
    row = overall_rank({"x": {"t": bad}}, {}, ["t"])[0]
    assert row["score"] == INF and row["score_hi"] == INF and row["n"] == 5


def test_law_track_counts_a_seed_without_gains_and_a_diverged_run():
    lt = LawTrack("ctc", "CTC", "smcarm", "arm/deployed", tuning_seeds=(0, 1, 2), draws=2)
    lt.seeds = [{"seed": 0, "feasible": True}, {"seed": 1, "feasible": False},
                {"seed": 2, "feasible": True}]
    lt.rows = [{"seed": 0, "draw": 0, "status": "ok", "e_joint": 1e-8, "success": True},
               {"seed": 0, "draw": 1, "status": "lost", "e_joint": 3e-5, "success": False},
               {"seed": 2, "draw": 0, "status": "diverged", "e_joint": math.nan,
                "success": False},
               {"seed": 2, "draw": 1, "status": "ok", "e_joint": 2e-5, "success": True}]
    m = lt.error_matrix()
    assert m.tolist() == [[ERROR_FLOOR, 3e-5], [INF, INF], [INF, 2e-5]]
    s = lt.summary()
    assert (s["runs"], s["seeds"], s["seeds_ok"], s["finished"]) == (6, 3, 2, 3)
    assert s["success"] == pytest.approx(2 / 6)
    assert s["e_iqm"] == INF  # 3 seeds: nothing trimmed, two of them infinite


def test_errors_below_the_floor_are_ties():
    # 1e-8 against 3e-8 rad was a ratio of 3 under rules 1; both are below any sensor
    a = {"t": floored(np.array([[1e-8], [2e-8]]), True)}
    b = {"t": floored(np.array([[3e-8], [5e-7]]), True)}
    assert a["t"].tolist() == b["t"].tolist() == [[ERROR_FLOOR], [ERROR_FLOOR]]
    rows = overall_rank({"a": a, "b": b}, {}, ["t"])
    assert [r["score"] for r in rows] == pytest.approx([ERROR_FLOOR, ERROR_FLOOR], rel=1e-15)
    assert all(r["ratios"]["t"] == 1.0 for r in rows)
    assert rows[0]["band"] == rows[1]["band"] == (1, 2)
    (p,) = improvement_table({"a": a, "b": b}, ["a", "b"], ["t"])
    assert (p["p_improvement"], p["p_lo"], p["p_hi"]) == (0.5, 0.5, 0.5)


def test_a_laws_interval_is_unchanged_when_another_law_is_added():
    rng = np.random.default_rng(7)
    tracks = ["t1", "t2", "t3"]
    mats = {k: {t: rng.lognormal(-10 + i, 1.0, (3, 4)) for t in tracks}
            for i, k in enumerate(("a", "b", "c"))}
    two = {r["law"]: r for r in overall_rank({k: mats[k] for k in "ab"}, {}, tracks)}
    three = {r["law"]: r for r in overall_rank(mats, {}, tracks)}
    for k in "ab":
        assert (two[k]["score_lo"], two[k]["score_hi"]) == (three[k]["score_lo"],
                                                            three[k]["score_hi"])
    p2 = improvement_table({k: mats[k] for k in "ab"}, ["a", "b"], tracks)[0]
    p3 = next(r for r in improvement_table(mats, ["a", "b", "c"], tracks)
              if (r["law_x"], r["law_y"]) == ("a", "b"))
    assert p2 == p3


def test_probability_of_improvement_against_its_definition():
    # track 1: x = 1, 2, 3 against y = 2, 2, 5: wins 3 + (1/2 + 1/2 + 1) + 1 = 6 of 9 pairs
    # track 2: x = 1, inf against y = inf, inf: 1 + 1 + 1/2 + 1/2 = 3 of 4 pairs
    x = [np.array([1.0, 2.0, 3.0]), np.array([1.0, INF])]
    y = [np.array([2.0, 2.0, 5.0]), np.array([INF, INF])]
    want = (6 / 9 + 3 / 4) / 2
    assert probability_of_improvement(x, y) == pytest.approx(want)
    assert probability_of_improvement(y, x) == pytest.approx(1 - want)
    mats = {"x": {"t1": (x[0] * 1e-5)[:, None], "t2": (x[1] * 1e-5)[:, None]},
            "y": {"t1": (y[0] * 1e-5)[:, None], "t2": (y[1] * 1e-5)[:, None]}}
    (row,) = improvement_table(mats, ["x", "y"], ["t1", "t2"])
    assert row["p_improvement"] == pytest.approx(want)
    assert row["p_lo"] <= want <= row["p_hi"] and row["p_lo"] < row["p_hi"]
    assert (row["n_x"], row["n_y"], row["tracks"]) == (5, 5, 2)


def test_performance_profile_against_a_direct_count():
    runs = np.array([[1e-6, 3e-6, INF], [2e-5, 1e-4, 1e-6]])
    taus = [1e-6, 5e-6, 1e-4, 1.0]
    got = performance_profile(runs, taus)
    want = [sum(1 for r in runs.ravel() if r <= tau) / runs.size for tau in taus]
    assert got.tolist() == want == [2 / 6, 3 / 6, 5 / 6, 5 / 6]
    mats = {"a": {"t1": runs, "t2": np.array([[1e-3]])}}
    rows = profile_table(mats, ["a"], ["t1", "t2"])
    at = {(r["track"], r["tau"]): r["fraction"] for r in rows}
    for tau in PROFILE_TAUS:
        t1 = sum(1 for r in runs.ravel() if r <= tau) / 6
        t2 = float(1e-3 <= tau)
        assert at[("t1", tau)] == t1 and at[("all", tau)] == pytest.approx((t1 + t2) / 2)


def test_rank_bands_are_the_ranks_the_intervals_allow():
    lo = {"a": 1.0, "b": 1.5, "c": 4.0, "d": 0.5}
    hi = {"a": 2.0, "b": 3.0, "c": 5.0, "d": 9.0}
    bands = rank_bands(["a", "b", "c", "d"], lo, hi)
    # d overlaps everyone; c lies above a and b
    assert bands == {"a": (1, 3), "b": (1, 3), "c": (3, 4), "d": (1, 4)}
    # a law in a worse group (budget failures) is ranked after, whatever its interval
    assert rank_bands(["a", "b"], lo, hi, {"a": 0, "b": 1}) == {"a": (1, 1), "b": (2, 2)}


def test_sensitivity_gives_kendalls_tau_of_every_rule_as_scipy_does():
    rng = np.random.default_rng(9)
    tracks = ["t1", "t2"]
    laws = ["a", "b", "c", "d"]
    mats = {k: {t: rng.lognormal(-10, 2.0, (3, 2)) for t in tracks} for k in laws}
    p95 = {k: {t: float(np.max(mats[k][t])) for t in tracks} for k in laws}
    tv = {k: {t: float(rng.uniform(1, 10)) for t in tracks} for k in laws}
    sens = sensitivity(mats, p95, tv, {}, tracks)
    main = sens["ranks"]["iqm"]
    assert main == {r["law"]: r["rank"] for r in overall_rank(mats, {}, tracks)}
    for rule, _ in SENSITIVITY_RULES:
        want = kendalltau([main[k] for k in laws], [sens["ranks"][rule][k] for k in laws])
        assert sens["tau"][rule] == pytest.approx(want.statistic)
    assert sens["tau"]["iqm"] == 1.0


def test_an_infinite_track_score_stays_infinite_under_every_alternative_rule():
    """Rules 1 dropped a track whose median was infinite from the alternatives' ratios, so
    a law that diverged there ranked better under them than under the main rule."""
    tracks = ["t1", "t2"]
    mats = {"good": {"t1": np.array([[2e-5], [2e-5]]), "t2": np.array([[2e-5], [2e-5]])},
            "wild": {"t1": np.array([[1e-5], [1e-5]]), "t2": np.array([[INF], [INF]])}}
    p95 = {k: {t: float(mats[k][t].max()) for t in tracks} for k in mats}
    tv = {k: {t: 1.0 for t in tracks} for k in mats}
    sens = sensitivity(mats, p95, tv, {}, tracks)
    for rule, _ in SENSITIVITY_RULES:
        if rule != "mean_rank":  # a rank per track: 1.5 each, the tie broken by name
            assert sens["ranks"][rule] == {"good": 1, "wild": 2}, rule
    assert sens["values"]["worst_ratio"]["wild"] == INF

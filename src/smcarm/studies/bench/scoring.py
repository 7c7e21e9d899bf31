"""The bench's scoring rules: per-track scores with bootstrap intervals, the overall rank with
its rank bands, the probability of improvement between laws, performance profiles, and how the
rank moves under other reasonable rules. The statistics themselves are in
:mod:`smcarm.studies.bench.stats`.

The rules are versioned (:data:`RULES`); ``leaderboard.csv`` names the version. Changing any
rule below (a threshold, the bootstrap, the aggregation) must change :data:`RULES_VERSION`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from smcarm.studies.bench.stats import (
    BOOTSTRAP,
    BOOTSTRAP_SEED,
    ERROR_FLOOR,
    PROFILE_TAUS,
    geo_iqm,
    improvement,
    interval,
    performance_profile,
    probability_of_improvement,
    rank_bands,
    resample_indices,
    resampled,
    seed_values,
)

RULES_VERSION = 2
#: Name of the scoring rules, written in every leaderboard row.
RULES = f"smcarm-bench-rules/{RULES_VERSION}"
#: smcarm's scores version: bumped whenever a change moves any score (a simulation, a metric, a
#: law's code, the scoring runs), whether or not the rules changed. A board records it
#: (``suite.json``, ``run.json``); ``smcarm bench --against`` merges new laws only into a board of
#: the same scores version, rules and suite.
SCORES_VERSION = 1
#: What each rule says, as index.html prints it (docs/bench.md says it at length).
RULE_TEXT = (
    "error: e_joint = sqrt(mean_i e_i^2), the RMS over joints of the window RMS joint errors "
    f"[rad], of every scoring run, floored at {ERROR_FLOOR:g} rad (smaller errors are ties: no "
    "modelled sensor resolves them)",
    "replicates: the tuning seeds. A seed's replicate is the median error of its scoring draws; "
    "a run that diverged or failed, and every run of a seed that found no gains meeting the "
    "budget, counts as an infinite error. Two seeds that chose the same gains are two "
    "replicates; one seed's draws are one",
    "track score: the interquartile mean (IQM, 25 % trimmed, as rliable) of the log of the "
    "seeds' replicates, as an error [rad]; 95 % interval from a two-stage bootstrap (the seeds, "
    f"then each drawn seed's draws; {BOOTSTRAP} resamples), each law and track its own random "
    f"stream (root seed {BOOTSTRAP_SEED}), so adding a law moves no other law's interval",
    "overall score: the same IQM over every (track, seed) replicate, with a bootstrap "
    "stratified by track; n = the replicates. Laws with a budget failure on any track rank "
    "after every law without one, by number of failed tracks, then by score",
    "rank band: the ranks compatible with the intervals: 1 + the laws whose interval lies "
    "wholly below, to N - the laws whose interval lies wholly above",
    "probability of improvement P(X < Y): over every pair of replicates of X and Y on a track, "
    "P(e_X < e_Y) + P(e_X = e_Y) / 2, averaged over tracks, with a bootstrap interval "
    "(probability_of_improvement.csv)",
    "performance profile: the fraction of runs with error at or below tau, per track and "
    "averaged over tracks (profiles.csv)",
    "p95: the 95th percentile of the error over the runs (a run's own value: no "
    "interpolation)",
    "peak torque: the largest max_i peak|tau_i| / limit_i over the runs (1 = at the limit)",
    "chattering: tv_tau, the total variation of the torque over the window [N m], median",
    "success: a run is a success when its status is ok (every window RMS error below the "
    "lost thresholds, not diverged) and its peak torque is within the track's limit; the "
    "rate over the track's runs (a seed without gains: failures), and over each robustness "
    "condition's draws",
    "budget failure: no tuning seed found gains that meet the track's torque and chattering "
    "budget with an ok run (or the law cannot run the track); listed with the reason",
    "integration error: step_err (median), and the relative change of the error when dt is "
    "halved on draw 0; a track moves when any law changes by more than the suite's "
    "dt_check_tol",
)


def overlaps(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Whether two intervals ``(low, high)`` share a point."""
    return bool(a[0] <= b[1] and b[0] <= a[1])


def _nanmedian(x: np.ndarray, axis) -> np.ndarray:
    with warnings.catch_warnings():  # a resample of runs that all diverged: no chattering
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(x, axis=axis)


def track_stats(law: str, track: str, e: np.ndarray, tv: np.ndarray, success: np.ndarray
                ) -> dict:
    """The statistics of one law on one track.

    Parameters
    ----------
    law, track : str
        Name the random stream of the bootstrap.
    e : array (S, D)
        Floored errors of every run, seeds by draws (``inf``: diverged, failed, or a seed
        without gains).
    tv : array (S, D)
        Chattering tv_tau of every run (NaN where there is none).
    success : array (S, D) of bool

    Returns
    -------
    dict
        ``e_iqm, e_lo, e_hi`` (track score and interval), ``e_p95``, ``tv_median, tv_lo,
        tv_hi``, ``success, success_lo, success_hi``, ``n_seeds``, ``n_draws``.
    """
    e = np.asarray(e, dtype=float)
    s, d = e.shape
    out: dict = {"n_seeds": s, "n_draws": d}
    if e.size == 0:
        for k in ("e_iqm", "e_lo", "e_hi", "e_p95", "tv_median", "tv_lo", "tv_hi", "success",
                  "success_lo", "success_hi"):
            out[k] = math.nan
        return out
    idx = resample_indices(law, track, e.shape)
    out["e_iqm"] = float(geo_iqm(seed_values(e)))
    out["e_lo"], out["e_hi"] = interval(geo_iqm(seed_values(resampled(e, idx))))
    out["e_p95"] = float(np.percentile(e, 95, method="inverted_cdf"))
    tv = np.asarray(tv, dtype=float)
    out["tv_median"] = float(_nanmedian(tv, None))
    out["tv_lo"], out["tv_hi"] = interval(_nanmedian(resampled(tv, idx), (1, 2)))
    sc = np.asarray(success, dtype=float)
    out["success"] = float(sc.mean())
    out["success_lo"], out["success_hi"] = interval(resampled(sc, idx).mean(axis=(1, 2)))
    return out


def bootstrap_replicates(mats: Mapping[str, Mapping[str, np.ndarray]]
                         ) -> dict[str, dict[str, np.ndarray]]:
    """Every law's resampled replicates per track: ``out[law][track]``, shape (B, S), from
    the same streams as :func:`track_stats` (so the overall interval resamples what the
    track intervals resample)."""
    return {k: {t: seed_values(resampled(m, resample_indices(k, t, m.shape)))
                for t, m in per.items()} for k, per in mats.items()}


def _order_key(failed: int, value: float, law: str) -> tuple:
    return (failed > 0, failed, value if not math.isnan(value) else math.inf, law)


def overall_rank(mats: Mapping[str, Mapping[str, np.ndarray]],
                 failed: Mapping[str, Sequence[str]], tracks: Sequence[str],
                 boot: Mapping[str, Mapping[str, np.ndarray]] | None = None,
                 intervals: bool = True) -> list[dict]:
    """The overall ranking.

    Parameters
    ----------
    mats : mapping
        ``mats[law][track]``: the law's floored errors on the track, seeds by draws.
    failed : mapping
        ``failed[law]``: the tracks on which the law failed its budget (or could not run).
    tracks : sequence of str
    boot : mapping, optional
        :func:`bootstrap_replicates` of ``mats`` (computed when absent).
    intervals : bool
        False: the order and scores only (no bootstrap).

    Returns
    -------
    list of dict
        In rank order: ``law``, ``rank``, ``score`` (IQM of the log replicates over every
        track, as an error [rad]), ``score_lo``, ``score_hi``, ``n`` (replicates), ``band``
        (best and worst rank compatible with the intervals), ``track_score`` and ``ratios``
        (per track: the track score, and it over the best law's), ``failed`` (count).
    """
    per = {k: {t: float(geo_iqm(seed_values(mats[k][t]))) for t in tracks} for k in mats}
    best = {}
    for t in tracks:
        vals = [per[k][t] for k in per if math.isfinite(per[k][t])]
        best[t] = min(vals) if vals else math.nan
    if intervals and boot is None:
        boot = bootstrap_replicates({k: {t: mats[k][t] for t in tracks} for k in mats})
    rows = []
    for k in mats:
        reps = np.concatenate([seed_values(mats[k][t]) for t in tracks])
        row = {"law": k, "score": float(geo_iqm(reps)), "n": int(reps.size),
               "track_score": per[k],
               "ratios": {t: per[k][t] / best[t] if best[t] > 0 else math.nan for t in tracks},
               "failed": len(failed.get(k, ()))}
        if intervals:
            row["score_lo"], row["score_hi"] = interval(
                geo_iqm(np.concatenate([boot[k][t] for t in tracks], axis=1)))
        rows.append(row)
    rows.sort(key=lambda r: _order_key(r["failed"], r["score"], r["law"]))
    for i, r in enumerate(rows):
        r["rank"] = i + 1
    if intervals:
        keys = [r["law"] for r in rows]
        bands = rank_bands(keys, {r["law"]: r["score_lo"] for r in rows},
                           {r["law"]: r["score_hi"] for r in rows},
                           {r["law"]: r["failed"] for r in rows},
                           {r["law"]: r["rank"] for r in rows})
        for r in rows:
            r["band"] = bands[r["law"]]
    return rows


def improvement_table(mats: Mapping[str, Mapping[str, np.ndarray]], order: Sequence[str],
                      tracks: Sequence[str],
                      boot: Mapping[str, Mapping[str, np.ndarray]] | None = None
                      ) -> list[dict]:
    """The probability of improvement of every law over every law ranked after it.

    Returns
    -------
    list of dict
        ``law_x, law_y, p_improvement, p_lo, p_hi`` (P(X < Y), lower error is better, with its
        95 % bootstrap interval), ``tracks``, ``n_x, n_y`` (replicates of each law).
    """
    if boot is None:
        boot = bootstrap_replicates({k: {t: mats[k][t] for t in tracks} for k in order})
    rep = {k: [seed_values(mats[k][t]) for t in tracks] for k in order}
    rows = []
    for i, x in enumerate(order):
        for y in order[i + 1:]:
            samples = np.mean([improvement(boot[x][t], boot[y][t]) for t in tracks], axis=0)
            lo, hi = interval(samples)
            rows.append({"law_x": x, "law_y": y,
                         "p_improvement": probability_of_improvement(rep[x], rep[y]),
                         "p_lo": lo, "p_hi": hi, "tracks": len(tracks),
                         "n_x": sum(r.size for r in rep[x]),
                         "n_y": sum(r.size for r in rep[y])})
    return rows


def profile_table(mats: Mapping[str, Mapping[str, np.ndarray]], order: Sequence[str],
                  tracks: Sequence[str], taus: Sequence[float] = PROFILE_TAUS) -> list[dict]:
    """Performance profiles: per track and law, the fraction of runs at or below each tau;
    track ``all``: the mean of the tracks' fractions (each track weighs the same, whatever
    its number of draws).

    Returns
    -------
    list of dict
        ``track, law, tau, fraction, runs``.
    """
    rows = []
    for k in order:
        fr = {t: performance_profile(mats[k][t], taus) for t in tracks}
        for t in tracks:
            rows += [{"track": t, "law": k, "tau": float(tau), "fraction": float(f),
                      "runs": int(mats[k][t].size)} for tau, f in zip(taus, fr[t], strict=True)]
        mean = np.mean([fr[t] for t in tracks], axis=0)
        rows += [{"track": "all", "law": k, "tau": float(tau), "fraction": float(f),
                  "runs": int(sum(mats[k][t].size for t in tracks))}
                 for tau, f in zip(taus, mean, strict=True)]
    return rows


def _geo(x: Sequence[float]) -> float:
    """Geometric mean of the values given (NaN = no value); ``inf`` if one is infinite."""
    x = [v for v in x if not math.isnan(v) and v > 0]
    if any(v == math.inf for v in x):
        return math.inf
    return float(np.exp(np.mean(np.log(x)))) if x else math.nan


def _ranks(keys: Sequence[str], value: Mapping[str, float], failed: Mapping[str, int]
           ) -> dict[str, int]:
    order = sorted(keys, key=lambda k: _order_key(failed.get(k, 0), value[k], k))
    return {k: i + 1 for i, k in enumerate(order)}


def kendall_tau(a: Mapping[str, int], b: Mapping[str, int]) -> float:
    """Kendall's tau (``scipy.stats.kendalltau``, tau-b) between two rankings of the same
    keys: 1 = the same order; NaN for fewer than two keys."""
    from scipy.stats import kendalltau

    keys = list(a)
    if len(keys) < 2:
        return math.nan
    return float(kendalltau([a[k] for k in keys], [b[k] for k in keys]).statistic)


#: The main rule and the alternative aggregations of the sensitivity view, in report order.
SENSITIVITY_RULES = (
    ("iqm", "IQM of the log replicates over tracks and seeds (the rule)"),
    ("geomean", "geometric mean of track-score ratios"),
    ("geomean_p95", "geometric mean of p95-error ratios"),
    ("mean_rank", "mean of the per-track ranks"),
    ("worst_ratio", "worst track-score ratio over tracks"),
    ("geomean_tv", "geometric mean of (error ratio x chattering ratio)"),
)


def sensitivity(mats: Mapping[str, Mapping[str, np.ndarray]],
                p95: Mapping[str, Mapping[str, float]], tv: Mapping[str, Mapping[str, float]],
                failed: Mapping[str, Sequence[str]], tracks: Sequence[str]) -> dict:
    """The overall rank under each of :data:`SENSITIVITY_RULES`, leave-one-track-out ranks of
    the main rule, and Kendall's tau of each ranking against the main rule's.

    Parameters
    ----------
    mats : mapping
        As for :func:`overall_rank`.
    p95, tv : mapping
        ``[law][track]``: the p95 error and the median chattering (absent: failed).
    failed : mapping
    tracks : sequence of str

    Returns
    -------
    dict
        ``{"ranks": {rule: {law: rank}}, "tau": {rule: tau}, "loo": {law: (min, max)},
        "values": {rule: {law: value}}}``.
    """
    laws = list(mats)
    nf = {k: len(failed.get(k, ())) for k in laws}
    main = overall_rank(mats, failed, tracks, intervals=False)
    # the alternatives, as in rules 1, score a law with a budget failure over the tracks it
    # passed (it ranks after the others anyway); an infinite error elsewhere stays infinite
    errors = {r["law"]: {t: v for t, v in r["track_score"].items()
                         if t not in failed.get(r["law"], ())} for r in main}

    def ratios(table):
        out = {k: {} for k in laws}
        for t in tracks:
            vals = [table[k].get(t, math.nan) for k in laws]
            vals = [v for v in vals if math.isfinite(v)]
            b = min(vals) if vals else math.nan
            for k in laws:
                v = table[k].get(t, math.nan)
                if not math.isnan(v) and b > 0:
                    out[k][t] = v / b
        return out

    r_med, r_p95, r_tv = ratios(errors), ratios(p95), ratios(tv)
    per_track_rank = {k: [] for k in laws}
    for t in tracks:
        have = sorted((errors[k][t], k) for k in laws
                      if not math.isnan(errors[k].get(t, math.nan)))
        for i, (_, k) in enumerate(have):
            per_track_rank[k].append(i + 1)
    value = {
        "iqm": {r["law"]: r["score"] for r in main},
        "geomean": {k: _geo(list(r_med[k].values())) for k in laws},
        "geomean_p95": {k: _geo(list(r_p95[k].values())) for k in laws},
        "mean_rank": {k: float(np.mean(per_track_rank[k])) if per_track_rank[k] else math.nan
                      for k in laws},
        "worst_ratio": {k: max(r_med[k].values()) if r_med[k] else math.nan for k in laws},
        "geomean_tv": {k: _geo([r_med[k][t] * r_tv[k].get(t, math.nan) for t in r_med[k]])
                       for k in laws},
    }
    ranks = {rule: _ranks(laws, value[rule], nf) for rule, _ in SENSITIVITY_RULES}
    tau = {rule: kendall_tau(ranks["iqm"], ranks[rule]) for rule, _ in SENSITIVITY_RULES}
    loo = {k: [] for k in laws}
    if len(tracks) > 1:
        for t in tracks:
            keep = [x for x in tracks if x != t]
            sub = overall_rank(mats, {k: [x for x in failed.get(k, ()) if x != t]
                                      for k in laws}, keep, intervals=False)
            for r in sub:
                loo[r["law"]].append(r["rank"])
    loo_range = {k: (min(v), max(v)) if v else (ranks["iqm"][k], ranks["iqm"][k])
                 for k, v in loo.items()}
    return {"ranks": ranks, "tau": tau, "loo": loo_range, "values": value}

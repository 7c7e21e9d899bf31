"""The bench's scoring rules: per-track scores with bootstrap intervals, the overall rank, and
how the rank moves under other reasonable rules.

The rules are versioned (:data:`RULES`); ``leaderboard.csv`` names the version. Changing any
rule below (a threshold, the bootstrap, the aggregation) must change :data:`RULES_VERSION`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

RULES_VERSION = 1
#: Name of the scoring rules, written in every leaderboard row.
RULES = f"smcarm-bench-rules/{RULES_VERSION}"
#: Bootstrap resamples, and the seed of the bootstrap's generator (intervals are reproducible).
BOOTSTRAP = 2000
BOOTSTRAP_SEED = 20260
#: What each rule says, as docs/bench.md and index.html print it.
RULE_TEXT = (
    "error: e_joint = sqrt(mean_i e_i^2), the RMS over joints of the window RMS joint errors "
    "[rad], of every scoring run (each tuning seed's gains on each fresh scoring draw)",
    "median and 95 % interval: the median over tuning seeds x draws, with a percentile "
    f"bootstrap interval ({BOOTSTRAP} resamples of the runs, seed {BOOTSTRAP_SEED}); a "
    "scoring run that diverged or failed counts as an infinite error",
    "p95: the 95th percentile of the error over the same runs (a run's own value: no "
    "interpolation)",
    "peak torque: the largest max_i peak|tau_i| / limit_i over the runs (1 = at the limit)",
    "chattering: tv_tau, the total variation of the torque over the window [N m], median",
    "success: a run is a success when its status is ok (every window RMS error below the "
    "lost thresholds, not diverged) and its peak torque is within the track's limit; the "
    "rate over the track's runs, and over each robustness condition's draws",
    "budget failure: no tuning seed found gains that meet the track's torque and chattering "
    "budget with an ok run (or the law cannot run the track); listed with the reason",
    "integration error: step_err (median), and the relative change of the error when dt is "
    "halved on draw 0; a track moves when any law changes by more than the suite's "
    "dt_check_tol",
    "overall: per track, each law's median error over the best law's; the geometric mean of "
    "these ratios over tracks (1 = best everywhere). Laws with a budget failure on any track "
    "rank after every law without one, by number of failed tracks, then by the geometric "
    "mean over the tracks they passed. The 95 % interval of the overall score resamples every "
    "track's runs together (500 resamples)",
)


def bootstrap_median(values: Sequence[float], rng: np.random.Generator | None = None
                     ) -> tuple[float, float, float]:
    """Median of ``values`` with a percentile-bootstrap 95 % interval.

    Parameters
    ----------
    values : sequence of float
        Values; NaN are ignored, ``inf`` (a run that did not finish) counts as the largest.
    rng : Generator, optional
        Default: a generator seeded with :data:`BOOTSTRAP_SEED`.

    Returns
    -------
    (median, low, high) : floats, NaN when there is no finite value.
    """
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return math.nan, math.nan, math.nan
    rng = rng or np.random.default_rng(BOOTSTRAP_SEED)
    idx = rng.integers(0, v.size, size=(BOOTSTRAP, v.size))
    meds = np.median(v[idx], axis=1)
    # percentiles of the resampled medians themselves (no interpolation: a run that did not
    # finish counts as an infinite error, and inf - inf has no value)
    lo, hi = np.percentile(meds, [2.5, 97.5], method="inverted_cdf")
    return float(np.median(v)), float(lo), float(hi)


def bootstrap_rate(flags: Sequence[bool]) -> tuple[float, float, float]:
    """A success rate with its percentile-bootstrap 95 % interval (the runs resampled as for
    :func:`bootstrap_median`); NaN without runs."""
    v = np.asarray(flags, dtype=float)
    if v.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    means = v[rng.integers(0, v.size, size=(BOOTSTRAP, v.size))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5], method="inverted_cdf")
    return float(v.mean()), float(lo), float(hi)


def overlaps(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Whether two intervals ``(low, high)`` share a point."""
    return bool(a[0] <= b[1] and b[0] <= a[1])


def _geo(x: Sequence[float]) -> float:
    """Geometric mean of the values given (NaN = no value); ``inf`` if one is infinite."""
    x = [v for v in x if not math.isnan(v) and v > 0]
    if any(v == math.inf for v in x):
        return math.inf
    return float(np.exp(np.mean(np.log(x)))) if x else math.nan


def overall_rank(errors: Mapping[str, Mapping[str, float]], failed: Mapping[str, Sequence[str]],
                 tracks: Sequence[str]) -> list[dict]:
    """The overall ranking.

    Parameters
    ----------
    errors : mapping
        ``errors[law][track]``: the law's median error on the track (absent or NaN: failed).
    failed : mapping
        ``failed[law]``: the tracks on which the law failed its budget (or could not run).
    tracks : sequence of str

    Returns
    -------
    list of dict
        In rank order: ``law``, ``rank``, ``score`` (geometric mean of error ratios over the
        tracks passed), ``ratios`` (per track), ``failed`` (count).
    """
    best = {}
    for t in tracks:
        vals = [errors[k][t] for k in errors if math.isfinite(errors[k].get(t, math.nan))]
        best[t] = min(vals) if vals else math.nan
    rows = []
    for k in errors:
        ratios = {t: errors[k].get(t, math.nan) / best[t] if best[t] > 0 else math.nan
                  for t in tracks}
        nf = len(failed.get(k, ()))
        rows.append({"law": k, "score": _geo(list(ratios.values())), "ratios": ratios,
                     "failed": nf})
    rows.sort(key=lambda r: (r["failed"] > 0, r["failed"],
                             r["score"] if math.isfinite(r["score"]) else math.inf, r["law"]))
    for i, r in enumerate(rows):
        r["rank"] = i + 1
    return rows


def bootstrap_overall(samples: Mapping[str, Mapping[str, np.ndarray]], tracks: Sequence[str],
                      n: int = BOOTSTRAP // 4) -> dict[str, tuple[float, float]]:
    """95 % interval of each law's overall score: every track's runs resampled (per law), the
    per-track medians, ratios to the best and their geometric mean recomputed ``n`` times.

    ``samples[law][track]`` holds the law's errors over its scoring runs (absent: failed).
    """
    rng = np.random.default_rng(BOOTSTRAP_SEED + 1)
    laws = list(samples)
    scores = {k: [] for k in laws}
    for _ in range(n):
        med = {}
        for k in laws:
            med[k] = {}
            for t in tracks:
                v = samples[k].get(t)
                if v is None or len(v) == 0:
                    continue
                med[k][t] = float(np.median(v[rng.integers(0, len(v), len(v))]))
        for t in tracks:
            vals = [med[k][t] for k in laws if t in med[k]]
            b = min(vals) if vals else math.nan
            for k in laws:
                if t in med[k]:
                    med[k][t] = med[k][t] / b if b > 0 else math.nan
        for k in laws:
            scores[k].append(_geo(list(med[k].values())))
    out = {}
    for k in laws:
        s = np.asarray(scores[k], float)
        s = s[~np.isnan(s)]
        out[k] = (tuple(float(x) for x in np.percentile(s, [2.5, 97.5], method="inverted_cdf"))
                  if s.size else (math.nan, math.nan))
    return out


def _ranks(keys: Sequence[str], value: Mapping[str, float], failed: Mapping[str, int]
           ) -> dict[str, int]:
    order = sorted(keys, key=lambda k: (failed.get(k, 0) > 0, failed.get(k, 0),
                                        value[k] if math.isfinite(value[k]) else math.inf, k))
    return {k: i + 1 for i, k in enumerate(order)}


def kendall_tau(a: Mapping[str, int], b: Mapping[str, int]) -> float:
    """Kendall's tau between two rankings of the same keys (1 = the same order)."""
    keys = list(a)
    n = len(keys)
    if n < 2:
        return 1.0
    s = 0
    for i in range(n):
        for j in range(i + 1, n):
            x = np.sign(a[keys[i]] - a[keys[j]]) * np.sign(b[keys[i]] - b[keys[j]])
            s += x
    return float(s / (n * (n - 1) / 2))


#: The alternative aggregations of the sensitivity view, in report order.
SENSITIVITY_RULES = (
    ("geomean", "geometric mean of median-error ratios (the rule)"),
    ("geomean_p95", "geometric mean of p95-error ratios"),
    ("mean_rank", "mean of the per-track ranks"),
    ("worst_ratio", "worst median-error ratio over tracks"),
    ("geomean_tv", "geometric mean of (error ratio x chattering ratio)"),
)


def sensitivity(errors: Mapping[str, Mapping[str, float]],
                p95: Mapping[str, Mapping[str, float]], tv: Mapping[str, Mapping[str, float]],
                failed: Mapping[str, Sequence[str]], tracks: Sequence[str]) -> dict:
    """The overall rank under each of :data:`SENSITIVITY_RULES`, leave-one-track-out ranks,
    and Kendall's tau of each ranking against the rule's.

    Returns
    -------
    dict
        ``{"ranks": {rule: {law: rank}}, "tau": {rule: tau}, "loo": {law: (min, max)}}``.
    """
    laws = list(errors)
    nf = {k: len(failed.get(k, ())) for k in laws}

    def ratios(table):
        out = {k: {} for k in laws}
        for t in tracks:
            vals = [table[k].get(t, math.nan) for k in laws]
            vals = [v for v in vals if math.isfinite(v)]
            b = min(vals) if vals else math.nan
            for k in laws:
                v = table[k].get(t, math.nan)
                if math.isfinite(v) and b > 0:
                    out[k][t] = v / b
        return out

    r_med, r_p95, r_tv = ratios(errors), ratios(p95), ratios(tv)
    per_track_rank = {k: [] for k in laws}
    for t in tracks:
        have = sorted((errors[k][t], k) for k in laws
                      if math.isfinite(errors[k].get(t, math.nan)))
        for i, (_, k) in enumerate(have):
            per_track_rank[k].append(i + 1)
    value = {
        "geomean": {k: _geo(list(r_med[k].values())) for k in laws},
        "geomean_p95": {k: _geo(list(r_p95[k].values())) for k in laws},
        "mean_rank": {k: float(np.mean(per_track_rank[k])) if per_track_rank[k] else math.nan
                      for k in laws},
        "worst_ratio": {k: max(r_med[k].values()) if r_med[k] else math.nan for k in laws},
        "geomean_tv": {k: _geo([r_med[k][t] * r_tv[k].get(t, math.nan) for t in r_med[k]])
                       for k in laws},
    }
    ranks = {rule: _ranks(laws, value[rule], nf) for rule, _ in SENSITIVITY_RULES}
    tau = {rule: kendall_tau(ranks["geomean"], ranks[rule]) for rule, _ in SENSITIVITY_RULES}
    loo = {k: [] for k in laws}
    if len(tracks) > 1:
        for t in tracks:
            keep = [x for x in tracks if x != t]
            sub = overall_rank({k: {x: errors[k].get(x, math.nan) for x in keep} for k in laws},
                               {k: [x for x in failed.get(k, ()) if x != t] for k in laws}, keep)
            for r in sub:
                loo[r["law"]].append(r["rank"])
    loo_range = {k: (min(v), max(v)) if v else (ranks["geomean"][k], ranks["geomean"][k])
                 for k, v in loo.items()}
    return {"ranks": ranks, "tau": tau, "loo": loo_range, "values": value}

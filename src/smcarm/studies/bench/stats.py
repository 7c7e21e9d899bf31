"""The bench's statistics (rules ``smcarm-bench-rules/2``, docs/bench.md "Statistics").

The unit of replication is the tuning seed: on each track a law has S replicates, one per
tuning seed, each the median error of that seed's D scoring draws. A seed that found no gains
meeting the budget, and a run that diverged or failed, count as an infinite error; nothing is
dropped and nothing is de-duplicated (two seeds that chose the same trial are two replicates).

The aggregates follow rliable (Agarwal et al., "Deep RL at the edge of the statistical
precipice", NeurIPS 2021), written here in a few lines since rliable is not a dependency: the
interquartile mean (IQM, the 25 % trimmed mean, :func:`iqm`), the stratified bootstrap (the
tracks are the strata), the probability of improvement (:func:`probability_of_improvement`)
and performance profiles (:func:`performance_profile`). Errors span decades across tracks, so
the IQM is taken of their logarithms (:func:`geo_iqm`).

Every law (and every track) draws its resamples from a stream of its own
(:func:`bootstrap_rng`): adding or removing a law never moves another law's interval.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence

import numpy as np

#: Errors below this [rad] are ties: 1/48 of the 17-bit encoder step of the deployed tracks
#: (2 pi / 2^17 = 4.8e-5 rad) and 1/10 of their position noise (1e-5 rad). No sensor the bench
#: models resolves a joint error this small, so a ratio between two such errors means nothing.
ERROR_FLOOR = 1e-6
#: Bootstrap resamples of every interval, and the root seed of every law's stream.
BOOTSTRAP = 2000
BOOTSTRAP_SEED = 20260
#: Thresholds tau [rad] of the performance profiles: four per decade from the floor to 1 rad.
PROFILE_TAUS = tuple(ERROR_FLOOR * 10.0 ** (i / 4) for i in range(25))


def stream_key(name: str) -> int:
    """A stable 64-bit integer of ``name`` (Python's ``hash`` changes between processes)."""
    return int.from_bytes(hashlib.sha256(name.encode("utf-8")).digest()[:8], "little")


def bootstrap_rng(*names: str) -> np.random.Generator:
    """The generator of the resamples of ``names`` (a law, a law and a track, ...):
    ``SeedSequence(BOOTSTRAP_SEED, spawn_key=(stream_key(n) for n in names))``."""
    key = tuple(stream_key(n) for n in names)
    return np.random.default_rng(np.random.SeedSequence(BOOTSTRAP_SEED, spawn_key=key))


def floored(errors: np.ndarray, finished: np.ndarray) -> np.ndarray:
    """``max(error, ERROR_FLOOR)`` for runs that finished, ``inf`` for the others."""
    e = np.maximum(np.asarray(errors, dtype=float), ERROR_FLOOR)
    return np.where(np.asarray(finished, dtype=bool) & ~np.isnan(e), e, math.inf)


def resample_indices(law: str, track: str, shape: tuple[int, int], n: int = BOOTSTRAP
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The two-stage bootstrap of one law on one track: ``n`` resamples of its S seeds (with
    replacement), and for each seed drawn, of that seed's D runs.

    Returns
    -------
    (seeds, runs) : int arrays of shapes ``(n, S)`` and ``(n, S, D)``; a resampled matrix
        is ``m[seeds[..., None], runs]``.
    """
    s, d = shape
    rng = bootstrap_rng(law, track)
    return rng.integers(0, s, size=(n, s)), rng.integers(0, d, size=(n, s, d))


def resampled(m: np.ndarray, idx: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Matrix ``m`` (S x D) resampled by :func:`resample_indices`: shape ``(n, S, D)``."""
    seeds, runs = idx
    return np.asarray(m)[seeds[..., None], runs]


def seed_values(m: np.ndarray) -> np.ndarray:
    """The replicates: each seed's median over its runs (last axis); ``inf`` counts as the
    largest error (a seed whose runs mostly diverged is an infinite replicate)."""
    # np.median of a row holding inf is inf or the mean of a finite value and inf (inf): the
    # median's order statistics without an inf - inf
    return np.median(m, axis=-1)


def iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of ``x`` along ``axis`` without its lowest and highest
    ``floor(n / 4)`` values (``scipy.stats.trim_mean(x, 0.25)``, as rliable defines it).
    ``inf`` sorts last and stays in the mean when it is not trimmed."""
    x = np.sort(np.moveaxis(np.asarray(x, dtype=float), axis, -1), axis=-1)
    n = x.shape[-1]
    k = int(0.25 * n)
    return x[..., k:n - k].mean(axis=-1)


def geo_iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """``exp(iqm(log x))``: the IQM of the logarithm of positive errors, as an error."""
    return np.exp(iqm(np.log(np.asarray(x, dtype=float)), axis=axis))


def interval(samples: np.ndarray) -> tuple[float, float]:
    """Percentile-bootstrap 95 % interval: the 2.5 % and 97.5 % points of ``samples`` (a
    sample's own value, no interpolation: ``inf - inf`` has no value); NaN ignored."""
    s = np.asarray(samples, dtype=float).ravel()
    s = s[~np.isnan(s)]
    if s.size == 0:
        return math.nan, math.nan
    lo, hi = np.percentile(s, [2.5, 97.5], method="inverted_cdf")
    return float(lo), float(hi)


def improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X < Y) + P(X = Y) / 2 over every pair of replicates (last axis of each): the
    probability that a replicate of X has a smaller error than one of Y, ties counting half."""
    x = np.asarray(x, dtype=float)[..., :, None]
    y = np.asarray(y, dtype=float)[..., None, :]
    return ((x < y) + 0.5 * (x == y)).mean(axis=(-2, -1))


def probability_of_improvement(x: Sequence[np.ndarray], y: Sequence[np.ndarray]) -> float:
    """rliable's probability of improvement of X over Y: :func:`improvement` on every track
    (``x[t]``, ``y[t]``: the two laws' replicates there), averaged over the tracks."""
    return float(np.mean([improvement(a, b) for a, b in zip(x, y, strict=True)]))


def performance_profile(runs: np.ndarray, taus: Sequence[float] = PROFILE_TAUS) -> np.ndarray:
    """The fraction of ``runs`` (errors, ``inf`` = failed) at or below each ``tau``."""
    r = np.asarray(runs, dtype=float).ravel()
    if r.size == 0:
        return np.full(len(taus), math.nan)
    return (r[None, :] <= np.asarray(taus, dtype=float)[:, None]).mean(axis=1)


def rank_bands(keys: Sequence[str], lo: Mapping[str, float], hi: Mapping[str, float],
               group: Mapping[str, int] | None = None, rank: Mapping[str, int] | None = None
               ) -> dict[str, tuple[int, int]]:
    """The ranks compatible with the intervals.

    A law is certainly better than ``k`` when it is in a better group (fewer failed tracks),
    or in the same group with an interval wholly below ``k``'s (``hi < lo[k]``); certainly
    worse in the mirror case. The band of ``k`` is ``1 + #certainly better`` to
    ``N - #certainly worse``: laws whose intervals overlap share ranks. A printed rank outside
    it (a point outside its own interval) widens the band to hold it.

    Returns
    -------
    dict
        ``{law: (best rank, worst rank)}``.
    """
    g = group or {}
    n = len(keys)
    out = {}
    for k in keys:
        gk = g.get(k, 0)
        better = sum(1 for j in keys if j != k and (
            g.get(j, 0) < gk or (g.get(j, 0) == gk and hi[j] < lo[k])))
        worse = sum(1 for j in keys if j != k and (
            g.get(j, 0) > gk or (g.get(j, 0) == gk and lo[j] > hi[k])))
        a, b = 1 + better, n - worse
        if rank is not None:
            a, b = min(a, rank[k]), max(b, rank[k])
        out[k] = (a, b)
    return out


def band_text(band: tuple[int, int]) -> str:
    """``3`` or ``2-13``."""
    return str(band[0]) if band[0] == band[1] else f"{band[0]}-{band[1]}"

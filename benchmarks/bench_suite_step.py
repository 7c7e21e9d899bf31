"""The bench suite's integration step against a much finer one, and what it saves.

For every track of the suite and every law given, at the law's start gains on scoring draw 0
(the held-out offset, the track's own draw), the run at the suite's step (``[simulation]``:
v3 has one RK4 step per 1-ms control period) against DP5 at an eighth of it, the reference:
the relative change of ``e_joint`` (the bench's objective), whether the status is the same,
and the wall time of both (warm runs, the best of three; the previous suite's DP5 at 0.5 ms in
the same process as the baseline). A law whose error is at the level of its own chattering
moves with any step; the bench's dt/2 check flags such pairs in every leaderboard.

Run: ``python benchmarks/bench_suite_step.py [--laws ctc,smc] [--tracks ur5-circle/ideal]``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from smcarm.errors import SimulationDiverged
from smcarm.laws import get_law
from smcarm.scenario import load_scenarios
from smcarm.sim import simulate
from smcarm.studies.bench import load_suite
from smcarm.studies.bench.runner import _dump, _error, default_laws, scoring_draws, scoring_table
from smcarm.studies.bench.suite import track_document


def _timed(sc, reps: int = 3) -> tuple[float, float, str]:
    """``(e_joint, best wall time of ``reps`` warm runs, status)``."""
    try:
        res = simulate(sc)
    except SimulationDiverged:
        return float("nan"), float("nan"), "diverged"
    best = float("nan") if not reps else 1e9
    for _ in range(reps):
        t0 = time.perf_counter()
        res = simulate(sc)
        best = min(best, time.perf_counter() - t0)
    return _error(res), best, str(res.status)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default=None)
    ap.add_argument("--laws", default=None)
    ap.add_argument("--tracks", default=None)
    args = ap.parse_args()
    suite = load_suite(args.suite)
    laws = args.laws.split(",") if args.laws else default_laws()
    tracks = [t for t in suite.tracks if not args.tracks or t.name in args.tracks.split(",")]
    print(f"load average {os.getloadavg()}")
    print("| track | law | e_joint (suite step) | rel. change vs DP5 dt/8 | the same for DP5 "
          "0.5 ms | status same | t suite [s] | t DP5 0.5 ms [s] |")
    print("|---|---|---|---|---|---|---|---|")
    rel_all, rel_old, speed = [], [], []
    with tempfile.TemporaryDirectory() as d:
        for track in tracks:
            for k in laws:
                law = get_law(k)
                doc = track_document(track, law, suite)
                p = Path(d) / f"{track.folder}-{k}.toml"
                p.write_text(_dump(json.loads(json.dumps(doc)), "step check"))
                sc = load_scenarios(p)[0]
                sc = scoring_draws(sc, suite.score_seed, 1,
                                   scoring_table(track, suite.heldout_offset), str(p))[0]
                e, t, st = _timed(sc)
                fine = replace(sc, sim=replace(sc.sim, dt=sc.sim.dt / 8, method="dp5"))
                ef, _, stf = _timed(fine, 0)  # the reference: not timed
                old = replace(sc, sim=replace(sc.sim, dt=0.0005, method="dp5"))
                eo, t_old, _ = _timed(old)
                rel = abs(e / ef - 1) if ef > 0 else float("nan")
                ro = abs(eo / ef - 1) if ef > 0 else float("nan")
                rel_all.append(rel)
                rel_old.append(ro)
                speed.append(t_old / t)
                print(f"| {track.name} | {k} | {e:.4g} | {rel:.2e} | {ro:.2e} | {st == stf} | "
                      f"{t:.3f} | {t_old:.3f} |", flush=True)
    for name, x in (("suite step", rel_all), ("DP5 at 0.5 ms (suite v2)", rel_old)):
        r = np.array(x)
        print(f"relative change of e_joint against DP5 at dt/8, {name}: median "
              f"{np.nanmedian(r):.1e}, 90th percentile {np.nanpercentile(r, 90):.1e}, max "
              f"{np.nanmax(r):.1e}, above 1e-2: {int(np.sum(r > 1e-2))} of "
              f"{int(np.isfinite(r).sum())}")
    print(f"speed-up of the suite step over DP5 at 0.5 ms: median {np.nanmedian(speed):.2f}x "
          f"(load average {os.getloadavg()})")


if __name__ == "__main__":
    main()

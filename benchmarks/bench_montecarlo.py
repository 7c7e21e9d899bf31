"""1000-run Monte Carlo campaign of paper case 2 with BIFTSMC: wall time and per-run cost.

Runs ``paper-case2-montecarlo.toml`` (model-error scale, disturbance amplitudes and initial offset
drawn at random) with BIFTSMC only through :func:`smcarm.studies.montecarlo.run_campaign`, and
compares
the per-run cost with one warm single run of paper case 2 measured in this process (the figure of
``bench_single_run.py``). Three measurements:

1. a single warm run (+ metrics), wall and CPU time;
2. a 200-run campaign in this process (``workers = 1``), CPU time per run: the campaign's own
   overhead (draws, disturbance sampling, metrics, CSV) against (1), free of scheduling noise;
3. the full campaign on ``WORKERS`` local processes, wall time (worker start-up included).

The load average is printed because on a shared machine other processes take cores and (3) only
means something when the load is low. Run: ``python benchmarks/bench_montecarlo.py [RUNS]
[WORKERS]``. Target: 1000 runs <= 15 s on a 2-core machine.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

import smcarm
from smcarm.scenario import shipped_path
from smcarm.studies.montecarlo import run_campaign

MC = shipped_path("paper-case2-montecarlo")


def campaign(tmp, name, runs, workers):
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_campaign(MC, os.path.join(tmp, name), runs, seed=0, workers=workers,
                       controllers=["biftsmc"], progress=False, figures=False)
    return time.perf_counter() - t0, time.process_time() - c0, res


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    workers = int(sys.argv[2]) if len(sys.argv) > 2 else (os.cpu_count() or 1)
    sc = smcarm.paper_scenario(2, "biftsmc")
    smcarm.simulate(sc)                                   # compile / load from cache
    best = (1e9, 1e9)
    for _ in range(10):
        t0, c0 = time.perf_counter(), time.process_time()
        smcarm.simulate(sc).metrics()
        best = min(best, (time.perf_counter() - t0, time.process_time() - c0))
    single_wall, single_cpu = best
    print(f"load average before: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"single warm run + metrics: {1e3 * single_wall:.1f} ms wall, "
          f"{1e3 * single_cpu:.1f} ms CPU")
    with tempfile.TemporaryDirectory() as tmp:
        n1 = min(runs, 200)
        w1, c1, _ = campaign(tmp, "inproc", n1, 1)
        print(f"{n1}-run campaign in this process: {1e3 * c1 / n1:.1f} ms CPU per run "
              f"({c1 / n1 / single_cpu:.2f}x a single run), {1e3 * w1 / n1:.1f} ms wall per run")
        wall, _, res = campaign(tmp, "full", runs, workers)
    ok = sum(r[2] == "ok" for r in res["rows"])
    print(f"{runs}-run campaign on {workers} worker(s): {wall:.1f} s wall (start-up included), "
          f"{1e3 * wall / runs:.1f} ms per run, {1e3 * wall * workers / runs:.1f} ms per run per "
          f"worker ({wall * workers / runs / single_wall:.2f}x a single run); {ok}/{runs} ok")
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    print(f"target 1000 runs <= 15 s: {'met' if wall * 1000 / runs <= 15 else 'NOT met'}")


if __name__ == "__main__":
    main()

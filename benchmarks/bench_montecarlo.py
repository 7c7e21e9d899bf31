"""Monte Carlo campaigns, batched against run by run: wall time of the two targets.

1. ``paper-case2-montecarlo`` with BIFTSMC only (model-error scale, disturbance amplitudes and
   initial offset drawn), ``RUNS`` runs on ``WORKERS`` local processes; target 1000 runs <= 8 s.
2. A UR5 campaign (``ur5-circle`` with BIFTSMC, its disturbance amplitudes, viscous friction and
   initial offset drawn), ``UR5_RUNS`` runs on ``WORKERS`` processes, scaled to 1000 runs in
   proportion (start-up included once, so the scaled figure is slightly pessimistic); target
   1000 runs <= 90 s.

Each campaign runs twice in this process, one after the other: batched (the default: a chunk's
draws in one compiled call, scored in one pass, :mod:`smcarm.engine.batch`) and run by run
(``batch=False``: ``smcarm.simulate`` and ``Result.metrics`` per draw, the baseline), and the
two ``runs.csv`` are checked to be byte-identical. A single warm run of paper case 2 (loop,
status and metrics) is printed as the per-run floor. The load average is printed beside every
figure: on a shared machine other processes take the cores and only the ratio of two figures
measured together means something.

Before the campaigns on ``WORKERS`` processes, both paths run ``CPU_RUNS`` runs (UR5: a tenth
of them) in this process, and their CPU time per run is printed with the wall time 1000 runs
would take at that cost on idle cores: the figure that other jobs on a shared machine disturb
least. It is split into the compiled loop's CPU time and the work around it (drawing,
assembly, disturbance samples, status, metrics, rows).

Run: ``python benchmarks/bench_montecarlo.py [RUNS] [WORKERS] [UR5_RUNS] [CPU_RUNS]``
(defaults 1000, the number of cores, 100, 200; ``UR5_RUNS = 0`` skips the UR5 campaign).
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import smcarm
from smcarm.scenario import shipped_path
from smcarm.studies.montecarlo import run_campaign

MC = shipped_path("paper-case2-montecarlo")

UR5_RANDOM = """
[random."plant.disturbance.sine[0].amplitude"]     # +-50 % around the file's
dist = "uniform"
low = [1.0, 1.0, 0.5, 0.1, 0.1, 0.025]
high = [3.0, 3.0, 1.5, 0.3, 0.3, 0.075]

[random."plant.friction.viscous"]                  # +-20 %
dist = "uniform"
low = [0.4, 0.4, 0.24, 0.08, 0.08, 0.04]
high = [0.6, 0.6, 0.36, 0.12, 0.12, 0.06]

[random."initial.q_offset"]
dist = "normal"
mean = 0.0
std = 0.002
"""


def load() -> str:
    return f"load {os.getloadavg()[0]:.2f}"


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)  # worker processes that have ended
    return r.ru_utime + r.ru_stime


_LOOP_CPU = [0.0]


def _count_loop_cpu() -> None:
    """Add the CPU time of every compiled closed loop this process runs (one batch call or one
    run) to ``_LOOP_CPU``: what the campaign spends around the loop is the rest."""
    import smcarm.engine.batch as batch
    import smcarm.engine.simulator as simulator

    def timed(fn):
        def wrapper(*args, **kw):
            c0 = time.process_time()
            try:
                return fn(*args, **kw)
            finally:
                _LOOP_CPU[0] += time.process_time() - c0
        return wrapper

    batch.call = timed(batch.call)
    simulator.run_loop = timed(simulator.run_loop)


def campaign(path, out, runs, workers, batch):
    """Wall time, CPU time (this process's plus its ended workers') of one campaign, and its
    result."""
    t0, c0, k0 = time.perf_counter(), time.process_time(), _children_cpu()
    res = run_campaign(path, out, runs, seed=0, workers=workers, controllers=["biftsmc"],
                       progress=False, figures=False, batch=batch)
    cpu = time.process_time() - c0 + _children_cpu() - k0
    return time.perf_counter() - t0, cpu, res


def compare(name, path, tmp: Path, runs, workers, target_s, cpu_runs):
    """Both paths on one campaign; prints and returns the batched wall time for 1000 runs."""
    for batch in (True, False):  # compile / load both paths' loops before timing
        campaign(path, tmp / f"{name}-warm-{batch}", 2, 1, batch)
    # in this process (workers = 1): CPU time per run, which other jobs on the machine
    # disturb far less than wall time
    n1 = min(runs, cpu_runs)
    cpu, loop = {}, {}
    for batch in (True, False):
        _LOOP_CPU[0] = 0.0
        _, c, _ = campaign(path, tmp / f"{name}-cpu-{batch}", n1, 1, batch)
        cpu[batch], loop[batch] = c / n1, _LOOP_CPU[0] / n1
    print(f"{name}: {n1} runs in this process, CPU per run: batched {1e3 * cpu[True]:.1f} ms, "
          f"run by run {1e3 * cpu[False]:.1f} ms ({cpu[False] / cpu[True]:.2f}x; {load()}); "
          f"1000 runs on {workers} idle cores at that CPU cost: {cpu[True] * 1000 / workers:.1f}"
          f" s batched, {cpu[False] * 1000 / workers:.1f} s run by run")
    for batch, what in ((True, "batched"), (False, "run by run")):
        around = cpu[batch] - loop[batch]
        print(f"  {what}: the compiled loop {1e3 * loop[batch]:.1f} ms per run, the work around "
              f"it {1e3 * around:.1f} ms ({100 * around / loop[batch]:.0f} % of the loop)")
    print(f"{name}: {runs} runs on {workers} worker(s), {load()} before")
    wb, cb, rb = campaign(path, tmp / f"{name}-batched", runs, workers, True)
    print(f"  batched    : {wb:7.1f} s wall, {1e3 * wb / runs:6.1f} ms per run, "
          f"{cb:6.1f} s CPU in all processes ({load()})")
    wu, cu, _ = campaign(path, tmp / f"{name}-plain", runs, workers, False)
    print(f"  run by run : {wu:7.1f} s wall, {1e3 * wu / runs:6.1f} ms per run, "
          f"{cu:6.1f} s CPU in all processes ({load()})")
    same = ((tmp / f"{name}-batched" / "runs.csv").read_bytes()
            == (tmp / f"{name}-plain" / "runs.csv").read_bytes())
    status = rb["columns"].index("status")
    ok = sum(r[status] == "ok" for r in rb["rows"])
    print(f"  ratio run by run / batched: {wu / wb:.2f}x; runs.csv identical: {same}; "
          f"{ok}/{runs} ok")
    per_1000 = wb * 1000 / runs
    what = "" if runs == 1000 else f" (scaled from {runs} runs)"
    print(f"  target 1000 runs <= {target_s:g} s: {per_1000:.1f} s{what}: "
          f"{'met' if per_1000 <= target_s else 'NOT met'}")
    return per_1000


def main():
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    workers = int(sys.argv[2]) if len(sys.argv) > 2 else (os.cpu_count() or 1)
    ur5_runs = int(sys.argv[3]) if len(sys.argv) > 3 else 100
    cpu_runs = int(sys.argv[4]) if len(sys.argv) > 4 else 200
    print(f"{os.cpu_count()} cores, {load()}")
    _count_loop_cpu()
    sc = smcarm.paper_scenario(2, "biftsmc")
    smcarm.simulate(sc)                                   # compile / load from cache
    best = 1e9
    for _ in range(5):
        t0 = time.perf_counter()
        smcarm.simulate(sc).metrics()
        best = min(best, time.perf_counter() - t0)
    print(f"single warm run of paper case 2 + metrics: {1e3 * best:.1f} ms wall; "
          f"{runs} of them on {workers} cores, no overhead: {best * runs / workers:.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        compare("paper-case2-montecarlo, BIFTSMC", MC, tmp, runs, workers, 8.0, cpu_runs)
        if ur5_runs:
            text = shipped_path("ur5-circle").read_text(encoding="utf-8") + UR5_RANDOM
            ur5 = tmp / "ur5-montecarlo.toml"
            ur5.write_text(text, encoding="utf-8")
            compare("ur5-circle campaign, BIFTSMC", ur5, tmp, ur5_runs, workers, 90.0,
                    cpu_runs // 10)
    print(f"{load()} after")


if __name__ == "__main__":
    main()

"""Throughput of Monte Carlo campaigns and tuning studies with 1, 2 and 4 workers, locally and
on the real scale-out engines.

* Monte Carlo (``paper-case2-montecarlo``, BIFTSMC): the local process pool with 1, 2 and 4
  workers, and a Dask cluster started from the command line (``dask scheduler`` plus 1, 2 and 4
  ``dask worker`` processes, as on several machines, here all on this one). Every run's rows
  are checked equal to the one-worker run's.
* Tuning (paper case 1, BIFTSMC): ``--workers`` 1, 2 and 4 on the default journal file, and
  two ``smcarm tune`` processes on one study on a PostgreSQL server started in a temporary
  folder (where PostgreSQL is installed).

Throughput is runs (or trials) per second of wall time, start-up included; the load average is
printed beside it, since other processes take cores. Run: ``python benchmarks/bench_scale_out.py
[RUNS] [TRIALS]`` (default 400 runs, 120 trials).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import smcarm  # noqa: E402
from real_servers import (  # noqa: E402
    dask_cluster,
    dask_missing,
    postgres_missing,
    postgres_server,
)
from smcarm.scenario import shipped_path  # noqa: E402
from smcarm.studies.montecarlo import run_campaign  # noqa: E402
from smcarm.studies.tuning import tune  # noqa: E402

MC = shipped_path("paper-case2-montecarlo")
BUDGET = {"tau_max": 100.0, "tv_tau": 1000.0}


def _load() -> str:
    return f"load {os.getloadavg()[0]:.1f}"


def _campaign(tmp: str, name: str, runs: int, **kw) -> tuple[float, bytes]:
    out = Path(tmp) / name
    t0 = time.perf_counter()
    run_campaign(MC, out, runs, seed=0, controllers=["biftsmc"], progress=False, figures=False,
                 **kw)
    return time.perf_counter() - t0, (out / "runs.csv").read_bytes()


def montecarlo(runs: int) -> None:
    smcarm.simulate(smcarm.paper_scenario(2, "biftsmc"))  # the loop compiled / cached
    print(f"Monte Carlo, {runs} runs of paper-case2-montecarlo (BIFTSMC, 15 s each), "
          f"{os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        ref = None
        for w in (1, 2, 4):
            wall, rows = _campaign(tmp, f"local{w}", runs, workers=w)
            ref = ref or rows
            print(f"  local pool, {w} worker(s): {wall:6.1f} s, {runs / wall:6.1f} runs/s, "
                  f"rows {'equal' if rows == ref else 'DIFFER'} ({_load()})")
        if dask_missing():
            print(f"  Dask: skipped ({dask_missing()})")
            return
        for w in (1, 2, 4):
            t0 = time.perf_counter()
            with dask_cluster(workers=w) as addr:
                up = time.perf_counter() - t0
                wall, rows = _campaign(tmp, f"dask{w}", runs, scheduler=addr)
            print(f"  Dask cluster, {w} worker process(es): {wall:6.1f} s, {runs / wall:6.1f} "
                  f"runs/s (cluster start-up {up:.1f} s not included), rows "
                  f"{'equal' if rows == ref else 'DIFFER'} ({_load()})")


def tuning(trials: int) -> None:
    print(f"\nTuning, {trials} trials of BIFTSMC on paper case 1 (15 s runs)")
    with tempfile.TemporaryDirectory() as tmp:
        for w in (1, 2, 4):
            t0 = time.perf_counter()
            tune("paper-case1", "biftsmc", trials, out=Path(tmp) / f"w{w}", budget=BUDGET,
                 workers=w)
            wall = time.perf_counter() - t0
            print(f"  journal file, --workers {w}: {wall:6.1f} s, {trials / wall:5.2f} "
                  f"trials/s ({_load()})")
        why = postgres_missing()
        if why:
            print(f"  PostgreSQL: skipped ({why})")
            return
        for n in (1, 2):
            with postgres_server() as url:  # a fresh server: a new study for each count
                env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
                t0 = time.perf_counter()
                procs = [subprocess.Popen(
                    [sys.executable, "-m", "smcarm.cli", "tune", "paper-case1", "--law",
                     "biftsmc", "--trials", str(trials), "--budget", "tau_max=100,tv_tau=1000",
                     "--storage", url, "--out", str(Path(tmp) / f"pg{n}-{k}"), "--resume",
                     "--quiet"], env=env, stdout=subprocess.DEVNULL)
                    for k in range(n)]
                for p in procs:
                    p.wait()
                wall = time.perf_counter() - t0
                print(f"  PostgreSQL, {n} smcarm tune process(es) on one study: {wall:6.1f} s, "
                      f"{trials / wall:5.2f} trials/s ({_load()})")


def main() -> None:
    runs = int(sys.argv[1]) if len(sys.argv) > 1 else 400
    trials = int(sys.argv[2]) if len(sys.argv) > 2 else 120
    montecarlo(runs)
    tuning(trials)


if __name__ == "__main__":
    main()

"""A bench suite on a command-line Dask cluster with a PostgreSQL storage, against a local run.

Starts a scheduler and ``--workers`` worker processes with Dask's command line on this machine,
and a PostgreSQL server in a temporary folder (``initdb`` + ``pg_ctl``, as the scale-out tests
do: tests/real_servers.py), runs ``smcarm bench SUITE --scheduler ADDR --storage URL``, and
compares its tables with those of a local bench folder (``--local DIR``, made beforehand with
the same suite and laws): every CSV, every ``best.toml`` and ``leaderboard.md``, byte for byte,
apart from the wall times (the ``seconds`` column, the "Wall time N s." sentence). Prints both
wall times (the local one from its ``run.json``).

A part of the suite (``--scenarios``) may be compared with a whole board (a merged one, as
committed under ``leaderboards/``): then only the files of the part's tracks are compared, since
the board's own tables rank every track, and the local wall time is that of the board's part of
the same scenarios (its ``run.json`` ``parts``). ``--compare-only`` compares an ``--out`` folder
that a previous run of this script wrote, running nothing.

Run: ``python benchmarks/bench_suite_cluster.py --local DIR [--quick] [--suite S]
[--scenarios A,B] [--workers 2] [--out DIR] [--compare-only]`` (``--scenarios``: a part of the
suite, as ``smcarm bench --scenarios`` ran the local one, or as a merged board's part).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from real_servers import dask_cluster, postgres_server  # noqa: E402
from smcarm.outputs.board import without_wall_times  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--local", required=True, help="a local bench folder of the same suite")
    ap.add_argument("--suite", default=None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scenarios", default=None, help="a part of the suite (as the local one)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default=None)
    ap.add_argument("--compare-only", action="store_true",
                    help="compare the bench already in --out; run nothing")
    args = ap.parse_args()
    local = Path(args.local)
    out = Path(args.out or tempfile.mkdtemp(prefix="smcarm-cluster-")) / "bench"
    from smcarm.cli import main as smcarm_main

    print(f"load average {os.getloadavg()}")
    if args.compare_only:
        run = json.loads((out / "run.json").read_text())
        code, wall = 0, run["seconds"]
        what = f"{out} (scheduler {run.get('scheduler')}, storage {run.get('storage', '?')[:10]}…)"
    else:
        what = f"cluster: {args.workers} Dask workers, PostgreSQL storage"
        with dask_cluster(args.workers) as addr, postgres_server() as url:
            cmd = ["bench", *([args.suite] if args.suite else []),
                   *(["--quick"] if args.quick else []),
                   *(["--scenarios", args.scenarios] if args.scenarios else []),
                   "--scheduler", addr, "--storage", url, "--out", str(out), "--quiet"]
            t0 = time.perf_counter()
            code = smcarm_main(cmd)
            wall = time.perf_counter() - t0
    loc = json.loads((local / "run.json").read_text())
    scen = args.scenarios.split(",") if args.scenarios else None
    whole = json.loads((local / "suite.json").read_text()).get("scenarios") == scen
    # a part against a larger board: its tracks' files only, and that part's wall time
    under = [p.parent.name for p in out.glob("*/results.json")] if not whole else None
    loc = next((r for r in loc.get("parts") or [] if r.get("scenarios") == scen), loc)
    files = sorted(p.relative_to(local) for p in local.rglob("*")
                   if p.suffix in (".csv", ".md", ".toml") and "tune-seed" not in str(p)
                   and p.name != "suite.toml"
                   and (under is None or p.relative_to(local).parts[0] in under))
    same = [f for f in files if (out / f).is_file()
            and without_wall_times(local / f) == without_wall_times(out / f)]
    differ = [str(f) for f in files if f not in same]
    if under is not None:
        print(f"compared the {len(under)} tracks of the part only ({local} is a larger suite)")
    print(f"{what}: exit {code}, "
          f"{wall:.0f} s wall; local bench ({loc.get('processes', 1)} processes, journal): "
          f"{loc['seconds']:.0f} s wall")
    print(f"{len(same)} of {len(files)} files equal byte for byte (wall times aside)"
          + (f"; differ: {', '.join(differ[:5])}" if differ else ""))
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()

"""What ranking one new law against a published board costs, against what the board cost.

Runs ``smcarm bench --against BOARD --laws LAW [--plugin MODULE] --out DIR`` (every track of the
board, the board's suite and rules, only the new law's pairs) and prints its wall time beside
the board's: the board's own ``seconds``, or for a merged board the sum of its parts' (the
benches took the time, not the merge). The ratio is the issue's aim: one law in at most 1/10 of
the board's time. It also prints the new law's pair seconds, summed, beside the board's mean
per law, since those do not depend on how busy the processes were kept.

``--compare-only`` reads an ``--out`` folder that ``--against`` already wrote, running nothing.

Run: ``python benchmarks/bench_against.py --board leaderboards/smcarm-default-v3 --laws sta
--plugin smcarm_sta --out DIR [--compare-only]`` (the plugin importable, e.g.
``PYTHONPATH=examples/sta-plugin/src``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def _pair_seconds(board: Path, laws: set[str] | None = None) -> dict[str, float]:
    """Seconds per law, summed over the board's tracks (each track's ``results.json``)."""
    out: dict[str, float] = {}
    for f in sorted(board.glob("*/results.json")):
        for r in json.loads(f.read_text())["laws"]:
            if laws is None or r["law"] in laws:
                out[r["law"]] = out.get(r["law"], 0.0) + r["seconds"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--board", required=True)
    ap.add_argument("--laws", required=True)
    ap.add_argument("--plugin", default=None)
    ap.add_argument("--out", required=True)
    ap.add_argument("--compare-only", action="store_true")
    args = ap.parse_args()
    board, out = Path(args.board), Path(args.out)
    print(f"load average {os.getloadavg()}")
    if not args.compare_only:
        from smcarm.cli import main as smcarm_main

        t0 = time.perf_counter()
        code = smcarm_main(["bench", "--against", str(board), "--laws", args.laws,
                            *(["--plugin", args.plugin] if args.plugin else []),
                            "--out", str(out), "--quiet"])
        print(f"--against: exit {code}, {time.perf_counter() - t0:.0f} s in this process")
    run = json.loads((out / "run.json").read_text())
    pub = json.loads((board / "run.json").read_text())
    board_s = sum(p["seconds"] for p in pub["parts"]) if pub.get("parts") else pub["seconds"]
    new = set(args.laws.split(","))
    print(f"--against {args.laws}: {run['seconds']:.0f} s wall on {run.get('processes')} "
          f"processes; the board: {board_s:.0f} s wall ({board_s / 60:.1f} min); ratio "
          f"1/{board_s / run['seconds']:.1f} (aim: at most 1/10)")
    theirs = _pair_seconds(board)
    mine = _pair_seconds(out, new)
    mean = sum(theirs.values()) / len(theirs)
    for law, s in mine.items():
        print(f"{law}: {s:.0f} s of pair time over the tracks; the board's laws: {mean:.0f} s "
              f"on average ({min(theirs.values()):.0f}-{max(theirs.values()):.0f} s)")
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()

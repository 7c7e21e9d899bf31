"""Where a full ``smcarm bench`` suite's time goes: measured (track, law) pairs, and the suite.

For a sample of (track, law) pairs of the suite (``--pairs``: one per track by default, the
laws in rotation so that every law is timed somewhere), it runs each pair in full, exactly as
the bench does (:func:`smcarm.studies.bench.runner.run_law_on_track`: every tuning seed's
study at the suite's trials and draws, the scoring runs, the dt/2 check, every robustness
level), on ``--processes`` local processes, and prints each pair's measured wall time split
into its phases (``LawTrack.phases``: tuning, scoring, step check, robustness) with the
outcome counts of its trials (pruned at the prefix, stopped by the exact bound, complete).

Then the suite: per track, the measured mean over the pairs timed on it, times the number of
laws; summed over the tracks and divided by the processes, the wall time of the whole suite
on idle cores at that cost (the bench keeps every process busy until the last pairs). That is
a projection from measured pairs, and it says so; ``--pairs all`` runs the suite itself.
A baseline (paper case 1, CTC, 15 s, one run) is timed in the same process first, so that
numbers from machines under other loads compare; the load average is printed beside it.

``--boards A,B`` instead reads benches that ran (whole suites, or parts of one: ``smcarm bench
--scenarios``) and prints their measured time per track from their ``run.json`` (every pair's
seconds per phase, summed over the laws, and each bench's wall time), and the tracks of the
suite that none of them ran: measured, not projected. With ``--machines N[,M...]`` it then
projects, from every pair's measured seconds (each track's ``results.json``), the wall time of
the same suite on N machines of this kind (each running as many processes as the benches did):
the pairs dealt longest first to the first free process (a Dask cluster hands out tasks as
workers free up), beside the lower bound (the longest pair, or the pair time over the
processes). That is a projection from measured pairs and says so; the Dask and storage overhead
of a cluster is not in it (``bench_suite_cluster.py`` measures it on one machine).

``--trials A,B`` reads bench folders that still hold their studies' trials
(``<track>/<law>/tune-seed<S>/trials.csv``; a published board leaves them out) and splits the
simulated seconds of every trial (its prefix and its full runs) by what the trial was:
*improving* (it met the budget and entered the TPE sampler's good group when it ran: the
``K``-th best value so far, ``K = tpe_gamma(trials)``, or fewer than ``K`` feasible trials
before it), *complete, out* (met the budget but could not enter it), *bound* (the exact stop),
*prefix* (the prefix proved it infeasible) and *other* (a draw over the budget, lost or
diverged). The improving trials are those no exact early stop can shorten: each must run all
its draws to the end for the study to stay the same (docs/tuning.md, "Exact early stopping").

Run: ``python benchmarks/bench_suite_time.py [--suite default] [--pairs 1|2|all]
[--laws a,b] [--processes 2] [--out DIR]``, ``... --boards DIR[,DIR...] [--machines 1,10]``
or ``... --trials DIR[,DIR...]``.
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import json
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

import smcarm
from smcarm.scenario import load_scenarios
from smcarm.studies.bench import load_suite
from smcarm.studies.bench.runner import _local_pool, default_laws, run_law_on_track


def _baseline() -> float:
    sc = next(s for s in load_scenarios("paper-case1") if s.law.key == "ctc")
    smcarm.simulate(sc)  # compile or load
    best = 1e9
    for _ in range(3):
        t0 = time.perf_counter()
        smcarm.simulate(sc)
        best = min(best, time.perf_counter() - t0)
    return best


def _outcomes(lawdir: Path) -> Counter:
    """Trial outcomes of every study of a pair (its tune-seed<S>/trials.csv)."""
    import csv

    c: Counter = Counter()
    for f in sorted(lawdir.glob("tune-seed*/trials.csv")):
        with open(f, newline="") as fh:
            for r in csv.DictReader(fh):
                o = r.get("outcome", "")
                c["prefix" if o.startswith("prefix:") else o.split(":")[-1] or "?"] += 1
    return c


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--suite", default=None)
    ap.add_argument("--pairs", default="1", help="pairs per track (a number) or 'all'")
    ap.add_argument("--laws", default=None, help="laws to rotate over (default: every law)")
    ap.add_argument("--processes", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default=None, help="keep the pairs' folders here")
    ap.add_argument("--boards", default=None, help="benches that ran: their measured times")
    ap.add_argument("--machines", default=None,
                    help="with --boards: project the suite's wall time on these machine counts")
    ap.add_argument("--trials", default=None,
                    help="bench folders with their trials: simulated seconds per kind of trial")
    args = ap.parse_args()
    if args.trials:
        trial_time([Path(b) for b in args.trials.split(",")])
        return
    suite = load_suite(args.suite)
    if args.boards:
        pairs, procs = measured(suite, [Path(b) for b in args.boards.split(",")])
        if args.machines:
            project(pairs, procs, [int(m) for m in args.machines.split(",")])
        return
    laws = args.laws.split(",") if args.laws else default_laws()
    per = len(laws) if args.pairs == "all" else int(args.pairs)
    pairs = [(t, laws[(i * per + j) % len(laws)]) for i, t in enumerate(suite.tracks)
             for j in range(min(per, len(laws)))]
    print(f"suite {suite.name} v{suite.version}: {len(suite.tracks)} tracks x {len(laws)} laws, "
          f"{suite.trials} trials x {len(suite.seeds)} seeds, {suite.tune_draws} draws per "
          f"candidate; timing {len(pairs)} pairs on {args.processes} processes")
    print(f"load average {os.getloadavg()}; baseline paper-case1 CTC 15 s: "
          f"{_baseline():.3f} s")
    out = Path(args.out or tempfile.mkdtemp(prefix="smcarm-suite-time-"))
    url = f"journal:{(out / 'studies.journal').resolve()}"
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if args.processes > 1:
            pool = stack.enter_context(_local_pool(args.processes))
            futures = [pool.submit(run_law_on_track, suite, t, k, out, url) for t, k in pairs]
            done = [f.result() for f in futures]
        else:
            done = [run_law_on_track(suite, t, k, out, url) for t, k in pairs]
    wall = time.perf_counter() - t0
    print("| track | law | seconds | tuning | scoring | step | robustness | trials: prefix / "
          "bound / complete / other |")
    print("|---|---|---|---|---|---|---|---|")
    by_track: dict[str, list[float]] = {}
    phase_tot: Counter = Counter()
    for (t, k), lt in zip(pairs, done, strict=True):
        ph = lt.phases
        phase_tot.update(ph)
        c = _outcomes(out / t.folder / k)
        other = sum(v for o, v in c.items() if o not in ("prefix", "bound", "ok"))
        print(f"| {t.name} | {k} | {lt.seconds:.1f} | {ph.get('tuning', 0):.1f} | "
              f"{ph.get('scoring', 0):.1f} | {ph.get('step', 0):.1f} | "
              f"{ph.get('robustness', 0):.1f} | {c['prefix']} / {c['bound']} / {c['ok']} / "
              f"{other} |" + (f" ({lt.reason[:60]})" if lt.reason else ""))
        by_track.setdefault(t.name, []).append(lt.seconds)
    total = sum(sum(v) / len(v) * len(laws) for v in by_track.values())
    share = {k: v / sum(phase_tot.values()) for k, v in phase_tot.items()}
    print(f"measured: {len(pairs)} pairs, {sum(lt.seconds for lt in done):.0f} s of process "
          f"time in {wall:.0f} s wall; phases " + ", ".join(f"{k} {100 * v:.0f} %"
                                                             for k, v in share.items()))
    print(f"the suite ({len(suite.tracks) * len(laws)} pairs) at these per-track means: "
          f"{total:.0f} s of process time = {total / args.processes / 3600:.2f} h wall on "
          f"{args.processes} idle processes (a projection from the pairs timed; "
          f"load average {os.getloadavg()})")
    (out / "suite_time.json").write_text(json.dumps({
        "pairs": [{"track": t.name, "law": k, "seconds": lt.seconds, "phases": lt.phases}
                  for (t, k), lt in zip(pairs, done, strict=True)],
        "projection_s": total, "processes": args.processes, "wall_s": wall}, indent=1))


KINDS = ("improving", "complete, out", "bound", "prefix", "other")


def trial_kinds(rows: list[dict], trials: int) -> list[tuple[str, float]]:
    """``(kind, simulated seconds)`` of each trial of one study (its ``trials.csv`` rows, one
    process: trial numbers are the order they ran in); the kinds are :data:`KINDS`."""
    from smcarm.studies.tuning.study import good_cutoff_of  # the tuner's own rule

    good, out = [], []
    for r in sorted(rows, key=lambda r: int(r["number"])):
        sec = float(r["seconds_prefix"] or 0) + float(r["seconds_full"] or 0)
        o = r["outcome"]
        if o == "ok" and r["feasible"] == "True":
            v = float(r["value"])
            cut = good_cutoff_of(good, trials)
            out.append(("improving" if cut is None or v <= cut else "complete, out", sec))
            good.append(v)
        elif o == "bound":
            out.append(("bound", sec))
        elif o.startswith("prefix:"):
            out.append(("prefix", sec))
        else:
            out.append(("other", sec))
    return out


def trial_time(benches: list[Path]) -> dict[str, Counter]:
    """Print, per bench folder, its trials' count and simulated seconds per kind
    (:func:`trial_kinds`); returns the seconds per kind of each."""
    import csv

    print("| bench | studies | trials | " + " | ".join(f"{k}: trials / s / share"
                                                       for k in KINDS) + " |")
    print("|---|---|---|" + "---|" * len(KINDS))
    found = {}
    for b in benches:
        trials = int(json.loads((b / "run.json").read_text())["suite"]["trials"])
        files = sorted(b.glob("*/*/tune-seed*/trials.csv"))
        n, sec = Counter(), Counter()
        for f in files:
            with open(f, newline="") as fh:
                for kind, s in trial_kinds(list(csv.DictReader(fh)), trials):
                    n[kind] += 1
                    sec[kind] += s
        tot = sum(sec.values()) or 1.0
        print(f"| {b} | {len(files)} | {sum(n.values())} | " + " | ".join(
            f"{n[k]} / {sec[k]:.0f} / {100 * sec[k] / tot:.0f} %" for k in KINDS) + " |")
        found[str(b)] = sec
    return found


def makespan(seconds: list[float], processes: int) -> float:
    """Wall time of jobs of these ``seconds`` dealt longest first, each to the process that
    frees up first (LPT list scheduling: within 4/3 of the best possible order)."""
    free = [0.0] * processes
    for s in sorted(seconds, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + s)
    return max(free)


def project(pairs: list[float], procs: int, machines: list[int]) -> None:
    """Print the suite's projected wall time on each machine count (``procs`` processes each)."""
    total, longest = sum(pairs), max(pairs)
    print(f"projection from {len(pairs)} measured pairs ({total:.0f} s of pair time, the longest "
          f"{longest:.0f} s), {procs} processes per machine, cluster overhead not included:")
    print("| machines | processes | projected wall | lower bound |")
    print("|---|---|---|---|")
    for m in machines:
        p = m * procs
        print(f"| {m} | {p} | {makespan(pairs, p) / 60:.1f} min | "
              f"{max(longest, total / p) / 60:.1f} min |")


def measured(suite, boards: list[Path]) -> tuple[list[float], int]:
    """The measured time of benches that ran, per track, from their ``run.json``; returns every
    pair's seconds (each track's ``results.json``) and the processes the benches ran on."""
    print("| track | laws | pair seconds, summed | tuning | scoring | step | robustness |")
    print("|---|---|---|---|---|---|---|")
    seen, walls, total, pairs = set(), [], 0.0, []
    folders = {t.name: t.folder for t in suite.tracks}
    for b in boards:
        info = json.loads((b / "suite.json").read_text())
        if (info["suite"], info["version"], info.get("quick")) != (suite.name, suite.version,
                                                                   suite.quick):
            print(f"{b}: a bench of {info['suite']} v{info['version']}, not of {suite.name} "
                  f"v{suite.version}: left out")
            continue
        run = json.loads((b / "run.json").read_text())
        # a merged board: its parts' benches, not the merge, took the time
        for r in run.get("parts") or [run]:
            walls.append((Path(r.get("board", b)), r["seconds"], r.get("processes"),
                          r["machine"]["load_average"], (r.get("git_commit") or "")[:7]))
        for t, sec in run["track_seconds"].items():
            ph = run.get("phase_seconds", {}).get(t, {})
            seen.add(t)
            total += sec
            res = json.loads((b / folders[t] / "results.json").read_text())
            pairs += [r["seconds"] for r in res["laws"]]
            print(f"| {t} | {len(run['laws'])} | {sec:.0f} | {ph.get('tuning', 0):.0f} | "
                  f"{ph.get('scoring', 0):.0f} | {ph.get('step', 0):.0f} | "
                  f"{ph.get('robustness', 0):.0f} |")
    for b, w, procs, load, code in walls:
        print(f"{b}: {w:.0f} s wall ({w / 60:.1f} min) on {procs} processes, load average at "
              f"its end {load}" + (f", code {code}" if code else ""))
    print(f"measured: {len(seen)} of the suite's {len(suite.tracks)} tracks, {total:.0f} s of "
          f"pair time, {sum(w[1] for w in walls) / 60:.1f} min of wall time in all")
    left = [t.name for t in suite.tracks if t.name not in seen]
    if left:
        print(f"not run: {', '.join(left)}")
    return pairs, max((w[2] or 1 for w in walls), default=1)


if __name__ == "__main__":
    main()

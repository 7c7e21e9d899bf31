"""Command-line interface: argument parsing and exit codes only.

Exit status, the same for ``run``, ``reproduce``, ``montecarlo``, ``tune`` and ``compare``
(docs/status.md): 0 every run ``ok`` or ``lost``; 2 bad input (one line on stderr naming the
file and field), an output folder in the way or being written by another process; 3 a run
diverged or failed (every row is written, the message gives the time and state), or no tuning
trial met the budget (the study is kept); 4 a worker process died (e.g. killed for memory): the
folder is kept and ``--resume`` finishes it; 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import warnings

from smcarm.errors import DeprecatedSpelling, ScenarioError, SmcarmError, WorkerDied, suggest

EXIT_USAGE = 2
EXIT_DIVERGED = 3
#: A Monte Carlo worker process died (e.g. killed for memory); the folder stays resumable.
EXIT_WORKER = 4
#: Interrupted (Ctrl-C); what was written is kept.
EXIT_INTERRUPTED = 130


_CONTROL = re.compile("[\x00-\x1f\x7f\x85\u2028\u2029]")


def one_line(text) -> str:
    """``text`` as one console line: control characters (a newline in a scenario name or a
    file name, ...) are written as their escapes (``\\n``), so a message never spans lines."""
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), str(text))


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: a wrong option is one line naming it (and where to find
    help), exit status 2, not the usage block."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{one_line(self.prog)}: error: {one_line(message)} (see "
                              f"{self.prog} --help)\n")


# Options shared by several commands, each added by one helper so that it reads and behaves
# the same everywhere (tests/test_cli.py holds the table of which command takes which).

def _figure_args(p: argparse.ArgumentParser) -> None:
    """``--format`` and ``--dpi``: every command that writes figures."""
    p.add_argument("--format", default="png", help="figure formats, comma-separated among png, "
                   "pdf, svg (default png)")
    p.add_argument("--dpi", type=int, default=110, help="resolution of raster figures "
                   "(default 110)")


def _force_arg(p: argparse.ArgumentParser, what: str = "run") -> None:
    """``--force``: every command that writes a folder; it replaces only smcarm's own earlier
    outputs there (docs/outputs.md)."""
    p.add_argument("--force", action="store_true", help=f"start a new {what} in a folder "
                   f"holding smcarm's earlier outputs (those are replaced; files smcarm did "
                   f"not write are kept)")


def _laws_arg(p: argparse.ArgumentParser, helptext: str) -> None:
    """``--laws`` (``--controllers``, its old spelling, until 0.4): every command that selects
    laws of a file."""
    p.add_argument("--laws", "--controllers", dest="laws", help=helptext)


#: Old spellings accepted until 0.4, and the new ones (CHANGELOG.md).
_OLD_SPELLINGS = {"--controllers": "--laws", "controllers": "laws"}


def _plugin_arg(p: argparse.ArgumentParser) -> None:
    """``--plugin``: every command that resolves control laws (docs/own-law.md)."""
    p.add_argument("--plugin", action="append", default=[], metavar="MODULE|FILE.py",
                   help="import this module (a name importable from sys.path, or the path of "
                   "a .py file) before laws are looked up, so that the laws it registers with "
                   "smcarm.register_law are known; repeatable; also read from $SMCARM_PLUGINS "
                   "and passed on to worker processes")


def _scheduler_timeout_arg(p: argparse.ArgumentParser) -> None:
    """``--scheduler-timeout``: every command that takes ``--scheduler``."""
    from smcarm.studies.montecarlo import SCHEDULER_TIMEOUT

    p.add_argument("--scheduler-timeout", type=float, metavar="SECONDS",
                   help=f"how long the --scheduler is given to answer before the command "
                   f"gives up (default {SCHEDULER_TIMEOUT:g} s)")


def _study_args(p: argparse.ArgumentParser) -> None:
    """``--storage`` and ``--pareto``: every command that runs tuning studies."""
    p.add_argument("--storage", help="SQLAlchemy URL, journal:PATH or memory "
                   "(default: Optuna journal file in --out)")
    p.add_argument("--pareto", action="store_true", help="two objectives: error and tv_tau")


#: Largest ``--runs`` of one campaign: a million draws already take days on a large cluster,
#: and the task list and runs.csv grow with it.
MAX_RUNS = 1_000_000
#: ``--workers`` beyond this many per core only add processes (each holds the model and Numba).
MAX_WORKERS_PER_CORE = 4
_SCHEMES = ("tcp", "tls", "ws", "wss", "inproc", "ucx")


def _parser() -> argparse.ArgumentParser:
    from smcarm import __version__

    p = _Parser(prog="smcarm", description="Sliding-mode control of robot arms: reproduce the "
                "BIFTSMC paper, run scenario files.")
    p.add_argument("--version", action="version", version=f"smcarm {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def add(name: str, summary: str, details: str = ""):
        return sub.add_parser(name, help=summary, description=summary[0].upper() + summary[1:]
                              + (". " + details if details else "."))

    r = add("reproduce", "run both cases of the paper; write tables, figures, report",
            "Writes table3.csv (case 1), table5.csv (case 2), figures 3-18 and report.md.")
    r.add_argument("--out", required=True, help="output directory")
    _force_arg(r)
    r.add_argument("--quiet", action="store_true", help="no progress display")
    r.add_argument("--realistic", action="store_true", help="also run both cases under the "
                   "documented realistic deployment (1 kHz, delay, noise, encoder, estimated "
                   "acceleration, torque limits) and compare against the ideal runs")
    r.add_argument("--extended", action="store_true", help="as --realistic, with ASMC, "
                   "ABIFTSMC, STSMC and PID beside the paper's four, gains by the rule in "
                   "docs/extensions.md")
    _figure_args(r)
    s = add("run", "run one scenario file (all its laws)",
            "Writes metrics.csv and figures into --out; the file is checked completely before "
            "anything is run or written (format: docs/scenarios.md).")
    s.add_argument("scenario", help="scenario TOML file (or the name of a shipped one)")
    s.add_argument("--out", required=True, help="output directory")
    _force_arg(s)
    s.add_argument("--quiet", action="store_true", help="no progress display")
    _figure_args(s)
    _laws_arg(s, "comma-separated law keys of the file to run (default: all), e.g. smc,biftsmc")
    s.add_argument("--exact", action="store_true", help="also print every metric of every "
                   "law as repr(float) (the exact value metrics.csv rounds to ten digits), "
                   "and e_joint, the RMS over joints of the window RMS joint errors, as the "
                   "bench scores it")
    s.add_argument("--check-step", action="store_true", help="also run every law at "
                   "dt/2 and print each metric's ratio dt/2 / dt (docs/numerics.md)")
    _plugin_arg(s)
    m = add("montecarlo", "Monte Carlo campaign over a scenario's [random] quantities",
            "Writes runs.csv (one row per run and law), summary.csv and figures; "
            "--resume finishes an interrupted campaign (docs/montecarlo.md).")
    m.add_argument("scenario", help="scenario TOML file with a [random] table (or the name of "
                   "a shipped one)")
    m.add_argument("--runs", type=int, help=f"number of draws (1 to {MAX_RUNS}; required but "
                   "with --show-draw)")
    m.add_argument("--seed", type=int, default=0, help="campaign seed, >= 0 (default 0)")
    m.add_argument("--out", help="campaign directory (required but with --show-draw)")
    m.add_argument("--show-draw", type=int, metavar="R", help="print the values draw R of the "
                   "campaign (with --seed) draws and its sensor-noise seed, exactly, without "
                   "running anything")
    m.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help=f"local worker processes (default: all cores; at most "
                        f"{MAX_WORKERS_PER_CORE} per core)")
    m.add_argument("--resume", action="store_true", help="finish an interrupted campaign")
    _force_arg(m, "campaign")
    m.add_argument("--scheduler", help="address of a Dask distributed scheduler, "
                   "[tcp://]host:port")
    _scheduler_timeout_arg(m)
    _laws_arg(m, "comma-separated law keys of the file to run (default: all)")
    m.add_argument("--chunk", type=int, help="runs per task (default: automatic)")
    m.add_argument("--quiet", action="store_true", help="no progress display")
    _figure_args(m)
    _plugin_arg(m)
    _tune_parsers(sub)
    b = add("bench", "tune every law on every track of a benchmark suite with the same budget "
            "and write a leaderboard",
            "A suite is a TOML file of scenarios under conditions (default: the shipped suite); "
            "writes leaderboard.csv, leaderboard.md, index.html, run.json and one folder per "
            "track with every law's best.toml (docs/bench.md)")
    b.add_argument("suite", nargs="?", help="suite TOML file or the name of a shipped one "
                   "(default: the shipped default suite)")
    b.add_argument("--laws", help="comma-separated law keys (default: every registered law, "
                   "plugins included)")
    b.add_argument("--trials", type=int, help="trials per study (default: the suite's)")
    b.add_argument("--draws", type=int, help="draws of the robust objective and of the "
                   "scoring (default: the suite's)")
    b.add_argument("--workers", type=int, default=1, help="processes per tuning study")
    b.add_argument("--processes", type=int, default=None,
                   help="local processes running (track, law) pairs at once (default: one "
                        "per core; the rows are the same with any number)")
    b.add_argument("--storage", help="Optuna storage of the studies: SQLAlchemy URL, "
                   "journal:PATH or memory (default: a journal file in --out)")
    b.add_argument("--resume", action="store_true", help="continue the bench in --out")
    b.add_argument("--scheduler", help="Dask scheduler address: every (track, law) pair runs "
                   "as a task on its workers (they need --out and the storage)")
    _scheduler_timeout_arg(b)
    b.add_argument("--quick", action="store_true", help="the suite's reduced form (few "
                   "trials, draws and seeds, short runs)")
    b.add_argument("--scenarios", metavar="A,B", help="a partial suite: only these of its "
                   "scenarios (every condition of each), under its whole protocol; its name "
                   "and digest say so")
    b.add_argument("--verify", metavar="BOARD", help="check a published board instead: run "
                   "--sample of its best.toml files again and compare their rows with its "
                   "scores.csv bit for bit (exit 1 on a difference); no --out")
    b.add_argument("--sample", type=int, metavar="K", help="with --verify: how many best.toml "
                   "files (default: one per track, the laws taken in turn)")
    b.add_argument("--against", metavar="BOARD", help="rank --laws against a published board: "
                   "bench only those laws under the board's own suite and rules, and write the "
                   "combined leaderboard into --out (the board's laws are not run again)")
    b.add_argument("--merge", metavar="A,B", help="join the boards of parts of one suite "
                   "(benches with --scenarios) into the board of their union, running nothing "
                   "again; with --out")
    b.add_argument("--out", help="output directory (required unless --verify)")
    b.add_argument("--quiet", action="store_true", help="no progress lines")
    _plugin_arg(b)
    add("scenarios", "list the scenario files shipped with smcarm",
        "Any of these names can be given to run and montecarlo instead of a file.")
    c = sub.add_parser("laws", aliases=["controllers"], help="list the control laws and their "
                       "gains", description="List the control laws and their gains. Every gain "
                       "with its meaning, unit, allowed range and default. --check compiles a "
                       "law with bounds checking and runs it on random states of every shipped "
                       "robot size (out-of-bounds access, unwritten outputs, allocations per "
                       "call). 'smcarm controllers' is the old name, accepted until 0.4.")
    c.add_argument("name", nargs="?", help="one law (default: all)")
    c.add_argument("--check", action="store_true", help="check the law's kernels (needs NAME)")
    _plugin_arg(c)
    rb = add("robots", "list the built-in robots and their joint counts",
             "URDF robots need the extra: pip install 'smcarm[urdf]'.")
    rb.add_argument("--show", metavar="NAME|URDF", help="list one robot's joints (type, "
                    "limits) and frames")
    ca = add("cache", "show the compile cache: where it is, its size and its entries",
             "Compiled loops are kept there so that a (robot, law) pair compiles once; "
             "--clear deletes them (they are rebuilt when next needed)")
    ca.add_argument("--clear", action="store_true",
                    help="delete every entry the cache's index lists (nothing else)")
    return p


def _tune_parsers(sub) -> None:
    """``smcarm tune`` and ``smcarm compare --tuned`` (smcarm.studies.tuning; docs/tuning.md)."""
    for name in ("tune", "compare"):
        helptext = ("tune one law's gains with Optuna under a torque and chattering budget"
                    if name == "tune" else "tune every law of a scenario with the same budget "
                    "and trial count; report scenario gains against tuned gains")
        detail = (" Search ranges come from the law's declared gain ranges (--space overrides);"
                  " the study lives in an Optuna storage (a journal file in --out by default), so"
                  " it resumes after a kill (docs/tuning.md).")
        t = sub.add_parser(name, help=helptext, description=helptext[0].upper() + helptext[1:]
                           + "." + detail)
        t.add_argument("scenario", help="scenario TOML file (or the name of a shipped one)")
        if name == "tune":
            t.add_argument("--law", required=True, help="key of the law to tune")
        else:
            t.add_argument("--tuned", action="store_true", help="tune the laws (required)")
            _laws_arg(t, "comma-separated law keys of the file to tune (default: all)")
        t.add_argument("--trials", type=int, required=True, help="trials per study")
        t.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
        t.add_argument("--out", required=True, help="output directory")
        t.add_argument("--workers", type=int, default=1, help="processes per study")
        t.add_argument("--resume", action="store_true", help="continue the study in --out")
        _force_arg(t, "study")
        _study_args(t)
        _figure_args(t)
        t.add_argument("--objective", default="e_joint", help="e_joint (default) or e_task")
        t.add_argument("--budget", help="tau_max=..,tv_tau=.. [N m]")
        t.add_argument("--robust", type=int, help="score the p95 over RUNS draws of [random]")
        t.add_argument("--space", help="search-space TOML file overriding the declared ranges")
        t.add_argument("--quiet", action="store_true", help="no progress display")
        _plugin_arg(t)


def _tune_command(args) -> int:
    from smcarm.outputs.folders import figure_options
    from smcarm.studies.tuning import NoFeasibleTrial, compare_tuned, tune
    from smcarm.studies.tuning.report import objective_unit

    common = dict(seed=args.seed, out=args.out, workers=args.workers, resume=args.resume,
                  force=args.force, storage=args.storage, pareto=args.pareto,
                  objective=args.objective, budget=args.budget, robust=args.robust,
                  space=args.space, progress=not args.quiet)
    fig = _figures(args)
    try:
        if args.command == "tune":
            with figure_options(fig["formats"], fig["dpi"]):
                res = tune(args.scenario, args.law, args.trials, **common)
            gains = ", ".join(f"{k} = {float(v):.6g}" for k, v in res.best_gains.items())
            unit = objective_unit(args.objective)
            print(f"{res.law.label}: best trial {res.best_trial}, {args.objective} = "
                  f"{res.best_value:.6g} {unit}; {gains}")
            if res.best_trial == 0:
                print("no later trial beat trial 0, the scenario's own gains (within the "
                      "search ranges)")
            figs = ", ".join(f"{f}.{fmt}" for f in ("convergence", "importance")
                             for fmt in fig["formats"])
            print(f"wrote {args.out}/trials.csv, best.toml, {figs}")
            return 0
        if not args.tuned:
            raise ScenarioError("compare needs --tuned (for the scenario's own gains: smcarm "
                                "run)", "--tuned")
        out = compare_tuned(args.scenario, args.trials, laws=_keys(args.laws, args.laws_option),
                            formats=fig["formats"],
                            dpi=fig["dpi"], **common)
    except NoFeasibleTrial as err:
        print(f"smcarm: {one_line(err)}", file=sys.stderr)
        return EXIT_DIVERGED
    unit = objective_unit(args.objective)
    for r in out["rows"]:
        v = r[args.objective]
        print(f"{r['label']:8s} {r['gains']:8s} {args.objective} {v:10.4g} {unit}  tau_max "
              f"{r['tau_max']:8.4g} N m  tv_tau {r['tv_tau']:10.4g} N m  {r['status']}")
    print(f"wrote {args.out}/compare.csv, report.md, best.toml")
    return 0


def _verify_command(args) -> int:
    """``smcarm bench --verify BOARD``: one line per checked file; exit 1 on a difference."""
    from smcarm.studies.bench import verify_board

    def line(c) -> None:
        what = "same rows" if c.ok else f"{len(c.mismatches)} cell(s) differ"
        print(f"{'ok' if c.ok else 'DIFFERS'}  {c.file}: {c.law} on {c.track}, seed {c.seed}, "
              f"{c.draws} draw(s): {what}", flush=True)

    res = verify_board(args.verify, args.sample, progress=line)
    for m in res.mismatches:
        print(f"smcarm: {m}", file=sys.stderr)
    bad = sum(not c.ok for c in res.checked)
    print(f"{len(res.checked) - bad} of {len(res.checked)} best.toml file(s) give their rows of "
          "scores.csv bit for bit")
    return 1 if bad else 0


def _bench_command(args) -> int:
    from smcarm.studies.bench import bench_against, run_bench
    from smcarm.studies.bench.stats import band_text

    if args.verify is not None:
        return _verify_command(args)
    if args.merge is not None:
        from smcarm.studies.bench.published import merge_boards

        res = merge_boards(_keys(args.merge, "--merge", "board folders", lower=False), args.out,
                           command=args.argv)
    elif args.against is not None:
        res = bench_against(args.against, _keys(args.laws, "--laws") or [], args.out,
                            workers=args.workers, storage=args.storage,
                            progress=not args.quiet, command=args.argv,
                            processes=args.processes)
    else:
        res = run_bench(args.suite, args.out, laws=_keys(args.laws, "--laws"),
                        trials=args.trials, draws=args.draws, workers=args.workers,
                        storage=args.storage, resume=args.resume, quick=args.quick,
                        scenarios=_keys(args.scenarios, "--scenarios", "scenario names",
                                        lower=False),
                        progress=not args.quiet,
                        command=args.argv, scheduler=args.scheduler,
                        scheduler_timeout=args.scheduler_timeout, processes=args.processes)
    labels = {k: res.results[res.suite.tracks[0].name][k].label for k in res.laws}
    for r in res.ranking:
        fail = f"  budget failures on {r['failed']} track(s)" if r["failed"] else ""
        band = band_text(r["band"])
        print(f"{r['rank']:3d}  {labels[r['law']]:10s} score {r['score']:10.4g}  "
              f"[{r['score_lo']:.4g}, {r['score_hi']:.4g}] n = {r['n']}, rank band "
              f"{band}{fail}")
    for t, laws in res.moved.items():
        if laws:
            print(f"smcarm: warning: track {t} moves at dt/2 ({', '.join(laws)}): its scores "
                  "depend on the integration step", file=sys.stderr)
    print(f"wrote {args.out}/leaderboard.csv, leaderboard.md, index.html, run.json and one "
          f"folder per track ({res.seconds:.0f} s)")
    return 0


def _keys(arg: str | None, option: str = "--laws", what: str = "law keys",
          lower: bool = True) -> list[str] | None:
    """A comma-separated list (law keys, lower-cased; other names with ``lower=False``, as
    given); ``None`` when not given."""
    if arg is None:
        return None
    keys = [c.strip().lower() if lower else c.strip() for c in arg.split(",") if c.strip()]
    if not keys:
        raise ScenarioError(f"{option}: expected comma-separated {what}, got {arg!r}")
    return keys


def _exact_lines(comp) -> list[str]:
    """``smcarm run --exact``: ``LABEL METRIC = repr(value)`` for every completed run's metrics
    and its ``e_joint``, by the bench's one definition (``studies.bench.runner._error``)."""
    from smcarm.studies.bench.runner import _error

    lines = []
    for res, met in zip(comp.results, comp.metrics, strict=True):
        lines += [f"{res.controller} {k} = {float(v)!r}" for k, v in met.items()
                  if isinstance(v, int | float) and not isinstance(v, bool)]
        lines.append(f"{res.controller} e_joint = {_error(res)!r}")
    return lines


def _check_scheduler(addr: str) -> None:
    """``[scheme://]host:port`` (what ``distributed.Client`` connects to)."""
    rest = addr
    if "://" in addr:
        scheme, rest = addr.split("://", 1)
        if scheme not in _SCHEMES:
            raise ScenarioError(f"--scheduler: unknown protocol {scheme!r} in {addr!r}; "
                                f"expected one of {', '.join(_SCHEMES)}")
        if scheme == "inproc":
            return
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536 or any(
            c.isspace() or c in "/?#@" for c in host):
        raise ScenarioError(f"--scheduler: expected an address [tcp://]host:port (port 1 to "
                            f"65535), got {addr!r}")


def _check_args(args) -> None:
    """Every command-line check, before a file is read or a folder created."""
    out = getattr(args, "out", None)
    if out is not None and not out.strip():
        raise ScenarioError("--out: expected a directory, got an empty name")
    if args.command == "montecarlo" and args.show_draw is None:
        for need in ("runs", "out"):  # argparse's own wording for a missing option
            if getattr(args, need) is None:
                raise ScenarioError(f"the following arguments are required: --{need}")
    if args.command == "montecarlo":
        if args.show_draw is not None and args.show_draw < 0:
            raise ScenarioError(f"--show-draw: expected a draw number >= 0, got "
                                f"{args.show_draw}")
        if args.runs is not None and not 1 <= args.runs <= MAX_RUNS:
            raise ScenarioError(f"--runs: expected 1 to {MAX_RUNS}, got {args.runs}")
        if args.seed < 0:
            raise ScenarioError(f"--seed: expected an integer >= 0, got {args.seed}")
        cap = MAX_WORKERS_PER_CORE * (os.cpu_count() or 1)
        if not 1 <= args.workers <= cap:
            raise ScenarioError(f"--workers: expected 1 to {cap} ({MAX_WORKERS_PER_CORE} per "
                                f"core), got {args.workers}")
        if args.chunk is not None and not 1 <= args.chunk <= MAX_RUNS:
            raise ScenarioError(f"--chunk: expected 1 to {MAX_RUNS}, got {args.chunk}")
        if args.scheduler is not None:
            _check_scheduler(args.scheduler)
    procs = getattr(args, "processes", None)
    cap = MAX_WORKERS_PER_CORE * (os.cpu_count() or 1)
    if procs is not None and not 1 <= procs <= cap:
        raise ScenarioError(f"--processes: expected 1 to {cap} ({MAX_WORKERS_PER_CORE} per "
                            f"core), got {procs}")
    if args.command == "bench":
        _check_bench_args(args)
    timeout = getattr(args, "scheduler_timeout", None)
    if timeout is not None and not 0 < timeout <= 3600:  # NaN fails too
        raise ScenarioError(f"--scheduler-timeout: expected seconds in (0, 3600], got {timeout:g}")


def _not_with(mode: str, why: str, options) -> None:
    """Refuse, in one line, the first of ``options`` (``(name, value)``) that was given."""
    given = [o for o, v in options if v]
    if given:
        raise ScenarioError(f"{mode}: {why}; {given[0]} does not apply")


def _check_bench_args(args) -> None:
    """``smcarm bench``'s modes: a bench (``--out``), ``--verify BOARD`` (nothing written),
    ``--against BOARD --laws ... --out`` (the board's own suite) and ``--merge A,B --out``
    (the parts' own results)."""
    modes = [o for o, v in (("--verify", args.verify), ("--against", args.against),
                            ("--merge", args.merge)) if v is not None]
    if len(modes) > 1:
        raise ScenarioError(f"{modes[0]} and {modes[1]}: expected one of them")
    if args.merge is not None:
        _not_with("--merge", "joins the parts' own results", (
            ("SUITE", args.suite), ("--laws", args.laws), ("--trials", args.trials),
            ("--draws", args.draws), ("--quick", args.quick), ("--scenarios", args.scenarios),
            ("--resume", args.resume), ("--scheduler", args.scheduler)))
    if args.sample is not None and args.verify is None:
        raise ScenarioError("--sample: only with --verify BOARD")
    if args.verify is not None:
        _not_with("--verify", "checks the board's own files", (
            ("SUITE", args.suite), ("--out", args.out), ("--laws", args.laws),
            ("--resume", args.resume), ("--quick", args.quick), ("--scenarios", args.scenarios)))
        return
    if args.out is None:
        raise ScenarioError("the following arguments are required: --out")
    if args.against is not None:
        _not_with("--against", "the board's own suite and options are run", (
            ("SUITE", args.suite), ("--trials", args.trials), ("--draws", args.draws),
            ("--quick", args.quick), ("--scenarios", args.scenarios), ("--resume", args.resume),
            ("--scheduler", args.scheduler)))
        if not args.laws:
            raise ScenarioError("--against: expected --laws, the laws to rank against the "
                                "board")


def _cache_command(clear: bool) -> int:
    """``smcarm cache [--clear]``."""
    from smcarm.engine.cache import cache_dir, cache_entries, clear_cache

    d = cache_dir()
    if clear:
        done = clear_cache()
        if done.failed:
            path, why = done.failed[0]
            print(f"smcarm: error: {d}: could not delete {len(done.failed)} files of the compile "
                  f"cache ({path.name}: {why}); cleared {done.modules} compiled modules "
                  f"({done.bytes / 1e6:.1f} MB)", file=sys.stderr)
            return 2
        print(f"cleared {done.modules} compiled modules ({done.bytes / 1e6:.1f} MB) from {d}")
        return 0
    entries = cache_entries()
    total = sum(e["bytes"] for e in entries)
    print(f"compile cache: {d}  ({len(entries)} modules, {total / 1e6:.1f} MB; "
          "set SMCARM_CACHE_DIR to move it; smcarm cache --clear empties it)")
    for e in sorted(entries, key=lambda e: (e["kind"] != "loop", e["kind"], e["what"])):
        print(f"  {e['name']}  {e['kind']:8s} {e['what']:16s} {len(e['files']):3d} files "
              f"{e['bytes'] / 1e3:9.1f} kB")
    return 0


def _select(scenarios: list, keys: list[str] | None, source: str,
            option: str = "--laws") -> list:
    """The scenarios whose law key is in ``keys`` (file order); an unknown key is an error
    naming ``option`` as the user wrote it."""
    if keys is None:
        return scenarios
    have = [sc.law.key for sc in scenarios]
    for k in keys:
        if k not in have:
            raise ScenarioError(f"{option}: {k!r} is not in the file{suggest(k, have)} "
                                f"; it has {', '.join(have)}", source)
    return [sc for sc in scenarios if sc.law.key in keys]


def _trials_kept(args) -> int | None:
    """Finished (complete or pruned) trials in the default study files of a ``tune`` or
    ``compare`` folder (an Optuna journal ``study.journal`` or SQLite ``study.db``); None when
    they cannot be counted (another storage, a file this cannot read)."""
    from pathlib import Path

    from smcarm.studies.tuning.storage import finished_trials

    if getattr(args, "storage", None) is not None:
        return None
    out = Path(args.out)
    folders = [out] if args.command == "tune" else sorted(p for p in out.glob("*")
                                                          if p.is_dir())
    total = 0
    try:
        for d in folders:
            for name in ("study.journal", "study.db"):  # the first one there is the study
                if (d / name).is_file():
                    total += finished_trials(d / name)
                    break
    except Exception:  # noqa: BLE001 - a count is a courtesy: without it the line says less
        return None
    return total


def _kept_line(args, what: str, again: str) -> str:
    """The Ctrl-C line of a command that resumes: ``what`` is kept (for a study, counted when
    its file can be read), and ``again`` goes on; an in-memory study keeps nothing."""
    import shlex

    if args.command in ("tune", "compare"):
        if getattr(args, "storage", None) == "memory":
            return ("smcarm: interrupted; an in-memory study (--storage memory) keeps no "
                    f"trial; run again with: {shlex.join(args.argv)}")
        kept = _trials_kept(args)
        if kept is not None:
            where = "the study" if args.command == "tune" else "the studies of every law"
            what = f"{kept} finished trials are kept in {where}"
    return f"smcarm: interrupted; {what}; resume with: {again}"


def _interrupted(args) -> str:
    """The line for Ctrl-C: what is kept, and the exact command that goes on from there."""
    import shlex

    # what goes on from a kept campaign or study is --resume alone (--force started it anew)
    argv = [a for a in args.argv if a != "--force" or args.command in ("run", "reproduce")]
    out = getattr(args, "out", None)
    if args.command in ("montecarlo", "tune", "compare", "bench"):
        again = shlex.join(argv + ([] if "--resume" in argv else ["--resume"]))
        if args.command == "montecarlo":
            runs = os.path.join(out, "runs.csv")
            try:  # a regular file only: a FIFO in its place must not hang the exit
                import stat

                if not stat.S_ISREG(os.stat(runs).st_mode):
                    raise OSError(runs)
                fd = os.open(runs, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
                with os.fdopen(fd, "rb") as fh:
                    kept = max(sum(1 for line in fh if line.endswith(b"\n")) - 1, 0)
                what = f"{kept} finished runs are kept in {runs}"
            except OSError:
                what = "no run had finished"
        elif args.command == "bench":
            what = "the finished trials are kept in the studies"
        else:
            what = "the finished trials are kept in the study"
        return _kept_line(args, what, again)
    if out is not None:
        again = shlex.join(argv + ([] if "--force" in argv else ["--force"]))
        return (f"smcarm: interrupted; files already written in {out} are whole (each is "
                f"written atomically); run again with: {again}")
    return "smcarm: interrupted"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``smcarm`` command."""
    args = _parser().parse_args(argv)
    # Other libraries' warnings (NumPy overflow on absurd input, ...) are held back: an error is
    # reported by its one line alone; after a success each distinct warning gets one line.
    args.argv = ["smcarm", *(sys.argv[1:] if argv is None else argv)]
    # the option as typed (argparse also takes a unique prefix, "--contr"): errors name it so
    typed = [a.partition("=")[0] for a in args.argv[1:] if a.startswith("--")]
    args.laws_option = next((a for a in typed if len(a) > 2 and "--controllers".startswith(a)
                             and not "--laws".startswith(a)), "--laws")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        for old in (args.command, args.laws_option):
            if old in _OLD_SPELLINGS:
                warnings.warn(DeprecatedSpelling(f"{old!r} is the old spelling of "
                                                 f"{_OLD_SPELLINGS[old]!r} (accepted until "
                                                 "0.4)"), stacklevel=1)
        try:
            code = _with_plugins(args)
        except WorkerDied as err:
            print(f"smcarm: error: {one_line(err)}", file=sys.stderr)
            return EXIT_WORKER
        except SmcarmError as err:  # bad input (ScenarioError), an output dir in the way, ...
            print(f"smcarm: error: {one_line(err)}", file=sys.stderr)
            return EXIT_USAGE
        except OSError as err:  # e.g. an output directory that cannot be created or written
            where = f"{err.filename}: " if err.filename else ""
            print(f"smcarm: error: {one_line(where)}{one_line(err.strerror or err)}",
                  file=sys.stderr)
            return EXIT_USAGE
        except RecursionError:
            print("smcarm: error: input nested too deeply", file=sys.stderr)
            return EXIT_USAGE
        except KeyboardInterrupt:
            print(one_line(_interrupted(args)), file=sys.stderr)
            return EXIT_INTERRUPTED
    seen = set()
    for w in caught:
        first = (str(w.message).splitlines() or [""])[0]  # a library's text: its first line
        line = f"smcarm: warning: {w.category.__name__}: {one_line(first)}"
        if line not in seen:
            seen.add(line)
            print(line, file=sys.stderr)
    return code


def _report_diverged(comps) -> int:
    """One stderr line per run that is not a plain ok (lost, diverged, error, over a limit);
    exit status 3 if a run diverged or failed."""
    comps = list(comps)
    for c in comps:
        for line in c.status_lines():
            print(f"smcarm: {one_line(line)}", file=sys.stderr)
    return EXIT_DIVERGED if any(c.failed_runs for c in comps) else 0


def _figures(args) -> dict:
    """``formats``, ``dpi`` and ``command`` keyword arguments of the writing functions."""
    from smcarm.outputs.folders import parse_formats

    if not 10 <= args.dpi <= 2400:
        raise SmcarmError(f"--dpi: expected 10 to 2400, got {args.dpi}")
    return {"formats": parse_formats(args.format), "dpi": args.dpi, "command": args.argv}


def _writes(command: str) -> tuple[str, ...]:
    """What ``command`` writes at the top of its folder (glob patterns), read from where the
    command defines its outputs: an input file there of one of these names would be replaced,
    so such an ``--out`` is refused before anything runs."""
    from smcarm.outputs.folders import FIGURE_FORMATS

    def globs(names):  # a figure in any of the formats it may be written in
        return tuple(f"{n.rpartition('.')[0]}.*" if n.rpartition(".")[2] in FIGURE_FORMATS
                     else n for n in names)

    if command == "run":
        from smcarm.studies.run import RUN_FIGURES, RUN_FILES

        return (*RUN_FILES, *(f"{s}.*" for s in RUN_FIGURES))
    if command == "montecarlo":
        from smcarm.studies.montecarlo import CAMPAIGN_FILES

        return CAMPAIGN_FILES
    if command == "tune":
        from smcarm.studies.tuning.study import TUNE_FILES

        return globs(TUNE_FILES)
    if command == "compare":
        from smcarm.studies.tuning.compare import COMPARE_FILES

        return COMPARE_FILES
    if command == "bench":
        from smcarm.studies.bench.runner import BENCH_FILES

        return BENCH_FILES
    return ()


def _plugins(args) -> dict[str, str]:
    """Import the plugin modules of ``$SMCARM_PLUGINS`` and ``--plugin`` (one line for a bad
    one); return the environment change that passes ``--plugin`` on to child processes
    (spawned workers, ``controllers --check``), which import them on their own."""
    from smcarm.laws.registry import PLUGIN_ENV, REGISTRY, load_plugins, split_plugins

    REGISTRY._load_plugins()  # entry points first, as everywhere
    env = os.environ.get(PLUGIN_ENV)
    load_plugins(split_plugins(env or ""), PLUGIN_ENV)  # set after the registry's first use
    load_plugins(args.plugin, "--plugin")
    if not args.plugin:
        return {}
    # files by their absolute path: a child may run in another folder
    given = [os.path.abspath(x) if x.endswith(".py") else x for x in args.plugin]
    return {PLUGIN_ENV: os.pathsep.join([*split_plugins(env or ""), *given])}


def _with_plugins(args) -> int:
    """:func:`_dispatch` with the plugins imported and ``--plugin`` in the environment of the
    processes it starts."""
    env = _plugins(args) if hasattr(args, "plugin") else {}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        return _dispatch(args)
    finally:  # main() may run in a caller's process (tests): leave its environment as it was
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _dispatch(args) -> int:
    from smcarm.outputs.folders import MANIFEST, check_input_kept, writing

    _check_args(args)
    inputs = []
    if getattr(args, "scenario", None) and getattr(args, "out", None):
        from smcarm.scenario import resolve_path

        try:
            inputs = [resolve_path(args.scenario)]
        except SmcarmError:
            inputs = []  # the command itself reports a missing file, in its own words
        check_input_kept(args.out, inputs, (*_writes(args.command), MANIFEST))
    if args.command == "bench" and args.suite:
        from smcarm.studies.bench.suite import suite_path

        try:
            inputs = [suite_path(args.suite)]
        except SmcarmError:
            inputs = []
        check_input_kept(args.out, inputs, (*_writes("bench"), MANIFEST))
    with writing(args.command, protect=inputs):
        return _dispatch_command(args)


def _dispatch_command(args) -> int:
    if args.command == "reproduce" and (args.realistic or args.extended):
        from smcarm.studies.compare import reproduce_realistic

        comps = reproduce_realistic(args.out, force=args.force, progress=not args.quiet,
                                    extended=args.extended, **_figures(args))
        print(f"wrote {args.out}/table3.csv, table5.csv (realistic), table3_ideal.csv, "
              "table5_ideal.csv, report.md and 16 figures")
        return _report_diverged([*comps["ideal"].values(), *comps["realistic"].values()])
    if args.command == "montecarlo" and args.show_draw is not None:
        from smcarm.scenario import resolve_path
        from smcarm.studies.montecarlo import load_campaign, show_draw

        camp = load_campaign(resolve_path(args.scenario))
        print("\n".join(one_line(s) for s in show_draw(camp, args.seed, args.show_draw)))
        return 0
    if args.command == "montecarlo":
        from smcarm.scenario import resolve_path
        from smcarm.studies.montecarlo import run_campaign

        ctrl = _keys(args.laws, args.laws_option)
        res = run_campaign(resolve_path(args.scenario), args.out, args.runs, seed=args.seed,
                           workers=args.workers, resume=args.resume, force=args.force,
                           scheduler=args.scheduler, scheduler_timeout=args.scheduler_timeout,
                           controllers=ctrl, progress=not args.quiet, chunk=args.chunk,
                           **_figures(args))
        from smcarm.studies.montecarlo import SUCCESS_MEANING

        for s in res["summary"]:
            print(f"{s['label']:8s} success {float(s['success_rate'] or 0):6.1%}  "
                  f"(ok {s['ok']}, lost {s['lost']}, diverged {s['diverged']}, error "
                  f"{s['error']})  median e_1 {s.get('e_1_median', '-')}  median tv_tau "
                  f"{s.get('tv_tau_median', '-')}")
        print(SUCCESS_MEANING)
        print(f"wrote {args.out}/runs.csv, summary.csv, mc_errors and mc_torque figures, "
              "run.json, scenario.toml")
        bad = {k: sum(int(s.get(k) or 0) for s in res["summary"]) for k in ("diverged", "error")}
        if any(bad.values()):  # the same rule as run and reproduce
            print(f"smcarm: {bad['diverged']} run(s) diverged, {bad['error']} failed (error); "
                  f"their status and message are in {one_line(args.out)}/runs.csv",
                  file=sys.stderr)
            return EXIT_DIVERGED
        return 0
    if args.command in ("tune", "compare"):
        return _tune_command(args)
    if args.command == "bench":
        return _bench_command(args)
    if args.command == "reproduce":
        from smcarm.studies.compare import reproduce

        comps = reproduce(args.out, force=args.force, progress=not args.quiet,
                          **_figures(args))
        print(f"wrote {args.out}/table3.csv, table5.csv, report.md and 16 figures")
        return _report_diverged(comps.values())
    if args.command == "run":
        from smcarm.scenario import load_scenarios
        from smcarm.studies.run import run_file

        scs = load_scenarios(args.scenario)
        scs = _select(scs, _keys(args.laws, args.laws_option), scs[0].source,
                      args.laws_option)
        if args.check_step:  # built (and checked) before anything runs or is written
            from smcarm.studies.comparison import half_step

            halves = [half_step(sc) for sc in scs]
            for sc in halves:
                sc.check()
        comp = run_file(scs, args.out, force=args.force, progress=not args.quiet,
                        **_figures(args))
        if comp.results:
            print(f"wrote {args.out}/metrics.csv, report.md, timeseries/, figures, run.json, "
                  "scenario.toml")
        code = _report_diverged([comp])
        if args.exact:
            for line in _exact_lines(comp):
                print(one_line(line))
        if args.check_step:
            from smcarm.studies.comparison import compare, step_check_lines

            for line in step_check_lines(comp, compare(halves)):
                print(line)
        return code
    if args.command == "cache":
        return _cache_command(args.clear)
    if args.command == "scenarios":
        from smcarm.scenario import shipped_names, shipped_path

        for name in shipped_names():
            print(f"{name:24s} {shipped_path(name)}")
        return 0
    if args.command in ("laws", "controllers"):
        from smcarm.laws import REGISTRY, get_law

        word = args.command  # as the user wrote it
        if args.check:
            from smcarm.laws.check import check_law

            if not args.name:
                raise ScenarioError(f"{word} --check: name the law to check, e.g. "
                                    f"smcarm {word} --check mylaw")
            report = check_law(get_law(args.name, field=word).key)
            print("\n".join(report.lines()))
            return 0 if report.ok else EXIT_DIVERGED
        laws = [get_law(args.name, field=word)] if args.name else REGISTRY.values()
        print(f"  {'gain':9s} {'unit':16s} {'range':10s} {'default':15s} meaning")
        for law in laws:
            print(f"{law.key} ({law.label}, {law.equations}) [{law.origin}]:")
            print(f"  reads: {law.describe_signals()}")
            for p in law.params:
                default = "required" if p.default is None else f"default {p.default:g}"
                meaning = re.sub(r"\s*\[[^\]]*\]$", "", p.doc)  # the unit has its own column
                print(f"  {p.name:9s} {p.unit or '-':16s} {p.describe_range():10s} "
                      f"{default:15s} {meaning}")
        for name, why in REGISTRY.failures.items() if not args.name else ():
            print(f"{name} (failed to load): {why}")
        print("Each gain is a number (all joints) or a list with one value per joint.")
        return 0
    if args.command == "robots" and args.show:
        from smcarm.robots.urdf import describe

        print(describe(args.show))
        return 0
    if args.command == "robots":
        from smcarm.robots.urdf import builtin_table

        for name, n, desc in builtin_table():
            count = "?" if n is None else str(n)
            note = "" if n is not None else " (needs: pip install 'smcarm[urdf]')"
            print(f"{name:14s} {count:>2s} joints  {desc}{note}")
        return 0
    raise AssertionError(args.command)


if __name__ == "__main__":
    sys.exit(main())

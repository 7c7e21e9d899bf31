"""Command-line interface: argument parsing and exit codes only.

Exit status: 0 success; 2 bad input (one line on stderr naming the file and field); 3 a run
diverged (the others are written, the message gives the time and state), or no tuning trial met
the budget (the study is kept); 4 a Monte Carlo worker process died (e.g. killed for memory):
the campaign folder is kept and ``--resume`` finishes it.
"""

from __future__ import annotations

import argparse
import os
import sys

from .errors import ScenarioError, SmcarmError, WorkerDied

EXIT_USAGE = 2
EXIT_DIVERGED = 3
#: A Monte Carlo worker process died (e.g. killed for memory); the folder stays resumable.
EXIT_WORKER = 4


def _figure_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--format", default="png", help="figure formats, comma-separated among png, "
                   "pdf, svg (default png)")
    p.add_argument("--dpi", type=int, default=110, help="resolution of raster figures "
                   "(default 110)")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="smcarm", description="Sliding-mode control of robot arms: "
                                "reproduce the BIFTSMC paper, run scenario files.")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("reproduce", help="run both cases of the paper; write tables, figures, "
                       "report")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--force", action="store_true", help="write into a non-empty directory")
    r.add_argument("--quiet", action="store_true", help="no progress display")
    r.add_argument("--realistic", action="store_true", help="also run both cases under the "
                   "documented realistic deployment (1 kHz, delay, noise, encoder, estimated "
                   "acceleration, torque limits) and compare against the ideal runs")
    _figure_args(r)
    s = sub.add_parser("run", help="run one scenario file (all its controllers)")
    s.add_argument("scenario", help="scenario TOML file (or the name of a shipped one)")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--force", action="store_true", help="write into a non-empty directory")
    s.add_argument("--quiet", action="store_true", help="no progress display")
    _figure_args(s)
    m = sub.add_parser("montecarlo", help="Monte Carlo campaign over a scenario's [random] "
                       "quantities")
    m.add_argument("scenario", help="scenario TOML file with a [random] table (or the name of "
                   "a shipped one)")
    m.add_argument("--runs", type=int, required=True, help="number of draws")
    m.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    m.add_argument("--out", required=True, help="campaign directory")
    m.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="local worker processes (default: all cores)")
    m.add_argument("--resume", action="store_true", help="finish an interrupted campaign")
    m.add_argument("--scheduler", help="address of a Dask distributed scheduler")
    m.add_argument("--controllers", help="comma-separated controller keys (default: all)")
    m.add_argument("--chunk", type=int, help="runs per task (default: automatic)")
    m.add_argument("--quiet", action="store_true", help="no progress display")
    _figure_args(m)
    _tune_parsers(sub)
    sub.add_parser("scenarios", help="list the scenario files shipped with smcarm")
    sub.add_parser("controllers", help="list the control laws and their gains")
    sub.add_parser("robots", help="list the built-in robots and their joint counts")
    return p


def _tune_parsers(sub) -> None:
    """``smcarm tune`` and ``smcarm compare --tuned`` (smcarm.tuning; docs/tuning.md)."""
    for name in ("tune", "compare"):
        helptext = ("tune one law's gains with Optuna under a torque and chattering budget"
                    if name == "tune" else "tune every law of a scenario with the same budget "
                    "and trial count; report scenario gains against tuned gains")
        t = sub.add_parser(name, help=helptext)
        t.add_argument("scenario", help="scenario TOML file (or the name of a shipped one)")
        if name == "tune":
            t.add_argument("--law", required=True, help="key of the law to tune")
        else:
            t.add_argument("--tuned", action="store_true", help="tune the laws (required)")
        t.add_argument("--trials", type=int, required=True, help="trials per study")
        t.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
        t.add_argument("--out", required=True, help="output directory")
        t.add_argument("--workers", type=int, default=1, help="processes per study")
        t.add_argument("--resume", action="store_true", help="continue the study in --out")
        if name == "tune":
            t.add_argument("--storage", help="SQLAlchemy URL, journal:PATH or memory "
                           "(default: sqlite in --out)")
            t.add_argument("--pareto", action="store_true", help="two objectives: error and "
                           "tv_tau")
        t.add_argument("--objective", default="e_joint", help="e_joint (default) or e_task")
        t.add_argument("--budget", help="tau_max=..,tv_tau=.. [N m]")
        t.add_argument("--robust", type=int, help="score the p95 over RUNS draws of [random]")
        t.add_argument("--space", help="search-space TOML file overriding the declared ranges")
        t.add_argument("--quiet", action="store_true", help="no progress display")


def _tune_command(args) -> int:
    from .tuning import NoFeasibleTrial, compare_tuned, tune

    common = dict(seed=args.seed, out=args.out, workers=args.workers, resume=args.resume,
                  objective=args.objective, budget=args.budget, robust=args.robust,
                  space=args.space, progress=not args.quiet)
    try:
        if args.command == "tune":
            res = tune(args.scenario, args.law, args.trials, storage=args.storage,
                       pareto=args.pareto, **common)
            gains = ", ".join(f"{k} = {float(v):.6g}" for k, v in res.best_gains.items())
            print(f"{res.law.label}: best trial {res.best_trial}, {args.objective} = "
                  f"{res.best_value:.6g}; {gains}")
            print(f"wrote {args.out}/trials.csv, best.toml, convergence.png, importance.png")
            return 0
        if not args.tuned:
            raise ScenarioError("compare needs --tuned (for the scenario's own gains: smcarm "
                                "run)", "--tuned")
        out = compare_tuned(args.scenario, args.trials, **common)
    except NoFeasibleTrial as err:
        print(f"smcarm: {err}", file=sys.stderr)
        return EXIT_DIVERGED
    for r in out["rows"]:
        v = r[args.objective]
        print(f"{r['law']:8s} {r['gains']:8s} {args.objective} {v:10.4g}  tau_max "
              f"{r['tau_max']:8.4g}  tv_tau {r['tv_tau']:10.4g}  {r['status']}")
    print(f"wrote {args.out}/compare.csv, report.md, best.toml")
    return 0


def _resolve_path(arg: str):
    """``arg`` as a path, or the shipped scenario of that name when no such file exists."""
    from pathlib import Path

    from .scenarios import shipped_names, shipped_path

    if not Path(arg).exists() and arg.removesuffix(".toml") in shipped_names():
        return shipped_path(arg)
    return Path(arg)


def _resolve_scenario(arg: str):
    """The scenarios of a file path, or of a shipped file named without its path."""
    from .scenarios import load_scenarios

    return load_scenarios(_resolve_path(arg))


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``smcarm`` command."""
    args = _parser().parse_args(argv)
    args.argv = ["smcarm", *(sys.argv[1:] if argv is None else argv)]
    try:
        return _dispatch(args)
    except WorkerDied as err:
        print(f"smcarm: error: {err}", file=sys.stderr)
        return EXIT_WORKER
    except SmcarmError as err:  # bad input (ScenarioError), an output dir in the way, ...
        print(f"smcarm: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as err:  # e.g. an output directory that cannot be created or written
        where = f"{err.filename}: " if err.filename else ""
        print(f"smcarm: error: {where}{err.strerror or err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("smcarm: interrupted", file=sys.stderr)
        return 130


def _report_diverged(comps) -> int:
    bad = [d for c in comps for d in c.diverged]
    for d in bad:
        print(f"smcarm: {d}", file=sys.stderr)
    return EXIT_DIVERGED if bad else 0


def _figures(args) -> dict:
    """``formats``, ``dpi`` and ``command`` keyword arguments of the writing functions."""
    from .outputs import parse_formats

    if not 10 <= args.dpi <= 2400:
        raise SmcarmError(f"--dpi: expected 10 to 2400, got {args.dpi}")
    return {"formats": parse_formats(args.format), "dpi": args.dpi, "command": args.argv}


def _dispatch(args) -> int:
    if args.command == "reproduce" and args.realistic:
        from .study import reproduce_realistic

        comps = reproduce_realistic(args.out, force=args.force, progress=not args.quiet,
                                    **_figures(args))
        print(f"wrote {args.out}/table3.csv, table5.csv (realistic), table3_ideal.csv, "
              "table5_ideal.csv, report.md and 16 figures")
        return _report_diverged([*comps["ideal"].values(), *comps["realistic"].values()])
    if args.command == "montecarlo":
        from .montecarlo import run_campaign

        if args.runs < 1 or args.workers < 1 or (args.chunk is not None and args.chunk < 1):
            raise ScenarioError("--runs, --workers and --chunk must be >= 1")
        ctrl = ([c.strip().lower() for c in args.controllers.split(",")]
                if args.controllers else None)
        res = run_campaign(_resolve_path(args.scenario), args.out, args.runs, seed=args.seed,
                           workers=args.workers, resume=args.resume, scheduler=args.scheduler,
                           controllers=ctrl, progress=not args.quiet, chunk=args.chunk,
                           **_figures(args))
        for s in res["summary"]:
            print(f"{s['controller']:8s} success {float(s['success_rate'] or 0):6.1%}  "
                  f"median e_1 {s.get('e_1_median', '-')}  median tv_tau "
                  f"{s.get('tv_tau_median', '-')}")
        print(f"wrote {args.out}/runs.csv, summary.csv, mc_errors and mc_torque figures, "
              "run.json, scenario.toml")
        return 0
    if args.command in ("tune", "compare"):
        return _tune_command(args)
    if args.command == "reproduce":
        from .study import reproduce

        comps = reproduce(args.out, force=args.force, progress=not args.quiet,
                          **_figures(args))
        print(f"wrote {args.out}/table3.csv, table5.csv, report.md and 16 figures")
        return _report_diverged(comps.values())
    if args.command == "run":
        from .study import run_file

        scs = _resolve_scenario(args.scenario)
        comp = run_file(scs, args.out, force=args.force, progress=not args.quiet,
                        **_figures(args))
        if comp.results:
            print(f"wrote {args.out}/metrics.csv, report.md, timeseries/, figures, run.json, "
                  "scenario.toml")
        return _report_diverged([comp])
    if args.command == "scenarios":
        from .scenarios import shipped_names, shipped_path

        for name in shipped_names():
            print(f"{name:24s} {shipped_path(name)}")
        return 0
    if args.command == "controllers":
        from .controllers import REGISTRY

        for law in REGISTRY.values():
            gains = ", ".join(p.name + ("" if p.default is None else f"={p.default:g}")
                              for p in law.params)
            print(f"{law.key:8s} {law.label:8s} [{law.origin}] {law.equations:48s} gains: {gains}")
        for name, why in REGISTRY.failures.items():
            print(f"{name:8s} (failed to load) {why}")
        return 0
    if args.command == "robots":
        from .models.urdf import builtin_table

        for name, n, desc in builtin_table():
            count = "?" if n is None else str(n)
            note = "" if n is not None else " (needs: pip install 'smcarm[urdf]')"
            print(f"{name:14s} {count:>2s} joints  {desc}{note}")
        return 0
    raise AssertionError(args.command)


if __name__ == "__main__":
    sys.exit(main())

"""Running a bench suite: every law tuned on every track with the same budget, scored on fresh
draws, checked at half the step, and tried under the robustness conditions (:func:`run_bench`).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcarm.errors import ScenarioError, SimulationDiverged, SmcarmError
from smcarm.outputs.folders import (
    LOCK,
    OutputExistsError,
    folder_kind,
    output_folder,
    remove_stale_tmp,
    write_run_json,
    write_text_atomic,
)
from smcarm.studies.bench.scoring import RULES, bootstrap_median, bootstrap_rate
from smcarm.studies.bench.suite import ROBUSTNESS, Suite, Track, load_suite, robustness_tables
from smcarm.studies.bench.suite import track_document as _track_document

#: The files ``smcarm bench`` writes at the top of its folder.
BENCH_FILES = ("leaderboard.csv", "leaderboard.md", "tracks.csv", "sensitivity.csv",
               "index.html", "run.json", "suite.toml", "studies.journal")
#: Seed offset of the robustness conditions' draws (after the scoring seed's own).
_ROBUST_SEED = 1


@dataclass
class LawTrack:
    """One law on one track: its tuning seeds, scoring runs and checks.

    Attributes
    ----------
    law, label, origin : str
    track : str
    reason : str
        Empty when the law met the budget with at least one tuning seed; else why not.
    seeds : list of dict
        Per tuning seed: ``seed``, ``feasible``, ``best_trial``, ``value`` (its tuning
        objective), ``gains``, ``file`` (the scoring scenario at its gains).
    rows : list of dict
        One per scoring run: ``seed``, ``draw``, ``status``, ``e_joint``, ``tau_ratio``,
        ``success`` and every metric of the run.
    rep_seed : int or None
        The tuning seed whose gains ``best.toml`` holds (the median of the seeds' medians).
    robustness : dict
        Per robustness condition: ``(successes, runs)``.
    dt_change : float
        Relative change of the error on draw 0 at ``dt/2`` (NaN when not run).
    seconds : float
    """

    law: str
    label: str
    origin: str
    track: str
    reason: str = ""
    seeds: list = field(default_factory=list)
    rows: list = field(default_factory=list)
    rep_seed: int | None = None
    robustness: dict = field(default_factory=dict)
    dt_change: float = math.nan
    seconds: float = 0.0

    @property
    def failed(self) -> bool:
        """No tuning seed met the budget, or the law could not run the track."""
        return bool(self.reason)

    def values(self, key: str) -> np.ndarray:
        """``key`` over the scoring runs (NaN where a run did not finish)."""
        return np.array([float(r.get(key, math.nan)) for r in self.rows], dtype=float)

    def summary(self) -> dict:
        """The scores of docs/bench.md: medians with bootstrap 95 % intervals, percentiles,
        rates."""
        out = {"law": self.law, "label": self.label, "origin": self.origin, "track": self.track,
               "reason": self.reason,
               "seeds_ok": sum(s["feasible"] for s in self.seeds),
               "seeds": len(self.seeds), "runs": len(self.rows), "rep_seed": self.rep_seed}
        e = self.values("e_joint")
        done = np.array([r["status"] in ("ok", "lost") for r in self.rows], dtype=bool)
        e = np.where(done, e, math.inf)  # a run that did not finish: the worst error
        out["e_median"], out["e_lo"], out["e_hi"] = bootstrap_median(e)
        out["e_p95"] = (float(np.percentile(e, 95, method="inverted_cdf")) if e.size
                        else math.nan)
        out["finished"] = int(done.sum())
        tv = self.values("tv_tau")
        out["tv_median"], out["tv_lo"], out["tv_hi"] = bootstrap_median(tv)
        tr = self.values("tau_ratio")
        out["tau_peak_ratio"] = float(np.nanmax(tr)) if np.isfinite(tr).any() else math.nan
        tm = self.values("tau_max")
        out["tau_peak"] = float(np.nanmax(tm)) if np.isfinite(tm).any() else math.nan
        se = self.values("step_err")
        out["step_err"] = float(np.nanmedian(se)) if np.isfinite(se).any() else math.nan
        succ = [bool(r.get("success")) for r in self.rows]
        out["success"], out["success_lo"], out["success_hi"] = bootstrap_rate(succ)
        for c in ROBUSTNESS:
            k, n = self.robustness.get(c, (0, 0))
            out[f"success_{c}"] = k / n if n else math.nan
        out["dt_change"] = self.dt_change
        out["seconds"] = self.seconds
        return out


def _noise_seed(seed: int, run: int) -> int:
    """The sensor-noise seed of Monte Carlo run ``run`` of a campaign with seed ``seed``."""
    from smcarm.scenario.random import draw

    return draw([], seed, run)[1]


def _dump(doc: dict, header: str) -> str:
    from smcarm.scenario.writer import dumps

    return dumps(doc, header)


def _error(res) -> float:
    """e_joint: RMS over joints of the window RMS joint errors (as the tuning objective)."""
    rms = res.rms_errors()
    return float(np.sqrt(np.mean(np.square([rms[f"e_{i + 1}"] for i in range(res.n)]))))


def _limit(track: Track, sc) -> np.ndarray | None:
    lim = track.budget.get("tau_max")
    if lim is None:
        lim = sc.plant.model.torque_limit
    return None if lim is None else np.broadcast_to(np.asarray(lim, float), (sc.n,))


def score_run(sc, track: Track) -> dict:
    """Simulate ``sc`` and score it: status, ``e_joint``, ``tau_ratio`` (peak torque over the
    track's limit), ``success`` and every metric (NaN metrics for a diverged run)."""
    from smcarm.sim import simulate

    try:
        res = simulate(sc)
    except SimulationDiverged as err:
        return {"status": "diverged", "e_joint": math.nan, "tau_ratio": math.nan,
                "success": False, "detail": str(err).replace("\n", " ")}
    except Exception as err:  # noqa: BLE001 - a failed run is a row (as in montecarlo)
        return {"status": "error", "e_joint": math.nan, "tau_ratio": math.nan,
                "success": False, "detail": f"{type(err).__name__}: {err}".replace("\n", " ")}
    m = res.metrics()
    lim = _limit(track, sc)
    peak = np.max(np.abs(res.tau), axis=0)
    ratio = float(np.max(peak / lim)) if lim is not None else math.nan
    ok = res.status == "ok" and (lim is None or ratio <= 1.0)
    return {"status": str(res.status), "e_joint": _error(res), "tau_ratio": ratio,
            "success": bool(ok), **{k: float(v) for k, v in m.items()}}


def scoring_draws(sc, track: Track, seed: int, draws: int, random: dict | None = None,
                  source: str = "") -> list:
    """The scenarios of scoring draws ``0 … draws-1`` with seed ``seed``: the ``[random]``
    table's draws exactly as ``smcarm montecarlo --seed seed`` draws them, or (no table, sensor
    noise) the campaign's noise seeds; one run where nothing is random."""
    from smcarm.scenario.random import apply_draw, draw, parse_random

    if random:
        n_sines = sc.plant.disturbance.amplitude.shape[0]
        entries = parse_random(random, sc.n, n_sines, source)
        out = []
        for r in range(draws):
            values, ns = draw(entries, seed, r)
            out.append(apply_draw(sc, values, ns, {}))
        return out
    if track.noisy:
        return [apply_draw(sc, {}, _noise_seed(seed, r), {}) for r in range(draws)]
    return [sc]


def _tune_one(suite: Suite, track: Track, law, doc: dict, seed: int, lawdir: Path, storage: str,
              resume: bool, workers: int) -> dict:
    from smcarm.studies.tuning import NoFeasibleTrial, tune

    tdoc = json.loads(json.dumps(doc))
    tdoc["deployment"]["seed"] = _noise_seed(seed, 0)  # tuning noise: never a scoring seed's
    tfile = lawdir / f"tune-seed{seed}.toml"
    write_text_atomic(tfile, _dump(tdoc, f"smcarm bench: {law.label} on track {track.name}, "
                                         f"tuning seed {seed} (trial 0 = these gains)"))
    robust = suite.tune_draws if track.random is not None else None
    name = f"{suite.name}/{track.name}/{law.key}/seed{seed}"
    tdir = lawdir / f"tune-seed{seed}"
    if resume and tdir.is_dir() and folder_kind(tdir) is None:
        # killed before tune wrote its manifest (so before its study existed): only smcarm's
        # temporary files can be there
        remove_stale_tmp(tdir)
    try:
        res = tune(tfile, law.key, suite.trials, seed, tdir,
                   workers=workers, resume=resume, storage=storage, objective=suite.objective,
                   budget=track.budget, robust=robust, study_name=name, figures=False)
    except NoFeasibleTrial as err:
        res = err.result
        return {"seed": seed, "feasible": False, "best_trial": None, "value": math.nan,
                "gains": None, "trials": len(res.rows) if res is not None else 0}
    return {"seed": seed, "feasible": True, "best_trial": res.best_trial,
            "value": float(res.best_value), "gains": dict(res.best_gains),
            "trials": len(res.rows)}


def _score_file(suite: Suite, track: Track, law, doc: dict, gains: dict, seed: int) -> str:
    from smcarm.studies.tuning.tuned_toml import replace_controllers

    sdoc = json.loads(json.dumps(doc))
    sdoc["deployment"]["seed"] = _noise_seed(suite.score_seed, 0)  # scoring draw 0's noise
    draws = suite.track_draws(track)
    how = (f"smcarm montecarlo THIS.toml --runs {draws} --seed {suite.score_seed} "
           f"--controllers {law.key}" if track.random is not None else
           "smcarm run THIS.toml (scoring draw 0; draw r uses the noise seed of Monte Carlo run "
           f"r with seed {suite.score_seed})" if track.noisy else "smcarm run THIS.toml")
    head = (f"smcarm bench {suite.name} v{suite.version} ({RULES}): {law.label} on track "
            f"{track.name}, gains tuned with seed {seed}.\nReproduces its rows of scores.csv: "
            f"{how}")
    text = _dump(sdoc, head)
    return replace_controllers(text, {law.key: gains})


def _compile_files(parent: int, files: list[str]) -> list[str]:
    """A precompile process: a 2 ms run of each scenario file compiles (or loads) its loop into
    the shared cache. Returns the files that failed; the bench itself then reports why."""
    import warnings

    import smcarm
    from smcarm._procs import die_with_parent
    from smcarm.scenario import load_scenarios

    die_with_parent(parent)
    warnings.simplefilter("ignore")
    failed = []
    for f in files:
        try:
            sc = load_scenarios(f)[0]
            smcarm.simulate(sc.with_sim(t_end=0.002, window=(0.0, 0.002)))
        except Exception:  # noqa: BLE001 - the bench runs this pair again and names the error
            failed.append(f)
    return failed


def _spread(kinds: dict[str, list[str]], n: int) -> list[list[str]]:
    """The precompile files over ``n`` processes: each model kind's files in one process where
    there are enough kinds (its loop compiles once), every other process walking its files
    from the end, so that two processes reach a law's kernels (shared by every kind) at
    different times and the later one loads them."""
    groups = list(kinds.values())
    if len(groups) < n:  # fewer kinds than processes: split the largest kinds' files
        groups = [f[i::n] for f in groups for i in range(n) if f[i::n]]
    parts: list[list[str]] = [[] for _ in range(n)]
    for i, g in enumerate(groups):
        parts[i % n] += g
    return [p[::-1] if i % 2 else p for i, p in enumerate(parts) if p]


def precompile(suite: Suite, keys: Sequence[str], processes: int) -> dict:
    """Compile the closed loop of every (track, law) pair the bench runs, over ``processes``
    spawned processes, before any study starts.

    From an empty cache, compiling is much of a bench's time (a model kind's loop once, 5–13 s
    of CPU, then under a second per law) and one process compiles one thing at a time; the
    studies then load the code from the shared cache. A pair that fails here is left to the
    bench, which lists it with its reason.

    Returns
    -------
    dict
        ``{"processes", "pairs", "failed", "seconds"}`` (recorded in ``run.json``).
    """
    import multiprocessing as mp
    import os
    import tempfile

    from smcarm.laws import get_law

    t0 = time.perf_counter()
    if processes < 2:  # one core: the bench compiles as it goes, at the same speed
        return {"processes": 0, "pairs": 0, "failed": 0, "seconds": 0.0}
    with tempfile.TemporaryDirectory(prefix="smcarm-bench-") as tmp:
        files = []
        kinds: dict[str, list[str]] = {}  # model kind -> its files: one compiled loop each
        seen = set()
        for track in suite.tracks:
            for k in keys:
                if (str(track.file), k) in seen:
                    continue
                seen.add((str(track.file), k))
                law = get_law(k, "--laws")
                try:
                    doc = _track_document(track, law, suite)
                except SmcarmError:
                    continue  # run_law_on_track reports it
                f = Path(tmp) / f"{len(files)}.toml"
                f.write_text(_dump(doc, "smcarm bench: precompile"), encoding="utf-8")
                files.append(str(f))
                kind = str(doc.get("robot", {}).get("model", "urdf"))
                kinds.setdefault(kind, []).append(str(f))
        n = max(1, min(processes, len(files)))
        failed: list[str] = []
        if files:
            with mp.get_context("spawn").Pool(n) as pool:
                for part in pool.starmap(_compile_files,
                                         [(os.getpid(), p) for p in _spread(kinds, n)]):
                    failed += part
    return {"processes": n, "pairs": len(files), "failed": len(failed),
            "seconds": time.perf_counter() - t0}


def run_law_on_track(suite: Suite, track: Track, key: str, out: Path, storage: str,
                     resume: bool = False, workers: int = 1) -> LawTrack:
    """Tune ``key`` on ``track`` with every tuning seed of the suite, score the tuned gains on
    the scoring draws, check them at ``dt/2`` and under the robustness conditions.

    Writes ``out/<track>/<law>/``: ``tune-seed<S>.toml`` and ``tune-seed<S>/`` (each study's
    :func:`~smcarm.studies.tuning.tune` outputs), ``seed<S>.toml`` (the scoring scenario at that
    seed's gains) and ``best.toml`` (the representative seed's).
    """
    from smcarm.laws import get_law
    from smcarm.scenario import load_scenarios

    t0 = time.perf_counter()
    try:
        law = get_law(key, "--laws")
    except ScenarioError:
        raise
    lt = LawTrack(law.key, law.label, law.origin, track.name)
    lawdir = out / track.folder / law.key
    try:
        doc = _track_document(track, law, suite)
        lawdir.mkdir(parents=True, exist_ok=True)
        lt.seeds = [_tune_one(suite, track, law, doc, s, lawdir, storage, resume, workers)
                    for s in suite.seeds]
    except SmcarmError as err:
        from smcarm.errors import WorkerDied
        from smcarm.outputs.folders import FolderLocked

        if isinstance(err, OutputExistsError | FolderLocked | WorkerDied):
            raise  # the folder or a worker, not the law: the bench stops (exit 2 or 4)
        lt.reason = f"cannot run this track: {err}"
        lt.seconds = time.perf_counter() - t0
        return lt
    except Exception as err:  # noqa: BLE001 - a law that breaks (a plugin's compile error, ...)
        # is listed with its reason; the other laws go on
        lt.reason = f"cannot run this track: {type(err).__name__}: {err}".replace("\n", " ")
        lt.seconds = time.perf_counter() - t0
        return lt
    ok = [s for s in lt.seeds if s["feasible"]]
    if not ok:
        lt.reason = (f"budget: no trial met the budget ({_budget_text(track)}) with any of the "
                     f"{len(lt.seeds)} tuning seeds")
        lt.seconds = time.perf_counter() - t0
        return lt
    draws = suite.track_draws(track)
    meds = {}
    files = {}
    for s in ok:
        text = _score_file(suite, track, law, doc, s["gains"], s["seed"])
        path = lawdir / f"seed{s['seed']}.toml"
        write_text_atomic(path, text)
        s["file"] = path.name
        files[s["seed"]] = (path, text)
        sc = load_scenarios(path)[0]  # scored from the file: best.toml reproduces it exactly
        es = []
        for r, scr in enumerate(scoring_draws(sc, track, suite.score_seed, draws, track.random,
                                              str(path))):
            row = {"seed": s["seed"], "draw": r, **score_run(scr, track)}
            lt.rows.append(row)
            es.append(row["e_joint"])
        es = np.asarray(es, float)
        meds[s["seed"]] = float(np.median(es)) if np.isfinite(es).all() else math.inf
    # the representative seed: the median of the seeds' median errors (the lower of the two
    # middle ones for an even count)
    order = sorted(meds, key=lambda k: (meds[k], k))
    lt.rep_seed = order[(len(order) - 1) // 2]
    path, text = files[lt.rep_seed]
    write_text_atomic(lawdir / "best.toml", text)
    rep = load_scenarios(lawdir / "best.toml")[0]
    # dt/2 on draw 0: does the score depend on the integration step?
    from smcarm.studies.comparison import half_step

    d0 = scoring_draws(rep, track, suite.score_seed, 1, track.random, str(path))[0]
    e0 = next(r["e_joint"] for r in lt.rows if r["seed"] == lt.rep_seed and r["draw"] == 0)
    try:
        eh = score_run(half_step(d0), track)["e_joint"]
        lt.dt_change = abs(eh / e0 - 1.0) if e0 > 0 and math.isfinite(eh) else math.nan
    except SmcarmError:
        lt.dt_change = math.nan
    for i, (cond, (dep, rnd)) in enumerate(robustness_tables(suite, track).items()):
        sc = rep.with_deployment(**dep) if dep else rep
        runs = scoring_draws(sc, track, suite.score_seed + _ROBUST_SEED + i,
                             suite.robustness_draws, rnd, f"{suite.source}: robustness.{cond}")
        succ = [score_run(x, track)["success"] for x in runs]
        lt.robustness[cond] = (int(sum(succ)), len(succ))
    lt.seconds = time.perf_counter() - t0
    return lt


def _budget_text(track: Track) -> str:
    b = track.budget
    parts = [f"{k} <= {v:g} N m" for k, v in b.items()]
    if "tau_max" not in b:
        parts.insert(0, "the robot's torque limits")
    return ", ".join(parts) + ", status ok"


def _write_track(out: Path, track: Track, results: Sequence[LawTrack]) -> None:
    from smcarm.outputs.bench_report import csv_text

    cols = ["law", "seed", "draw", "status", "e_joint", "tau_ratio", "success"]
    for lt in results:
        for r in lt.rows:
            cols += [k for k in r if k not in cols and k != "detail"]
    rows = [{"law": lt.law, **r} for lt in results for r in lt.rows]
    write_text_atomic(out / track.folder / "scores.csv", csv_text(rows, cols + ["detail"]))


@dataclass
class BenchResult:
    """What :func:`run_bench` returns.

    Attributes
    ----------
    suite : Suite
    laws : list of str
    results : dict
        ``results[track name][law key]`` -> :class:`LawTrack`.
    ranking : list of dict
        The overall ranking (:func:`smcarm.studies.bench.scoring.overall_rank` plus intervals).
    sensitivity : dict
    track_seconds : dict
    moved : dict
        Per track: the laws whose error moved at ``dt/2`` beyond the suite's tolerance.
    seconds : float
    """

    suite: Suite
    laws: list
    results: dict
    ranking: list
    sensitivity: dict
    track_seconds: dict
    moved: dict
    seconds: float


def _check_folder(out: Path, resume: bool) -> None:
    if not out.exists():
        return
    if not out.is_dir():
        raise OutputExistsError(f"{out}: exists and is not a directory")
    if resume and folder_kind(out) is None:
        remove_stale_tmp(out)  # a kill before the first manifest: temporary files only
    if not any(p.name != LOCK for p in out.iterdir()):
        return
    if resume and folder_kind(out) != "bench":
        raise OutputExistsError(f"{out}: holds no run of smcarm bench (no manifest.json of "
                                "smcarm bench's there); --resume continues only a bench that "
                                "smcarm bench started in that folder")
    if not resume:
        raise OutputExistsError(f"{out}: output directory is not empty; pass --resume to "
                                "continue the bench there")


def default_laws() -> list[str]:
    """Every registered law without an observer (built-in, plugins, registered at run time)."""
    from smcarm.laws import REGISTRY

    return [k for k in REGISTRY if "+" not in k]


def _task_result(future, scheduler: str) -> LawTrack:
    """A Dask task's :class:`LawTrack`; a lost worker or a failed task is one line (exit 4:
    the studies written so far are kept, and ``--resume`` goes on)."""
    from smcarm.errors import WorkerDied

    try:
        return future.result()
    except SmcarmError:
        raise
    except Exception as err:  # noqa: BLE001 - KilledWorker, a lost connection, ...
        raise WorkerDied(f"--scheduler {scheduler}: a task ended with {type(err).__name__}: "
                         f"{err}; rerun with --resume".replace("\n", " ")) from None


def run_bench(suite: str | Path | Suite | None = None, out: str | Path = "bench",
              laws: Sequence[str] | None = None, trials: int | None = None,
              draws: int | None = None, workers: int = 1, storage: str | None = None,
              resume: bool = False, quick: bool = False, progress: bool = True,
              command: Sequence[str] | None = None,
              scheduler: str | None = None) -> BenchResult:
    """Run a bench suite and write its leaderboard (docs/bench.md).

    Parameters
    ----------
    suite : path, str or Suite, optional
        Suite file, name of a shipped suite, or a loaded :class:`Suite`; default the shipped
        ``default`` suite.
    out : path
        Output folder: ``leaderboard.csv``, ``leaderboard.md``, ``tracks.csv``,
        ``sensitivity.csv``, ``index.html``, ``run.json``, ``suite.toml``, one folder per track.
    laws : sequence of str, optional
        Law keys; default every registered law (:func:`default_laws`), plugins included.
    trials, draws : int, optional
        Override the suite's trials per study and its draws.
    workers : int
        Processes per tuning study (``smcarm tune --workers``).
    storage : str, optional
        Optuna storage of every study (SQLAlchemy URL, ``journal:PATH``); default the journal
        file ``out/studies.journal``. ``memory`` keeps nothing (no resume).
    resume : bool
        Continue a bench in ``out``: finished studies are read back, unfinished ones continue.
    quick : bool
        The suite's ``[quick]`` reduction.
    progress : bool
        One line per law and track on stderr.
    command : sequence of str, optional
        The command line recorded in ``run.json``.
    scheduler : str, optional
        Address of a Dask distributed scheduler: every (track, law) pair runs as one task on
        its workers, which must reach ``out`` (a shared file system) and the storage (a
        PostgreSQL URL across machines). The rows are those of a local bench.

    Raises
    ------
    ScenarioError
        Bad input (named): unknown law, bad suite file, bad option.
    """
    from smcarm.laws import get_law
    from smcarm.outputs.bench_report import ReportRules, write_report
    from smcarm.studies.bench.scoring import (
        RULE_TEXT,
        SENSITIVITY_RULES,
        bootstrap_overall,
        overall_rank,
        overlaps,
        sensitivity,
    )

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ScenarioError(f"expected a number of workers >= 1, got {workers!r}", "--workers")
    if not isinstance(suite, Suite):
        suite = load_suite(suite, quick=quick, trials=trials, draws=draws)
    keys = list(laws) if laws is not None else default_laws()
    if not keys:
        raise ScenarioError("expected at least one law", "--laws")
    composed = [k for k in keys if "+" in str(k)]
    if composed:
        # smcarm tune reads a law from [controllers.<key>]; an observer is an option of the base
        # law's table there (observer = "ndob"), not a key of its own
        raise ScenarioError(f"a law with an observer ({composed[0]}) cannot be benched: "
                            "smcarm tune tunes the laws of [controllers.<law>] tables",
                            "--laws")
    keys = [get_law(k, "--laws").key for k in keys]  # unknown names fail here, before any run
    if len(set(keys)) != len(keys):
        raise ScenarioError(f"a law is named twice in {keys}", "--laws")
    if storage == "memory" and (resume or workers > 1 or scheduler):
        raise ScenarioError("an in-memory study cannot be resumed or shared by workers",
                            "--storage")
    outp = Path(out)
    _check_folder(outp, resume)
    t_start = time.perf_counter()
    with output_folder(outp, fresh=not resume, kind="bench", claims=BENCH_FILES):
        write_text_atomic(outp / "suite.toml", suite.text)
        url = storage or f"journal:{(outp / 'studies.journal').resolve()}"
        if storage is None:
            from smcarm.outputs.folders import record

            record(outp / "studies.journal")
        from smcarm.studies.tuning import open_storage

        open_storage(url)  # an unreachable storage fails here, before any study
        import os

        pending = {}
        if scheduler:  # the workers compile their own loops
            from smcarm.studies.montecarlo import _connect

            client = _connect(scheduler)
            compiled = {"processes": 0, "pairs": 0, "failed": 0, "seconds": 0.0}
            where = outp.resolve()
            pending = {(t.name, k): client.submit(run_law_on_track, suite, t, k, where, url,
                                                  resume, workers, pure=False)
                       for t in suite.tracks for k in keys}
        else:
            compiled = precompile(suite, keys, os.cpu_count() or 1)
        results: dict[str, dict[str, LawTrack]] = {}
        track_seconds = {}
        for track in suite.tracks:
            t0 = time.perf_counter()
            results[track.name] = {}
            for k in keys:
                if pending:
                    lt = _task_result(pending[(track.name, k)], scheduler)
                else:
                    lt = run_law_on_track(suite, track, k, outp, url, resume, workers)
                results[track.name][k] = lt
                if progress:
                    s = lt.summary()
                    what = (lt.reason if lt.failed else
                            f"e_joint {s['e_median']:.3g} [{s['e_lo']:.3g}, {s['e_hi']:.3g}] "
                            f"rad, {s['seeds_ok']}/{s['seeds']} seeds met the budget")
                    print(f"bench: {track.name} {lt.label}: {what} ({lt.seconds:.1f} s)",
                          file=sys.stderr, flush=True)
            _write_track(outp, track, list(results[track.name].values()))
            track_seconds[track.name] = time.perf_counter() - t0
        if pending:
            client.close()
        names = [t.name for t in suite.tracks]
        summ = {t: {k: results[t][k].summary() for k in keys} for t in names}
        errors = {k: {t: summ[t][k]["e_median"] for t in names if not results[t][k].failed}
                  for k in keys}
        p95 = {k: {t: summ[t][k]["e_p95"] for t in names if not results[t][k].failed}
               for k in keys}
        tv = {k: {t: summ[t][k]["tv_median"] for t in names if not results[t][k].failed}
              for k in keys}
        failed = {k: [t for t in names if results[t][k].failed] for k in keys}
        ranking = overall_rank(errors, failed, names)
        samples = {k: {t: results[t][k].values("e_joint")[
            np.isfinite(results[t][k].values("e_joint"))] for t in names
            if not results[t][k].failed} for k in keys}
        ci = bootstrap_overall(samples, names)
        for r in ranking:
            r["score_lo"], r["score_hi"] = ci[r["law"]]
        sens = sensitivity(errors, p95, tv, failed, names)
        moved = {t: [results[t][k].label for k in keys
                     if math.isfinite(results[t][k].dt_change)
                     and results[t][k].dt_change > suite.dt_check_tol] for t in names}
        seconds = time.perf_counter() - t_start
        res = BenchResult(suite, keys, results, ranking, sens, track_seconds, moved, seconds)
        write_report(outp, res, summ, ReportRules(RULES, RULE_TEXT, SENSITIVITY_RULES,
                                                  ROBUSTNESS, overlaps))
        import platform

        write_run_json(outp, command, seeds={"tuning": list(suite.seeds),
                                             "scoring": suite.score_seed},
                       suite={"name": suite.name, "version": suite.version,
                              "file": suite.source, "digest": suite.digest,
                              "quick": suite.quick, "overrides": suite.overrides,
                              "trials": suite.trials, "tune_draws": suite.tune_draws,
                              "draws": suite.draws,
                              "robustness_draws": suite.robustness_draws},
                       rules=RULES, laws={k: get_law(k).origin for k in keys},
                       storage=url, workers=workers, scheduler=scheduler, seconds=seconds,
                       precompile=compiled,
                       track_seconds=track_seconds,
                       machine={"cpus": os.cpu_count(), "platform": platform.platform(),
                                "load_average": list(os.getloadavg())
                                if hasattr(os, "getloadavg") else None})
        return res

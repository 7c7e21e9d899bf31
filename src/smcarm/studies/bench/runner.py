"""Running a bench suite: every law tuned on every track with the same budget, scored on fresh
draws, checked at half the step, and tried under the robustness conditions (:func:`run_bench`).
"""

from __future__ import annotations

import contextlib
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
from smcarm.studies.bench.lawtrack import OVER_BUDGET, LawTrack, _finished
from smcarm.studies.bench.scoring import RULES, SCORES_VERSION
from smcarm.studies.bench.suite import (
    DEPLOYED,
    ESTIMATOR,
    ROBUSTNESS,
    Suite,
    Track,
    check_suite,
    load_suite,
    startup_trials,
)
from smcarm.studies.bench.suite import track_document as _track_document

#: The files ``smcarm bench`` writes at the top of its folder.
BENCH_FILES = ("leaderboard.csv", "leaderboard.md", "tracks.csv", "sensitivity.csv",
               "probability_of_improvement.csv", "profiles.csv", "budget.csv",
               "robustness.csv", "robustness_levels.csv", "index.html", "run.json",
               "suite.toml", "suite.json", "studies.journal")
#: Fractions of the trial budget whose best gains are scored too (the budget-sensitivity
#: table: is the ranking still moving at the full budget?).
BUDGET_FRACTIONS = (0.25, 0.5)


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
    """The torque a scoring run is held to [N·m per joint]: the actuator limit that applies on
    the track where there is one, else the suite's ``tau_max``, else the robot's own."""
    lim = track.torque_limit
    if lim is None:
        lim = track.budget.get("tau_max")
    if lim is None:
        lim = sc.plant.model.torque_limit
    return None if lim is None else np.broadcast_to(np.asarray(lim, float), (sc.n,))


def score_run(sc, track: Track) -> dict:
    """Simulate ``sc`` and score it: status, ``e_joint``, ``tau_ratio`` (peak torque over the
    track's limit), ``tv_rate`` (chattering per second of the window [N·m/s]), ``success`` and
    every metric (NaN metrics for a diverged run). A finished run over either budget has the
    status :data:`OVER_BUDGET` (its run status in ``run_status``)."""
    from smcarm.sim import simulate

    nan = math.nan
    try:
        res = simulate(sc)
    except SimulationDiverged as err:
        return {"status": "diverged", "e_joint": nan, "tau_ratio": nan, "tv_rate": nan,
                "success": False, "run_status": "diverged",
                "detail": str(err).replace("\n", " ")}
    except Exception as err:  # noqa: BLE001 - a failed run is a row (as in montecarlo)
        return {"status": "error", "e_joint": nan, "tau_ratio": nan, "tv_rate": nan,
                "success": False, "run_status": "error",
                "detail": f"{type(err).__name__}: {err}".replace("\n", " ")}
    m = res.metrics()
    lim = _limit(track, sc)
    peak = np.max(np.abs(res.tau), axis=0)
    ratio = float(np.max(peak / lim)) if lim is not None else nan
    w0, w1 = sc.window
    rate = float(m["tv_tau"]) / (float(w1) - float(w0))
    over = [what for what, bad in (
        ("torque", lim is not None and ratio > 1.0),
        ("chattering", track.tv_rate is not None and rate > track.tv_rate)) if bad]
    status = str(res.status)
    row = {"status": OVER_BUDGET if over and status in ("ok", "lost") else status,
           "e_joint": _error(res), "tau_ratio": ratio, "tv_rate": rate,
           "success": bool(status == "ok" and not over), "run_status": status,
           **{k: float(v) for k, v in m.items()}}
    if over and status in ("ok", "lost"):
        row["detail"] = f"over the {' and the '.join(over)} budget"
    return row


def scoring_table(track: Track, heldout: float) -> dict:
    """The ``[random]`` table of a track's scoring runs: the track's own (a Monte Carlo track)
    plus a held-out initial offset ~ N(0, ``heldout``²) per joint where the track does not draw
    one, so that no track is scored on its tuning run."""
    table = dict(track.random or {})
    table.setdefault("initial.q_offset", {"dist": "normal", "mean": 0.0, "std": float(heldout)})
    return table


def scoring_draws(sc, seed: int, draws: int, random: dict, source: str = "") -> list:
    """The scenarios of scoring draws ``0 … draws-1`` with seed ``seed``: the ``[random]``
    table's draws (and their sensor-noise seeds) exactly as ``smcarm montecarlo --seed seed``
    draws them."""
    from smcarm.scenario.random import apply_draw, draw, parse_random

    n_sines = sc.plant.disturbance.amplitude.shape[0]
    entries = parse_random(random, sc.n, n_sines, source)
    out = []
    for r in range(draws):
        values, ns = draw(entries, seed, r)
        out.append(apply_draw(sc, values, ns, {}))
    return out


def at_level(sc, condition: str, level: float):
    """``sc`` under one graded level of a robustness condition (docs/bench.md):
    ``model_error``: the nominal scale × ``level`` (per-link error kept); ``noise``: the rules'
    deployed sensor noise × ``level``; ``delay``: ``level`` samples; ``disturbance``: every
    disturbance sine's amplitude × ``level``."""
    from dataclasses import replace

    from smcarm.scenario.random import rescaled_nominal

    if condition == "model_error":
        s = float(level) * float(sc.nominal_scale)
        return replace(sc, nominal=rescaled_nominal(sc, s), nominal_scale=s)
    if condition == "noise":
        return sc.with_deployment(noise_q=np.full(sc.n, level * DEPLOYED["noise_q"]),
                                  noise_dq=np.full(sc.n, level * DEPLOYED["noise_dq"]))
    if condition == "delay":
        return sc.with_deployment(delay_samples=int(level))
    if condition == "disturbance":
        d = sc.plant.disturbance
        return replace(sc, plant=replace(sc.plant, disturbance=replace(
            d, amplitude=d.amplitude * float(level))))
    raise ValueError(condition)


def _tune_one(suite: Suite, track: Track, law, doc: dict, seed: int, lawdir: Path, storage: str,
              resume: bool, workers: int) -> dict:
    from smcarm.scenario.writer import relocate
    from smcarm.studies.tuning import NoFeasibleTrial, tune

    tdoc = relocate(json.loads(json.dumps(doc)), lawdir)  # the user's files named from lawdir
    tdoc["deployment"]["seed"] = _noise_seed(seed, 0)  # tuning noise: never a scoring seed's
    # every candidate on draws of the scoring runs' own distribution (the held-out offset and
    # the track's [random] table), drawn with the tuning seed: the same distribution as the
    # scoring runs, other samples (tuned at one start, a law could break its torque budget
    # from every other)
    tdoc["random"] = scoring_table(track, suite.heldout_offset)
    tfile = lawdir / f"tune-seed{seed}.toml"
    write_text_atomic(tfile, _dump(tdoc, f"smcarm bench: {law.label} on track {track.name}, "
                                         f"tuning seed {seed} (trial 0 = these gains)"))
    robust = suite.tune_draws
    name = f"{suite.name}/{track.name}/{law.key}/seed{seed}"
    from smcarm.studies.tuning.space import search_space

    dims = len(search_space(law)[0])
    tdir = lawdir / f"tune-seed{seed}"
    if resume and storage == _own_journal(lawdir.parent.parent):
        _restart_unfinished(storage, name, suite.trials)
    if resume and tdir.is_dir() and folder_kind(tdir) is None:
        # killed before tune wrote its manifest (so before its study existed): only smcarm's
        # temporary files can be there
        remove_stale_tmp(tdir)
    try:
        res = tune(tfile, law.key, suite.trials, seed, tdir,
                   workers=workers, resume=resume, storage=storage, objective=suite.objective,
                   budget=track.budget, robust=robust, study_name=name, figures=False,
                   startup_trials=startup_trials(dims))
    except NoFeasibleTrial as err:
        res = err.result
        rows = res.rows if res is not None else []
        return {"seed": seed, "feasible": False, "best_trial": None, "value": math.nan,
                "gains": None, "trials": len(rows), "curve": _curve(rows, suite.trials),
                "at": {f: None for f in BUDGET_FRACTIONS}}
    return {"seed": seed, "feasible": True, "best_trial": res.best_trial,
            "value": float(res.best_value), "gains": dict(res.best_gains),
            "trials": len(res.rows), "curve": _curve(res.rows, suite.trials),
            "at": {f: _best_within(res, math.ceil(f * suite.trials)) for f in BUDGET_FRACTIONS}}


def _own_journal(outp: Path) -> str:
    """The storage URL of the bench folder ``outp``'s own journal (the default storage)."""
    return f"journal:{(outp / 'studies.journal').resolve()}"


def _restart_unfinished(url: str, name: str, trials: int) -> None:
    """Delete the study ``name`` from the bench's own journal if a kill cut it short (fewer
    than ``trials`` trials done), so that ``--resume`` starts it again from its first trial:
    the same suggestions as an uninterrupted bench (its sampler is seeded), not a sampler
    started again halfway. Only the bench's own journal: no other process can be working on
    its studies (the folder is locked), unlike a shared ``--storage``."""
    import optuna

    from smcarm.studies.tuning import open_storage
    from smcarm.studies.tuning.storage import study_id

    st = open_storage(url)
    sid = study_id(st, name)  # this study only: the other process deletes its own meanwhile
    if sid is None:
        return
    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    if len(st.get_all_trials(sid, deepcopy=False, states=done)) < trials:
        st.delete_study(sid)


def _feasible_values(rows: Sequence[dict], trials: int) -> list[float]:
    """Each trial's objective where it completed within the budget, else NaN (by number)."""
    vals = [math.nan] * trials
    for r in rows:
        k = int(r["number"])
        if k < trials and r["state"] == "COMPLETE" and r["feasible"] and r["value"] != "":
            vals[k] = float(r["value"])
    return vals


def _curve(rows: Sequence[dict], trials: int) -> list[float]:
    """The anytime curve: the best feasible objective after each trial (NaN before any)."""
    best, out = math.inf, []
    for v in _feasible_values(rows, trials):
        if v < best:
            best = v
        out.append(best if math.isfinite(best) else math.nan)
    return out


def _best_within(res, n: int) -> dict | None:
    """The gains of the best feasible trial among the study's first ``n`` (lowest number on a
    tie, as the full study's best), or ``None``."""
    vals = _feasible_values(res.rows, n)
    ok = [k for k, v in enumerate(vals) if math.isfinite(v)]
    if not ok:
        return None
    k = min(ok, key=lambda j: (vals[j], j))
    trial = next(t for t in res.study.get_trials(deepcopy=False) if t.number == k)
    return {**res.best_gains, **{name: float(v) for name, v in trial.params.items()}}


def _score_file(suite: Suite, track: Track, law, doc: dict, gains: dict, seed: int,
                lawdir: Path) -> str:
    from smcarm.scenario.writer import relocate
    from smcarm.studies.tuning.tuned_toml import replace_laws

    # written into lawdir (seed<k>.toml, best.toml): the user's files named from there
    sdoc = relocate(json.loads(json.dumps(doc)), lawdir)
    sdoc["deployment"]["seed"] = _noise_seed(suite.score_seed, 0)
    # the scoring runs: this table's draws with the scoring seed (held out: never the tuning
    # run's start, never a tuning seed's draws)
    sdoc["random"] = scoring_table(track, suite.heldout_offset)
    draws = suite.track_draws(track)
    how = (f"smcarm montecarlo THIS.toml --runs {draws} --seed {suite.score_seed} "
           f"--laws {law.key}")
    head = (f"smcarm bench {suite.name} v{suite.version} ({RULES}): {law.label} on track "
            f"{track.name}, gains tuned with seed {seed}.\nReproduces its rows of scores.csv: "
            f"{how}")
    text = _dump(sdoc, head)
    return replace_laws(text, {law.key: gains})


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


def precompile(suite: Suite, keys: Sequence[str], processes: int, pool=None) -> dict:
    """Compile the closed loop of every (track, law) pair the bench runs, over ``processes``
    spawned processes, before any study starts.

    From an empty cache, compiling is much of a bench's time (a model kind's loop once, 5–13 s
    of CPU, then under a second per law) and one process compiles one thing at a time; the
    studies then load the code from the shared cache. A pair that fails here is left to the
    bench, which lists it with its reason.

    ``pool``: a :class:`concurrent.futures.Executor` of ``processes`` processes to compile in
    (the bench's own, whose processes then run the pairs with the code loaded); default a pool
    of its own.

    Returns
    -------
    dict
        ``{"processes", "pairs", "failed", "seconds"}`` (recorded in ``run.json``).
    """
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
            parts = _spread(kinds, n)
            with contextlib.ExitStack() as own:
                ex = pool or own.enter_context(_local_pool(n))
                for part in ex.map(_compile_files, [os.getpid()] * len(parts), parts):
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
    from smcarm.studies.bench.suite import start_gains as lt_start_gains

    t0 = time.perf_counter()
    try:
        law = get_law(key, "--laws")
    except ScenarioError:
        raise
    lt = LawTrack(law.key, law.label, law.origin, track.name,
                  tuning_seeds=tuple(suite.seeds), draws=suite.track_draws(track))
    lawdir = out / track.folder / law.key
    try:
        doc = _track_document(track, law, suite)
        lawdir.mkdir(parents=True, exist_ok=True)
        lt.seeds = [_tune_one(suite, track, law, doc, s, lawdir, storage, resume, workers)
                    for s in suite.seeds]
        lt.phases["tuning"] = time.perf_counter() - t0
    except SmcarmError as err:
        from smcarm.errors import StorageError, WorkerDied
        from smcarm.outputs.folders import FolderLocked

        if isinstance(err, OutputExistsError | FolderLocked | WorkerDied | StorageError):
            # the folder, a worker or the storage, not the law: the bench stops (exit 2 or 4)
            # and --resume goes on; tabled, it would rank the law on a machine's failure
            raise
        lt.reason = f"cannot run this track: {err}"
        lt.seconds = time.perf_counter() - t0
        return lt
    except Exception as err:  # noqa: BLE001 - a law that breaks (a plugin's compile error, ...)
        # is listed with its reason; the other laws go on
        from smcarm.studies.tuning.storage import storage_errors, storage_failed

        # tune names its own storage failures (StorageError, above); this is one raised
        # around it. A JSONDecodeError here is a law's, not a journal line's
        if isinstance(err, storage_errors()) and not isinstance(err, json.JSONDecodeError):
            raise storage_failed(storage, err) from None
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
    table = scoring_table(track, suite.heldout_offset)

    def score(gains: dict, seed: int, tag: str) -> list[dict]:
        text = _score_file(suite, track, law, doc, gains, seed, lawdir)
        import tomllib

        from smcarm.scenario.loader import scenarios_from_dict

        (sc,) = scenarios_from_dict(tomllib.loads(text), str(lawdir / f"{tag}.toml"), lawdir)
        return [{"seed": seed, "draw": r, **score_run(x, track)} for r, x in
                enumerate(scoring_draws(sc, suite.score_seed, draws, table, str(lawdir)))]

    # what tuning bought: the start gains (every study's trial 0) on the same scoring draws
    t1 = time.perf_counter()
    start = {**lt_start_gains(law, suite)}
    lt.start_rows = score(start, -1, "start")
    for s in lt.seeds:
        lt.curves[s["seed"]] = s.get("curve", [])
    meds = {}
    files = {}
    for s in ok:
        text = _score_file(suite, track, law, doc, s["gains"], s["seed"], lawdir)
        path = lawdir / f"seed{s['seed']}.toml"
        write_text_atomic(path, text)
        s["file"] = path.name
        files[s["seed"]] = (path, text)
        sc = load_scenarios(path)[0]  # scored from the file: best.toml reproduces it exactly
        es = []
        for r, scr in enumerate(scoring_draws(sc, suite.score_seed, draws, table, str(path))):
            row = {"seed": s["seed"], "draw": r, **score_run(scr, track)}
            lt.rows.append(row)
            es.append(row["e_joint"] if _finished(row) else math.inf)
        es = np.asarray(es, float)
        meds[s["seed"]] = float(np.median(es)) if np.isfinite(es).all() else math.inf
    # the budget-sensitivity table: each seed's best gains within a fraction of the trials
    for f in BUDGET_FRACTIONS:
        lt.fraction_rows[f] = [row for s in lt.seeds if s.get("at", {}).get(f) is not None
                               for row in score(s["at"][f], s["seed"], f"at{f:g}")]
    # the representative seed: the median of the seeds' median errors (the lower of the two
    # middle ones for an even count)
    order = sorted(meds, key=lambda k: (meds[k], k))
    lt.rep_seed = order[(len(order) - 1) // 2]
    path, text = files[lt.rep_seed]
    write_text_atomic(lawdir / "best.toml", text)
    rep = load_scenarios(lawdir / "best.toml")[0]
    # dt/2 on draw 0: does the score depend on the integration step?
    from smcarm.studies.comparison import half_step

    t2 = time.perf_counter()
    lt.phases["scoring"] = t2 - t1

    d0 = scoring_draws(rep, suite.score_seed, 1, table, str(path))[0]
    e0 = next(r["e_joint"] for r in lt.rows if r["seed"] == lt.rep_seed and r["draw"] == 0)
    try:
        eh = score_run(half_step(d0), track)["e_joint"]
        lt.dt_change = abs(eh / e0 - 1.0) if e0 > 0 and math.isfinite(eh) else math.nan
    except SmcarmError:
        lt.dt_change = math.nan
    # robustness: every graded level of every condition, on draws of the condition's own seed
    # (common to its levels and to every law)
    t3 = time.perf_counter()
    lt.phases["step"] = t3 - t2
    for cond, levels in suite.robustness.items():
        runs = scoring_draws(rep, suite.robustness_seeds[cond], suite.robustness_draws, table,
                             f"{suite.source}: robustness.{cond}")
        per = []
        for level in levels:
            succ = []
            for x in runs:
                try:
                    succ.append(score_run(at_level(x, cond, level), track)["success"])
                except SmcarmError:
                    succ.append(False)  # a level the run cannot take (e.g. a delay past t_end)
            per.append((level, int(sum(succ)), len(succ)))
        lt.levels[cond] = per
        lt.robustness[cond] = (sum(k for _, k, _ in per), sum(n for _, _, n in per))
    lt.seconds = time.perf_counter() - t0
    lt.phases["robustness"] = time.perf_counter() - t3
    return lt


def _budget_text(track: Track) -> str:
    b = track.budget
    parts = [f"{k} <= {v:g} N m" for k, v in b.items()]
    if "tau_max" not in b:
        parts.insert(0, "the robot's torque limits")
    return ", ".join(parts) + ", status ok"


def _write_track(out: Path, track: Track, results: Sequence[LawTrack]) -> None:
    from smcarm.outputs.bench_report import csv_text
    from smcarm.studies.bench.results import curve_steps

    # the anytime curves: each law's best feasible objective per seed, as its steps (the trial
    # at which it first exists or improves; it holds until the next row: results._curves)
    arows = [{"law": lt.law, "seed": seed, "trial": k + 1, "best": v}
             for lt in results for seed, curve in lt.curves.items()
             for k, v in curve_steps(curve)]
    write_text_atomic(out / track.folder / "anytime.csv",
                      csv_text(arows, ["law", "seed", "trial", "best"]))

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
    improvements : list of dict
        The probability of improvement of each law over each law ranked after it
        (:func:`smcarm.studies.bench.scoring.improvement_table`).
    profiles : list of dict
        The performance profiles (:func:`smcarm.studies.bench.scoring.profile_table`).
    boards : dict
        :func:`protocol_boards`: ``budget`` (the budget-sensitivity rows), ``robustness`` (the
        robustness board) and ``levels`` (every graded level's success count).
    wall : dict
        Where ``seconds`` does not hold the whole board's time, what does (the report's wall
        time sentence): ``parts`` (a merge: each part's ``scenarios``, ``seconds`` and
        ``processes``), ``against`` (``--against``: the laws ``added`` and ``published``, and
        the board's ``board_seconds``) or ``resumed`` (a bench that resumed an earlier run).
    """

    suite: Suite
    laws: list
    results: dict
    ranking: list
    sensitivity: dict
    track_seconds: dict
    moved: dict
    seconds: float
    improvements: list = field(default_factory=list)
    profiles: list = field(default_factory=list)
    boards: dict = field(default_factory=dict)
    wall: dict = field(default_factory=dict)


def protocol_boards(results: dict, keys: Sequence[str], names: Sequence[str],
                    ranking: list[dict], trials: int) -> dict:
    """What the protocol adds to the ranking (docs/bench.md, rules 2), in place and returned.

    Each ranking row gains ``start_score`` (the overall score of the law's start gains, trial 0
    of every study, on the same scoring draws: what tuning bought), ``robustness`` (the mean
    success rate over every track, robustness condition and graded level), ``robustness_rank``,
    ``signals`` (what the law reads) and ``startup_trials`` (its studies' random start-up:
    :func:`~smcarm.studies.bench.suite.startup_trials` of its tuned gains). Returns
    ``budget``: per fraction of the trial budget
    (:data:`BUDGET_FRACTIONS` and 1), each law's overall score and rank from the best gains
    within that many trials, and Kendall's tau of that ranking against the full budget's;
    ``robustness``: the robustness board; ``levels``: every graded level's successes.
    """
    from smcarm.laws import get_law
    from smcarm.studies.bench.scoring import kendall_tau, overall_rank
    from smcarm.studies.tuning.space import search_space

    full = {r["law"]: r["rank"] for r in ranking}
    failed = {k: [t for t in names if results[t][k].failed] for k in keys}
    start = overall_rank({k: {t: results[t][k].error_matrix(results[t][k].start_rows, (-1,))
                              if results[t][k].start_rows else np.full((1, 1), math.inf)
                              for t in names} for k in keys}, {}, names, intervals=False)
    start_score = {r["law"]: r["score"] for r in start}
    budget = []
    for f in (*BUDGET_FRACTIONS, 1.0):
        if f == 1.0:
            rows = ranking
        else:
            mats = {k: {t: results[t][k].error_matrix(results[t][k].fraction_rows.get(f, []))
                        for t in names} for k in keys}
            rows = overall_rank(mats, failed, names, intervals=False)
        tau = kendall_tau({r["law"]: r["rank"] for r in rows}, full)
        for r in rows:
            budget.append({"fraction": f, "trials": math.ceil(f * trials), "law": r["law"],
                           "rank": r["rank"], "score": r["score"], "kendall_tau": tau})
    rob = {k: [results[t][k].robustness_score for t in names] for k in keys}
    rob = {k: float(np.mean([0.0 if math.isnan(x) else x for x in v])) for k, v in rob.items()}
    order = sorted(keys, key=lambda k: (-rob[k], full[k], k))
    rboard = [{"rank": i + 1, "law": k, "robustness": rob[k],
               **{f"robustness:{t}": results[t][k].robustness_score for t in names}}
              for i, k in enumerate(order)]
    levels = [{"track": t, "law": k, "condition": c, "level": lv, "successes": n_ok,
               "runs": n} for t in names for k in keys
              for c, per in results[t][k].levels.items() for lv, n_ok, n in per]
    rrank = {r["law"]: r["rank"] for r in rboard}
    for r in ranking:
        k = r["law"]
        r["start_score"] = start_score[k]
        r["robustness"] = rob[k]
        r["robustness_rank"] = rrank[k]
        r["signals"] = get_law(k).describe_signals()
        r["startup_trials"] = startup_trials(len(search_space(get_law(k))[0]))
    return {"budget": budget, "robustness": rboard, "levels": levels}


#: The start policy of rules 2 in words (:func:`smcarm.studies.bench.suite.start_gains`).
START_POLICY = ("trial 0 of every study puts each tuned gain at its declared default, else "
                "the middle of its tuning range (geometric on a log scale); the suite's "
                "[start.<law>] sets only gains without a range, and the scenario file's own "
                "gains never enter")
#: The sampler of every study (``smcarm tune``), in words.
SAMPLER = "Optuna's TPE, seeded by the tuning seed"


def report_rules():
    """The :class:`~smcarm.outputs.bench_report.ReportRules` of the current scoring rules: what
    the report states of its protocol, and the rules' own functions it formats with."""
    from smcarm.outputs.bench_report import ReportRules
    from smcarm.studies.bench.scoring import RULE_TEXT, SENSITIVITY_RULES, overlaps
    from smcarm.studies.bench.stats import ERROR_FLOOR, band_text, rank_bands

    return ReportRules(RULES, RULE_TEXT, SENSITIVITY_RULES, ROBUSTNESS, ERROR_FLOOR, overlaps,
                       rank_bands, band_text, start=START_POLICY, sampler=SAMPLER,
                       estimator=dict(ESTIMATOR))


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


def _holds_a_bench(out: Path) -> bool:
    """Whether ``out`` holds a bench that ``--resume`` continues (on a new or empty folder,
    or one a kill left before its first manifest, ``--resume`` starts afresh)."""
    return out.is_dir() and folder_kind(out) == "bench"


def start_bench_folder(outp: Path, suite: Suite, storage: str | None) -> str:
    """In the open bench folder ``outp``: the suite's ``suite.toml`` and ``suite.json``, the
    default journal recorded as the bench's own file; the storage opened once (an unreachable
    one fails here, before any study). Returns the storage URL."""
    from smcarm.outputs.folders import record
    from smcarm.studies.tuning import open_storage

    write_text_atomic(outp / "suite.toml", suite.text)
    write_text_atomic(outp / "suite.json", json.dumps(_suite_identity(suite), indent=1) + "\n")
    url = storage or _own_journal(outp)
    if storage is None:
        record(outp / "studies.journal")
    open_storage(url)
    return url


def _suite_identity(suite: Suite) -> dict:
    """What a resumed bench must share with the one it continues."""
    return {"suite": suite.name, "version": suite.version, "digest": suite.digest,
            "rules": RULES, "scores": SCORES_VERSION, "quick": suite.quick,
            "overrides": suite.overrides,
            **({"scenarios": list(suite.scenarios)} if suite.scenarios else {})}


def _check_same_suite(outp: Path, suite: Suite) -> None:
    """``--resume`` continues only the bench of the same suite (and rules): anything else is
    refused in one line before a file is touched."""
    f = outp / "suite.json"
    try:
        old = json.loads(f.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return  # killed before it was written: nothing ran yet
    new = _suite_identity(suite)
    for k in ("suite", "version", "digest", "rules", "quick", "overrides", "scenarios"):
        if old.get(k) != json.loads(json.dumps(new.get(k))):
            raise ScenarioError(f"{outp} holds a bench of {old.get('suite')!r} v"
                                f"{old.get('version')} ({k} differs: {old.get(k)!r} there, "
                                f"{new[k]!r} now); --resume continues only the same suite, "
                                "rules and options", "--resume")


def default_laws() -> list[str]:
    """Every registered law without an observer (built-in, plugins, registered at run time)."""
    from smcarm.laws import REGISTRY

    return [k for k in REGISTRY if "+" not in k]


def phase_seconds(results: dict) -> dict:
    """Per track, the seconds its pairs spent in each phase (:attr:`LawTrack.phases`),
    summed over the laws: where a bench's time went (``run.json``)."""
    out = {}
    for t, per in results.items():
        acc: dict[str, float] = {}
        for lt in per.values():
            for k, v in lt.phases.items():
                acc[k] = acc.get(k, 0.0) + v
        out[t] = {k: round(v, 3) for k, v in acc.items()}
    return out


def peak_memory(children: int) -> dict:
    """Peak resident memory [MiB] of this process and of its largest finished child process
    (``getrusage``), and ``bound_mib``: this process plus ``children`` processes (those that
    ran at once) at the largest child's peak, an upper bound of the whole run's peak (Linux
    and macOS; empty elsewhere)."""
    try:
        import resource
    except ImportError:  # not on Windows
        return {}
    scale = 1 / 1024 if sys.platform != "darwin" else 1 / 1024 ** 2  # KiB on Linux
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * scale
    return {"self_mib": round(own, 1), "largest_child_mib": round(child, 1),
            "bound_mib": round(own + children * child, 1), "children_at_once": children}


def _local_pool(n: int):
    """``n`` spawned processes that end with this one (a killed bench leaves none running)."""
    import multiprocessing as mp
    import os
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(n, mp_context=mp.get_context("spawn"),
                               initializer=_pool_process, initargs=(os.getpid(),))


def _pool_process(parent: int) -> None:
    """A bench pool process: it ends with the bench's process, and it opens the bench's
    journal once (:func:`~smcarm.studies.tuning.storage.reuse_journals`)."""
    from smcarm._procs import die_with_parent
    from smcarm.studies.tuning.storage import enter_reuse

    die_with_parent(parent)
    enter_reuse()


def _costliest_first(suite: Suite, keys: Sequence[str]) -> list[tuple[Track, str]]:
    """Every (track, law) pair, the tracks of the robots with the most joints and the longest
    runs first: a pool that ends on the cheap 2R pairs leaves no core idle for long."""
    from smcarm.studies.bench.suite import _base

    def cost(t: Track) -> float:
        doc = _base(str(t.file))[0]
        t_end = float(t.simulation.get("t_end", doc["simulation"]["t_end"]))
        return len(doc["initial"]["q_offset"]) ** 2 * t_end

    order = sorted(suite.tracks, key=lambda t: -cost(t))  # stable: suite order on a tie
    return [(t, k) for t in order for k in keys]


def _task_result(future, where: str) -> LawTrack:
    """A Dask task's or a pool process's :class:`LawTrack`; a lost worker or a failed task is
    one line starting with ``where`` (exit 4: the studies written so far are kept, and
    ``--resume`` goes on)."""
    from smcarm.errors import WorkerDied

    try:
        return future.result()
    except SmcarmError:
        raise
    except Exception as err:  # noqa: BLE001 - KilledWorker, a lost connection, ...
        raise WorkerDied(f"{where}: a task ended with {type(err).__name__}: "
                         f"{err}; rerun with --resume".replace("\n", " ")) from None


def run_pairs(suite: Suite, keys: Sequence[str], outp: Path, url: str,
              stack: contextlib.ExitStack, *, resume: bool = False, workers: int = 1,
              processes: int | None = None, progress: bool = True,
              scheduler: str | None = None, scheduler_timeout: float | None = None,
              published: dict | None = None) -> tuple[dict, dict, dict, int]:
    """Run every (track, law) pair of ``keys`` on the suite's tracks: on a Dask
    ``scheduler``, over a local pool of ``processes`` processes (default one per core; the
    pool enters ``stack``), or in this process; write each track's tables as its pairs end.

    ``published``: per track, the :class:`LawTrack` objects of laws already scored (a
    published board's, ``--against``), placed before the new laws in each track.

    Returns
    -------
    tuple
        ``(results, track_seconds, precompile, processes)``: ``results[track][law]``, per track
        the seconds its pairs ran (summed), :func:`precompile`'s record and the local
        processes that ran pairs at once.
    """
    import os

    from smcarm.studies.tuning.storage import reuse_journals

    pending = {}
    procs = 1  # local processes running pairs at once
    stack.enter_context(reuse_journals())  # this process opens the journal once too
    if scheduler:  # the workers compile their own loops
        from smcarm.studies.montecarlo import _connect

        client = _connect(scheduler, scheduler_timeout)
        # closed on a failed pair too: the scheduler then drops the pairs still queued
        stack.callback(client.close)
        compiled = {"processes": 0, "pairs": 0, "failed": 0, "seconds": 0.0}
        where = outp.resolve()
        pending = {(t.name, k): client.submit(run_law_on_track, suite, t, k, where, url,
                                              resume, workers, pure=False)
                   for t in suite.tracks for k in keys}
    else:
        n_proc = min(int(processes or os.cpu_count() or 1), len(suite.tracks) * len(keys))
        pool = stack.enter_context(_local_pool(n_proc)) if n_proc > 1 else None
        compiled = precompile(suite, keys, n_proc, pool)
        if pool is not None:  # every core busy: the (track, law) pairs over the pool
            procs = n_proc
            pending = {(t.name, k): pool.submit(run_law_on_track, suite, t, k, outp, url,
                                                resume, workers)
                       for t, k in _costliest_first(suite, keys)}
    results: dict[str, dict[str, LawTrack]] = {}
    track_seconds = {}
    for track in suite.tracks:
        results[track.name] = dict((published or {}).get(track.name, {}))
        for k in keys:
            if pending:
                lt = _task_result(pending[(track.name, k)], f"--scheduler {scheduler}"
                                  if scheduler else "a bench process")
            else:
                lt = run_law_on_track(suite, track, k, outp, url, resume, workers)
            results[track.name][k] = lt
            if progress:
                s = lt.summary()
                what = (lt.reason if lt.failed else
                        f"e_joint {s['e_iqm']:.3g} [{s['e_lo']:.3g}, {s['e_hi']:.3g}] "
                        f"rad (n = {s['n_seeds']} seeds x {s['n_draws']} draws), "
                        f"{s['seeds_ok']}/{s['seeds']} seeds met the budget")
                print(f"bench: {track.name} {lt.label}: {what} ({lt.seconds:.1f} s)",
                      file=sys.stderr, flush=True)
        _write_track(outp, track, list(results[track.name].values()))
        # the seconds its pairs ran, summed (several pairs run at once on a pool)
        track_seconds[track.name] = sum(lt.seconds for lt in results[track.name].values())
    return results, track_seconds, compiled, procs


def run_bench(suite: str | Path | Suite | None = None, out: str | Path = "bench",
              laws: Sequence[str] | None = None, trials: int | None = None,
              draws: int | None = None, workers: int = 1, storage: str | None = None,
              resume: bool = False, quick: bool = False, progress: bool = True,
              command: Sequence[str] | None = None,
              scheduler: str | None = None,
              scheduler_timeout: float | None = None,
              processes: int | None = None,
              scenarios: Sequence[str] | None = None) -> BenchResult:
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
    scenarios : sequence of str, optional
        A partial suite: only these scenarios of it (:func:`load_suite`).
    progress : bool
        One line per law and track on stderr.
    command : sequence of str, optional
        The command line recorded in ``run.json``.
    scheduler : str, optional
        Address of a Dask distributed scheduler: every (track, law) pair runs as one task on
        its workers, which must reach ``out`` (a shared file system) and the storage (a
        PostgreSQL URL across machines). The rows are those of a local bench.
    scheduler_timeout : float, optional
        Seconds the scheduler is given to answer (``--scheduler-timeout``; default
        :data:`smcarm.studies.montecarlo.SCHEDULER_TIMEOUT`).
    processes : int, optional
        Without a scheduler: the (track, law) pairs run over this many local processes
        (default one per core; 1 runs them in this process). The rows are the same.

    Raises
    ------
    ScenarioError
        Bad input (named): unknown law, bad suite file, bad option.
    """
    from smcarm.laws import get_law

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ScenarioError(f"expected a number of workers >= 1, got {workers!r}", "--workers")
    if not isinstance(suite, Suite):
        suite = load_suite(suite, quick=quick, trials=trials, draws=draws, scenarios=scenarios)
    keys = list(laws) if laws is not None else default_laws()
    if not keys:
        raise ScenarioError("expected at least one law", "--laws")
    composed = [k for k in keys if "+" in str(k)]
    if composed:
        # smcarm tune reads a law from [laws.<key>]; an observer is an option of the base
        # law's table there (observer = "ndob"), not a key of its own
        raise ScenarioError(f"a law with an observer ({composed[0]}) cannot be benched: "
                            "smcarm tune tunes the laws of [laws.<law>] tables",
                            "--laws")
    keys = [get_law(k, "--laws").key for k in keys]  # unknown names fail here, before any run
    if len(set(keys)) != len(keys):
        raise ScenarioError(f"a law is named twice in {keys}", "--laws")
    if storage == "memory" and (resume or workers > 1 or scheduler):
        raise ScenarioError("an in-memory study cannot be resumed or shared by workers",
                            "--storage")
    # the whole suite checked before anything runs or is written: every track as every law
    # will run it (one line naming the suite file and the field)
    check_suite(suite, [get_law(k) for k in keys])
    outp = Path(out)
    _check_folder(outp, resume)
    if resume:
        _check_same_suite(outp, suite)
    resumed = resume and _holds_a_bench(outp)
    t_start = time.perf_counter()
    with output_folder(outp, fresh=not resume, kind="bench", claims=BENCH_FILES), \
            contextlib.ExitStack() as stack:
        url = start_bench_folder(outp, suite, storage)

        results, track_seconds, compiled, procs = run_pairs(
            suite, keys, outp, url, stack, resume=resume, workers=workers,
            processes=processes, progress=progress, scheduler=scheduler,
            scheduler_timeout=scheduler_timeout)
        stack.close()  # the pool's processes end here: their peak memory is then counted
        return finish_bench(outp, suite, keys, results, track_seconds, t_start,
                            command=command, storage=url, workers=workers,
                            scheduler=scheduler, precompile=compiled, processes=procs,
                            memory=peak_memory(max(procs, compiled["processes"])),
                            phase_seconds=phase_seconds(results),
                            # its seconds are this run's: the runs it resumed are not counted
                            **({"resumed": True} if resumed else {}))


def finish_bench(outp: Path, suite: Suite, keys: Sequence[str],
                 results: dict[str, dict[str, LawTrack]], track_seconds: dict,
                 t_start: float, *, command: Sequence[str] | None = None,
                 storage: str | None = None, workers: int = 1, scheduler: str | None = None,
                 precompile: dict | None = None, **run_extra) -> BenchResult:
    """Everything a bench writes once every :class:`LawTrack` exists: each track's
    ``results.json``, the ranking, the statistics, the budget and robustness boards, the report
    and ``run.json``. :func:`run_bench` and ``smcarm bench --against``
    (:func:`smcarm.studies.bench.published.bench_against`) both end here, so a merged board is
    computed exactly as a full bench's.

    Parameters
    ----------
    outp : Path
        The bench folder (open: :func:`~smcarm.outputs.folders.output_folder`).
    suite : Suite
    keys : sequence of str
        The laws in the bench's order (the order of every table's rows among equals).
    results : dict
        ``results[track name][law key]`` for every law in ``keys`` on every track.
    track_seconds : dict
        Per track, the seconds its pairs ran, summed (``run.json``).
    t_start : float
        ``time.perf_counter()`` at the start: the bench's wall time.
    command, storage, workers, scheduler, precompile
        Recorded in ``run.json``.
    **run_extra
        Further ``run.json`` fields, as they are (``--against`` records its board).

    Returns
    -------
    BenchResult
    """
    import os
    import platform

    from smcarm.outputs.bench_report import write_report
    from smcarm.studies.bench.results import write_results
    from smcarm.studies.bench.scoring import (
        bootstrap_replicates,
        improvement_table,
        overall_rank,
        profile_table,
        sensitivity,
    )

    for track in suite.tracks:
        write_results(outp, track, [results[track.name][k] for k in keys])
    names = [t.name for t in suite.tracks]
    summ = {t: {k: results[t][k].summary() for k in keys} for t in names}
    p95 = {k: {t: summ[t][k]["e_p95"] for t in names if not results[t][k].failed}
           for k in keys}
    tv = {k: {t: summ[t][k]["tv_median"] for t in names if not results[t][k].failed}
          for k in keys}
    failed = {k: [t for t in names if results[t][k].failed] for k in keys}
    # every run of every seed, a failed one as inf (docs/bench.md, "Statistics")
    mats = {k: {t: results[t][k].error_matrix() for t in names} for k in keys}
    boot = bootstrap_replicates(mats)
    ranking = overall_rank(mats, failed, names, boot)
    order = [r["law"] for r in ranking]
    improvements = improvement_table(mats, order, names, boot)
    profiles = profile_table(mats, order, names)
    sens = sensitivity(mats, p95, tv, failed, names)
    boards = protocol_boards(results, keys, names, ranking, suite.trials)
    moved = {t: [results[t][k].label for k in keys
                 if math.isfinite(results[t][k].dt_change)
                 and results[t][k].dt_change > suite.dt_check_tol] for t in names}
    seconds = time.perf_counter() - t_start
    wall = {k: run_extra[k] for k in ("parts", "against", "resumed") if k in run_extra}
    res = BenchResult(suite, list(keys), results, ranking, sens, track_seconds, moved,
                      seconds, improvements, profiles, boards, wall)
    write_report(outp, res, summ, report_rules())

    write_run_json(outp, command, seeds={"tuning": list(suite.seeds),
                                         "scoring": suite.score_seed},
                   suite={"name": suite.name, "version": suite.version,
                          "file": suite.source, "digest": suite.digest,
                          "quick": suite.quick, "overrides": suite.overrides,
                          **({"scenarios": list(suite.scenarios)} if suite.scenarios else {}),
                          "trials": suite.trials, "tune_draws": suite.tune_draws,
                          "draws": suite.draws,
                          "robustness_draws": suite.robustness_draws},
                   rules=RULES, scores_version=SCORES_VERSION,
                   laws={k: results[names[0]][k].origin for k in keys},
                   storage=storage, workers=workers, scheduler=scheduler, seconds=seconds,
                   precompile=precompile or {},
                   track_seconds=track_seconds,
                   machine={"cpus": os.cpu_count(), "platform": platform.platform(),
                            "load_average": list(os.getloadavg())
                            if hasattr(os, "getloadavg") else None},
                   **run_extra)
    return res

"""A tuning study: Optuna's study of one law on one scenario, its workers, resume and outputs
(:func:`tune`)."""

from __future__ import annotations

import json
import math
import os
import socket
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from smcarm.errors import ScenarioError, SmcarmError
from smcarm.outputs.folders import (
    LOCK,
    OutputExistsError,
    folder_kind,
    output_folder,
    record,
    write_text_atomic,
)
from smcarm.studies.tuning.objective import Problem
from smcarm.studies.tuning.report import TuneResult, _best, _csv, _rows
from smcarm.studies.tuning.space import Dim, load_space, search_space
from smcarm.studies.tuning.storage import (
    _CONSTRAINTS,
    STUDY_ATTR,
    TRIAL_ATTR,
    _new_constraint_api,
    _optuna,
    _sampler,
    open_storage,
    rdb_backend,
    rdb_has_trial,
    storage_errors,
    storage_failed,
    study_id,
    trial_info,
    write_finished_trial,
)
from smcarm.studies.tuning.tuned_toml import relocate_text, replace_laws


class NoFeasibleTrial(SmcarmError):
    """No trial of a study met the budget; the study and its outputs are kept.

    Attributes
    ----------
    result : TuneResult or None
        The study's outcome (its trials), when there is one.
    """

    #: The outputs are all written: a forced run's stale files are removed all the same.
    outputs_complete = True

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


# ---- run status and torque limit ------------------------------------------------------------


# ---- search space and budget -----------------------------------------------------------------


# ---- one trial ---------------------------------------------------------------------------------


# ---- TOML text of the tuned scenario -------------------------------------------------------------


# ---- the study ---------------------------------------------------------------------------------


class _Objective:
    """The callable Optuna runs per trial (picklable plain settings; the problem is rebuilt)."""

    def __init__(self, problem: Problem, dims: Sequence[Dim], fixed: Mapping, pareto: bool,
                 worker: int = 0, total: int | None = None):
        self.problem, self.dims, self.fixed = problem, list(dims), dict(fixed)
        self.pareto, self.worker = pareto, worker
        #: The study's total trials: with it (and pruning, one objective) a trial stops as
        #: soon as it cannot enter the sampler's good group (:func:`good_cutoff`).
        self.total = total
        self.seconds = 0.0  # time spent simulating (for the overhead measure)
        self.seconds_call = 0.0  # time spent in this objective (simulation and scoring)
        self.seconds_suggest = 0.0  # in trial.suggest_float: the sampler's work
        self.suggest_each: list[float] = []  # the same, per trial (it grows with the study)

    def __call__(self, trial):
        t0 = time.perf_counter()
        try:
            return self._call(trial)
        finally:
            self.seconds_call += time.perf_counter() - t0

    def _call(self, trial):
        optuna = _optuna()
        t0 = time.perf_counter()
        values = {d.name: trial.suggest_float(d.name, d.low, d.high, log=d.log)
                  for d in self.dims}
        self.suggest_each.append(time.perf_counter() - t0)
        self.seconds_suggest += self.suggest_each[-1]
        values.update(self.fixed)
        cutoff = None
        if self.total is not None and self.problem.prune and not self.pareto:
            cutoff = good_cutoff(trial.study.get_trials(deepcopy=False), self.total)
        ev = self.problem.evaluate(values, cutoff)
        self.seconds += ev.seconds_prefix + ev.seconds_full
        if _new_constraint_api():
            for name, c in zip(("torque", "tv_tau", "status"), ev.constraints, strict=True):
                trial.set_constraint(name, c)
        # one attribute, one storage write: each write costs about as much as a short trial
        trial.set_user_attr(TRIAL_ATTR, {
            _CONSTRAINTS: ev.constraints, "outcome": ev.outcome, "worker": self.worker,
            "process": _PROCESS, "seconds_prefix": ev.seconds_prefix,
            "seconds_full": ev.seconds_full, "metrics": ev.metrics,
            **({"bound": ev.bound} if ev.outcome == "bound" else {})})
        if not math.isfinite(ev.value):
            raise optuna.TrialPruned(ev.outcome)
        if self.pareto:
            return ev.value, ev.tv_tau
        return ev.value


@dataclass
class _Settings:
    """Everything a worker process needs to rebuild the study's objective."""

    path: str
    law: str
    objective: str
    budget: dict
    robust: int | None
    seed: int
    prune: bool
    space: dict | None
    pareto: bool
    storage: str
    study_name: str
    trials: int
    startup_trials: int | None = None

    def meta(self, digest: str) -> dict:
        """The study's identity, stored with it and checked on resume."""
        return {"scenario_digest": digest, "law": self.law, "seed": self.seed,
                "objective": self.objective, "budget": self.budget, "robust": self.robust,
                "pareto": self.pareto, "space": self.space}


def good_cutoff(trials, total: int) -> float | None:
    """The objective value a trial must beat to enter the TPE sampler's good group at any
    later point of a study of ``total`` trials: the ``K``-th best value of the complete
    feasible ``trials`` so far, ``K = tpe_gamma(total)``; ``None`` with fewer of them.

    Why a trial whose objective is above it can stop at once without changing the study: TPE
    splits the trials into a good group (the best ``tpe_gamma(n) <= K`` complete feasible ones)
    and the rest, each ordered by trial number, and its next suggestion depends on the
    trials' parameters and that split only, never on the values inside a group. The ``K``-th
    best can only fall as trials are added, so such a trial is in the rest at every later
    split, as a complete, an infeasible or a pruned trial alike; it is never the best trial
    either (docs/tuning.md, "Exact early stopping"; tested against the unstopped study).
    """
    optuna = _optuna()
    return good_cutoff_of([float(t.value) for t in trials
                           if t.state == optuna.trial.TrialState.COMPLETE and t.value is not None
                           and all(c <= 0 for c in trial_info(t).get(_CONSTRAINTS, [1.0]))],
                          total)


def good_cutoff_of(values: Sequence[float], total: int) -> float | None:
    """:func:`good_cutoff` from the objective values of the complete feasible trials so far
    (also what ``benchmarks/bench_suite_time.py --trials`` applies to a study's trials.csv)."""
    from smcarm.studies.tuning.storage import tpe_gamma

    k = tpe_gamma(total)
    return sorted(values)[k - 1] if len(values) >= k else None


def _build(s: _Settings, worker: int = 0):
    problem = Problem(s.path, s.law, s.objective, s.budget, s.robust, s.seed, s.prune)
    dims, fixed = search_space(problem.law, s.space)
    return problem, _Objective(problem, dims, fixed, s.pareto, worker, s.trials)


_COUNTED = ("COMPLETE", "PRUNED")
#: Which machine and process ran a trial (several may share one study).
_PROCESS = f"{socket.gethostname()}:{os.getpid()}"


def _counted_states():
    optuna = _optuna()
    return tuple(getattr(optuna.trial.TrialState, x) for x in _COUNTED)


def _n_done(study) -> int:
    return len(study.get_trials(deepcopy=False, states=_counted_states()))


class _Mirror:
    """The study as this process's sampler sees it: an in-memory copy of the shared study.

    Optuna's relational storage costs 2 to 4 ms per call on SQLite, and a trial run on it makes
    dozens of calls (a write per parameter and per constraint, a read of the history per
    parameter): about 130 ms a trial, more than twice the trial itself. Here the sampler works
    on memory; the shared storage gets each finished trial in one write (on a relational
    storage one transaction of one statement per table, :func:`write_finished_trial`;
    elsewhere ``create_new_trial`` with the finished trial as its template) and is read once
    per trial, for the trials that other processes finished (Optuna's cache reads only the new
    ones). On a relational storage that read is one query (does the trial after the last one
    known exist?) unless it finds a new trial or another process's trial is still running.

    A trial is written when it ends, so a killed process leaves no RUNNING trial behind.

    Parameters
    ----------
    shared : optuna.Study
        The study in its storage (SQLite, journal, a server).
    sampler : optuna.samplers.BaseSampler
        This process's sampler.
    alone : bool
        No other process writes the study (one worker on the folder's own storage, which the
        folder's lock keeps to this command): the storage is read once, at the start.
    """

    def __init__(self, shared, sampler, alone: bool = False):
        optuna = _optuna()
        self.shared, self.alone = shared, alone
        self.local = optuna.create_study(storage=optuna.storages.InMemoryStorage(),
                                         sampler=sampler, directions=shared.directions)
        self._seen: set[int] = set()  # trial ids in the shared storage copied (or written)
        self._states = _counted_states()
        self._rdb = rdb_backend(shared)
        #: Highest trial number up to which the shared study is known whole (relational storage).
        self._known = -1
        self._read_all = True  # the next sync reads the shared study, not just checks it
        #: Seconds spent in this process: whole trials, writes and reads of the shared storage.
        self.timing = {"trials_s": 0.0, "storage_write_s": 0.0, "storage_read_s": 0.0}
        self.sync()

    def _changed(self) -> bool:
        """Whether the shared study may hold trials this copy lacks (one query on a relational
        storage; always on the others, whose reads are cheap)."""
        if self._rdb is None or self._read_all:
            return True
        return rdb_has_trial(self._rdb, self.shared._study_id, self._known + 1)

    def sync(self) -> int:
        """Copy the trials that other processes finished; return the number of counted
        trials."""
        if self.alone and self._seen:
            return _n_done(self.local)
        t0 = time.perf_counter()
        if self._changed():
            trials = self.shared.get_trials(deepcopy=False)
            for t in trials:
                if t.state in self._states and t._trial_id not in self._seen:
                    self._seen.add(t._trial_id)
                    self.local.add_trial(t)
            numbers = [t.number for t in trials]
            # a trial another process is running will change: read again until it is finished
            self._read_all = (any(not t.state.is_finished() for t in trials)
                              or numbers != list(range(len(numbers))))
            self._known = len(numbers) - 1
        n = _n_done(self.local)
        self.timing["storage_read_s"] += time.perf_counter() - t0
        return n

    def run(self, obj):
        """Run one trial of ``obj`` on the local copy and write it to the shared storage (a
        failed or interrupted trial is not written: it is run again on resume); return it."""
        ran: list = []
        t0 = time.perf_counter()
        self.local.optimize(obj, n_trials=1, catch=(), callbacks=[lambda _s, t: ran.append(t)])
        t1 = time.perf_counter()
        if ran and ran[0].state in self._states:
            if self._rdb is not None:
                tid, number = write_finished_trial(self._rdb, self.shared._study_id, ran[0])
                if number == self._known + 1:
                    self._known = number
                else:  # others wrote trials meanwhile: read them at the next sync
                    self._read_all = True
            else:
                tid = self.shared._storage.create_new_trial(self.shared._study_id,
                                                            template_trial=ran[0])
            self._seen.add(tid)
        self.timing["trials_s"] += t1 - t0
        self.timing["storage_write_s"] += time.perf_counter() - t1
        return ran[0] if ran else None


def _optimize(mirror: _Mirror, obj: _Objective, total: int, callbacks=(), slots=None) -> None:
    """Run trials until the study holds ``total`` counted trials.

    ``slots`` (a ``multiprocessing.Value`` shared by the processes of one ``smcarm tune``) holds
    the trials still to start: each process takes one before it starts a trial, so ``--trials
    N --workers K`` ends with exactly N (without it, two processes that both see N - 1 trials
    both start one).
    """
    while mirror.sync() < total:
        if slots is not None:
            with slots.get_lock():
                if slots.value <= 0:
                    return
                slots.value -= 1
        trial = mirror.run(obj)
        for cb in callbacks:
            cb(mirror, trial)


def _worker_main(s: _Settings, worker: int, barrier, slots, parent: int) -> None:
    """Body of an extra worker process (``workers > 1``)."""
    from smcarm._procs import die_with_parent

    die_with_parent(parent)  # a killed `smcarm tune` takes its workers with it
    optuna = _optuna()
    _, obj = _build(s, worker)
    study = optuna.load_study(study_name=s.study_name, storage=open_storage(s.storage))
    mirror = _Mirror(study, _sampler(s.seed + worker, s.startup_trials))
    barrier.wait(120)
    _optimize(mirror, obj, s.trials, slots=slots)


def _fail_left_running(study, storage_url: str, default_storage: bool) -> None:
    """A killed process leaves its trial RUNNING: fail it so that the trial is run again."""
    optuna = _optuna()
    if default_storage:  # DIR's own file: nobody else runs on it during a --resume
        st = study._storage
        for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
            st.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)
    else:  # a shared server: only trials whose heartbeat stopped
        optuna.storages.fail_stale_trials(study)


def tune(scenario: str | Path, law: str, trials: int, seed: int = 0, out: str | Path = "tune",
         workers: int = 1, resume: bool = False, storage: str | None = None,
         objective: str = "e_joint", budget: Mapping | str | None = None,
         robust: int | None = None, pareto: bool = False, space: Mapping | str | Path | None = None,
         prune: bool = True, progress: bool = False, study_name: str | None = None,
         startup_trials: int | None = None, force: bool = False,
         figures: bool = True) -> TuneResult:
    """Tune one law's gains on a scenario file under a budget; write the study's outputs.

    Parameters
    ----------
    scenario : path or str
        Scenario file, or the name of a shipped one.
    law : str
        Key of the law to tune; the file must configure it (its gains are trial 0).
    trials : int
        Total number of trials of the study (completed or pruned; a resume counts those done).
    seed : int
        Sampler seed and seed of the robust draws.
    out : path
        Output directory: ``study.journal`` (default storage), ``trials.csv``, ``best.toml``,
        ``convergence.png``, ``importance.png``, ``pareto.png`` (with ``pareto``), ``tune.json``.
    workers : int
        Processes working on the study (this one plus ``workers - 1`` spawned).
    resume : bool
        Continue the study in ``out`` (or ``storage``); required when it exists.
    storage : str, optional
        SQLAlchemy URL (``postgresql+psycopg2://…``, ``sqlite:///PATH``), ``journal:PATH`` or
        ``memory``; default ``journal:out/study.journal`` (``out/study.db`` where a resumed
        folder holds one, from an earlier version).
    objective : {"e_joint", "e_task"}
    budget : mapping or str, optional
        ``tau_max`` [N·m] and ``tv_tau`` [N·m] (``"tau_max=100,tv_tau=500"``).
    robust : int, optional
        Score the 95th percentile over this many draws of the file's ``[random]`` table.
    pareto : bool
        Two objectives: error and tv_tau.
    space : mapping or path, optional
        Search-space overrides (:func:`search_space`, :func:`load_space`).
    prune : bool
        Stop trials whose first :data:`PREFIX` of the run already breaks the budget.
    progress : bool
        A progress bar (stderr) with the best feasible value so far.
    study_name : str, optional
        Default ``"<scenario name>/<law>"``.
    startup_trials : int, optional
        Random trials before TPE starts modelling (Optuna's default, 10, when ``None``).
    force : bool
        Start a new study in a folder that holds smcarm's earlier tuning outputs: those are
        replaced (the earlier study file first), files smcarm did not write are kept.
    figures : bool
        Write ``convergence.png``, ``importance.png`` (and ``pareto.png``); ``smcarm bench``
        leaves them out (a second each, for hundreds of small studies).

    Returns
    -------
    TuneResult

    Raises
    ------
    ScenarioError
        Bad input (named); a study that exists without ``resume``, or with another scenario,
        law or seed; ``resume`` in a folder that holds no study of ``smcarm tune``.
    NoFeasibleTrial
        No trial met the budget (the study and outputs are written first).

    Notes
    -----
    The figures are written in the formats and at the resolution of the enclosing
    :func:`smcarm.outputs.folders.figure_options` block (png at 110 dpi without one), as
    ``smcarm tune --format/--dpi`` sets them.
    """
    _optuna()  # one line, before anything else, when Optuna is missing
    from smcarm.scenario import resolve_path

    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ScenarioError(f"expected a number of trials >= 1, got {trials}", "--trials")
    if workers < 1:
        raise ScenarioError(f"expected a number of workers >= 1, got {workers}", "--workers")
    path = resolve_path(str(scenario))
    problem = Problem(path, law, objective, budget, robust, seed, prune)
    if space is not None and not isinstance(space, Mapping):
        space = load_space(space, problem.law)
    dims, fixed = search_space(problem.law, space)
    if storage == "memory" and (resume or workers > 1):
        raise ScenarioError("an in-memory study cannot be resumed or shared by workers",
                            "--storage")
    outp = Path(out)
    _check_study_folder(outp, "tune", resume, force)
    default_storage = storage is None
    with output_folder(outp, force=force, fresh=not resume, kind="tune", claims=TUNE_FILES,
                       clear=STUDY_FILES if force and default_storage else ()):
        url = storage or _default_url(outp, resume)
        if default_storage:  # listed before Optuna creates them, so --force removes them
            for f in (("study.db",) if url.startswith("sqlite") else STUDY_FILES[:2]):
                record(outp / f)
        try:
            return _tune_in(url, outp, problem, dims, fixed, s_args=(
                str(path), problem.law.key, objective, problem.budget, robust, int(seed), prune,
                dict(space) if space else None, pareto), trials=trials, workers=workers,
                resume=resume, default_storage=default_storage, progress=progress,
                study_name=study_name, startup_trials=startup_trials, figures=figures)
        except storage_errors() as err:
            raise storage_failed(url, err) from None


#: The default storage in a tuning folder: Optuna's journal file and its lock (``study.db``,
#: SQLite, was the default before; a folder that holds one resumes on it).
STUDY_FILES = ("study.journal", "study.journal.lock", "study.db")


def _default_url(outp: Path, resume: bool) -> str:
    if resume and (outp / "study.db").is_file() and not (outp / "study.journal").exists():
        return f"sqlite:///{(outp / 'study.db').resolve()}"
    return f"journal:{(outp / 'study.journal').resolve()}"


def _tune_in(url: str, outp: Path, problem: Problem, dims, fixed, s_args: tuple, trials: int,
             workers: int, resume: bool, default_storage: bool, progress: bool,
             study_name: str | None, startup_trials: int | None,
             figures: bool = True) -> TuneResult:
    """The study of :func:`tune` in the storage ``url``, its run and its outputs."""
    optuna = _optuna()
    pareto = s_args[-1]
    seed = s_args[5]
    st = open_storage(url)
    name = study_name or f"{problem.base.name}/{problem.law.key}"
    s = _Settings(*s_args, url, name, trials, startup_trials)
    meta = s.meta(problem.digest)
    exists = study_id(st, name) is not None
    directions = ["minimize", "minimize"] if pareto else ["minimize"]
    if exists:
        if not resume:
            raise ScenarioError(f"study {name!r} already exists in {url}; pass --resume to "
                                "continue it", "--resume")
        old = optuna.load_study(study_name=name, storage=st).user_attrs.get(STUDY_ATTR, {})
        # no attribute yet: another process is creating the study this instant (a server)
        for k, opt in () if not old else (
                ("scenario_digest", "SCENARIO"), ("law", "--law"), ("seed", "--seed"),
                ("objective", "--objective"), ("budget", "--budget"), ("robust", "--robust"),
                ("pareto", "--pareto"), ("space", "--space")):
            if json.dumps(old.get(k), sort_keys=True) != json.dumps(meta[k], sort_keys=True):
                what = k.replace("_", " ")
                raise ScenarioError(f"study {name!r} was made with another {what} "
                                    f"({old.get(k)!r}); start a new one in another "
                                    "directory", opt)
    study = optuna.create_study(study_name=name, storage=st, directions=directions,
                                load_if_exists=True)
    if not exists:
        study.set_user_attr(STUDY_ATTR, meta)
    else:
        _fail_left_running(study, url, default_storage)
    mirror = _Mirror(study, _sampler(int(seed), startup_trials),
                     alone=default_storage and workers == 1)
    if not _n_done(mirror.local):
        # trial 0: the scenario's own gains (inside the ranges), so tuning starts from them
        start = {d.name: min(max(float(problem.base.gains_input.get(d.name, d.low)), d.low),
                             d.high) for d in dims
                 if isinstance(problem.base.gains_input.get(d.name), int | float)}
        if start:
            mirror.local.enqueue_trial(start)
    obj = _Objective(problem, dims, fixed, pareto, 0, trials)
    t0 = time.perf_counter()
    _run(mirror, obj, s, workers, progress)
    seconds = time.perf_counter() - t0
    obj.timing = _timing(mirror, obj, seconds)
    return _finish(study, problem, dims, outp, seconds, obj, figures)


def _timing(mirror: _Mirror, obj: _Objective, seconds: float) -> dict:
    """Where this process's optimisation time went, in seconds (:attr:`TuneResult.timing`)."""
    m = mirror.timing
    return {"optimisation_s": seconds, "simulation_s": obj.seconds,
            "sampler_s": obj.seconds_suggest,
            "objective_other_s": obj.seconds_call - obj.seconds - obj.seconds_suggest,
            "optuna_bookkeeping_s": m["trials_s"] - obj.seconds_call,
            "storage_write_s": m["storage_write_s"], "storage_read_s": m["storage_read_s"],
            "other_s": seconds - m["trials_s"] - m["storage_write_s"] - m["storage_read_s"],
            "sampler_s_quarters": _quarter_means(obj.suggest_each)}


def _quarter_means(xs: Sequence[float]) -> list[float]:
    """Means of the four quarters of ``xs`` in order (empty quarters left out)."""
    n = len(xs)
    parts = [xs[k * n // 4:(k + 1) * n // 4] for k in range(4)]
    return [sum(p) / len(p) for p in parts if p]


#: What :func:`tune` writes into its folder (checked before the study starts).
TUNE_FILES = (*STUDY_FILES, "trials.csv", "best.toml", "convergence.png", "importance.png",
              "pareto.png", "tune.json")


def _check_study_folder(outp: Path, kind: str, resume: bool, force: bool) -> None:
    """Refuse a folder the study must not write: a non-empty one without ``resume`` or
    ``force``; with ``resume``, one that holds anything but a study of ``smcarm <kind>``."""
    if resume and force:
        raise ScenarioError("--resume continues the study, --force starts a new one: pass one",
                            "--force")
    if not outp.exists():
        return
    if not outp.is_dir():
        raise OutputExistsError(f"{outp}: exists and is not a directory")
    if not any(p.name != LOCK for p in outp.iterdir()):
        return
    if resume and folder_kind(outp) != kind:
        raise OutputExistsError(f"{outp}: holds no study of smcarm {kind} (no manifest.json of "
                                f"smcarm {kind}'s there); --resume continues only a study that "
                                f"smcarm {kind} started in that folder")
    if not resume and not force:
        raise OutputExistsError(f"{outp}: output directory is not empty; pass --resume to "
                                "continue the study there, or --force to start a new one")


def _run(mirror: _Mirror, obj: _Objective, s: _Settings, workers: int, progress: bool) -> None:
    from tqdm import tqdm

    done0 = _n_done(mirror.local)
    bar = tqdm(total=s.trials, initial=min(done0, s.trials), unit="trial",
               desc=f"tune {s.law}", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    best = [math.inf]

    def cb(m: _Mirror, trial):
        cons = trial_info(trial).get(_CONSTRAINTS)
        if trial.values and cons is not None and all(c <= 0 for c in cons):
            best[0] = min(best[0], trial.values[0])
        bar.n = min(_n_done(m.local), s.trials)
        bar.set_postfix_str(f"best {best[0]:.4g}" if math.isfinite(best[0]) else "best -")
        bar.refresh()

    procs = []
    with bar:
        slots = None
        if workers > 1:
            import multiprocessing as mp

            # trial 0 (the scenario's gains, enqueued here only) first, before the workers start
            waiting = _optuna().trial.TrialState.WAITING
            if mirror.local.get_trials(deepcopy=False, states=(waiting,)):
                _optimize(mirror, obj, min(s.trials, _n_done(mirror.local) + 1), [cb])

            ctx = mp.get_context("spawn")
            barrier = ctx.Barrier(workers)
            slots = ctx.Value("q", max(0, s.trials - mirror.sync()))
            procs = [ctx.Process(target=_worker_main, args=(s, k, barrier, slots, os.getpid()),
                                 daemon=True)
                     for k in range(1, workers)]
            for p in procs:
                p.start()
            barrier.wait(120)  # start together, so every process takes its share
        _optimize(mirror, obj, s.trials, [cb], slots)
        for p in procs:
            p.join()
    bad = [p.exitcode for p in procs if p.exitcode != 0]
    if bad:
        from smcarm.errors import WorkerDied  # exit status 4, as a Monte Carlo worker

        raise WorkerDied(f"{len(bad)} tuning worker process(es) failed (exit {bad[0]}); the "
                         "study is kept: --resume continues it")
    mirror.sync()  # the study the outputs are made from: every worker's trials


def _finish(study, problem: Problem, dims, outp: Path, seconds: float, obj,
            figures: bool = True) -> TuneResult:
    rows = _rows(study, dims)
    write_text_atomic(outp / "trials.csv", _csv(rows))
    num = _best(study, rows)
    best_gains = best_value = None
    best_metrics: dict = {}
    if num is not None:
        t = study.trials[num]
        best_gains = problem.gains({**t.params, **obj.fixed})
        best_value = float(t.values[0])
        best_metrics = dict(trial_info(t).get("metrics", {}))
        text = problem.text or problem.path.read_text(encoding="utf-8")
        head = (f"# Tuned by smcarm tune: {problem.law.label}, trial {num} of study "
                f"{study.study_name!r}, {problem.objective} = {best_value!r}\n")
        # the scenario's own text moved into outp: its relative paths renamed from there
        text = relocate_text(text, problem.path.parent, outp)
        write_text_atomic(outp / "best.toml",
                          head + replace_laws(text, {problem.law.key: best_gains}))
    res = TuneResult(problem.law, study, problem, best_gains, best_value, num, best_metrics,
                     rows, seconds, dict(getattr(obj, "timing", {})))
    if figures:
        res.plot_convergence(outp / "convergence.png")
        res.plot_importance(outp / "importance.png")
        if res.problem_is_pareto:
            res.plot_pareto(outp / "pareto.png")
    summary = {"law": problem.law.key, "best_trial": num, "best_value": best_value,
               "best_gains": best_gains, "best_metrics": best_metrics,
               "pruning": res.pruning_summary(), "seconds": seconds, "timing": res.timing}
    write_text_atomic(outp / "tune.json", json.dumps(summary, indent=1, default=str) + "\n")
    if num is None:
        raise NoFeasibleTrial(f"no trial of study {study.study_name!r} met the budget "
                              f"({len(rows)} trials); the study is kept in {outp}", res)
    return res


# ---- every law, same effort ------------------------------------------------------------------



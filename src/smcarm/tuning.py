"""Gain tuning with Optuna: every law searched with the same budget and the same effort.

:func:`tune` searches one law's gains on one scenario file; :func:`compare_tuned` tunes every law
of the file under the same torque and chattering budget and the same number of trials, so that a
comparison says something about the laws rather than about hand-picked gains (docs/tuning.md).

* **Search space**: each gain's declared range (``Param.tune``, log scale where ``Param.log``);
  gains without a range (redundant margins such as ``nu``, safeguards such as ``e_floor``) keep
  the scenario's value unless a space file asks for them (:func:`load_space`). One value per gain,
  shared by every joint.
* **Objective**: the RMS tracking error over the scenario's metrics window, ``e_joint`` =
  ``sqrt(mean_i e_i²)`` over joints [rad] or ``e_task`` = the same over task coordinates [m].
  ``robust = RUNS`` scores its 95th percentile over ``RUNS`` draws of the file's ``[random]``
  table, drawn exactly as :mod:`smcarm.montecarlo` draws campaign runs ``0 … RUNS-1`` with the
  tuning seed, so every trial sees the same draws.
* **Constraints** (Optuna constraints, not penalties; a value ``≤ 0`` is met):
  ``max_i peak|τ_i| / limit_i − 1`` (limit: ``budget["tau_max"]``, else the robot's torque
  limit), ``tv_tau / budget["tv_tau"] − 1``, and ``0``/``1`` for the run status (``ok`` or not;
  a diverged run is not ok). With ``robust`` the worst draw counts.
* **Pruning**: a trial first simulates the first :data:`PREFIX` of the run. The peak torque and
  the total variation over the part of the window it covers can only grow with the rest of the
  run, so a prefix that already breaks the budget (or is lost or diverged) proves the trial
  infeasible: it is stopped there (state ``PRUNED``) without the full run.
* **Storage**: an SQLite file ``DIR/study.db`` (Optuna's RDB storage) unless ``storage`` names
  another SQLAlchemy URL; the study is the record, so a killed study resumes and several
  processes (``workers``, or other machines on a shared server) work on one study.
* **Determinism**: the TPE sampler is seeded, trial 0 is the scenario's own gains, and runs are
  deterministic, so the same seed with one worker gives the same trial sequence.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import socket
import sys
import time
import tomllib
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .controllers import get_law
from .controllers.base import ControlLaw
from .errors import ScenarioError, SimulationDiverged, SmcarmError
from .outputs import (
    LOCK,
    OutputExistsError,
    folder_kind,
    output_folder,
    record,
    write_text_atomic,
)

#: Fraction of ``t_end`` simulated first to prune trials that already break the budget.
PREFIX = 0.2
OBJECTIVES = ("e_joint", "e_task")
BUDGET_KEYS = ("tau_max", "tv_tau")
STUDY_ATTR = "smcarm"
TRIAL_ATTR = "smcarm"
_CONSTRAINTS = "constraints"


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

def run_fields(res, model) -> tuple[str | None, np.ndarray | None]:
    """``(status, torque_limit)`` of a run: ``Result.status`` (``"ok"``/``"lost"``; ``None``
    without a run) and the robot's ``RobotModel.torque_limit`` (per joint, ``inf`` where none
    is given, or ``None``)."""
    lim = model.torque_limit
    status = None if res is None else str(res.status)
    return status, (None if lim is None else np.asarray(lim, dtype=float))


# ---- search space and budget -----------------------------------------------------------------

@dataclass(frozen=True)
class Dim:
    """One searched gain: its name and range, on a log scale or not."""

    name: str
    low: float
    high: float
    log: bool


def search_space(law: ControlLaw, space: Mapping | None = None, source: str = "--space"
                 ) -> tuple[list[Dim], dict[str, float]]:
    """The searched gains of ``law`` and the gains fixed by ``space``.

    Parameters
    ----------
    law : ControlLaw
    space : mapping, optional
        Overrides: ``gain = {low = .., high = .., log = ..}`` (searched; ``log`` defaults to the
        declared one), ``gain = number`` (fixed at that value) or ``gain = false`` (not searched:
        the scenario's value). Gains it does not name keep their declared range.
    source : str
        Where ``space`` came from, for error messages.

    Raises
    ------
    ScenarioError
        Unknown gain, a range that is empty, inverted, outside the gain's allowed values, or on a
        log scale through zero.
    """
    params = {p.name: p for p in law.params}
    space = dict(space or {})
    for k in space:
        if k not in params:
            raise ScenarioError(f"not a gain of {law.label}; expected one of {sorted(params)}",
                                source, f"{law.key}.{k}")
    dims, fixed = [], {}
    for p in law.params:
        fld = f"{law.key}.{p.name}"
        spec = space.get(p.name, None if p.tune is None else {})
        if spec is None or spec is False:
            continue
        if isinstance(spec, int | float) and not isinstance(spec, bool):
            if not p.ok(float(spec)):
                raise ScenarioError(f"expected a value in {p.describe_range()} ({p.doc}), got "
                                    f"{float(spec):g}", source, fld)
            fixed[p.name] = float(spec)
            continue
        if not isinstance(spec, Mapping):
            raise ScenarioError("expected {low = .., high = .., log = ..}, a number or false",
                                source, fld)
        for k in spec:
            if k not in ("low", "high", "log"):
                raise ScenarioError("unknown key; expected low, high, log", source, f"{fld}.{k}")
        if p.tune is None and not ("low" in spec and "high" in spec):
            raise ScenarioError("this gain has no declared range: give low and high", source,
                                fld)
        low = spec.get("low", p.tune[0] if p.tune else None)
        high = spec.get("high", p.tune[1] if p.tune else None)
        log = spec.get("log", p.log)
        for k, v in (("low", low), ("high", high)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ScenarioError("expected a finite number", source, f"{fld}.{k}")
        if not isinstance(log, bool):
            raise ScenarioError("expected true or false", source, f"{fld}.log")
        low, high = float(low), float(high)
        if not low < high:
            raise ScenarioError(f"empty or inverted range [{low:g}, {high:g}]", source, fld)
        if not (p.ok(low) and p.ok(high)):
            raise ScenarioError(f"range [{low:g}, {high:g}] leaves the allowed values "
                                f"{p.describe_range()} ({p.doc})", source, fld)
        if log and low <= 0:
            raise ScenarioError(f"a log-scale range needs low > 0, got {low:g}", source, fld)
        dims.append(Dim(p.name, low, high, log))
    if not dims:
        raise ScenarioError(f"nothing to search: every gain of {law.label} is fixed", source,
                            law.key)
    return dims, fixed


def load_space(path: str | Path, law: ControlLaw) -> dict:
    """Read a search-space TOML file for ``law``.

    The file holds either the overrides directly (``xi1 = {low = 1, high = 500}``) or one table
    per law (``[biftsmc]``), so that one file serves :func:`compare_tuned`.
    """
    from .controllers import REGISTRY
    from .scenarios.loader import _read_toml

    doc = _read_toml(Path(path), str(path))
    if any(k in REGISTRY for k in doc):
        for k in doc:
            if k not in REGISTRY:
                raise ScenarioError(f"expected tables named after laws {sorted(REGISTRY)}",
                                    str(path), k)
        doc = doc.get(law.key, {})
    search_space(law, doc, str(path))  # validate here, naming the file
    return doc


def parse_budget(text: str | Mapping | None) -> dict[str, float]:
    """``"tau_max=100,tv_tau=500"`` (or a mapping) → ``{"tau_max": 100.0, "tv_tau": 500.0}``."""
    if text is None:
        return {}
    if isinstance(text, Mapping):
        items = list(text.items())
    else:
        items = []
        for part in filter(None, (s.strip() for s in str(text).split(","))):
            k, eq, v = part.partition("=")
            if not eq:
                raise ScenarioError(f"expected KEY=VALUE, got {part!r}", "--budget")
            items.append((k.strip(), v.strip()))
    out = {}
    for k, v in items:
        if k not in BUDGET_KEYS:
            raise ScenarioError(f"unknown budget key; expected one of {list(BUDGET_KEYS)}",
                                "--budget", k)
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ScenarioError(f"expected a number, got {v!r}", "--budget", k) from None
        if not (math.isfinite(x) and x > 0):
            raise ScenarioError(f"expected a number > 0, got {x:g}", "--budget", k)
        out[k] = x
    return out


# ---- one trial ---------------------------------------------------------------------------------

@dataclass
class Evaluation:
    """What one set of gains scored.

    Attributes
    ----------
    outcome : str
        ``ok`` (full run, budget met), ``over_budget``, ``lost``, ``diverged``, or one of these
        with ``prefix:`` in front when the prefix already decided it (the run was stopped there).
    value : float
        The objective (``nan`` when stopped early or diverged).
    constraints : list of float
        ``[torque, tv_tau, status]``, each met when ``≤ 0``.
    tv_tau : float
    metrics : dict
        Every ``metrics.csv`` column of the nominal (first) run, when it ran in full.
    seconds_prefix, seconds_full : float
        Wall time spent in the prefix and in the full runs.
    """

    outcome: str
    value: float
    constraints: list[float]
    tv_tau: float = math.nan
    metrics: dict = field(default_factory=dict)
    seconds_prefix: float = 0.0
    seconds_full: float = 0.0

    @property
    def feasible(self) -> bool:
        """All constraints met."""
        return all(c <= 0 for c in self.constraints)

    @property
    def stopped_early(self) -> bool:
        """The prefix decided the trial."""
        return self.outcome.startswith("prefix:")


class Problem:
    """One law on one scenario file, with its objective, budget and common draws.

    Parameters
    ----------
    path : path
        Scenario file.
    law : str
        Law key; the file must configure it.
    objective : {"e_joint", "e_task"}
    budget : mapping
        ``tau_max`` and/or ``tv_tau`` (see :func:`parse_budget`).
    robust : int, optional
        Number of draws of the file's ``[random]`` table to score (their 95th percentile).
    seed : int
        Seed of those draws.
    prune : bool
        Simulate a prefix first and stop trials it proves infeasible.
    """

    def __init__(self, path: str | Path, law: str, objective: str = "e_joint",
                 budget: Mapping | None = None, robust: int | None = None, seed: int = 0,
                 prune: bool = True):
        from .scenarios import load_scenarios
        from .scenarios.loader import _read_toml

        self.path = Path(path)
        self.text = self.path.read_text(encoding="utf-8") if self.path.is_file() else ""
        doc = _read_toml(self.path, str(self.path))
        self.doc = doc
        self.law = get_law(law, "--law", str(law))
        ctrl = doc.get("controllers", {})
        if self.law.key not in ctrl:
            raise ScenarioError(f"law {self.law.key!r} is not configured by {self.path}; it "
                                f"has {sorted(ctrl)}", "--law")
        if objective not in OBJECTIVES:
            raise ScenarioError(f"expected one of {list(OBJECTIVES)}, got {objective!r}",
                                "--objective")
        self.objective = objective
        self.budget = parse_budget(budget)
        self.base = next(sc for sc in load_scenarios(self.path) if sc.law.key == self.law.key)
        if objective == "e_task" and self.base.plant.model.fk is None:
            raise ScenarioError("this robot has no task-space position; use e_joint",
                                "--objective")
        self.robust = robust
        self.seed = int(seed)
        self.prune = prune
        self.scenarios = [self.base]
        if robust is not None:
            self.scenarios = self._draws(int(robust))
        lim = self.budget.get("tau_max")
        if lim is None:
            _, lim = run_fields(None, self.base.plant.model)
        self.tau_limit = None if lim is None else np.broadcast_to(np.asarray(lim, float),
                                                                  (self.base.n,))

    def _draws(self, runs: int) -> list:
        from .montecarlo import apply_draw, draw, parse_random

        if runs < 1:
            raise ScenarioError(f"expected a number of draws >= 1, got {runs}", "--robust")
        if "random" not in self.doc:
            raise ScenarioError("--robust needs a [random] table in the scenario", str(self.path),
                                "random")
        n_sines = self.base.plant.disturbance.amplitude.shape[0]
        entries = parse_random(self.doc["random"], self.base.n, n_sines, str(self.path))
        out = []
        for r in range(runs):
            values, noise_seed = draw(entries, self.seed, r)
            out.append(apply_draw(self.base, values, noise_seed, {}))
        return out

    @property
    def digest(self) -> str:
        """Hash of the scenario text (a resumed study must tune the same file)."""
        return hashlib.sha1(self.text.encode()).hexdigest()[:16]

    def gains(self, values: Mapping[str, float]) -> dict:
        """The scenario's gains with ``values`` substituted (what a trial runs)."""
        return {**self.base.gains_input, **{k: float(v) for k, v in values.items()}}

    def error(self, res) -> float:
        """The objective of one run: RMS over joints (or task coordinates) of Eq. (51)."""
        rms = res.rms_errors()
        if self.objective == "e_task":
            vals = [rms[f"e_{lab}"] for lab in res.task_labels]
        else:
            vals = [rms[f"e_{i + 1}"] for i in range(res.n)]
        return float(np.sqrt(np.mean(np.square(vals))))

    def _constraints(self, peak: np.ndarray, tv: float, status: str) -> list[float]:
        c_tau = -1.0 if self.tau_limit is None else float(np.max(peak / self.tau_limit) - 1.0)
        tv_b = self.budget.get("tv_tau")
        c_tv = -1.0 if tv_b is None else float(tv / tv_b - 1.0)
        return [c_tau, c_tv, 0.0 if status == "ok" else 1.0]

    def _prefix(self, sc) -> tuple[list[float], str] | None:
        """Constraints of the first :data:`PREFIX` of ``sc``'s run; ``None`` if it proves
        nothing (all met so far)."""
        from .simulator import simulate

        opt = sc.sim
        steps = max(2, int(round(PREFIX * opt.t_end / opt.dt)))
        t_pre = steps * opt.dt
        if t_pre >= opt.t_end:
            return None
        w0, w1 = sc.window
        # the full run's window cut at the prefix's end (run_status scores a prefix that misses
        # it whole): not with_sim, whose window must fit
        short = replace(sc, sim=replace(sc.sim, t_end=t_pre),
                        window=(min(w0, t_pre), min(w1, t_pre)))
        try:
            res = simulate(short)
        except SimulationDiverged:
            return [0.0, 0.0, 1.0], "diverged"
        status, _ = run_fields(res, sc.plant.model)
        peak = np.max(np.abs(res.tau), axis=0)
        m = (res.t >= w0 - 1e-9) & (res.t <= w1 + 1e-9)
        tv = float(np.abs(np.diff(res.tau[m], axis=0)).sum()) if m.sum() >= 2 else 0.0
        cons = self._constraints(peak, tv, status)
        if all(c <= 0 for c in cons):
            return None
        return cons, ("lost" if status != "ok" else "over_budget")

    def evaluate(self, values: Mapping[str, float]) -> Evaluation:
        """Run the trial ``values`` (gain name → value) and score it."""
        from .simulator import simulate

        gains = self.gains(values)
        scs = [sc.with_gains(**gains) for sc in self.scenarios]
        t_pre = 0.0
        if self.prune:
            t0 = time.perf_counter()
            early = self._prefix(scs[0])
            t_pre = time.perf_counter() - t0
            if early is not None:
                return Evaluation(f"prefix:{early[1]}", math.nan, early[0], seconds_prefix=t_pre)
        t0 = time.perf_counter()
        errs, worst, first = [], None, {}
        tv_all = []
        outcome = "ok"
        for k, sc in enumerate(scs):
            try:
                res = simulate(sc)
            except SimulationDiverged:
                return Evaluation("diverged", math.nan, [0.0, 0.0, 1.0], metrics=first,
                                  seconds_prefix=t_pre, seconds_full=time.perf_counter() - t0)
            status, _ = run_fields(res, sc.plant.model)
            m = res.metrics()
            if k == 0:
                first = m
            peak = np.max(np.abs(res.tau), axis=0)
            cons = self._constraints(peak, m["tv_tau"], status)
            worst = cons if worst is None else [max(a, b) for a, b in zip(worst, cons,
                                                                           strict=True)]
            errs.append(self.error(res))
            tv_all.append(m["tv_tau"])
            if status != "ok":
                outcome = "lost"
            if any(c > 0 for c in cons):
                # one draw over budget already makes the trial infeasible; skip the others
                outcome = outcome if outcome == "lost" else "over_budget"
                if k < len(scs) - 1:
                    outcome = f"draw{k}:{outcome}"
                    break
        q = 95 if self.robust is not None else 50  # one run: the percentile is the value
        value = float(np.percentile(errs, q))
        tv = float(np.percentile(tv_all, q))
        return Evaluation(outcome, value, worst, tv, first, t_pre, time.perf_counter() - t0)


# ---- TOML text of the tuned scenario -------------------------------------------------------------

_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise SmcarmError(f"cannot write the non-finite gain {v!r}")
        return repr(v)  # shortest round-trip form, valid TOML
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise SmcarmError(f"cannot write a gain of type {type(v).__name__}")


def replace_controllers(text: str, controllers: Mapping[str, Mapping]) -> str:
    """Scenario TOML ``text`` whose ``[controllers.*]`` tables are exactly ``controllers``.

    The rest of the file (comments included) is kept as written; the new tables take the place of
    the first old one. The result is parsed back and checked.

    Raises
    ------
    SmcarmError
        The file writes its controllers in a form this editor does not handle (e.g. inline).
    """
    lines = text.splitlines()
    keep, first, inside = [], None, False
    for line in lines:
        m = _HEADER.match(line)
        if m:
            inside = m.group(1).strip() == "controllers" or m.group(1).strip().startswith(
                "controllers.")
            if inside and first is None:
                first = len(keep)
        if not inside:
            keep.append(line)
    block = []
    for key, gains in controllers.items():
        block.append(f"[controllers.{key}]")
        block += [f"{k} = {_toml_value(v)}" for k, v in gains.items()]
        block.append("")
    if first is None:
        first = len(keep)
        block.insert(0, "")
    out = "\n".join(keep[:first] + block + keep[first:]).rstrip("\n") + "\n"
    try:
        got = tomllib.loads(out).get("controllers")
    except tomllib.TOMLDecodeError as err:
        raise SmcarmError(f"could not rewrite the controllers of the scenario: {err}") from None
    want = {k: {g: (list(v) if isinstance(v, tuple) else v) for g, v in d.items()}
            for k, d in controllers.items()}
    if got != want:
        raise SmcarmError("could not rewrite the controllers of the scenario (they are not "
                          "written as [controllers.<law>] tables)")
    return out


# ---- the study ---------------------------------------------------------------------------------

def _optuna():
    try:
        import optuna
    except ImportError:
        raise SmcarmError("tuning needs Optuna: pip install 'smcarm[tune]'") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


def _constraints_of(trial) -> list[float]:
    return list(trial_info(trial).get(_CONSTRAINTS, [1.0]))


def trial_info(trial) -> dict:
    """What smcarm recorded with a trial: ``constraints``, ``outcome``, ``worker``, ``process``
    (host:pid), ``seconds_prefix``, ``seconds_full`` and ``metrics`` (when it ran in full)."""
    return trial.user_attrs.get(TRIAL_ATTR, {})


def open_storage(url: str):
    """Optuna storage for ``url``: ``memory`` (nothing kept: no resume, one worker; the fast
    choice for short studies), ``journal:PATH`` (Optuna's journal file) or an SQLAlchemy URL.

    Raises
    ------
    ScenarioError
        The storage cannot be opened (named as ``--storage``).
    """
    optuna = _optuna()
    if url == "memory":
        return optuna.storages.InMemoryStorage()
    try:
        if url.startswith("journal:"):
            from optuna.storages.journal import JournalFileBackend

            return optuna.storages.JournalStorage(JournalFileBackend(url[len("journal:"):]))
        sqlite = url.startswith("sqlite")
        kw = {"connect_args": {"timeout": 60}} if sqlite else {}
        st = optuna.storages.RDBStorage(url, engine_kwargs=kw, heartbeat_interval=5,
                                        grace_period=20)
        if sqlite:
            _fast_sqlite(st.engine)
        return st
    except Exception as err:  # noqa: BLE001 - any driver error: one line for the user
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ScenarioError(f"cannot open storage {url!r}: {first}", "--storage") from None


def _fast_sqlite(engine) -> None:
    """Write-ahead log, synced at checkpoints: Optuna commits a dozen times per trial and a
    full sync at each costs more than a trial. A commit still reaches the OS before the call
    returns, so a killed process loses nothing (an OS crash may lose the last trials)."""
    from sqlalchemy import event

    def on_connect(dbapi_conn, _record):
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    event.listen(engine, "connect", on_connect)
    engine.dispose()  # connections opened while Optuna created its tables lack the pragmas


def _new_constraint_api() -> bool:
    """Optuna >= 5 takes constraints from ``Trial.set_constraint``; older ones from the
    sampler's ``constraints_func``."""
    return hasattr(_optuna().trial.Trial, "set_constraint")


def _sampler(seed: int, startup: int | None = None):
    optuna = _optuna()
    kw = {} if startup is None else {"n_startup_trials": startup}
    if not _new_constraint_api():
        kw["constraints_func"] = _constraints_of
    return optuna.samplers.TPESampler(seed=seed, **kw)


class _Objective:
    """The callable Optuna runs per trial (picklable plain settings; the problem is rebuilt)."""

    def __init__(self, problem: Problem, dims: Sequence[Dim], fixed: Mapping, pareto: bool,
                 worker: int = 0):
        self.problem, self.dims, self.fixed = problem, list(dims), dict(fixed)
        self.pareto, self.worker = pareto, worker
        self.seconds = 0.0  # time spent simulating (for the overhead measure)

    def __call__(self, trial):
        optuna = _optuna()
        values = {d.name: trial.suggest_float(d.name, d.low, d.high, log=d.log)
                  for d in self.dims}
        values.update(self.fixed)
        ev = self.problem.evaluate(values)
        self.seconds += ev.seconds_prefix + ev.seconds_full
        if _new_constraint_api():
            for name, c in zip(("torque", "tv_tau", "status"), ev.constraints, strict=True):
                trial.set_constraint(name, c)
        # one attribute, one storage write: each write costs about as much as a short trial
        trial.set_user_attr(TRIAL_ATTR, {
            _CONSTRAINTS: ev.constraints, "outcome": ev.outcome, "worker": self.worker,
            "process": _PROCESS, "seconds_prefix": ev.seconds_prefix,
            "seconds_full": ev.seconds_full, "metrics": ev.metrics})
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

    def meta(self, digest: str) -> dict:
        """The study's identity, stored with it and checked on resume."""
        return {"scenario_digest": digest, "law": self.law, "seed": self.seed,
                "objective": self.objective, "budget": self.budget, "robust": self.robust,
                "pareto": self.pareto, "space": self.space}


def _build(s: _Settings, worker: int = 0):
    problem = Problem(s.path, s.law, s.objective, s.budget, s.robust, s.seed, s.prune)
    dims, fixed = search_space(problem.law, s.space)
    return problem, _Objective(problem, dims, fixed, s.pareto, worker)


_COUNTED = ("COMPLETE", "PRUNED")
#: Which machine and process ran a trial (several may share one study).
_PROCESS = f"{socket.gethostname()}:{os.getpid()}"


def _n_done(study) -> int:
    optuna = _optuna()
    states = tuple(getattr(optuna.trial.TrialState, x) for x in _COUNTED)
    return len(study.get_trials(deepcopy=False, states=states))


def _optimize(study, obj: _Objective, total: int, callbacks=()) -> None:
    optuna = _optuna()
    states = tuple(getattr(optuna.trial.TrialState, x) for x in _COUNTED)
    remaining = total - _n_done(study)
    if remaining <= 0:
        return
    stop = optuna.study.MaxTrialsCallback(total, states=states)
    study.optimize(obj, n_trials=remaining, callbacks=[stop, *callbacks], catch=())


def _worker_main(s: _Settings, worker: int, barrier) -> None:
    """Body of an extra worker process (``workers > 1``)."""
    optuna = _optuna()
    _, obj = _build(s, worker)
    study = optuna.load_study(study_name=s.study_name, storage=open_storage(s.storage),
                              sampler=_sampler(s.seed + worker))
    barrier.wait(120)
    _optimize(study, obj, s.trials)


@dataclass
class TuneResult:
    """The outcome of :func:`tune`.

    Attributes
    ----------
    law : ControlLaw
    study : optuna.Study
    problem : Problem
    best_gains : dict or None
        The complete gains table of the best feasible trial (``None``: no trial met the budget).
    best_value : float or None
        Its objective.
    best_trial : int or None
        Its number.
    best_metrics : dict
        Its ``metrics.csv`` columns (nominal run).
    rows : list of dict
        One row per trial (the content of ``trials.csv``).
    seconds : float
        Wall time of the optimisation in this process.
    """

    law: ControlLaw
    study: object
    problem: Problem
    best_gains: dict | None
    best_value: float | None
    best_trial: int | None
    best_metrics: dict
    rows: list[dict]
    seconds: float = 0.0

    @property
    def feasible(self) -> bool:
        """At least one trial met the budget."""
        return self.best_gains is not None

    def pruning_summary(self) -> dict[str, float]:
        """Measured effect of prefix pruning: trials stopped, time the prefixes cost, and time
        saved (for each stopped trial, the median full-run time of this study minus its
        prefix), all in seconds."""
        full = [r["seconds_full"] for r in self.rows if r["seconds_full"] > 0
                and not str(r["outcome"]).startswith("draw")]
        med = float(np.median(full)) if full else math.nan
        stopped = [r for r in self.rows if str(r["outcome"]).startswith("prefix:")]
        prefix_cost = sum(r["seconds_prefix"] for r in self.rows)
        saved = sum(med - r["seconds_prefix"] for r in stopped) if full else math.nan
        spent = sum(r["seconds_prefix"] + r["seconds_full"] for r in self.rows)
        return {"trials": len(self.rows), "stopped": len(stopped), "median_full_s": med,
                "prefix_s": prefix_cost, "saved_s": saved,
                "net_saved_s": saved - sum(r["seconds_prefix"] for r in self.rows
                                           if not str(r["outcome"]).startswith("prefix:")),
                "simulated_s": spent}

    # -- figures (Matplotlib's object API: no global state) --

    def plot_convergence(self, path=None):
        """Objective of every trial and the best feasible value so far."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(7, 4), layout="constrained")
        ax = fig.add_subplot()
        xs, ys, feas = [], [], []
        for r in self.rows:
            if r["value"] != "" and math.isfinite(float(r["value"])):
                xs.append(r["number"])
                ys.append(float(r["value"]))
                feas.append(r["feasible"])
        xs, ys, feas = np.array(xs), np.array(ys), np.array(feas, bool)
        if len(xs):
            ax.scatter(xs[feas], ys[feas], s=12, color="tab:blue", label="feasible trial")
            ax.scatter(xs[~feas], ys[~feas], s=12, color="tab:gray", marker="x",
                       label="over budget / lost")
            best, cur = [], math.inf
            for y, f in zip(ys, feas, strict=True):
                cur = min(cur, y) if f else cur
                best.append(cur)
            ax.step(xs, best, where="post", color="tab:red", label="best feasible so far")
            ax.set_yscale("log")
            ax.legend(fontsize=8)
        ax.set_xlabel("trial")
        unit = "m" if self.problem.objective == "e_task" else "rad"
        ax.set_ylabel(f"{self.problem.objective} [{unit}]")
        ax.set_title(f"{self.problem.base.name} / {self.law.label}: convergence")
        return _save(fig, path)

    def importances(self) -> dict[str, float]:
        """Optuna's parameter importances (its default evaluator) on completed trials."""
        optuna = _optuna()
        target = (lambda t: t.values[0]) if self.problem_is_pareto else None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "too few trials": equal shares
                return optuna.importance.get_param_importances(self.study, target=target)
        except (RuntimeError, ValueError):  # no completed trial
            return {}

    @property
    def problem_is_pareto(self) -> bool:
        """The study has two objectives (error, tv_tau)."""
        return len(self.study.directions) > 1

    def plot_importance(self, path=None):
        """Bar chart of :meth:`importances`."""
        from matplotlib.figure import Figure

        imp = self.importances()
        fig = Figure(figsize=(6, 0.4 * max(3, len(imp)) + 1), layout="constrained")
        ax = fig.add_subplot()
        names = list(imp)[::-1]
        ax.barh(names, [imp[k] for k in names], color="tab:blue")
        if not imp:
            ax.text(0.5, 0.5, "too few completed trials", ha="center", transform=ax.transAxes)
        ax.set_xlabel("importance (Optuna, normalised)")
        ax.set_title(f"{self.problem.base.name} / {self.law.label}: parameter importance")
        return _save(fig, path)

    def plot_pareto(self, path=None):
        """Error against tv_tau of every completed trial, the Pareto front of feasible ones."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6, 4.5), layout="constrained")
        ax = fig.add_subplot()
        pts = [(float(r["value"]), float(r["value_tv_tau"]), r["feasible"]) for r in self.rows
               if r.get("value_tv_tau", "") != "" and r["value"] != ""]
        if pts:
            a = np.array(pts)
            f = a[:, 2].astype(bool)
            ax.scatter(a[~f, 1], a[~f, 0], s=12, marker="x", color="tab:gray",
                       label="infeasible")
            ax.scatter(a[f, 1], a[f, 0], s=12, color="tab:blue", label="feasible")
            front = pareto_front(a[f, :2])
            if len(front):
                fr = a[f][front]
                o = np.argsort(fr[:, 1])
                ax.plot(fr[o, 1], fr[o, 0], "o-", color="tab:red", label="Pareto front")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.legend(fontsize=8)
        ax.set_xlabel("tv_tau [N·m]")
        ax.set_ylabel(self.problem.objective)
        ax.set_title(f"{self.problem.base.name} / {self.law.label}: error vs chattering")
        return _save(fig, path)


def pareto_front(points: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated rows of ``points`` (both columns minimised)."""
    pts = np.asarray(points, float)
    keep = []
    for i, p in enumerate(pts):
        dominated = np.any(np.all(pts <= p, axis=1) & np.any(pts < p, axis=1))
        if not dominated:
            keep.append(i)
    return np.array(keep, dtype=int)


def _save(fig, path):
    if path is not None:
        from .outputs import FIGURE_FORMATS, save_figure

        fmt = Path(path).suffix.lstrip(".").lower()
        if fmt in FIGURE_FORMATS:  # atomic, and listed in the output folder's manifest
            save_figure(fig, path, formats=(fmt,), dpi=110)
        else:
            fig.savefig(path, dpi=110)
    return fig


def _rows(study, dims: Sequence[Dim]) -> list[dict]:
    rows = []
    for t in study.get_trials(deepcopy=False):
        info = trial_info(t)
        cons = info.get(_CONSTRAINTS)
        vals = t.values if t.values is not None else []
        m = info.get("metrics", {})
        row = {"number": t.number, "state": t.state.name, "outcome": info.get("outcome", ""),
               "worker": info.get("worker", ""), "process": info.get("process", ""),
            "value": vals[0] if vals else "",
            "feasible": bool(cons is not None and all(c <= 0 for c in cons))}
        if len(study.directions) > 1:
            row["value_tv_tau"] = vals[1] if len(vals) > 1 else ""
        for d in dims:
            row[d.name] = t.params.get(d.name, "")
        names = ("c_torque", "c_tv_tau", "c_status")
        for k, name in enumerate(names):
            row[name] = cons[k] if cons else ""
        for k in ("tau_max", "tv_tau"):
            row[k] = m.get(k, "")
        row["seconds_prefix"] = info.get("seconds_prefix", 0.0)
        row["seconds_full"] = info.get("seconds_full", 0.0)
        rows.append(row)
    return rows


def _csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(list(rows[0]))
        for r in rows:
            # repr: the shortest exact form, so trials.csv gives back the study's values
            w.writerow([repr(v) if isinstance(v, float) else v for v in r.values()])
    return buf.getvalue()


def _best(study, rows: list[dict]) -> int | None:
    """Number of the best feasible trial (lowest error; with two objectives, the lowest error
    on the feasible front)."""
    feas = [r for r in rows if r["state"] == "COMPLETE" and r["feasible"]]
    if not feas:
        return None
    return min(feas, key=lambda r: (float(r["value"]), r["number"]))["number"]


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
         startup_trials: int | None = None, force: bool = False) -> TuneResult:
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
        Output directory: ``study.db`` (default storage), ``trials.csv``, ``best.toml``,
        ``convergence.png``, ``importance.png``, ``pareto.png`` (with ``pareto``), ``tune.json``.
    workers : int
        Processes working on the study (this one plus ``workers - 1`` spawned).
    resume : bool
        Continue the study in ``out`` (or ``storage``); required when it exists.
    storage : str, optional
        SQLAlchemy URL (``postgresql://…``) or ``journal:PATH``; default ``sqlite:///out/study.db``.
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
        replaced (the earlier ``study.db`` first), files smcarm did not write are kept.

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
    """
    optuna = _optuna()
    from .scenarios import resolve_path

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
                       clear=("study.db",) if force and default_storage else ()):
        if default_storage:
            record(outp / "study.db")  # before Optuna creates it: listed, so --force removes it
        url = storage or f"sqlite:///{(outp / 'study.db').resolve()}"
        st = open_storage(url)
        name = study_name or f"{problem.base.name}/{problem.law.key}"
        s = _Settings(str(path), problem.law.key, objective, problem.budget, robust, int(seed),
                      prune, dict(space) if space else None, pareto, url, name, trials)
        meta = s.meta(problem.digest)
        exists = name in {x.study_name for x in optuna.get_all_study_summaries(st)}
        directions = ["minimize", "minimize"] if pareto else ["minimize"]
        if exists:
            if not resume:
                raise ScenarioError(f"study {name!r} already exists in {url}; pass --resume to "
                                    "continue it", "--resume")
            old = optuna.load_study(study_name=name, storage=st).user_attrs.get(STUDY_ATTR, {})
            for k, opt in (("scenario_digest", "SCENARIO"), ("law", "--law"), ("seed", "--seed"),
                           ("objective", "--objective"), ("budget", "--budget"),
                           ("robust", "--robust"), ("pareto", "--pareto"), ("space", "--space")):
                if json.dumps(old.get(k), sort_keys=True) != json.dumps(meta[k], sort_keys=True):
                    what = k.replace("_", " ")
                    raise ScenarioError(f"study {name!r} was made with another {what} "
                                        f"({old.get(k)!r}); start a new one in another "
                                        "directory", opt)
        study = optuna.create_study(study_name=name, storage=st, directions=directions,
                                    sampler=_sampler(int(seed), startup_trials),
                                    load_if_exists=True)
        if not exists:
            study.set_user_attr(STUDY_ATTR, meta)
            # trial 0: the scenario's own gains (inside the ranges), so tuning starts from them
            start = {d.name: min(max(float(problem.base.gains_input.get(d.name, d.low)), d.low),
                                 d.high) for d in dims
                     if isinstance(problem.base.gains_input.get(d.name), int | float)}
            if start:
                study.enqueue_trial(start)
        else:
            _fail_left_running(study, url, default_storage)
        obj = _Objective(problem, dims, fixed, pareto, 0)
        t0 = time.perf_counter()
        _run(study, obj, s, workers, progress)
        seconds = time.perf_counter() - t0
        return _finish(study, problem, dims, outp, seconds, obj)


#: What :func:`tune` writes into its folder (checked before the study starts).
TUNE_FILES = ("study.db", "trials.csv", "best.toml", "convergence.png", "importance.png",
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



def _run(study, obj: _Objective, s: _Settings, workers: int, progress: bool) -> None:
    from tqdm import tqdm

    done0 = _n_done(study)
    bar = tqdm(total=s.trials, initial=min(done0, s.trials), unit="trial",
               desc=f"tune {s.law}", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    best = [math.inf]

    def cb(study_, trial):
        cons = trial_info(trial).get(_CONSTRAINTS)
        if trial.values and cons is not None and all(c <= 0 for c in cons):
            best[0] = min(best[0], trial.values[0])
        bar.n = min(_n_done(study_) if workers > 1 else bar.n + 1, s.trials)
        bar.set_postfix_str(f"best {best[0]:.4g}" if math.isfinite(best[0]) else "best -")
        bar.refresh()

    procs = []
    with bar:
        if workers > 1:
            import multiprocessing as mp

            # an enqueued trial (trial 0, the scenario's gains) is run here first: two processes
            # on SQLite can both pop the same waiting trial (no row locks), and the second then
            # fails to tell it ("Cannot tell a COMPLETE trial")
            waiting = _optuna().trial.TrialState.WAITING
            if study.get_trials(deepcopy=False, states=(waiting,)):
                _optimize(study, obj, min(s.trials, _n_done(study) + 1), [cb])

            ctx = mp.get_context("spawn")
            barrier = ctx.Barrier(workers)
            procs = [ctx.Process(target=_worker_main, args=(s, k, barrier), daemon=True)
                     for k in range(1, workers)]
            for p in procs:
                p.start()
            barrier.wait(120)  # start together, so every process takes its share
        _optimize(study, obj, s.trials, [cb])
        for p in procs:
            p.join()
    bad = [p.exitcode for p in procs if p.exitcode != 0]
    if bad:
        from .errors import WorkerDied  # exit status 4, as a Monte Carlo worker

        raise WorkerDied(f"{len(bad)} tuning worker process(es) failed (exit {bad[0]}); the "
                         "study is kept: --resume continues it")


def _finish(study, problem: Problem, dims, outp: Path, seconds: float, obj) -> TuneResult:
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
        write_text_atomic(outp / "best.toml",
                          head + replace_controllers(text, {problem.law.key: best_gains}))
    res = TuneResult(problem.law, study, problem, best_gains, best_value, num, best_metrics,
                     rows, seconds)
    res.plot_convergence(outp / "convergence.png")
    res.plot_importance(outp / "importance.png")
    if res.problem_is_pareto:
        res.plot_pareto(outp / "pareto.png")
    summary = {"law": problem.law.key, "best_trial": num, "best_value": best_value,
               "best_gains": best_gains, "best_metrics": best_metrics,
               "pruning": res.pruning_summary(), "seconds": seconds}
    write_text_atomic(outp / "tune.json", json.dumps(summary, indent=1, default=str) + "\n")
    if num is None:
        raise NoFeasibleTrial(f"no trial of study {study.study_name!r} met the budget "
                              f"({len(rows)} trials); the study is kept in {outp}", res)
    return res


# ---- every law, same effort ------------------------------------------------------------------

def _full(problem: Problem) -> Evaluation:
    """The scenario's own gains scored like a trial (full run, no pruning)."""
    saved = problem.prune
    problem.prune = False
    try:
        return problem.evaluate({})
    finally:
        problem.prune = saved


def compare_tuned(scenario: str | Path, trials: int, seed: int = 0, out: str | Path = "compare",
                  budget: Mapping | str | None = None, objective: str = "e_joint",
                  workers: int = 1, robust: int | None = None, space: str | Path | None = None,
                  progress: bool = False, laws: Sequence[str] | None = None,
                  resume: bool = False, force: bool = False) -> dict:
    """Tune every law of a scenario file with the same budget and trial count; write a report.

    Writes ``out/<law>/`` (one :func:`tune` output each), ``out/compare.csv`` (scenario gains and
    tuned gains of each law: objective, peak torque, tv_tau, status), ``out/report.md`` and
    ``out/best.toml`` (the scenario with every law that met the budget at its tuned gains).
    ``resume`` continues the studies of an earlier ``compare`` in ``out``; ``force`` starts them
    again there (as :func:`tune`).

    Returns
    -------
    dict
        ``{"rows": table rows, "results": {law: TuneResult or None}}``.

    Raises
    ------
    NoFeasibleTrial
        No law met the budget (everything is written first).
    """
    from .scenarios import resolve_path
    from .scenarios.loader import _read_toml

    path = resolve_path(str(scenario))
    doc = _read_toml(path, str(path))
    keys = list(laws or doc.get("controllers", {}))
    bud = parse_budget(budget)
    outp = Path(out)
    _check_study_folder(outp, "compare", resume, force)
    with output_folder(outp, force=force, fresh=not resume, kind="compare",
                       claims=("compare.csv", "best.toml", "report.md")):
        results: dict[str, TuneResult | None] = {}
        rows = []
        for key in keys:
            problem = Problem(path, key, objective, bud, robust, seed)
            paper = _full(problem)
            try:
                res = tune(path, key, trials, seed, outp / key, workers=workers,
                           resume=resume, force=force, objective=objective, budget=bud,
                           robust=robust, space=space, progress=progress)
            except NoFeasibleTrial as err:
                res = err.result
                results[key] = None
            else:
                results[key] = res
            for kind, ev_val, gains, m, ok in (
                    ("scenario", paper.value, problem.base.gains_input, paper.metrics,
                     paper.feasible),
                    ("tuned", res.best_value if res and res.feasible else math.nan,
                     res.best_gains if res and res.feasible else None,
                     res.best_metrics if res and res.feasible else {}, bool(res and res.feasible))):
                rows.append({"law": problem.law.label, "gains": kind,
                             objective: ev_val, "tau_max": m.get("tau_max", math.nan),
                             "tv_tau": m.get("tv_tau", math.nan),
                             "status": ("meets budget" if ok else
                                        (paper.outcome if kind == "scenario" else
                                         "no trial met the budget")),
                             "values": gains})
        write_text_atomic(outp / "compare.csv", _csv([{k: v for k, v in r.items() if k != "values"}
                                                       for r in rows]))
        tuned = {k: r.best_gains for k, r in results.items() if r is not None}
        if tuned:
            text = path.read_text(encoding="utf-8")
            write_text_atomic(outp / "best.toml",
                              "# Tuned by smcarm compare --tuned (laws that met the budget)\n"
                              + replace_controllers(text, tuned))
        _report(outp / "report.md", doc.get("name", path.stem), rows, bud, trials, seed, objective,
                robust)
        if not tuned:
            raise NoFeasibleTrial(f"no law met the budget on {path}; the studies are kept in "
                                  f"{outp}")
        return {"rows": rows, "results": results}


def _fmt(v) -> str:
    if isinstance(v, float):
        return "—" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def _report(path: Path, name: str, rows: list[dict], budget: dict, trials: int, seed: int,
            objective: str, robust: int | None) -> None:
    bud = ", ".join(f"{k} ≤ {v:g} N·m" for k, v in budget.items()) or "none (status only)"
    lines = [f"# {name}: every law tuned with the same effort", "",
             f"Budget: {bud}. Trials per law: {trials} (Optuna TPE, seed {seed}; trial 0 = the "
             f"scenario's gains). Objective: {objective}"
             + (f", 95th percentile over {robust} draws" if robust else "") + ".", "",
             f"| law | gains | {objective} | tau_max [N·m] | tv_tau [N·m] | status |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['law']} | {r['gains']} | {_fmt(r[objective])} | "
                     f"{_fmt(r['tau_max'])} | {_fmt(r['tv_tau'])} | {r['status']} |")
    lines += ["", "## Gains", ""]
    for r in rows:
        if r["values"]:
            g = ", ".join(f"{k} = {_fmt(float(v)) if isinstance(v, int | float) else v}"
                          for k, v in r["values"].items())
            lines.append(f"- {r['law']} ({r['gains']}): {g}")
    write_text_atomic(path, "\n".join(lines) + "\n")

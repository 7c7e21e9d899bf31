"""A bench suite: a versioned TOML file of scenarios, each run under a list of conditions (a
track = one scenario under one condition), and the scenario document of one law on one track.

The shipped default suite is ``suites/default.toml`` (``load_suite()``); docs/bench.md describes
the format. Everything a score depends on is in the suite file or in the scoring rules
(:data:`smcarm.studies.bench.scoring.RULES`), and both carry a version.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from smcarm.errors import ScenarioError

#: The conditions a suite may name, in their order in a report.
CONDITIONS = ("ideal", "deployed", "montecarlo")
#: Robustness conditions (success rate per condition), in report order.
ROBUSTNESS = ("model_error", "noise", "delay", "disturbance")

# ---- the protocol of rules 2 (docs/bench.md): what every suite gets unless it overrides it --

#: The deployed condition of every suite (docs/deployment.md): a one-sample delay, 17-bit
#: encoders, sensor noise, Levant-estimated acceleration and conditional anti-windup. A suite's
#: ``[conditions.deployed.deployment]`` overrides single keys; the report prints the result.
DEPLOYED = {"delay_samples": 1, "counts_per_rev": 131072, "noise_q": 1e-5, "noise_dq": 1e-3,
            "acceleration": "levant", "levant_L": 20.0, "anti_windup": "conditional"}
#: The acceleration estimate of every track: no law reads the plant's exact q̈ (which carries
#: the disturbance and the model error), so every law has the same information.
ESTIMATOR = {"acceleration": "levant", "levant_L": 20.0}
#: Held-out scoring: every scoring run starts from an initial offset ~ N(0, σ²) per joint [rad]
#: drawn with the scoring seed, never the tuning run's own start.
HELDOUT_OFFSET = 0.002
#: The graded levels of each robustness condition (RealAIGym: a success rate per level).
#: ``model_error``: the nominal scale × the level (the file's per-link error kept);
#: ``noise``: the deployed condition's sensor noise × the level; ``delay``: that many samples of
#: delay; ``disturbance``: every disturbance sine's amplitude × the level.
ROBUSTNESS_LEVELS = {"model_error": (0.9, 0.8, 0.7, 0.6, 0.5),
                     "noise": (1.0, 3.0, 10.0, 30.0, 100.0),
                     "delay": (1, 2, 3, 4, 6),
                     "disturbance": (1.5, 2.0, 3.0, 4.0, 6.0)}
#: Fewest levels a robustness condition may have.
MIN_LEVELS = 5


def startup_trials(dims: int) -> int:
    """Random trials before TPE models the study, for ``dims`` tuned gains: ``2 dims + 2``
    (at least 4), so that the sampler's first split into good and bad trials sees about two
    points per dimension."""
    return max(4, 2 * int(dims) + 2)
SUITES_DIR = Path(__file__).resolve().parent / "suites"
DEFAULT_SUITE = "default"

_TOP = {"suite", "version", "description", "tuning", "scoring", "quick", "simulation",
        "conditions", "robustness", "start", "scenario"}
_TUNING = {"trials", "seeds", "draws", "objective"}
_SCORING = {"seed", "draws", "robustness_draws", "dt_check_tol", "heldout_offset"}
_QUICK = {"trials", "seeds", "tune_draws", "draws", "robustness_draws", "t_end"}
_SCEN = {"name", "file", "conditions", "budget", "deployed", "simulation", "metrics", "quick",
         "random"}
_COND = {"simulation", "deployment", "random"}


@dataclass(frozen=True)
class Track:
    """One scenario under one condition.

    Attributes
    ----------
    name : str
        ``<scenario name>/<condition>`` (also its folder, with ``/`` as ``-``).
    scenario : str
        The suite's name for the scenario.
    file : Path
        The scenario file.
    condition : str
        One of :data:`CONDITIONS`.
    budget : dict
        ``tau_max`` [N·m] and/or ``tv_tau`` [N·m] of every law's tuning on this track:
        ``tv_tau`` is the suite's per-second ``tv_rate`` × the metric window's length.
    tv_rate : float or None
        The chattering budget per second of the window [N·m/s].
    torque_limit : list of float or None
        The actuator limit that applies on the track [N·m per joint]: the deployed condition's
        ``torque_limit``, else the robot's own (URDF effort), else ``None``.
    simulation, metrics, deployment : dict
        Overrides of the scenario's tables.
    random : dict or None
        The ``[random]`` table (absolute values) of a Monte Carlo track.
    """

    name: str
    scenario: str
    file: Path
    condition: str
    budget: dict
    simulation: dict
    metrics: dict
    deployment: dict
    random: dict | None
    tv_rate: float | None = None
    torque_limit: list | None = None
    index: int = 0  # of its [[scenario]] table in the suite file

    @property
    def window(self) -> float:
        """Length of the metric window [s]."""
        w0, w1 = self.metrics["window"]
        return float(w1) - float(w0)

    @property
    def folder(self) -> str:
        """Folder name of the track in the output."""
        return self.name.replace("/", "-")


@dataclass(frozen=True)
class Suite:
    """A loaded bench suite (see docs/bench.md)."""

    name: str
    version: int
    description: str
    source: str
    text: str
    trials: int
    seeds: tuple[int, ...]
    tune_draws: int
    objective: str
    score_seed: int
    draws: int
    robustness_draws: int
    dt_check_tol: float
    robustness: dict
    start: dict
    tracks: tuple[Track, ...]
    quick: bool = False
    overrides: dict = field(default_factory=dict)
    heldout_offset: float = HELDOUT_OFFSET
    #: The scenarios a partial suite keeps (``--scenarios``), in the file's order; empty: all.
    #: Every (track, law) pair's files are those of the whole suite (they name the suite by
    #: :attr:`name`), so that partial boards merge into the whole one; the board says
    #: :attr:`title`.
    scenarios: tuple[str, ...] = ()

    @property
    def title(self) -> str:
        """The suite's name on its board: :attr:`name`, and the scenarios a partial suite
        keeps (``smcarm-default[2r-case1+2r-case2]``)."""
        return self.name + (f"[{'+'.join(self.scenarios)}]" if self.scenarios else "")

    @property
    def robustness_seeds(self) -> dict[str, int]:
        """The draw seed of each robustness condition (every level shares it: common random
        numbers across the levels)."""
        return {c: self.score_seed + 1 + i for i, c in enumerate(self.robustness)}

    @property
    def reserved_seeds(self) -> set[int]:
        """Seeds that scoring and robustness draw with: no tuning seed may be one of them."""
        return {self.score_seed, *self.robustness_seeds.values()}

    @property
    def digest(self) -> str:
        """Hash of the suite file's text (with the reductions and overrides applied)."""
        extra = repr(sorted(self.overrides.items())) + repr(self.quick)
        if self.scenarios:  # (a full suite's digest is the one it always had)
            extra += repr(self.scenarios)
        return hashlib.sha1((self.text + extra).encode()).hexdigest()[:16]

    def track_draws(self, track: Track) -> int:
        """Scoring draws per tuning seed on ``track``: every track's scoring runs are held out
        (a drawn initial offset at least), so every track has the suite's draws."""
        return self.draws


def _check_keys(tab, allowed, source: str, where: str) -> None:
    if not isinstance(tab, Mapping):
        raise ScenarioError("expected a table", source, where or None)
    for k in tab:
        if k not in allowed:
            raise ScenarioError(f"unknown key; expected one of {sorted(allowed)}", source,
                                f"{where}.{k}" if where else k)


def _int(tab: Mapping, key: str, default, source: str, where: str, lo: int = 1) -> int:
    v = tab.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ScenarioError(f"expected an integer >= {lo}, got {v!r}", source, f"{where}.{key}")
    return v


def suite_path(source: str | Path | None) -> Path:
    """The file of a suite: a path, or the name of a shipped one (``"default"``)."""
    if source is None:
        return SUITES_DIR / f"{DEFAULT_SUITE}.toml"
    p = Path(source)
    if p.exists():
        return p
    shipped = SUITES_DIR / f"{str(source).removesuffix('.toml')}.toml"
    if shipped.is_file():
        return shipped
    names = sorted(q.stem for q in SUITES_DIR.glob("*.toml"))
    raise ScenarioError(f"file not found, and no shipped suite of that name; shipped: {names}",
                        str(source))


def load_suite(source: str | Path | None = None, quick: bool = False, trials: int | None = None,
               draws: int | None = None, scenarios: Sequence[str] | None = None) -> Suite:
    """Read and check a suite file.

    Parameters
    ----------
    source : path or str, optional
        Suite file, or the name of a shipped suite; default the shipped ``default`` suite.
    quick : bool
        The suite's ``[quick]`` reduction: its scenarios marked ``quick = true`` (else the
        first), with fewer trials, seeds, draws and a shorter run.
    trials, draws : int, optional
        Override the suite's trials per study, and its draws (tuning and scoring alike).
    scenarios : sequence of str, optional
        A partial suite: only these ``[[scenario]]`` names, every condition of each, under the
        suite's whole protocol. Its :attr:`Suite.title` says so
        (``smcarm-default[2r-case1+2r-case2]``) and so does its digest, so that its board is
        never taken for the whole suite's; its pairs' files are the whole suite's.

    Raises
    ------
    ScenarioError
        Anything wrong in the file, one line naming the file and the field.
    """
    from smcarm.scenario import resolve_path
    from smcarm.scenario.loader import _read_toml
    from smcarm.studies.tuning.space import OBJECTIVES, parse_budget

    path = suite_path(source)
    src = str(path)
    doc = _read_toml(path, src)
    _check_keys(doc, _TOP, src, "")
    name = doc.get("suite")
    if not isinstance(name, str) or not name.strip() or "/" in name:
        raise ScenarioError("expected a suite name (a string without '/')", src, "suite")
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ScenarioError(f"expected an integer version >= 1, got {version!r}", src, "version")
    tun = doc.get("tuning", {})
    _check_keys(tun, _TUNING, src, "tuning")
    sco = doc.get("scoring", {})
    _check_keys(sco, _SCORING, src, "scoring")
    n_trials = _int(tun, "trials", 40, src, "tuning")
    seeds = tun.get("seeds", [0, 1, 2])
    if (not isinstance(seeds, list) or not seeds or len(set(seeds)) != len(seeds)
            or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds)):
        raise ScenarioError(f"expected a list of distinct integers >= 0, got {seeds!r}", src,
                            "tuning.seeds")
    tune_draws = _int(tun, "draws", 8, src, "tuning")
    objective = tun.get("objective", "e_joint")
    if objective not in OBJECTIVES:
        raise ScenarioError(f"expected one of {list(OBJECTIVES)}, got {objective!r}", src,
                            "tuning.objective")
    score_seed = _int(sco, "seed", 1000, src, "scoring", lo=0)
    n_draws = _int(sco, "draws", 8, src, "scoring")
    rob_draws = _int(sco, "robustness_draws", 4, src, "scoring")
    tol = sco.get("dt_check_tol", 0.1)
    if isinstance(tol, bool) or not isinstance(tol, int | float) or not (0 < tol < math.inf):
        raise ScenarioError(f"expected a number > 0, got {tol!r}", src, "scoring.dt_check_tol")
    held = sco.get("heldout_offset", HELDOUT_OFFSET)
    if isinstance(held, bool) or not isinstance(held, int | float) or not (0 < held < 0.1):
        raise ScenarioError(f"expected a standard deviation in (0, 0.1) rad, got {held!r}", src,
                            "scoring.heldout_offset")
    qk = doc.get("quick", {})
    _check_keys(qk, _QUICK, src, "quick")
    sim_all = doc.get("simulation", {})
    _check_keys(sim_all, {"control_period", "dt", "t_end", "method"}, src, "simulation")
    conds = doc.get("conditions", {})
    _check_keys(conds, set(CONDITIONS), src, "conditions")
    for c, tab in conds.items():
        _check_keys(tab, _COND, src, f"conditions.{c}")
    rob_doc = doc.get("robustness", {})
    _check_keys(rob_doc, set(ROBUSTNESS), src, "robustness")
    rob = {}
    for c in ROBUSTNESS:
        tab = rob_doc.get(c, {})
        if not isinstance(tab, Mapping):
            raise ScenarioError("expected a table", src, f"robustness.{c}")
        if "random" in tab or "deployment" in tab:
            raise ScenarioError("rules 2 grade each robustness condition over levels: give "
                                f"levels = [...] (at least {MIN_LEVELS}; docs/bench.md)", src,
                                f"robustness.{c}")
        _check_keys(tab, {"levels"}, src, f"robustness.{c}")
        levels = tab.get("levels", list(ROBUSTNESS_LEVELS[c]))
        integer = c == "delay"
        if (not isinstance(levels, list) or len(levels) < MIN_LEVELS
                or len(set(levels)) != len(levels)
                or any(isinstance(x, bool) or not isinstance(x, int if integer else int | float)
                       or not (0 < x < math.inf) for x in levels)
                or (c == "model_error" and any(x >= 1.5 for x in levels))):
            what = ("distinct whole numbers of samples >= 1" if integer else
                    "distinct factors in (0, 1.5)" if c == "model_error" else
                    "distinct factors > 0")
            raise ScenarioError(f"expected at least {MIN_LEVELS} {what}, got {levels!r}", src,
                                f"robustness.{c}.levels")
        rob[c] = tuple(levels)
    start = doc.get("start", {})
    if not isinstance(start, Mapping) or any(not isinstance(v, Mapping) for v in start.values()):
        raise ScenarioError("expected one table of gains per law ([start.<law>])", src, "start")

    scen = doc.get("scenario")
    if not isinstance(scen, list) or not scen:
        raise ScenarioError("expected at least one [[scenario]] table", src, "scenario")
    keep: tuple[str, ...] = ()
    if scenarios is not None:
        scen, keep = _selected(scen, scenarios, src)
    if quick:
        marked = [s for s in scen if isinstance(s, Mapping) and s.get("quick") is True]
        scen = marked or scen[:1]
        n_trials = _int(qk, "trials", 4, src, "quick")
        seeds = seeds[:_int(qk, "seeds", 2, src, "quick")]
        tune_draws = _int(qk, "tune_draws", 2, src, "quick")
        n_draws = _int(qk, "draws", 3, src, "quick")
        rob_draws = _int(qk, "robustness_draws", 2, src, "quick")
    overrides = {}
    if trials is not None:
        if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
            raise ScenarioError(f"expected a number of trials >= 1, got {trials!r}", "--trials")
        n_trials = overrides["trials"] = trials
    if draws is not None:
        if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
            raise ScenarioError(f"expected a number of draws >= 1, got {draws!r}", "--draws")
        n_draws = tune_draws = overrides["draws"] = draws

    reserved = {score_seed: "the scoring seed"}
    for i, c in enumerate(rob):
        reserved[score_seed + 1 + i] = f"the seed of robustness condition {c!r}"
    for sd in seeds:
        if sd in reserved:
            raise ScenarioError(f"tuning seed {sd} is {reserved[sd]} (tuning, scoring and "
                                "robustness draws stay apart; the robustness conditions draw "
                                f"with seeds {score_seed + 1}..{score_seed + len(rob)})", src,
                                "tuning.seeds")

    tracks = []
    names = set()
    all_scen = doc["scenario"]
    for s in scen:
        i = next(k for k, x in enumerate(all_scen) if x is s)
        where = f"scenario[{i}]"
        _check_keys(s, _SCEN, src, where)
        sname = s.get("name")
        if not isinstance(sname, str) or not sname.strip() or "/" in sname:
            raise ScenarioError("expected a name (a string without '/')", src, f"{where}.name")
        if sname in names:
            raise ScenarioError(f"scenario name {sname!r} given twice", src, f"{where}.name")
        names.add(sname)
        f = s.get("file")
        if not isinstance(f, str):
            raise ScenarioError("expected a scenario file or the name of a shipped one", src,
                                f"{where}.file")
        fpath = Path(f)
        if not fpath.is_absolute() and (path.parent / fpath).exists():
            fpath = path.parent / fpath  # relative to the suite file
        try:
            fpath = resolve_path(str(fpath) if fpath.exists() else f)
        except ScenarioError as err:  # a name that is no shipped scenario: the file named
            raise ScenarioError(f"{f}: {err.message}", src, f"{where}.file") from None
        if not fpath.exists():
            raise ScenarioError(f"{f}: file not found (a path is relative to the suite file's "
                                "folder)", src, f"{where}.file")
        budget = s.get("budget", {})
        if not isinstance(budget, Mapping):
            raise ScenarioError("expected a table {tau_max = ..., tv_rate = ...}", src,
                                f"{where}.budget")
        budget = dict(budget)
        if "tv_tau" in budget:
            raise ScenarioError("rules 2 budget chattering per second of the window: give "
                                "tv_rate [N m/s] (tv_tau over the window / its length)", src,
                                f"{where}.budget.tv_tau")
        tv_rate = budget.pop("tv_rate", None)
        if tv_rate is not None and (isinstance(tv_rate, bool)
                                    or not isinstance(tv_rate, int | float)
                                    or not (0 < tv_rate < math.inf)):
            raise ScenarioError(f"expected a number > 0 [N m/s], got {tv_rate!r}", src,
                                f"{where}.budget.tv_rate")
        try:
            budget = parse_budget(budget)
        except ScenarioError as err:
            raise ScenarioError(err.message, src, f"{where}.budget.{err.field or ''}") from None
        cl = s.get("conditions", list(CONDITIONS))
        if not isinstance(cl, list) or not cl or any(c not in CONDITIONS for c in cl):
            raise ScenarioError(f"expected a list among {list(CONDITIONS)}, got {cl!r}", src,
                                f"{where}.conditions")
        for key in ("deployed", "simulation", "metrics", "random"):
            if not isinstance(s.get(key, {}), Mapping):
                raise ScenarioError("expected a table", src, f"{where}.{key}")
        try:
            base = _base(str(fpath))
        except ScenarioError as err:  # the scenario file's own line, after the suite's field
            raise ScenarioError(str(err), src, f"{where}.file") from None
        for c in cl:
            ctab = conds.get(c, {})
            sim = {**sim_all, **ctab.get("simulation", {}), **s.get("simulation", {})}
            met = dict(s.get("metrics", {}))
            if quick:
                t_end = qk.get("t_end", 2.0)
                if isinstance(t_end, bool) or not isinstance(t_end, int | float) or t_end <= 0:
                    raise ScenarioError(f"expected a number > 0, got {t_end!r}", src,
                                        "quick.t_end")
                sim["t_end"] = min(float(t_end), float(sim.get("t_end", base[0]["simulation"]
                                                                 ["t_end"])))
                met["window"] = [min(0.5, sim["t_end"] / 4), sim["t_end"]]
            if "window" not in met:  # the file's window, clipped to a shortened run
                t_end = float(sim.get("t_end", base[0]["simulation"]["t_end"]))
                w0, w1 = base[0]["metrics"]["window"]
                met["window"] = [min(float(w0), t_end), min(float(w1), t_end)]
            # every condition estimates q̈ the same way (rules 2: the same information)
            dep = {**ESTIMATOR, **(DEPLOYED if c == "deployed" else {}),
                   **ctab.get("deployment", {})}
            if c == "deployed":
                dep.update(s.get("deployed", {}))
            lim = dep.get("torque_limit", base[2])
            if c == "deployed" and "torque_limit" not in dep and lim is not None:
                dep["torque_limit"] = lim  # the robot's own limits (URDF effort)
            if dep.get("acceleration") == "plant":
                field_ = (f"{where}.deployed.acceleration" if "acceleration"
                          in s.get("deployed", {}) and c == "deployed"
                          else f"conditions.{c}.deployment.acceleration")
                raise ScenarioError("a ranked track never gives a law the plant's exact q̈ "
                                    "(rules 2: the same information for every law); use "
                                    "\"levant\" or \"filtered_difference\"", src, field_)
            rnd = None
            if c == "montecarlo":
                table = {**ctab.get("random", {}), **s.get("random", {})}
                if not table:
                    raise ScenarioError("a montecarlo condition needs a random table", src,
                                        "conditions.montecarlo.random")
                rnd = resolve_random(table, base[0], src, "conditions.montecarlo.random")
            tbudget = dict(budget)
            w = float(met["window"][1]) - float(met["window"][0])
            if tv_rate is not None and w > 0:
                tbudget["tv_tau"] = float(tv_rate) * w
            tlim = None if lim is None else [float(x) for x in (
                lim if isinstance(lim, list | tuple) else [lim] * len(base[0]["initial"]
                                                                      ["q_offset"]))]
            tracks.append(Track(f"{sname}/{c}", sname, Path(fpath), c, tbudget, sim, met,
                                dep, rnd, None if tv_rate is None else float(tv_rate), tlim, i))
    text = path.read_text(encoding="utf-8")
    return Suite(name + ("-quick" if quick else ""), version, str(doc.get("description", "")),
                 src, text, n_trials, tuple(seeds), tune_draws, objective, score_seed, n_draws,
                 rob_draws, float(tol), rob, {k.lower(): dict(v) for k, v in start.items()},
                 tuple(tracks), quick, overrides, float(held), keep)


def _selected(scen: list, names: Sequence[str], src: str) -> tuple[list, tuple[str, ...]]:
    """The ``[[scenario]]`` tables named, in the file's order, and their names; an unknown,
    repeated or empty selection is refused in one line naming the suite's scenarios."""
    have = [s.get("name") for s in scen if isinstance(s, Mapping)]
    want = [str(n).strip() for n in names]
    bad = [n for n in want if n not in have]
    if not want or bad or len(set(want)) != len(want):
        what = f"unknown {bad}" if bad else ("repeated names" if want else "none given")
        raise ScenarioError(f"expected distinct scenario names of {src} "
                            f"({', '.join(map(str, have))}); {what}", "--scenarios")
    kept = [s for s in scen if isinstance(s, Mapping) and s.get("name") in want]
    return kept, tuple(s["name"] for s in kept)


@functools.lru_cache(maxsize=32)
def _base(path: str) -> tuple[dict, dict, list | None]:
    """The resolved document of a scenario file (its first controller), every controller's
    resolved gains, and the robot's torque limits (or None)."""
    from smcarm.scenario.loader import _read_toml, laws_table, scenarios_from_dict
    from smcarm.scenario.writer import scenario_document

    raw = _read_toml(Path(path), path)
    table = laws_table(raw, path)
    if not raw.get(table):
        # the file's laws never enter the bench (rules 2): a file without any is read
        # with a placeholder law, dropped again below
        raw = {**raw, table: {"ctc": {"kp": 1.0, "kd": 1.0}}}
    scs = scenarios_from_dict(raw, path)
    doc = scenario_document(scs[:1])
    ctrl = scenario_document(scs)["laws"]
    doc.pop("laws", None)
    lim = scs[0].plant.model.torque_limit
    lim = None if lim is None or not all(math.isfinite(x) for x in lim) else [float(x)
                                                                             for x in lim]
    return doc, ctrl, lim


def _lookup(doc: dict, name: str):
    """The scenario document's value of a random quantity (for ``relative = true``)."""
    import re

    m = re.match(r"^plant\.disturbance\.sine\[(\d+)\]\.(amplitude|frequency|phase)$", name)
    if m:
        sines = doc["plant"]["disturbance"].get("sine", [])
        k = int(m.group(1))
        return sines[k][m.group(2)] if k < len(sines) else None
    if name == "nominal.scale":
        return doc["nominal"].get("scale", 1.0)
    head, _, key = name.rpartition(".")
    tab = doc
    for part in head.split("."):
        tab = tab.get(part, {}) if isinstance(tab, Mapping) else {}
    return tab.get(key) if isinstance(tab, Mapping) else None


def resolve_random(table: Mapping, doc: dict, source: str, where: str) -> dict:
    """A ``[random]`` table with its ``relative = true`` entries made absolute: their
    parameters (``low``/``high``, ``mean``/``std``) times the scenario's value (per joint)."""
    out = {}
    for name, spec in table.items():
        if not isinstance(spec, Mapping):
            raise ScenarioError("expected a table {dist = ..., ...}", source, f"{where}.{name}")
        spec = dict(spec)
        rel = spec.pop("relative", False)
        if not isinstance(rel, bool):
            raise ScenarioError("expected true or false", source, f"{where}.{name}.relative")
        if rel:
            if spec.get("dist") not in ("uniform", "normal"):
                raise ScenarioError("relative = true takes a uniform or normal distribution",
                                    source, f"{where}.{name}.dist")
            base = _lookup(doc, name)
            if base is None:
                raise ScenarioError("the scenario has no value of this quantity to scale",
                                    source, f"{where}.{name}")
            vals = base if isinstance(base, list) else [base]
            for k, v in list(spec.items()):
                if k == "dist":
                    continue
                if isinstance(v, bool) or not isinstance(v, int | float):
                    raise ScenarioError("expected a number", source, f"{where}.{name}.{k}")
                spec[k] = [float(v) * float(b) for b in vals] if len(vals) > 1 else (
                    float(v) * float(vals[0]))
        out[name] = spec
    return out


def start_gains(law, suite: Suite) -> dict:
    """Trial 0 of every study of ``law`` (rules 2: one start policy for every law): each tuned
    gain at its declared default, else the middle of its declared tuning range (geometric on a
    log scale); a gain without a range (a safeguard such as SMC's ``ν``) at the suite's
    ``[start.<law>]`` value or its default. The scenario file's own gains never enter.

    Raises
    ------
    ScenarioError
        A required gain with no value (named as ``start.<law>.<gain>``), or a ``[start.<law>]``
        entry for a tuned gain (it would give that law another start than the rule).
    """
    given = suite.start.get(law.key, {})
    base_key = law.key.partition("+")[0]
    if "+" in law.key:  # a law with an observer: the base law's start, then the observer's
        given = {**suite.start.get(base_key, {}), **given}
    names = {p.name: p for p in law.params}
    for k in given:
        if k not in names:
            raise ScenarioError(f"not a gain of {law.label}", suite.source, f"start.{law.key}.{k}")
        if names[k].tune is not None:
            raise ScenarioError(f"{k} is tuned, so it starts by the rule (its default, else the "
                                "middle of its range), as every law's tuned gains do; [start] "
                                "sets only gains without a range", suite.source,
                                f"start.{law.key}.{k}")
    out = {}
    for p in law.params:
        if p.name in given:
            out[p.name] = given[p.name]
        elif p.default is not None:
            continue
        elif p.tune is not None:
            lo, hi = p.tune
            out[p.name] = math.sqrt(lo * hi) if p.log and lo > 0 else 0.5 * (lo + hi)
        else:
            raise ScenarioError(f"no starting value for the required gain {p.name!r} of "
                                f"{law.label} (it has no declared range): give it in the suite's "
                                f"[start.{law.key}] table", suite.source,
                                f"start.{law.key}.{p.name}")
    return out


def track_document(track: Track, law, suite: Suite) -> dict:
    """The scenario document of ``law`` on ``track``: the scenario file resolved (every default
    explicit, per-link model error drawn), the suite's simulation, metrics, deployment and random
    tables applied, and one ``[laws.<law>]`` table at the law's start gains."""
    doc, _, _ = _base(str(track.file))
    doc = copy.deepcopy(doc)
    doc["name"] = f"{suite.name}/{track.name}"
    doc["description"] = (f"smcarm bench track {track.name} of suite {suite.name} v"
                          f"{suite.version}: {doc.get('description', '')}")
    doc["simulation"].update(track.simulation)
    doc["metrics"].update(track.metrics)
    doc["deployment"].update(track.deployment)
    if track.random is not None:
        doc["random"] = copy.deepcopy(track.random)
    doc["laws"] = {law.key: start_gains(law, suite)}
    return doc


def check_suite(suite: Suite, laws: Sequence) -> None:
    """Check the whole suite before anything runs: every track's scenario, as every law will
    run it, must load (a continuous-time track cannot take the deployment, a torque limit must
    fit the arm, …), and every law must have its start gains.

    Raises
    ------
    ScenarioError
        One line naming the suite file, the field and what is wrong.
    """
    from smcarm.scenario.loader import scenarios_from_dict

    for track in suite.tracks:
        for law in laws:
            doc = track_document(track, law, suite)
            try:
                scenarios_from_dict(doc, f"{suite.source}: track {track.name}")
            except ScenarioError as err:
                field = ("simulation.control_period" if "simulation.control_period"
                         in err.message else _suite_field(track, err.field))
                raise ScenarioError(f"track {track.name}, law {law.key}: {err.message}",
                                    suite.source, field) from None


def _suite_field(track: Track, field: str | None) -> str:
    """The suite's field that sets a track scenario's ``field``."""
    head = (field or "").partition(".")[0]
    where = f"scenario[{track.index}]"
    if head == "deployment":
        return (f"conditions.{track.condition}.deployment.{field.partition('.')[2]}"
                if track.condition != "deployed" or field.partition(".")[2] not in ("torque_limit",
                                                                                   "torque_rate_limit")
                else f"{where}.deployed.{field.partition('.')[2]}")
    if head == "simulation":
        return f"simulation.{field.partition('.')[2]}"
    if head == "random":
        return f"conditions.montecarlo.{field}"
    if head in ("laws", "controllers"):
        return f"start.{field.partition('.')[2]}"
    return f"{where}.{field}" if field else where


def with_tracks(suite: Suite, names: Sequence[str]) -> Suite:
    """``suite`` restricted to the tracks named (for tests and partial runs)."""
    keep = tuple(t for t in suite.tracks if t.name in names)
    return replace(suite, tracks=keep)

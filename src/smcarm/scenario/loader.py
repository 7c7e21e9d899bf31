"""Read and validate scenario files (TOML).

Every field is checked (type, range, length, known keys only). A bad file raises
:class:`~smcarm.errors.ScenarioError` whose message names the file and the dotted field, e.g.
``case.toml: field 'laws.biftsmc.kappa': expected a value in (0, 1) …``.
The format is documented with a worked example in docs/scenarios.md.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np

from smcarm._files import read_regular
from smcarm.analysis.metrics import DEFAULT_LOST, DEFAULT_STEP_TOL
from smcarm.engine.deployment import (
    ACCELERATION_MODES,
    ANTI_WINDUP_MODES,
    VELOCITY_MODES,
    Deployment,
)
from smcarm.engine.integrators import TABLEAUX
from smcarm.engine.prepare import check_law
from smcarm.errors import DeprecatedSpelling, ScenarioError, show, suggest
from smcarm.laws import OBSERVERS, get_law, with_observer
from smcarm.plant.terms import Disturbance, Friction, Plant
from smcarm.robots.planar2r import PARAM_NAMES, planar2r
from smcarm.scenario.core import Scenario, SimOptions, check_timing, default_window
from smcarm.scenario.references import Circle, TaskSpaceReference

_NUM = (int, float)

#: The table of a scenario file that holds its laws (``[laws.<key>]``), and the spelling of it
#: that 0.2 wrote (``[controllers.<key>]``), read as before for one release more.
LAWS_TABLE = "laws"
OLD_LAWS_TABLE = "controllers"


def laws_table(doc: Mapping, source: str = "<scenario>", notice: bool = True) -> str:
    """The name of the table of laws ``doc`` uses: ``"laws"``, or ``"controllers"`` (the old
    spelling, with a :class:`~smcarm.errors.DeprecatedSpelling` notice unless ``notice`` is
    false: the reader of a file gives it, not every worker that builds its scenarios). Error
    fields start with that name, so they name the field as the user wrote it.

    Raises
    ------
    ScenarioError
        The document has both tables (one line: which one to keep).
    """
    if OLD_LAWS_TABLE not in doc:
        return LAWS_TABLE
    if LAWS_TABLE in doc:
        raise ScenarioError("expected one table of laws, [laws.<key>] or its old spelling "
                            "[controllers.<key>], got both (move the [controllers.*] tables "
                            "to [laws.*])", source, OLD_LAWS_TABLE)
    if notice:
        warnings.warn(DeprecatedSpelling(f"{source}: [controllers.<key>] is the old spelling of "
                                         "[laws.<key>] (accepted until 0.4)"), stacklevel=2)
    return OLD_LAWS_TABLE


def _respell(field: str | None, table: str) -> str | None:
    """``field`` as the file spells its table of laws (checks below the loader name
    ``laws.<key>…``, the spelling every law's pack and check default to)."""
    if field is None:
        return field
    for old in (OLD_LAWS_TABLE, LAWS_TABLE):
        if field == old or field.startswith(old + "."):
            return table + field[len(old):]
    return field


class _Table:
    """A TOML table being validated; remembers which keys were read."""

    def __init__(self, data: dict, source: str, path: str):
        if not isinstance(data, dict):
            raise ScenarioError(f"expected a table, got {type(data).__name__}", source,
                                path or None)
        self.data, self.source, self.path, self.seen = data, source, path, set()

    def _field(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def err(self, key: str, msg: str) -> ScenarioError:
        return ScenarioError(msg, self.source, self._field(key))

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default=None):
        self.seen.add(key)
        return self.data.get(key, default)

    def table(self, key: str, required: bool = False) -> _Table:
        self.seen.add(key)
        if key not in self.data:
            if required:
                raise self.err(key, "missing required table")
            return _Table({}, self.source, self._field(key))
        return _Table(self.data[key], self.source, self._field(key))

    def number(self, key: str, default: float | None = None, lo: float = -math.inf,
               hi: float = math.inf, lo_closed: bool = True, hi_closed: bool = True) -> float:
        v = self.raw(key, default)
        if v is None:
            raise self.err(key, "missing required number")
        if isinstance(v, bool) or not isinstance(v, _NUM):
            raise self.err(key, f"expected a number, got {type(v).__name__} {show(v)}")
        v = float(v)
        ok = (v >= lo if lo_closed else v > lo) and (v <= hi if hi_closed else v < hi)
        if not (math.isfinite(v) and ok):
            if hi == math.inf:
                rng = "" if lo == -math.inf else f" {'>=' if lo_closed else '>'} {lo:g}"
            else:
                rng = f" in {'[' if lo_closed else '('}{lo:g}, {hi:g}{']' if hi_closed else ')'}"
            raise self.err(key, f"expected a finite value{rng}, got {v:g}")
        return v

    def string(self, key: str, default: str | None = None, choices=None) -> str:
        v = self.raw(key, default)
        if v is None:
            raise self.err(key, "missing required string")
        if not isinstance(v, str):
            raise self.err(key, f"expected a string, got {type(v).__name__} {show(v)}")
        if choices is not None and v not in choices:
            raise self.err(key, f"expected one of {sorted(choices)}, got {show(v)}"
                           f"{suggest(v, choices)}")
        return v

    def vector(self, key: str, n: int, default=None, scalar_ok: bool = True) -> np.ndarray:
        v = self.raw(key, default)
        if v is None:
            raise self.err(key, f"missing required list of {n} numbers")
        if scalar_ok and isinstance(v, _NUM) and not isinstance(v, bool):
            return np.full(n, float(v))
        if (not isinstance(v, list | tuple) or len(v) != n
                or not all(isinstance(x, _NUM) and not isinstance(x, bool) for x in v)):
            raise self.err(key, f"expected a list of {n} numbers, got {show(v)}")
        arr = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise self.err(key, f"expected finite numbers, got {show(v)}")
        return arr

    def finish(self) -> None:
        unknown = [k for k in self.data if k not in self.seen]
        if unknown:
            raise self.err(unknown[0], f"unknown key; expected one of {sorted(self.seen)}"
                                       f"{suggest(unknown[0], self.seen)}")


#: Largest scenario file read [bytes]; real ones are a few kB.
MAX_FILE_BYTES = 1 << 20
#: Deepest nesting of tables and arrays accepted (the format itself needs 5).
MAX_DEPTH = 16
#: Largest integer accepted anywhere in a file: beyond it no field has a meaning.
MAX_INT = 1 << 63


def _read_bytes(path: Path, label: str) -> bytes:
    """A regular file's bytes, at most ``MAX_FILE_BYTES`` (FIFOs and devices are refused before
    they are read, so nothing blocks or streams forever)."""
    return read_regular(path, MAX_FILE_BYTES, "a scenario file (TOML)", ScenarioError, label)


# Strings and comments (skipped), the characters that end a key, and dots.
_TOKENS = re.compile(r'"""(?:[^"\\]|\\.|"(?!""))*"""|\'\'\'.*?\'\'\'|"(?:[^"\\\n]|\\.)*"'
                     r"|'[^'\n]*'|#[^\n]*|[=,\[\]{}\n]|\.", re.S)


def _check_dotted_keys(text: str, label: str) -> None:
    """Refuse a dotted key (``a.b.c = 1``, ``[a.b.c]``) of more than ``MAX_DEPTH`` parts before
    parsing: tomllib's time grows with the square of their number (50 000 parts: minutes)."""
    dots = 0
    for m in _TOKENS.finditer(text):
        tok = m.group()
        if tok == ".":
            dots += 1
            if dots >= MAX_DEPTH:
                line = text.count("\n", 0, m.start()) + 1
                raise ScenarioError(f"a dotted key on line {line} is nested more than "
                                    f"{MAX_DEPTH} levels deep", label)
        elif tok[0] not in "\"'#":
            dots = 0


def _check_tree(doc: dict, label: str) -> None:
    """Refuse nesting deeper than ``MAX_DEPTH`` and integers beyond ``MAX_INT`` (iteratively: a
    deep document must not exhaust the stack here or in any later step)."""
    stack: list[tuple[object, str, int]] = [(doc, "", 0)]
    while stack:
        v, where, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise ScenarioError(f"nested more than {MAX_DEPTH} levels deep", label,
                                where or None)
        if isinstance(v, dict):
            stack.extend((x, f"{where}.{k}" if where else str(k), depth + 1)
                         for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((x, f"{where}[{i}]", depth + 1) for i, x in enumerate(v))
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) >= MAX_INT:
            raise ScenarioError(f"integer too large ({len(str(abs(v)))} digits)", label, where)


def _read_toml(path: Path, label: str) -> dict:
    """Parse a scenario file; every failure is a one-line :class:`ScenarioError` naming it."""
    data = _read_bytes(path, label)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ScenarioError(f"not a UTF-8 text file (byte 0x{data[err.start]:02x} at offset "
                            f"{err.start}); scenario files are TOML text", label) from None
    if "\x00" in text:
        raise ScenarioError(f"not a text file (NUL byte at offset {text.index(chr(0))}); "
                            "scenario files are TOML text", label)
    _check_dotted_keys(text, label)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"TOML syntax error: {err}", label) from None
    except RecursionError:
        raise ScenarioError(f"nested too deeply to parse (the limit is {MAX_DEPTH} levels)",
                            label) from None
    except ValueError as err:  # e.g. an integer of more than 4300 digits
        raise ScenarioError(f"TOML value cannot be read: {err}", label) from None
    _check_tree(doc, label)
    return doc


def _flag(tab: _Table, key: str, default: bool = False) -> bool:
    v = tab.raw(key, default)
    if not isinstance(v, bool):
        raise tab.err(key, f"expected true or false, got {v!r}")
    return v


def _strings(tab: _Table, key: str) -> tuple[str, ...] | None:
    v = tab.raw(key)
    if v is None:
        return None
    if not isinstance(v, list) or not v or not all(isinstance(x, str) for x in v):
        raise tab.err(key, f"expected a non-empty list of strings, got {show(v)}")
    return tuple(v)


def _robot(tab: _Table, base: Path | None = None):
    """``[robot]``: the closed-form arm (``model = "planar2r"``, optional ``[robot.params]``),
    a built-in URDF robot (``name = "ur5"``) or a URDF file (``urdf = "arm.urdf"``, relative to
    the scenario file, else to smcarm's shipped robots)."""
    if tab.has("name") or tab.has("urdf"):
        return _urdf_robot(tab, base)
    tab.string("model", "planar2r", choices={"planar2r"})
    params = tab.table("params")
    for k in params.data:
        if k not in PARAM_NAMES:
            raise params.err(k, f"unknown planar2r parameter; expected some of "
                                f"{list(PARAM_NAMES)}{suggest(k, PARAM_NAMES)}")
    # every parameter but gravity is a length, mass or inertia: strictly positive
    over = {k: params.number(k, lo=-math.inf if k == "g" else 0.0, lo_closed=k == "g")
            for k in list(params.data)}
    params.finish()
    tab.finish()
    return planar2r(**over)


def _urdf_robot(tab: _Table, base: Path | None):
    from smcarm.robots.urdf import SHIPPED_PREFIX, shipped_urdf, shipped_urdfs, urdf_model

    if tab.has("model"):
        raise tab.err("model", "give 'model' (closed form) or 'name'/'urdf', not both")
    name = tab.string("name") if tab.has("name") else None
    urdf = None
    if tab.has("urdf"):
        # a shipped file only when asked for by name: a missing file of the user's is an error,
        # never silently replaced by smcarm's file of the same name
        given = tab.string("urdf")
        if given.startswith(SHIPPED_PREFIX):
            urdf = shipped_urdf(given[len(SHIPPED_PREFIX):])
            if not urdf.is_file():
                raise tab.err("urdf", f"smcarm ships no URDF {given[len(SHIPPED_PREFIX):]!r}; "
                                      f"shipped: {shipped_urdfs()}")
        else:
            u = Path(given)
            urdf = u if u.is_absolute() or base is None else base / u
            if not urdf.is_file():
                hint = (f" (smcarm ships one of that name: write urdf = "
                        f"\"{SHIPPED_PREFIX}{u.name}\")" if shipped_urdf(u.name).is_file() else "")
                raise tab.err("urdf", f"URDF file not found: {urdf}{hint}")
    joints = _strings(tab, "joints")
    ee = tab.string("end_effector") if tab.has("end_effector") else None
    gravity = tab.vector("gravity", 3, scalar_ok=False) if tab.has("gravity") else None
    axes = tab.string("task_axes") if tab.has("task_axes") else None
    tab.finish()
    try:
        return urdf_model(urdf, name=name, joints=joints, end_effector=ee, gravity=gravity,
                          task_axes=axes, field=tab.path)
    except ScenarioError as err:
        raise ScenarioError(err.message, tab.source, err.field) from None


_LIMITS = ("torque_limit", "velocity_limit")


def _limits(tab: _Table, model):
    """``[robot] torque_limit`` / ``velocity_limit`` (a number or one per joint, > 0): replace
    the model's (a URDF's effort / velocity limits) where given."""
    given = {}
    for key in _LIMITS:
        if tab.has(key):
            v = tab.vector(key, model.n)
            if not np.all(v > 0):
                raise tab.err(key, f"expected values > 0, got {[float(x) for x in v]}")
            given[key] = v
    return replace(model, **given) if given else model


def _nominal(tab: _Table, model):
    """``[nominal]``: ``scale`` (global, as case 2), per-link ``link_scale`` and/or a seeded
    random per-link scale ``1 + U(−link_spread, link_spread)`` (``seed``)."""
    scale = tab.number("scale", 1.0, lo=0.0, lo_closed=False)
    links = None
    if tab.has("link_scale"):
        links = tab.vector("link_scale", model.n, scalar_ok=False)
        if np.any(links <= 0):
            raise tab.err("link_scale", f"expected positive scales, got {show(links)}")
    spread = tab.number("link_spread", 0.0, lo=0.0, hi=1.0, hi_closed=False)
    seed = tab.raw("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise tab.err("seed", f"expected a non-negative integer, got {show(seed)}")
    tab.finish()
    if links is None and spread == 0.0:
        return (model.scaled(scale) if scale != 1.0 else model), scale
    from smcarm.robots.urdf import info, scale_links

    if info(model) is None:
        raise tab.err("link_scale" if links is not None else "link_spread",
                      "per-link model error needs a URDF robot ([robot] name or urdf)")
    f = np.ones(model.n) if links is None else links
    if spread > 0.0:
        f = f * (1.0 + np.random.default_rng(seed).uniform(-spread, spread, model.n))
    return scale_links(model, scale * f), scale


def _sine_terms(tab: _Table, key: str, n: int, required: bool = True):
    """An array of tables ``[[key]]`` of sinusoids: ``(amplitude, frequency, phase)``, each of
    shape ``(K, n)``."""
    terms = tab.raw(key, [])
    if not isinstance(terms, list) or (required and not terms):
        what = "a non-empty array" if required else "an array"
        raise tab.err(key, f"expected {what} of tables [[{tab._field(key)}]]")
    amp, freq, ph = [], [], []
    for k, term in enumerate(terms):
        t = _Table(term, tab.source, f"{tab._field(key)}[{k}]")
        amp.append(t.vector("amplitude", n))
        freq.append(t.vector("frequency", n, 1.0))
        ph.append(t.vector("phase", n, 0.0))
        t.finish()
    shape = (len(terms), n)
    return np.reshape(amp, shape), np.reshape(freq, shape), np.reshape(ph, shape)


def _plant(tab: _Table, model) -> Plant:
    from smcarm.plant.mujoco import ENGINES, INTEGRATORS

    n = model.n
    engine = tab.string("engine", "smcarm", choices=set(ENGINES))
    if tab.has("integrator") and engine != "mujoco":
        raise tab.err("integrator", "an integrator is for engine = 'mujoco' (smcarm's own "
                                    "is simulation.method)")
    integrator = tab.string("integrator", "RK4", choices=set(INTEGRATORS))
    if engine == "mujoco":
        from smcarm.robots.urdf import info

        if info(model) is None:
            raise tab.err("engine", "engine = 'mujoco' needs a URDF robot ([robot] name or "
                                    "urdf; the paper's arm: urdf = \"planar2r.urdf\")")
    fr = tab.table("friction")
    friction = Friction(fr.vector("viscous", n, 0.0), fr.vector("coulomb", n, 0.0),
                        fr.vector("sine", n, 0.0))
    fr.finish()
    dt = tab.table("disturbance")
    offset = dt.vector("offset", n, 0.0)
    amp, freq, ph = _sine_terms(dt, "sine", n, required=False)
    steps = dt.raw("step", [])
    if not isinstance(steps, list):
        raise dt.err("step", "expected an array of tables [[plant.disturbance.step]]")
    st, sa = [], []
    for k, term in enumerate(steps):
        t = _Table(term, tab.source, f"{dt.path}.step[{k}]")
        st.append(t.number("time", lo=0.0))
        sa.append(t.vector("amplitude", n))
        t.finish()
    dt.finish()
    dist = Disturbance(amp, freq, ph, offset, np.asarray(st, dtype=float),
                       np.reshape(sa, (len(sa), n)))
    tab.finish()
    return Plant(model, friction, dist, engine, integrator)


_REF_TYPES = {"circle", "circle3d", "line", "joint_sine", "quintic", "file", "minjerk"}
_SPACES = ("joint", "task")


def _reference(tab: _Table, model, base: Path | None = None):
    """``[reference]``: a planar ``circle`` (closed form: analytic IK; URDF: numerical IK), a
    3-D ``circle3d`` or ``line`` (numerical IK), joint-space ``joint_sine`` / ``quintic``, or a
    ``file`` of samples / a ``minjerk`` move through via points, in joint or task space
    (:mod:`smcarm.scenario.trajectories`)."""
    from smcarm.scenario.references import (
        Circle3D,
        JointSine,
        LimitChecked,
        Line3D,
        Quintic,
    )

    n = model.n
    kind = tab.string("type", "circle", choices=_REF_TYPES)
    if kind in ("file", "minjerk"):
        return _trajectory_reference(tab, model, kind, base)
    if kind in ("joint_sine", "quintic"):
        if kind == "joint_sine":
            offset = tab.vector("offset", n, 0.0)
            a, f, p = _sine_terms(tab, "sine", n)
            inner = JointSine(offset, a, f, p)
        else:
            times, pts = _via_points(tab, n)
            inner = Quintic(times, pts)
        tab.finish()
        return LimitChecked(model, inner)
    d = len(model.task_labels)
    if kind == "circle":
        if d != 2:
            raise tab.err("type", f"'circle' is planar; this robot's task space is "
                                  f"{''.join(model.task_labels)}: use 'circle3d'")
        path = Circle(tab.vector("center", 2, scalar_ok=False),
                      tab.number("radius", lo=0.0, lo_closed=False),
                      tab.number("omega", 1.0), tab.number("phase", 0.0))
    elif d != 3:
        raise tab.err("type", f"{kind!r} is 3-D; this robot's task space is "
                              f"{''.join(model.task_labels)}")
    elif kind == "circle3d":
        start = tab.vector("start", 3, scalar_ok=False) if tab.has("start") else None
        path = Circle3D(tab.vector("center", 3, scalar_ok=False),
                        tab.number("radius", lo=0.0, lo_closed=False),
                        tab.vector("normal", 3, [0.0, 0.0, 1.0], scalar_ok=False),
                        tab.number("omega", 1.0), tab.number("phase", 0.0), start)
        if not np.linalg.norm(path.normal) > 0:
            raise tab.err("normal", "expected a non-zero vector")
    else:
        path = Line3D(tab.vector("start", 3, scalar_ok=False),
                      tab.vector("end", 3, scalar_ok=False),
                      tab.number("omega", 1.0), tab.number("phase", 0.0))
    return _task_reference(tab, model, path)


def _via_points(tab: _Table, m: int, what: str = "numbers"):
    """``times`` (at least 2, strictly increasing) and ``points`` (one list of ``m`` per
    time)."""
    times = tab.raw("times")
    if (not isinstance(times, list) or len(times) < 2
            or not all(isinstance(x, _NUM) and not isinstance(x, bool) for x in times)):
        raise tab.err("times", f"expected a list of at least 2 numbers, got {show(times)}")
    pts = tab.raw("points")
    if (not isinstance(pts, list) or len(pts) != len(times)
            or not all(isinstance(r, list) and len(r) == m
                       and all(isinstance(x, _NUM) and not isinstance(x, bool) for x in r)
                       for r in pts)):
        raise tab.err("points", f"expected {len(times)} lists of {m} {what} (one per time), "
                                f"got {show(pts)}")
    T, P = np.array(times, float), np.array(pts, float)
    if not (np.all(np.isfinite(T)) and np.all(np.isfinite(P))):
        raise tab.err("times" if not np.all(np.isfinite(T)) else "points",
                      "expected finite numbers")
    if not all(b > a for a, b in zip(times, times[1:], strict=False)):
        raise tab.err("times", f"expected strictly increasing times, got {show(times)}")
    return T, P


def _task_reference(tab: _Table, model, path):
    """A task-space ``path`` turned into joint references: the closed-form arm's analytic IK
    (``elbow``), or numerical IK for a URDF robot (``q_init``, ``hold``, ``ik_tol``)."""
    from smcarm.scenario.references import IKReference

    n, d = model.n, len(model.task_labels)
    if model.ik is not None:
        branch = tab.string("elbow", "down", choices={"down", "up"})
        tab.finish()
        return TaskSpaceReference(model, path, branch)
    if not tab.has("q_init"):
        raise tab.err("q_init", f"missing required list of {n} numbers: the starting guess "
                                f"(and branch) of the numerical inverse kinematics")
    q_init = tab.vector("q_init", n, scalar_ok=False)
    hold = None
    if tab.has("hold"):
        h = tab.raw("hold")
        if (not isinstance(h, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                               and 1 <= i <= n for i in h)
                or len(set(h)) != len(h)):
            raise tab.err("hold", f"expected distinct joint numbers in 1..{n}, got {show(h)}")
        hold = tuple(i - 1 for i in h)
    if len(set(range(n)) - set(hold if hold is not None else range(d, n))) != d:
        raise tab.err("hold", f"{n} joints minus the held ones must equal the {d} task "
                              f"coordinates")
    tol = tab.number("ik_tol", 1e-12, lo=0.0, lo_closed=False, hi=1e-3)
    tab.finish()
    return IKReference(model, path, q_init, hold, tol)


def _data_path(tab: _Table, base: Path | None):
    """``path`` of a ``file`` reference: relative to the scenario file, or ``smcarm:NAME`` for
    a data file shipped with smcarm. Returns ``(given, resolved, shipped)``."""
    from smcarm.robots.urdf import SHIPPED_PREFIX

    given = tab.string("path")
    if given.startswith(SHIPPED_PREFIX):
        name = given[len(SHIPPED_PREFIX):]
        p = Path(str(resources.files("smcarm.scenario").joinpath(name)))
        if "/" in name or os.sep in name or not p.is_file():
            raise tab.err("path", f"smcarm ships no reference data file {name!r}; shipped: "
                                  f"{shipped_data_names()}")
        return given, p, True
    p = Path(given).expanduser()
    if not p.is_absolute() and base is not None:
        p = base / p
    ours = Path(str(resources.files("smcarm.scenario").joinpath(p.name)))
    try:  # a shipped scenario's own data file, named relative to it
        shipped = p.is_file() and p.resolve() == ours.resolve()
    except OSError:
        shipped = False
    return given, p, shipped


def _trajectory_reference(tab: _Table, model, kind: str, base: Path | None):
    """``type = "file"`` (samples read from a CSV or NPZ) or ``type = "minjerk"`` (via points
    in the scenario), in ``space = "joint"`` or ``"task"``."""
    from smcarm.scenario.references import LimitChecked
    from smcarm.scenario.trajectories import DataSource, Trajectory, read_samples

    space = tab.string("space", "task" if kind == "minjerk" else "joint", choices=_SPACES)
    if space == "task" and model.fk is None:
        raise tab.err("space", "this robot has no forward kinematics: use space = 'joint'")
    if space == "joint":
        cols = tuple(model.joint_names) if len(model.joint_names) == model.n else tuple(
            f"q{i + 1}" for i in range(model.n))
        key, what = "q", "joint positions [rad]"
    else:
        cols, key, what = tuple(model.task_labels), "x", "task positions [m]"
    if kind == "file":
        fit = tab.string("ends", "free", choices={"free", "rest"})
        given, path, shipped = _data_path(tab, base)
        label = given if shipped else str(path)
        t, values, digest = read_samples(path, cols, key, tab.source, tab._field("path"), label)
        if tab.has("sha256"):
            want = tab.string("sha256").lower()
            if not re.fullmatch(r"[0-9a-f]{64}", want):
                raise tab.err("sha256", f"expected 64 hexadecimal digits, got {show(want)}")
            if want != digest:
                raise tab.err("sha256", f"{label}: the file's SHA-256 is {digest}, the "
                                        f"scenario expects {want} (the file changed since the "
                                        f"scenario was written)")
        origin = DataSource(given, path, digest, shipped)
        field = tab._field("path")
    else:
        fit = {"pass": "rest", "stop": "stop"}[tab.string("via", "pass",
                                                          choices={"pass", "stop"})]
        t, values = _via_points(tab, len(cols), what)
        origin, field = None, tab._field("times")
    try:
        traj = Trajectory(t, values, fit, origin, field)
    except ScenarioError as err:
        where = f"{origin.given}: " if origin is not None else ""
        raise ScenarioError(where + err.message, tab.source, err.field) from None
    if space == "joint":
        tab.finish()
        return LimitChecked(model, traj)
    return _task_reference(tab, model, traj)


def _check_trajectory(reference, model, t_end: float, t: np.ndarray | None,
                      dq: np.ndarray | None, source: str) -> None:
    """A ``file`` reference's times must cover [0, t_end]; with samples ``t``, ``dq``, a
    ``file`` or ``minjerk`` reference must also stay within the robot's velocity limits."""
    from smcarm.scenario.trajectories import Trajectory, check_velocity

    traj = getattr(reference, "inner", None) or getattr(reference, "path", None)
    if not isinstance(traj, Trajectory):
        return
    if traj.origin is not None:
        t0, t1 = traj.span
        if t0 > 0.0 or t1 < t_end:
            raise ScenarioError(f"{traj.origin.given}: its times span [{t0:g}, {t1:g}] s; "
                                f"expected them to cover the run, [0, t_end = {t_end:g}] s",
                                source, traj.field)
    if t is None:
        return
    try:
        check_velocity(model, t, dq, traj.field)
    except ScenarioError as err:
        raise ScenarioError(err.message, source, err.field) from None


def _positive_vector(tab: _Table, key: str, n: int, default, allow_zero: bool = False):
    v = tab.vector(key, n, default)
    bad = v < 0 if allow_zero else v <= 0
    if np.any(bad):
        rng = ">= 0" if allow_zero else "> 0"
        raise tab.err(key, f"expected values {rng}, got {show(v)}")
    return v


def _deployment(tab: _Table, n: int, sim: SimOptions) -> Deployment:
    """The ``[deployment]`` table (docs/deployment.md); every option off by default. The table
    gives the types and the per-joint lengths; :class:`Deployment` itself checks every value
    (as it does for ``Scenario.with_deployment`` and ``Controller``)."""
    try:
        dep = Deployment(
            delay_samples=tab.raw("delay_samples", 0),
            noise_q=_positive_vector(tab, "noise_q", n, 0.0, allow_zero=True),
            noise_dq=_positive_vector(tab, "noise_dq", n, 0.0, allow_zero=True),
            counts_per_rev=tab.number("counts_per_rev", 0.0, lo=0.0),
            velocity=tab.string("velocity", "sensor", choices=set(VELOCITY_MODES)),
            velocity_cutoff_hz=tab.number("velocity_cutoff_hz", 0.0, lo=0.0),
            acceleration=tab.string("acceleration", "plant", choices=set(ACCELERATION_MODES)),
            cutoff_hz=tab.number("cutoff_hz", 50.0, lo=0.0, lo_closed=False),
            levant_L=_positive_vector(tab, "levant_L", n, 100.0),
            levant_lambda0=tab.number("levant_lambda0", 1.1, lo=0.0, lo_closed=False),
            levant_lambda1=tab.number("levant_lambda1", 1.5, lo=0.0, lo_closed=False),
            torque_limit=_positive_vector(tab, "torque_limit", n, math.inf),
            torque_rate_limit=_positive_vector(tab, "torque_rate_limit", n, math.inf),
            anti_windup=tab.string("anti_windup", "conditional",
                                   choices=set(ANTI_WINDUP_MODES)),
            seed=tab.raw("seed", 0),
        )
    except ScenarioError as err:
        if err.source:
            raise
        raise ScenarioError(err.message, tab.source, err.field) from None
    if dep.active and sim.control_period <= 0:
        raise tab.err(next(iter(tab.data)), "deployment options need a sampled "
                      "controller: set simulation.control_period > 0")
    tab.finish()
    return dep


def scenarios_from_dict(data: dict, source: str = "<scenario>",
                        base: Path | None = None) -> list[Scenario]:
    """Validate a parsed scenario document and build one :class:`Scenario` per controller.

    ``base`` is the folder relative URDF paths are resolved against (the scenario file's).
    """
    _check_tree(data, source)
    top = _Table(data, source, "")
    name = top.string("name", Path(source).stem if source != "<scenario>" else "scenario")
    description = top.string("description", "")
    robot_t = top.table("robot")
    for key in _LIMITS:  # read by _limits once the model (and its n) is known
        robot_t.seen.add(key)
    model = _limits(robot_t, _robot(robot_t, base))
    n = model.n
    nominal, scale = _nominal(top.table("nominal"), model)
    plant = _plant(top.table("plant"), model)
    reference = _reference(top.table("reference", required=True), model, base)
    ini = top.table("initial")
    q0_offset = ini.vector("q_offset", n, 0.0)
    dq0 = ini.vector("dq", n, 0.0)
    ini.finish()
    sim_t = top.table("simulation")
    dt = sim_t.number("dt", 1e-3, lo=0.0, lo_closed=False, hi=0.1)
    sim = SimOptions(
        t_end=sim_t.number("t_end", 15.0, lo=0.0, lo_closed=False),
        dt=dt,
        method=sim_t.string("method", "dp5", choices=set(TABLEAUX)),
        control_period=sim_t.number("control_period", 0.0, lo=0.0),
        saturate=_flag(sim_t, "saturate"),
    )
    if sim.saturate and model.torque_limit is None:
        raise sim_t.err("saturate", "saturate = true needs the robot's torque limits "
                                    "(robot.torque_limit, or a URDF with effort limits)")
    sim_t.finish()
    try:
        check_timing(sim)
    except ScenarioError as err:
        raise ScenarioError(err.message, source, err.field) from None
    deployment = _deployment(top.table("deployment"), n, sim)
    top.raw("random")  # the Monte Carlo distributions: validated by smcarm.studies.montecarlo
    met = top.table("metrics")
    win = met.vector("window", 2, default_window(sim.t_end), scalar_ok=False)
    if not (0.0 <= win[0] < win[1] <= sim.t_end + 1e-12):
        raise met.err("window", f"expected 0 <= t0 < t1 <= t_end = {sim.t_end:g}, got "
                                f"{show(win)}")
    if win[1] - win[0] < sim.dt * (1 - 1e-9):
        raise met.err("window", f"expected a window of at least one step dt = {sim.dt:g} s "
                                f"(two samples), got {show(win)}")
    lost = (met.number("lost_joint", DEFAULT_LOST[0], lo=0.0, lo_closed=False),
            met.number("lost_task", DEFAULT_LOST[1], lo=0.0, lo_closed=False))
    step_tol = met.number("step_tol", DEFAULT_STEP_TOL, lo=0.0, lo_closed=False)
    met.finish()
    table = laws_table(data, source, notice=False)  # the file's reader gave the notice
    ctrl = top.table(table, required=True)
    if not ctrl.data:
        raise ScenarioError(f"expected at least one [{table}.<name>] table", source, table)
    out = []
    for key, gains in ctrl.data.items():
        ctrl.seen.add(key)
        law = get_law(key, source, f"{table}.{key}")
        if not isinstance(gains, dict):
            raise ctrl.err(key, "expected a table of gains")
        if "observer" in gains:  # Remark 3: a disturbance observer fed forward (observers.py)
            gains = dict(gains)
            kind = gains.pop("observer")
            if not isinstance(kind, str):
                raise ctrl.err(f"{key}.observer", f"expected an observer name "
                                                  f"({', '.join(OBSERVERS)}), got {show(kind)}")
            law = with_observer(law, kind, source, f"{table}.{key}.observer")
        packed = law.pack(gains, n, source, f"{table}.{key}")
        out.append(Scenario(name=name, plant=plant, nominal=nominal, nominal_scale=scale,
                            reference=reference, law=law, gains=packed,
                            sim=sim, q0_offset=q0_offset, dq0=dq0,
                            window=(float(win[0]), float(win[1])), lost=lost, step_tol=step_tol,
                            description=description,
                            source=source, deployment=deployment))
    top.finish()
    for sc in out:  # memory a run needs (depends on the law's states): refused before any work
        try:
            sc.check()
            # the law's first-run check and its own checks (TDC's delay), before any work
            check_law(sc.law, sc.gains, sc.sim.control_period, sc.nominal, None, source)
        except ScenarioError as err:
            raise ScenarioError(err.message, source, _respell(err.field, table)) from None
    # Fail early, with the field named, if the path leaves the workspace or meets a singularity.
    t_check = np.linspace(0.0, sim.t_end, 2001)
    _check_trajectory(reference, model, sim.t_end, None, None, source)
    try:
        with np.errstate(all="ignore"):  # an overflow is reported below, not as a warning
            samples = reference.sample(t_check)
    except ScenarioError as err:
        raise ScenarioError(err.message, source, err.field or "reference") from None
    except ArithmeticError:
        raise ScenarioError("the reference overflows (a value is out of range: check its "
                            "amplitudes, radius and omega)", source, "reference") from None
    for what, a in zip(("q", "dq", "ddq"), samples, strict=False):
        if not np.all(np.isfinite(a)):
            k = int(np.flatnonzero(~np.all(np.isfinite(a), axis=-1))[0])
            raise ScenarioError(f"the reference's {what} is not finite at t = {t_check[k]:g} s "
                                "(an overflow: check its amplitudes, radius and omega)", source,
                                "reference")
    _check_trajectory(reference, model, sim.t_end, t_check, samples[1], source)
    return out


def resolve_path(arg: str | Path) -> Path:
    """``arg`` as a path, or the shipped scenario of that name (``"ur5-circle"``) when no such
    file exists. A name that is neither gets the nearest shipped name in its error."""
    p = Path(arg)
    if p.exists():
        return p
    name = str(arg).removesuffix(".toml")
    names = shipped_names()
    if name in names:
        return shipped_path(name)
    if "/" not in str(arg) and os.sep not in str(arg):
        hint = suggest(name, names)
        raise ScenarioError(f"file not found, and no shipped scenario of that name"
                            f"{hint or f'; shipped: {names}'}", str(arg))
    return p


def load_scenarios(path: str | Path) -> list[Scenario]:
    """Load a scenario file, or a shipped scenario by name (``load_scenarios("ur5-circle")``):
    one :class:`Scenario` per ``[laws.<name>]`` table (or its old spelling
    ``[controllers.<name>]``).

    Raises
    ------
    ScenarioError
        Missing file, TOML syntax error, unknown key, wrong type, out-of-range value,
        unreachable path; the message names the file and the field.
    """
    path = resolve_path(path)
    label = str(path)
    data = _read_toml(path, label)
    try:
        laws_table(data, label)
        return scenarios_from_dict(data, label, path.parent)
    except ScenarioError as err:
        if err.source is None:
            raise ScenarioError(err.message, label, err.field) from None
        raise
    except ArithmeticError as err:  # an absurd value no field check foresaw: still one line
        raise ScenarioError(f"a value is out of range ({type(err).__name__}: {err})",
                            label) from None


def shipped_path(name: str) -> Path:
    """Path of a scenario file shipped inside the package (``"paper-case1"``, …)."""
    fname = name if name.endswith(".toml") else f"{name}.toml"
    p = Path(str(resources.files("smcarm.scenario").joinpath(fname)))
    if not p.is_file():
        names = shipped_names()
        raise ScenarioError(f"no shipped scenario {name!r}{suggest(name, names)} (shipped: "
                            f"{', '.join(names)})")
    return p


def shipped_data_names() -> list[str]:
    """Names of the reference data files shipped with smcarm (``path = "smcarm:NAME"``)."""
    root = resources.files("smcarm.scenario")
    return sorted(p.name for p in root.iterdir() if p.name.endswith((".csv", ".npz")))


def shipped_names() -> list[str]:
    """Names of the scenario files shipped with smcarm."""
    root = resources.files("smcarm.scenario")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def paper_scenarios(case: int) -> list[Scenario]:
    """The four controllers of the paper's case ``1`` or ``2``, in the paper's order."""
    if case not in (1, 2):
        raise ScenarioError(f"the paper has cases 1 and 2, got {case!r}")
    return load_scenarios(shipped_path(f"paper-case{case}"))


def paper_scenario(case: int, controller: str) -> Scenario:
    """The paper's case ``1`` or ``2`` with one controller (``"ctc"``, ``"smc"``, ``"nftsmc"``,
    ``"biftsmc"``), gains from Table 2 or Table 4.

    Examples
    --------
    >>> sc = paper_scenario(1, "biftsmc")
    >>> sc.law.label
    'BIFTSMC'
    """
    for sc in paper_scenarios(case):
        if sc.law.key == controller.lower():
            return sc
    get_law(controller)  # raises the unknown-name error
    raise ScenarioError(f"controller {controller!r} is not in paper case {case}")

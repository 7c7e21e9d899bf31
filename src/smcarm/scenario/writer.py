"""Resolved scenarios written back as TOML: what ``scenario.toml`` of an output folder holds.

:func:`scenario_document` turns the :class:`~smcarm.scenario.Scenario` objects of one setting
(one per controller) into the document the loader reads, with every default made explicit and
every random choice resolved (e.g. a per-link model error drawn from ``link_spread`` becomes the
``link_scale`` it drew). :func:`dumps` is a small TOML emitter for such documents (``tomllib``
only reads). Loading the text again gives scenarios that run to the same numbers.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from smcarm.analysis.metrics import DEFAULT_STEP_TOL
from smcarm.errors import SmcarmError
from smcarm.scenario.core import Scenario

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


# --- TOML emitter ----------------------------------------------------------------------------

def _key(k: str) -> str:
    return k if _BARE.match(k) else _string(k)


def _string(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    r = repr(float(x))  # shortest text that reads back as the same double
    return r if any(c in r for c in ".en") else r + ".0"


def _value(v) -> str:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _float(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_key(str(k))} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def _is_table(v) -> bool:
    return isinstance(v, Mapping)


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, Mapping) for x in v)


def dumps(doc: Mapping, header: str = "") -> str:
    """A TOML document for ``doc`` (tables, arrays of tables, numbers, strings, lists).

    Floats are written with the shortest text that reads back as the same double, so
    ``tomllib.loads(dumps(doc)) == doc`` for such documents.
    """
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    _emit(doc, [], lines)
    return "\n".join(lines).strip("\n") + "\n"


def _emit(tab: Mapping, path: list[str], lines: list[str]) -> None:
    plain = [(k, v) for k, v in tab.items() if not (_is_table(v) or _is_table_array(v))]
    subs = [(k, v) for k, v in tab.items() if _is_table(v) or _is_table_array(v)]
    for k, v in plain:
        lines.append(f"{_key(str(k))} = {_value(v)}")
    for k, v in subs:
        p = [*path, _key(str(k))]
        if _is_table(v):
            inner_plain = any(not (_is_table(x) or _is_table_array(x)) for x in v.values())
            if inner_plain or not v:
                lines += ["", f"[{'.'.join(p)}]"]
            _emit(v, p, lines)
        else:
            for item in v:
                lines += ["", f"[[{'.'.join(p)}]]"]
                _emit(item, p, lines)


# --- resolved scenario → document ------------------------------------------------------------

def _vec(a) -> list:
    return np.asarray(a, dtype=float).ravel().tolist()


def _plain(v):
    """Gains as written: numbers or lists of numbers, never NumPy objects."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    return v


def file_text(path: Path, folder: Path | None) -> str:
    """How a written scenario names a user's file ``path``: relative to ``folder``, the folder
    of the file written (the loader resolves it from there, so the run repeats from any working
    folder and a folder moved with its data still runs), or absolute when ``folder`` is None."""
    p = Path(path).resolve()
    if folder is None:
        return str(p)
    return Path(os.path.relpath(p, Path(folder).resolve())).as_posix()


def relocate(doc: dict, folder: Path | None) -> dict:
    """``doc`` (a :func:`scenario_document`, paths absolute) with the user's files named
    relative to ``folder`` (:func:`file_text`), for writing the document there."""
    from smcarm.robots.urdf import SHIPPED_PREFIX

    out = dict(doc)
    for table, key in (("robot", "urdf"), ("reference", "path")):
        v = out.get(table, {}).get(key)
        if isinstance(v, str) and not v.startswith(SHIPPED_PREFIX) and Path(v).is_absolute():
            out[table] = {**out[table], key: file_text(Path(v), folder)}
    return out


def _robot(model, folder: Path | None = None) -> dict:
    from smcarm.robots.planar2r import PARAM_NAMES

    try:
        from smcarm.robots.urdf import (
            BUILTIN,
            SHIPPED_PREFIX,
            info,
            resolve_spec_path,
            shipped_urdf,
        )
    except ImportError:  # pragma: no cover - the module imports Pinocchio lazily
        info = None
    ui = info(model) if info is not None else None
    if ui is None:
        if model.name != "planar2r":
            raise SmcarmError(f"cannot write robot {model.name!r} as TOML")
        return {"model": "planar2r",
                "params": {k: float(v) for k, v in zip(PARAM_NAMES, model.params, strict=True)}}
    out: dict = {}
    spec = BUILTIN.get(model.name)
    if spec is not None and resolve_spec_path(spec).resolve() == ui.path.resolve():
        out["name"] = spec.name  # portable: the file is found again on another machine
    elif ui.path.resolve() == shipped_urdf(ui.path.name).resolve():
        out["urdf"] = SHIPPED_PREFIX + ui.path.name  # shipped: portable, found by name
    else:
        out["urdf"] = file_text(ui.path, folder)
    out["joints"] = list(model.joint_names)
    out["end_effector"] = ui.end_effector
    out["gravity"] = _vec(ui.backend.model.gravity.linear)
    out["task_axes"] = "".join(model.task_labels)
    return out


def _nominal(sc: Scenario) -> dict:
    model, nom, s = sc.plant.model, sc.nominal, float(sc.nominal_scale)
    same = nom is model or np.array_equal(nom.params, model.params)
    if same and s == 1.0:
        return {"scale": 1.0}
    if s != 1.0 and np.array_equal(nom.params, model.scaled(s).params):
        return {"scale": s}
    from smcarm.robots.urdf import info, link_factors

    f = link_factors(model, nom, s) if info(model) is not None else None
    if f is None:
        raise SmcarmError(f"{sc.source}: the nominal model is not a (per-link) scaled copy of "
                          "the plant's, so no [nominal] table can record it")
    return {"scale": s, "link_scale": f}


def _plant(sc: Scenario) -> dict:
    fr, d = sc.plant.friction, sc.plant.disturbance
    out: dict = {"friction": {k: _vec(getattr(fr, k)) for k in ("viscous", "coulomb", "sine")}}
    dist: dict = {"offset": _vec(d.offset)}
    amp = np.asarray(d.amplitude, float)
    if amp.size:
        dist["sine"] = [{"amplitude": _vec(a), "frequency": _vec(f), "phase": _vec(ph)}
                        for a, f, ph in zip(amp, d.frequency, d.phase, strict=True)]
    if d.step_time is not None and len(d.step_time):
        dist["step"] = [{"time": float(t), "amplitude": _vec(a)}
                        for t, a in zip(d.step_time, d.step_amplitude, strict=True)]
    out["disturbance"] = dist
    return out


def _reference(ref, folder: Path | None = None) -> dict:
    from smcarm.scenario.references import (
        Circle,
        Circle3D,
        IKReference,
        JointSine,
        LimitChecked,
        Line3D,
        Quintic,
        TaskSpaceReference,
    )
    from smcarm.scenario.trajectories import Trajectory

    if isinstance(ref, LimitChecked):
        ref = ref.inner
    if isinstance(ref, Trajectory):
        return _trajectory(ref, "joint", folder)
    if isinstance(ref, JointSine):
        return {"type": "joint_sine", "offset": _vec(ref.offset),
                "sine": [{"amplitude": _vec(a), "frequency": _vec(f), "phase": _vec(p)}
                         for a, f, p in zip(ref.amplitude, ref.frequency, ref.phase,
                                            strict=True)]}
    if isinstance(ref, Quintic):
        return {"type": "quintic", "times": _vec(ref.times),
                "points": np.asarray(ref.points, float).tolist()}
    if isinstance(ref, TaskSpaceReference):
        c = ref.path
        if isinstance(c, Trajectory):
            return {**_trajectory(c, "task", folder), "elbow": ref.branch}
        return {"type": "circle", "center": _vec(c.center), "radius": float(c.radius),
                "omega": float(c.omega), "phase": float(c.phase), "elbow": ref.branch}
    if not isinstance(ref, IKReference):
        raise SmcarmError(f"cannot write reference {type(ref).__name__} as TOML")
    c = ref.path
    if isinstance(c, Circle3D):
        out = {"type": "circle3d", "center": _vec(c.center), "radius": float(c.radius),
               "normal": _vec(c.normal), "omega": float(c.omega), "phase": float(c.phase)}
        if c.start is not None:
            out["start"] = _vec(c.start)
    elif isinstance(c, Line3D):
        out = {"type": "line", "start": _vec(c.start), "end": _vec(c.end),
               "omega": float(c.omega), "phase": float(c.phase)}
    elif isinstance(c, Trajectory):
        out = _trajectory(c, "task", folder)
    elif isinstance(c, Circle):
        out = {"type": "circle", "center": _vec(c.center), "radius": float(c.radius),
               "omega": float(c.omega), "phase": float(c.phase)}
    else:
        raise SmcarmError(f"cannot write path {type(c).__name__} as TOML")
    out["q_init"] = _vec(ref.q_init)
    if ref.hold is not None:
        out["hold"] = [int(i) + 1 for i in ref.hold]  # 1-based in files
    out["ik_tol"] = float(ref.tol)
    return out


def _trajectory(traj, space: str, folder: Path | None = None) -> dict:
    """A ``file`` reference (its data file's path, :func:`file_text` unless shipped, and
    SHA-256, so that the run can be repeated and a changed file is refused) or a ``minjerk`` one
    (its via points)."""
    src = traj.origin
    if src is not None:
        from smcarm.robots.urdf import SHIPPED_PREFIX

        # shipped data is found again by name on another machine; a user's file by its path
        path = SHIPPED_PREFIX + src.path.name if src.shipped else file_text(src.path, folder)
        return {"type": "file", "space": space, "path": path, "sha256": src.sha256,
                "ends": traj.fit}
    if traj.fit == "free":
        raise SmcarmError("cannot write a trajectory with free ends and no data file as TOML "
                          "(a minjerk move has fit 'rest' or 'stop')")
    return {"type": "minjerk", "space": space, "via": "stop" if traj.fit == "stop" else "pass",
            "times": _vec(traj.times), "points": np.asarray(traj.points, float).tolist()}


def _fields(obj) -> dict:
    """A dataclass's fields as TOML values; infinite limits (the default "none") are left out,
    as the loader reads only finite numbers."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray | list | tuple):
            arr = np.asarray(v, dtype=float)
            if np.all(np.isinf(arr)):
                continue
            v = arr.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and math.isinf(v):
            continue
        if v is None:
            continue
        out[f.name] = v
    return out


def scenario_document(scenarios: Sequence[Scenario], random: Mapping | None = None,
                      folder: Path | None = None) -> dict:
    """The scenario document of one setting with one ``[laws.<key>]`` per scenario.

    Parameters
    ----------
    scenarios : sequence of Scenario
        Scenarios that differ only in their controller (as :func:`load_scenarios` returns).
    random : mapping, optional
        A Monte Carlo ``[random]`` table to include as it is.
    folder : Path, optional
        The folder the document is written to: a user's URDF or reference data file is named
        relative to it (:func:`file_text`); absolute when not given.
    """
    if not scenarios:
        raise SmcarmError("no scenario to write")
    sc = scenarios[0]
    doc: dict = {"name": sc.name, "description": sc.description,
                 "robot": _robot(sc.plant.model, folder), "nominal": _nominal(sc),
                 "plant": _plant(sc), "reference": _reference(sc.reference, folder),
                 "initial": {"q_offset": _vec(sc.q0_offset), "dq": _vec(sc.dq0)},
                 "simulation": _fields(sc.sim), "deployment": _fields(sc.deployment),
                 "metrics": {"window": [float(sc.window[0]), float(sc.window[1])]}}
    if sc.step_tol != DEFAULT_STEP_TOL:  # the default is left out: shipped files stay as they are
        doc["metrics"]["step_tol"] = float(sc.step_tol)
    ctrl: dict = {}
    for s in scenarios:
        # every gain the run used, defaults included, from its one record (Scenario.gains)
        ctrl[s.law.key] = {k: _plain(v) for k, v in s.gains_input.items()}
    doc["laws"] = ctrl
    if random:
        doc["random"] = dict(random)
    return doc


def scenario_toml(scenarios: Sequence[Scenario], random: Mapping | None = None,
                  folder: Path | None = None) -> str:
    """:func:`scenario_document` as TOML text, with a header saying where it came from; give
    ``folder``, where the text is written, so that it names the user's files relative to it."""
    src = scenarios[0].source if scenarios else ""
    head = (f"Resolved by smcarm from {src}: every default explicit, random model error drawn.\n"
            "Run it again with: smcarm run scenario.toml --out DIR")
    return dumps(scenario_document(scenarios, random, folder), head)

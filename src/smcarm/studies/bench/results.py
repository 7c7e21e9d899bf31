"""A bench's results beyond ``scores.csv`` and ``anytime.csv``: each track folder's
``results.json`` (:func:`write_results`), what its :class:`~smcarm.studies.bench.lawtrack.LawTrack`
objects hold besides (the tuning seeds' outcomes, the start-gain and budget-fraction scorings,
the robustness levels, the dt/2 check), and :func:`load_results`, which rebuilds the LawTracks
from the three files, every value the ranking, the statistics, the boards and the report read
the same double as in the bench that wrote them (floats through ``repr``), so a merged board is
computed exactly as a full bench of every law would compute it.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path

from smcarm.errors import ScenarioError
from smcarm.studies.bench.lawtrack import LawTrack
from smcarm.studies.bench.suite import Suite, Track

#: The per-track file of a bench's results beyond ``scores.csv`` and ``anytime.csv``.
RESULTS = "results.json"
#: The format of :data:`RESULTS`.
RESULTS_FORMAT = "smcarm-bench-results/1"
#: The columns of ``scores.csv`` that hold text (every other one but the integers and
#: ``success`` holds a float, empty for NaN).
_TEXT = ("law", "status", "run_status", "detail")
_INT = ("seed", "draw")


# ---- results.json ------------------------------------------------------------------------------

def _same(a: float, b: float) -> bool:
    """The same double, NaN equal to NaN."""
    return repr(float(a)) == repr(float(b))


def _statuses(rows: Sequence[dict]) -> str | list[str]:
    """The rows' statuses: ``"ok"`` when every one is (most rows), else the list."""
    st = [r["status"] for r in rows]
    return "ok" if all(x == "ok" for x in st) else st


def _unstatuses(st: str | list[str], n: int) -> list[str]:
    return [st] * n if isinstance(st, str) else list(st)


def _record(lt: LawTrack) -> dict:
    """The compact record of ``lt`` that :func:`load_results` reads with ``scores.csv`` and
    ``anytime.csv``: the scoring rows and the anytime curves are not repeated here."""
    start = None
    if lt.start_rows:
        start = {"status": _statuses(lt.start_rows),
                 **{k: [r[k] for r in lt.start_rows] for k in ("e_joint", "success")}}
    tuned: dict[int, list[dict]] = {}
    for r in lt.rows:
        tuned.setdefault(r["seed"], []).append(r)
    fractions = {}
    for f, rows in lt.fraction_rows.items():
        per: dict[int, list[dict]] = {}
        for r in rows:
            per.setdefault(r["seed"], []).append(r)
        out = []
        for s, rs in per.items():
            assert [r["draw"] for r in rs] == list(range(len(rs))), (lt.law, f, s)
            t = tuned.get(s, [])
            # a seed whose best within the fraction is its best of all scores the same rows:
            # kept as a reference (the values compared here, so the reference is exact)
            if len(t) == len(rs) and all(a["status"] == b["status"]
                                         and _same(a["e_joint"], b["e_joint"])
                                         for a, b in zip(t, rs, strict=True)):
                out.append({"seed": s, "same": True})
            else:
                out.append({"seed": s, "status": _statuses(rs),
                            "e_joint": [r["e_joint"] for r in rs]})
        fractions[repr(float(f))] = out
    seeds = [{k: v for k, v in s.items() if k not in ("curve", "at")} for s in lt.seeds]
    return {"law": lt.law, "label": lt.label, "origin": lt.origin, "reason": lt.reason,
            "rep_seed": lt.rep_seed, "tuning_seeds": list(lt.tuning_seeds), "draws": lt.draws,
            "dt_change": lt.dt_change, "seconds": lt.seconds, "seeds": seeds,
            "robustness": {c: list(v) for c, v in lt.robustness.items()},
            "levels": {c: [list(x) for x in per] for c, per in lt.levels.items()},
            "start": start, "fractions": fractions, "curves": list(lt.curves)}


def _default(v):
    import numpy as np

    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    if isinstance(v, np.bool_):
        return bool(v)
    raise TypeError(f"{type(v).__name__} is not serializable")


def write_results(out: Path, track: Track, results: Sequence[LawTrack]) -> Path:
    """Write ``out/<track folder>/results.json``: every law's record on ``track``, in order."""
    from smcarm.outputs.folders import write_text_atomic

    def one(v) -> str:
        return json.dumps(v, default=_default, separators=(",", ":"))

    # compact, one law per line (NaN and inf as JSON's NaN and Infinity: Python reads them)
    text = (f'{{"format": {one(RESULTS_FORMAT)}, "track": {one(track.name)}, "laws": [\n'
            + ",\n".join(one(_record(lt)) for lt in results) + "\n]}\n")
    return write_text_atomic(out / track.folder / RESULTS, text)


def _csv(path: Path) -> tuple[list[str], list[dict]]:
    with open(path, newline="", encoding="utf-8") as fh:
        r = csv.DictReader(fh)
        return list(r.fieldnames or []), list(r)


def _cell(col: str, v: str):
    """A ``scores.csv`` cell as the bench held it (:func:`smcarm.outputs.bench_report.csv_text`
    wrote it: floats by ``repr``, NaN empty, booleans ``true``/``false``)."""
    if col in _TEXT:
        return v
    if col in _INT:
        return int(v)
    if col == "success":
        return v == "true"
    return math.nan if v == "" else float(v)


def _scores(path: Path, folder: str) -> tuple[list[str], dict[str, list[dict]]]:
    """``scores.csv``'s rows per law, each row with every column (empty: NaN; ``detail`` only
    where it was written), in the file's order."""
    if not path.is_file():
        raise ScenarioError(f"{path}: file not found (a board keeps every track's scores.csv)",
                            folder)
    cols, rows = _csv(path)
    out: dict[str, list[dict]] = {}
    for r in rows:
        row = {c: _cell(c, r[c]) for c in cols if c != "law" and (c != "detail" or r[c])}
        out.setdefault(r["law"], []).append(row)
    return cols, out


def curve_steps(curve: Sequence[float]) -> list[tuple[int, float]]:
    """The steps of an anytime curve (the best feasible objective after each trial, NaN before
    the first): ``(index, value)`` where it first exists or changes, the rows of
    ``anytime.csv``. A best improves only now and then: the file holds a few rows per curve,
    not one per trial, and no value is written twice."""
    out, prev = [], math.nan
    for k, v in enumerate(curve):
        if not (v == prev or (math.isnan(v) and math.isnan(prev))):
            out.append((k, v))
            prev = v
    return out


def _curves(path: Path, trials: int) -> dict[str, dict[int, list[float]]]:
    """The anytime curves of ``anytime.csv``, ``trials`` long: each row's value holds from its
    trial until the next row's (NaN before the first). A file with a row for every trial (as
    boards were first written) reads the same."""
    out: dict[str, dict[int, list[float]]] = {}
    if not path.is_file():
        return out
    for r in _csv(path)[1]:
        c = out.setdefault(r["law"], {}).setdefault(int(r["seed"]), [math.nan] * trials)
        k = int(r["trial"]) - 1
        c[k:] = [math.nan if r["best"] == "" else float(r["best"])] * (trials - k)
    return out


def _lawtrack(rec: dict, track: Track, rows: list[dict],
              curves: dict[int, list[float]]) -> LawTrack:
    lt = LawTrack(rec["law"], rec["label"], rec["origin"], track.name, reason=rec["reason"],
                  seeds=rec["seeds"], rows=rows, rep_seed=rec["rep_seed"],
                  dt_change=float(rec["dt_change"]), seconds=float(rec["seconds"]),
                  tuning_seeds=tuple(rec["tuning_seeds"]), draws=int(rec["draws"]))
    lt.robustness = {c: tuple(v) for c, v in rec["robustness"].items()}
    lt.levels = {c: [tuple(x) for x in per] for c, per in rec["levels"].items()}
    if rec["start"]:
        st = rec["start"]
        lt.start_rows = [{"seed": -1, "draw": d, "status": a, "e_joint": float(e),
                          "success": bool(ok)}
                         for d, (a, e, ok) in enumerate(zip(
                             _unstatuses(st["status"], len(st["e_joint"])), st["e_joint"],
                             st["success"], strict=True))]
    tuned: dict[int, list[dict]] = {}
    for r in rows:
        tuned.setdefault(r["seed"], []).append(r)
    for f, per in rec["fractions"].items():
        out = []
        for entry in per:
            s = entry["seed"]
            if entry.get("same"):
                out += [{"seed": s, "draw": r["draw"], "status": r["status"],
                         "e_joint": r["e_joint"]} for r in tuned[s]]
            else:
                out += [{"seed": s, "draw": d, "status": a, "e_joint": float(e)}
                        for d, (a, e) in enumerate(zip(
                            _unstatuses(entry["status"], len(entry["e_joint"])),
                            entry["e_joint"], strict=True))]
        lt.fraction_rows[float(f)] = out
    lt.curves = {s: curves.get(s, []) for s in rec["curves"]}
    return lt


def load_results(folder: str | Path, suite: Suite) -> dict[str, dict[str, LawTrack]]:
    """The :class:`~smcarm.studies.bench.runner.LawTrack` of every law on every track of the
    bench or board ``folder`` (its ``results.json``, ``scores.csv`` and ``anytime.csv``), as
    ``results[track name][law key]`` in the bench's order of laws.

    Raises
    ------
    ScenarioError
        A track folder without ``results.json`` (a board published before smcarm kept it) or
        one that names another track.
    """
    folder = Path(folder)
    out: dict[str, dict[str, LawTrack]] = {}
    for track in suite.tracks:
        d = folder / track.folder
        f = d / RESULTS
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ScenarioError(f"{f}: file not found: the board keeps no results of its laws "
                                "(published before smcarm wrote results.json); publish the "
                                "bench folder again", "--against") from None
        except (OSError, ValueError) as err:
            raise ScenarioError(f"{f}: cannot read it ({err})", "--against") from None
        if doc.get("format") != RESULTS_FORMAT or doc.get("track") != track.name:
            raise ScenarioError(f"{f}: expected the results ({RESULTS_FORMAT}) of track "
                                f"{track.name!r}, got {doc.get('format')!r} of "
                                f"{doc.get('track')!r}", "--against")
        _, rows = _scores(d / "scores.csv", "--against")
        curves = _curves(d / "anytime.csv", suite.trials)
        out[track.name] = {rec["law"]: _lawtrack(rec, track, rows.get(rec["law"], []),
                                                 curves.get(rec["law"], {}))
                           for rec in doc["laws"]}
    return out

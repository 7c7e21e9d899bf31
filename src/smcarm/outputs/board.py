"""A published leaderboard: the files of a bench that live in the repository, and the README's
leaderboard section generated from them.

A bench folder holds everything (Optuna journals, every trial); a published board keeps what a
reader, ``smcarm bench --verify`` and ``smcarm bench --against`` need: the tables, every track's
``scores.csv``, ``anytime.csv`` and ``results.json`` (what the ranking and the report read beyond
the scores), every ``best.toml``, ``index.html``, ``run.json``, ``suite.toml`` and
``suite.json``. The README's leaderboard section is
:func:`readme_section` of the committed ``leaderboard.csv`` and its neighbours, word for word:
a test holds the two equal, so the sentences can only say what the artefact says.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
from collections.abc import Sequence
from pathlib import Path

#: Top-level files of a bench that a published board keeps.
BOARD_FILES = ("leaderboard.csv", "leaderboard.md", "tracks.csv", "sensitivity.csv",
               "probability_of_improvement.csv", "profiles.csv", "budget.csv",
               "robustness.csv", "robustness_levels.csv", "index.html", "run.json",
               "suite.toml", "suite.json")
#: Per-track files a published board keeps (and every law's ``best.toml``).
TRACK_FILES = ("scores.csv", "anytime.csv", "results.json")
#: The markers around the README's generated section.
BEGIN, END = "<!-- leaderboard: begin (generated from {path}; do not edit) -->", \
    "<!-- leaderboard: end -->"


def publish(bench: str | Path, dest: str | Path) -> list[Path]:
    """Copy the publishable files of the bench folder ``bench`` into the new folder ``dest``.

    Returns
    -------
    list of Path
        The files written, relative to ``dest``.

    Raises
    ------
    FileExistsError
        ``dest`` exists (a published board is never overwritten: bump its version).
    """
    src, out = Path(bench), Path(dest)
    out.mkdir(parents=True, exist_ok=False)
    written = []
    for f in BOARD_FILES:
        if (src / f).is_file():
            shutil.copyfile(src / f, out / f)
            written.append(Path(f))
    for track in sorted(p for p in src.iterdir() if p.is_dir()):
        files = [track / f for f in TRACK_FILES if (track / f).is_file()]
        files += sorted(track.glob("*/best.toml"))
        for f in files:
            rel = f.relative_to(src)
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, out / rel)
            written.append(rel)
    return written


#: The columns of a bench's CSV files that hold wall times: the only cells in which two benches
#: of the same suite and laws may differ (one in a pool and one in a process, a local one and
#: one on a cluster, a full bench and ``--against``).
WALL_COLUMNS = ("seconds",)
#: :func:`smcarm.outputs.bench_report.wall_sentence`'s sentence, whole: it has no other full stop
_WALL_SENTENCE = re.compile(r"Wall time \d+ s[^.]*\.")


def without_wall_times(path: str | Path) -> str:
    """The text of a bench file with its wall times taken out: the :data:`WALL_COLUMNS` of a
    CSV file, and the "Wall time N s." sentence of ``leaderboard.md`` and ``index.html``. Two
    benches that computed the same results give the same text for every file."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".csv":
        rows = list(csv.reader(text.splitlines()))
        drop = {i for i, c in enumerate(rows[0]) if c in WALL_COLUMNS} if rows else set()
        return "\n".join(",".join(c for i, c in enumerate(r) if i not in drop) for r in rows)
    return _WALL_SENTENCE.sub("Wall time – s.", text)


def _rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def _num(s: str) -> float:
    return math.inf if s in ("inf", "∞") else (math.nan if s in ("", "nan") else float(s))


def _e(s: str) -> str:
    v = _num(s)
    return "∞" if v == math.inf else ("–" if math.isnan(v) else f"{v:.3g}")


def _pct(s: str) -> str:
    v = _num(s)
    return "–" if math.isnan(v) else f"{100 * v:.0f} %"


def readme_section(board: str | Path, root: str | Path | None = None) -> str:
    """The README's leaderboard section of the published board folder ``board``: a table and
    sentences computed from its CSV files, between :data:`BEGIN` and :data:`END`.

    ``root`` is the folder the README's link to the board is relative to (the repository).
    """
    board = Path(board)
    rel = board.relative_to(root).as_posix() if root is not None else board.as_posix()
    lb = _rows(board / "leaderboard.csv")
    run = json.loads((board / "run.json").read_text(encoding="utf-8"))
    suite = run.get("suite", {})
    budget = _rows(board / "budget.csv") if (board / "budget.csv").is_file() else []
    n = lb[0]["n"] if lb else "0"
    L = [BEGIN.format(path=f"{rel}/leaderboard.csv"), ""]
    L.append(f"Suite `{lb[0]['suite']}` v{suite.get('version')}, rules `{lb[0]['rules']}`: "
             f"{suite.get('trials')} trials × {len(run.get('seeds', {}).get('tuning', []))} "
             f"tuning seeds per law and track, {suite.get('draws')} held-out scoring draws per "
             f"seed; every law from the same start rule, with the same signals and per-second "
             f"budgets ([{rel}]({rel}/), docs/bench.md).")
    L.append("")
    L.append(f"| rank | band | law | score [rad] | 95 % interval (n = {n}) | at its start gains "
             "| robustness | reads |")
    L.append("|---|---|---|---|---|---|---|---|")
    for r in lb:
        iv = (f"[{_e(r['score_lo'])}, {_e(r['score_hi'])}]" if not r["failed_tracks"] else
              f"budget failure on {r['tracks_failed']} track(s)")
        L.append(f"| {r['rank']} | {r['band']} | {r['label']} | {_e(r['score'])} | {iv} | "
                 f"{_e(r['start_score'])} | {_pct(r['robustness'])} | {r['signals']} |")
    L.append("")
    tracks = _rows(board / "tracks.csv") if (board / "tracks.csv").is_file() else []
    L.extend(_sentences(lb, budget, tracks))
    L.append(_time_sentence(run))
    L.append("")
    L.append(END)
    return "\n".join(L)


def _time_sentence(run: dict) -> str:
    """What the board cost, from its ``run.json``: the bench's wall time, processes and machine,
    or a merge's parts and the sum of their wall times."""
    cpus = (run.get("machine") or {}).get("cpus")
    parts = run.get("parts")
    if parts:
        each = ", ".join(f"{'+'.join(p['scenarios'])} {p['seconds'] / 60:.0f} min on "
                         f"{_processes(p.get('processes'))}" for p in parts)
        return (f"Benched in {len(parts)} parts ({each}), {run['parts_seconds'] / 60:.0f} min "
                f"of wall time in all (run.json){_resumed(parts)}.")
    comp = (run.get("precompile") or {}).get("seconds", 0.0)
    return (f"Benched in {run['seconds'] / 60:.0f} min of wall time on "
            f"{_processes(run.get('processes'))} of a {cpus}-CPU machine, {comp:.0f} s of it "
            f"compiling (run.json){_resumed([run])}.")


def _resumed(runs: Sequence[dict]) -> str:
    """A resumed bench records its last run's time only: the sentence says so."""
    n = sum(1 for r in runs if r.get("resumed"))
    if not n:
        return ""
    which = "it resumed" if len(runs) == 1 else f"{n} of the parts resumed"
    return f"; {which} an earlier run, whose time is not counted"


def _processes(n) -> str:
    return f"{n} process" + ("" if n == 1 else "es")


def _sentences(lb: Sequence[dict], budget: Sequence[dict],
               tracks: Sequence[dict] = ()) -> list[str]:
    """What the board supports, computed: who shares the first band, how many laws the
    intervals separate, held-out runs over a budget, the budget sensitivity, and the robustness
    board's head."""
    out = []
    if not lb:
        return out
    bands = {r["label"]: [int(x) for x in re.split(r"[-–]", r["band"])] for r in lb}
    top = [r["label"] for r in lb if bands[r["label"]][0] == 1]
    first = lb[0]["label"]
    if len(top) == 1:
        out.append(f"{first} ranks first, and its band is rank 1 alone: its interval is below "
                   "every other law's.")
    else:
        out.append(f"{first} has the best score, but the intervals do not separate it from "
                   f"{', '.join(t for t in top if t != first)}: they share rank 1's band.")
    wide = [r["label"] for r in lb if len(set(bands[r["label"]])) > 1]
    if wide:
        out.append(f"{len(wide)} of {len(lb)} laws have a band wider than one rank; their order "
                   "is not supported by the intervals.")
    fails = [r["label"] for r in lb if r["failed_tracks"]]
    if fails:
        out.append(f"Met no trial's budget on at least one track (ranked last): "
                   f"{', '.join(fails)}.")
    over: dict[str, list[int]] = {}
    for r in tracks:
        if r.get("over_budget") not in (None, ""):
            o = over.setdefault(r["label"], [0, 0])
            o[0] += int(r["over_budget"])
            o[1] += int(r["runs"])
    broke = [f"{lab} ({k} of {n})" for lab, (k, n) in over.items() if k]
    if broke:
        out.append("Held-out scoring runs over the torque or chattering budget, each a failure "
                   f"(∞): {', '.join(broke)}. Tuned on other draws of the same distribution, "
                   "gains at the edge of a budget can still break it on held-out draws.")
    gain = [(r["label"], _num(r["start_score"]) / _num(r["score"])) for r in lb
            if _num(r["score"]) > 0 and math.isfinite(_num(r["score"]))
            and math.isfinite(_num(r["start_score"]))]
    if gain:
        lo = min(gain, key=lambda g: g[1])
        hi = max(gain, key=lambda g: g[1])
        out.append(f"Tuning lowered the score from the start gains' by {lo[1]:.3g}× "
                   f"({lo[0]}) to {hi[1]:.3g}× ({hi[0]}).")
    taus = {}
    for r in budget:
        taus.setdefault(float(r["fraction"]), _num(r["kendall_tau"]))
    part = [f for f in sorted(taus) if f < 1.0]
    if part:
        vals = ", ".join(f"{taus[f]:.2f} at {f:g} of the trials" for f in part)
        settled = all(taus[f] >= 0.9 for f in part if math.isfinite(taus[f]))
        out.append(f"Kendall's tau of the ranking against the full budget's: {vals}"
                   + ("; the ranking has settled at this budget." if settled else
                      "; the ranking is still moving with the budget, so more trials could "
                      "change it."))
    rob = sorted(lb, key=lambda r: (int(r["robustness_rank"]) if r["robustness_rank"] else 99))
    if rob and rob[0]["robustness"]:
        out.append("Most robust over the graded model error, noise, delay and disturbance "
                   "levels: " + ", ".join(f"{r['label']} ({_pct(r['robustness'])})"
                                          for r in rob[:3]) + ".")
    return out


def update_readme(readme: str | Path, board: str | Path, root: str | Path) -> bool:
    """Replace the README's section between the markers by :func:`readme_section`; return
    whether the text changed."""
    p = Path(readme)
    text = p.read_text(encoding="utf-8")
    new = readme_section(board, root)
    head = BEGIN.split("{path}")[0]
    a = text.index(head)
    b = text.index(END, a) + len(END)
    out = text[:a] + new + text[b:]
    if out != text:
        p.write_text(out, encoding="utf-8")
    return out != text

"""A published board (``leaderboards/<suite>-v<N>/``, :func:`smcarm.outputs.board.publish`) read
back: checked against its own ``best.toml`` files (:func:`verify_board`, ``smcarm bench
--verify``) and extended by new laws without running the published ones again
(:func:`bench_against`, ``smcarm bench --against``).

A board's results beyond its tables are read back by :mod:`smcarm.studies.bench.results`.
"""

from __future__ import annotations

import contextlib
import csv
import json
import shutil
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from smcarm.errors import ScenarioError
from smcarm.studies.bench.results import _csv, load_results
from smcarm.studies.bench.suite import Suite, Track

# ---- a board: its suite ------------------------------------------------------------------------

def read_board(board: str | Path, option: str = "--verify") -> tuple[Path, dict, Suite]:
    """The folder, ``suite.json`` and :class:`~smcarm.studies.bench.suite.Suite` of a published
    board (or a bench folder). The suite is the board's own ``suite.toml`` under its recorded
    reductions, and its digest must be the one recorded.

    Raises
    ------
    ScenarioError
        Not a board: missing, no ``suite.json``, ``suite.toml`` or ``leaderboard.csv``, a
        suite whose digest differs from the one recorded.
    """
    p = Path(board)
    if not p.is_dir():
        raise ScenarioError(f"{p}: no such board folder", option)
    for f in ("suite.json", "suite.toml", "leaderboard.csv"):
        if not (p / f).is_file():
            raise ScenarioError(f"{p}: not a board ({f} absent; a board is a folder that "
                                "smcarm bench wrote or smcarm.outputs.board.publish copied)",
                                option)
    try:
        info = json.loads((p / "suite.json").read_text(encoding="utf-8"))
        if not isinstance(info, dict):
            raise ValueError("expected an object")
    except (OSError, ValueError) as err:
        raise ScenarioError(f"{p / 'suite.json'}: cannot read it ({err})", option) from None
    suite = _board_suite(p, info, info.get("scenarios"))
    if suite.digest != info.get("digest"):
        raise ScenarioError(f"{p / 'suite.toml'}: its digest here is {suite.digest}, "
                            f"suite.json records {info.get('digest')!r}: the board's suite file "
                            "was changed", option)
    return p, info, suite


def _board_suite(p: Path, info: dict, scenarios) -> Suite:
    """The board ``p``'s own ``suite.toml`` under the reductions its ``suite.json`` records,
    restricted to ``scenarios`` (None: every scenario of the file)."""
    from smcarm.studies.bench.suite import load_suite

    ov = info.get("overrides") or {}
    return load_suite(p / "suite.toml", quick=bool(info.get("quick")), trials=ov.get("trials"),
                      draws=ov.get("draws"), scenarios=scenarios)


def _copy_best(src: Path, dst: Path, laws: Sequence[str]) -> None:
    """Each law's ``best.toml`` of the track folder ``src`` into the track folder ``dst`` (a
    law that met no budget there has none)."""
    for k in laws:
        if (src / k / "best.toml").is_file():
            (dst / k).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src / k / "best.toml", dst / k / "best.toml")


# ---- --verify ----------------------------------------------------------------------------------

@dataclass
class Checked:
    """One ``best.toml`` run again by :func:`verify_board`."""

    file: Path
    track: str
    law: str
    seed: int
    draws: int
    mismatches: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.mismatches


@dataclass
class VerifyResult:
    """What :func:`verify_board` found: the files it ran, each with its mismatches."""

    board: Path
    checked: list[Checked]

    @property
    def ok(self) -> bool:
        """Every checked file gave its rows of ``scores.csv`` bit for bit."""
        return all(c.ok for c in self.checked)

    @property
    def mismatches(self) -> list[str]:
        return [m for c in self.checked for m in c.mismatches]


def sample_files(board: Path, suite: Suite, laws: Sequence[str],
                 sample: int | None = None) -> list[tuple[Track, str]]:
    """The (track, law) pairs :func:`verify_board` checks: pair ``j`` is track ``j mod T`` (the
    suite's order) with law ``(j mod T + j div T) mod L`` of the board's laws sorted by key,
    so that one file per track (the default, ``sample = T``) checks ``T`` different laws and
    a later round moves every track on to the next law. Pairs without a ``best.toml`` (a law
    that met no budget there) are passed over; at most ``T * L`` pairs exist."""
    keys = sorted(laws)
    tracks = list(suite.tracks)
    n = len(tracks) if sample is None else sample
    out: list[tuple[Track, str]] = []
    for j in range(len(tracks) * len(keys)):
        if len(out) >= n:
            break
        t = tracks[j % len(tracks)]
        k = keys[(j % len(tracks) + j // len(tracks)) % len(keys)]
        if (board / t.folder / k / "best.toml").is_file():
            out.append((t, k))
    return out


def _check_file(board: Path, suite: Suite, track: Track, law: str, seed: int) -> Checked:
    """Run ``best.toml`` as its header says and compare its rows with ``scores.csv``'s."""
    import tomllib

    from smcarm.outputs.bench_report import _exact
    from smcarm.scenario import load_scenarios
    from smcarm.studies.bench.runner import score_run, scoring_draws

    path = board / track.folder / law / "best.toml"
    draws = suite.track_draws(track)
    ck = Checked(path, track.name, law, seed, draws)
    f = board / track.folder / "scores.csv"
    if not f.is_file():
        raise ScenarioError(f"{f}: file not found (a board keeps every track's scores.csv)",
                            "--verify")
    # the cells exactly as written (float columns by repr: equal text = the same double)
    cols, rows = _csv(f)
    cells = [r for r in rows if r["law"] == law and r["seed"] == str(seed)]
    sc = load_scenarios(path)[0]
    table = tomllib.loads(path.read_text(encoding="utf-8")).get("random", {})
    runs = scoring_draws(sc, suite.score_seed, draws, table, str(path))
    if len(cells) != len(runs):
        ck.mismatches.append(f"{path}: law {law}: scores.csv holds {len(cells)} rows of seed "
                             f"{seed}, best.toml gives {len(runs)} draws")
        return ck
    for r, (x, board_row) in enumerate(zip(runs, cells, strict=True)):
        got = {"seed": seed, "draw": r, **score_run(x, track)}
        for c in cols:
            if c == "law":
                continue
            a, b = board_row[c], _exact(got.get(c))
            if a != b:
                ck.mismatches.append(f"{path}: law {law}, draw {r}, column {c}: scores.csv "
                                     f"{a!r}, best.toml gives {b!r}")
    return ck


def verify_board(board: str | Path, sample: int | None = None,
                 progress=None) -> VerifyResult:
    """Run ``sample`` of a board's ``best.toml`` files again and compare their scoring rows with
    the board's ``scores.csv``, every column as written (docs/bench.md, "Check a board").

    Parameters
    ----------
    board : path
        A published board (or a bench folder).
    sample : int, optional
        How many files (:func:`sample_files`); default one per track.
    progress : callable, optional
        Called with each :class:`Checked` as it is done.

    Raises
    ------
    ScenarioError
        Not a board, or ``sample`` below 1.
    """
    if sample is not None and (isinstance(sample, bool) or not isinstance(sample, int)
                               or sample < 1):
        raise ScenarioError(f"expected a number of files >= 1, got {sample!r}", "--sample")
    p, _, suite = read_board(board)
    with open(p / "tracks.csv", newline="", encoding="utf-8") as fh:
        reps = {(r["track"], r["law"]): r["rep_seed"] for r in csv.DictReader(fh)}
    laws = sorted({k for _, k in reps})
    checked = []
    for track, law in sample_files(p, suite, laws, sample):
        ck = _check_file(p, suite, track, law, int(reps[(track.name, law)]))
        checked.append(ck)
        if progress is not None:
            progress(ck)
    return VerifyResult(p, checked)


# ---- --against ---------------------------------------------------------------------------------

def _same_scores(p: Path, info: dict, option: str) -> None:
    """Refuse, in one line, a board scored under other rules or another scores version than this
    smcarm's: its scores would not be the ones this smcarm computes."""
    from smcarm.studies.bench.scoring import RULES, SCORES_VERSION

    if info.get("rules") != RULES:
        raise ScenarioError(f"{p}: the board was scored under rules {info.get('rules')!r}, this "
                            f"smcarm scores under {RULES!r}: use a board of the same rules",
                            option)
    if "scores" not in info:
        raise ScenarioError(f"{p}: the board records no scores version (published before smcarm "
                            f"recorded one; this smcarm's is {SCORES_VERSION}): its scores "
                            "cannot be shown to be this smcarm's; publish a new bench", option)
    if info.get("scores") != SCORES_VERSION:
        raise ScenarioError(f"{p}: the board's scores version is {info.get('scores')!r}, this "
                            f"smcarm's is {SCORES_VERSION!r}: its scores would not be this "
                            "smcarm's", option)


def bench_against(board: str | Path, laws: Sequence[str], out: str | Path, workers: int = 1,
                  storage: str | None = None, progress: bool = True,
                  command: Sequence[str] | None = None, processes: int | None = None):
    """Bench ``laws`` under a published board's own suite and rules, and write the leaderboard of
    the board's laws and these together into ``out`` (docs/bench.md, "Rank your law against the
    published board").

    The published laws are not run again: their :class:`~smcarm.studies.bench.runner.LawTrack`
    objects are read back (:func:`load_results`) and the ranking, statistics, boards, report and
    ``run.json`` are :func:`~smcarm.studies.bench.runner.finish_bench`'s, as in a bench of every
    law. ``out`` gets every file a full bench writes, except the published laws' studies (their
    ``best.toml`` is copied).

    Returns
    -------
    BenchResult

    Raises
    ------
    ScenarioError
        Not a board; a board of other rules, another scores version or a changed suite; a law
        already on the board, unknown, or named twice.
    """
    from smcarm.laws import get_law
    from smcarm.outputs.folders import output_folder
    from smcarm.studies.bench.runner import (
        BENCH_FILES,
        _check_folder,
        finish_bench,
        peak_memory,
        run_pairs,
        start_bench_folder,
    )
    from smcarm.studies.bench.suite import check_suite

    p, info, suite = read_board(board, "--against")
    _same_scores(p, info, "--against")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ScenarioError(f"expected a number of workers >= 1, got {workers!r}", "--workers")
    keys = [str(k) for k in laws]
    if not keys:
        raise ScenarioError("expected at least one law to rank against the board", "--laws")
    if any("+" in k for k in keys):
        raise ScenarioError(f"a law with an observer ({next(k for k in keys if '+' in k)}) "
                            "cannot be benched: smcarm tune tunes the laws of [laws.<law>] "
                            "tables", "--laws")
    keys = [get_law(k, "--laws").key for k in keys]
    if len(set(keys)) != len(keys):
        raise ScenarioError(f"a law is named twice in {keys}", "--laws")
    published = load_results(p, suite)
    have = list(next(iter(published.values())))
    on = [k for k in keys if k in have]
    if on:
        raise ScenarioError(f"{on[0]} is already on the board {p} (its laws: "
                            f"{', '.join(have)}); --laws names only laws to add", "--laws")
    for k in have:  # the report reads each law's signals and tuned gains
        try:
            get_law(k)
        except ScenarioError:
            raise ScenarioError(f"the board's law {k!r} is not registered here: install its "
                                "plugin (docs/own-law.md) to rank against the board",
                                "--against") from None
    check_suite(suite, [get_law(k) for k in keys])
    outp = Path(out)
    _check_folder(outp, resume=False)
    t_start = time.perf_counter()
    with output_folder(outp, fresh=True, kind="bench", claims=BENCH_FILES):
        url = start_bench_folder(outp, suite, storage)
        with contextlib.ExitStack() as stack:
            results, track_seconds, compiled, procs = run_pairs(
                suite, keys, outp, url, stack, workers=workers, processes=processes,
                progress=progress, published=published)
        for track in suite.tracks:  # the published gains, beside the new laws' folders
            _copy_best(p / track.folder, outp / track.folder, have)
        return finish_bench(outp, suite, [*have, *keys], results, track_seconds, t_start,
                            command=command, storage=url, workers=workers,
                            precompile=compiled, processes=procs,
                            memory=peak_memory(max(procs, compiled["processes"])),
                            against={"board": str(p), "published": have, "added": keys,
                                     "board_seconds": _board_seconds(p)})


def _board_seconds(board: Path) -> float | None:
    """The wall time of the bench (or the benches of its parts) that made ``board``, from its
    ``run.json``; None where it records none."""
    try:
        run = _run_json(board)
    except ScenarioError:
        return None
    s = run.get("parts_seconds", run.get("seconds"))
    return float(s) if isinstance(s, (int, float)) and not isinstance(s, bool) else None


# ---- --merge -----------------------------------------------------------------------------------

def merge_boards(boards: Sequence[str | Path], out: str | Path,
                 command: Sequence[str] | None = None):
    """Merge the boards of partial suites (``smcarm bench --scenarios``) into the board of their
    union, without running anything again (docs/bench.md, "A suite in parts").

    The parts must be benches of one suite file, version, rules, scores version, reductions and
    laws (in one order), over disjoint scenarios. A pair's files do not depend on the rest of
    the suite, so each part's tracks are the whole suite's; the ranking, statistics, boards,
    report and ``run.json`` are then :func:`~smcarm.studies.bench.runner.finish_bench`'s over
    every track, as in one bench of the union. ``run.json`` records every part's wall time,
    machine and load (``parts``) and their sum (``parts_seconds``), and each track's time per
    phase as its part recorded it (``phase_seconds``).

    Returns
    -------
    BenchResult

    Raises
    ------
    ScenarioError
        Fewer than two boards; one that is not a board, is not a partial suite's, or differs
        from the first in its suite, rules, options or laws; scenarios in two parts.
    """
    from smcarm.outputs.folders import output_folder
    from smcarm.studies.bench.runner import (
        BENCH_FILES,
        _check_folder,
        _write_track,
        finish_bench,
        start_bench_folder,
    )

    if len(boards) < 2:
        raise ScenarioError("expected at least two boards of parts of one suite", "--merge")
    t_start = time.perf_counter()
    parts = []
    for b in boards:
        p, info, suite = read_board(b, "--merge")
        _same_scores(p, info, "--merge")
        if not suite.scenarios:
            raise ScenarioError(f"{p}: a board of the whole suite {suite.name!r}; --merge joins "
                                "boards of parts (smcarm bench --scenarios)", "--merge")
        parts.append((p, info, suite))
    p0, info0, s0 = parts[0]
    seen: dict[str, Path] = {}
    laws0: list[str] | None = None  # the first part's, which every other must have
    results: dict = {}
    track_seconds: dict = {}
    phases: dict = {}
    records = []
    for p, info, suite in parts:
        for k in ("suite", "version", "quick", "overrides"):
            if info.get(k) != info0.get(k):
                raise ScenarioError(f"{p}: its {k} is {info.get(k)!r}, {p0}'s is "
                                    f"{info0.get(k)!r}: parts of one suite only", "--merge")
        if suite.text != s0.text:
            raise ScenarioError(f"{p}: its suite.toml differs from {p0}'s: parts of one suite "
                                "file only", "--merge")
        for sc in suite.scenarios:
            if sc in seen:
                raise ScenarioError(f"{p}: scenario {sc!r} is in {seen[sc]} too; the parts must "
                                    "not overlap", "--merge")
            seen[sc] = p
        got = load_results(p, suite)
        laws = list(next(iter(got.values())))
        laws0 = laws if laws0 is None else laws0
        if laws != laws0:
            raise ScenarioError(f"{p}: its laws are {laws}, {p0}'s {laws0}: parts of one bench "
                                "have the same laws, in the same order", "--merge")
        results.update(got)
        run = _run_json(p)
        track_seconds.update(run.get("track_seconds", {}))
        phases.update(run.get("phase_seconds", {}))
        records.extend(_part_records(p, run, suite))
    whole = _board_suite(p0, info0, None)
    every = list(dict.fromkeys(t.scenario for t in whole.tracks))
    union = [sc for sc in every if sc in seen]
    suite = whole if union == every else _board_suite(p0, info0, union)
    outp = Path(out)
    _check_folder(outp, resume=False)
    with output_folder(outp, fresh=True, kind="bench", claims=BENCH_FILES):
        start_bench_folder(outp, suite, "memory")
        for track in suite.tracks:
            (outp / track.folder).mkdir(exist_ok=True)
            _write_track(outp, track, list(results[track.name].values()))
            _copy_best(seen[track.scenario] / track.folder, outp / track.folder, laws0)
        total = sum(r["seconds"] or 0.0 for r in records)
        return finish_bench(outp, suite, laws0, {t.name: results[t.name] for t in suite.tracks},
                            {t.name: track_seconds.get(t.name) for t in suite.tracks}, t_start,
                            command=command, storage=None, parts=records,
                            parts_seconds=total,
                            phase_seconds={t.name: phases[t.name] for t in suite.tracks
                                           if t.name in phases})


def _part_records(p: Path, run: dict, suite: Suite) -> list[dict]:
    """What a merge records of the part ``p`` (its ``run.json`` is ``run``): its bench's
    board, scenarios, wall time, machine, processes, memory, whether it resumed, and the code
    and date it ran with (its ``smcarm`` version, ``git_commit``, ``git_dirty`` and
    ``date_utc``: the time was measured with that code, not the merge's); or, for a merged
    board, the parts it was merged from (the benches took the time, not the merge)."""
    if run.get("parts"):
        return [dict(r) for r in run["parts"]]
    return [{"board": str(p), "scenarios": list(suite.scenarios),
             "seconds": run.get("seconds"), "machine": run.get("machine"),
             "processes": run.get("processes"), "memory": run.get("memory"),
             **({"resumed": True} if run.get("resumed") else {}),
             **{k: run[k] for k in ("smcarm", "git_commit", "git_dirty", "date_utc")
                if k in run}}]


def _run_json(board: Path) -> dict:
    try:
        doc = json.loads((board / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ScenarioError(f"{board / 'run.json'}: cannot read it ({err})", "--merge") from None
    return doc if isinstance(doc, dict) else {}

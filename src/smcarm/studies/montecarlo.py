"""Monte Carlo robustness campaigns: many draws of a scenario's uncertain quantities.

A scenario file marks quantities as random in a ``[random]`` table (docs/montecarlo.md)::

    [random]
    "nominal.scale" = { dist = "uniform", low = 0.5, high = 0.9 }
    "plant.disturbance.sine[0].amplitude" = { dist = "uniform", low = [1.5, 0.5], high = [4, 2] }
    "initial.q_offset" = { dist = "normal", mean = 0.0, std = 0.01 }

Run ``r`` of a campaign with seed ``S`` draws its values, in the order of the table, from
``numpy.random.default_rng(SeedSequence([S, r]).spawn(2)[0])``, and its sensor-noise seed from the
second child. A run therefore depends on ``(S, r)`` only: results are the same whatever the number
of workers, their order, a resume, or the scheduler. Every controller of the file runs on the same
draw (common random numbers, so controllers are compared on equal terms).

``runs.csv`` is append-only while the campaign runs (each finished chunk of runs is written with
one ``write`` then ``flush`` + ``fsync``); a resume drops a torn last line, keeps every complete
row and runs only the missing ``(run, law)`` pairs. At the end the file is rewritten sorted
by ``(run, law)`` so that it is byte-identical across worker counts.

Both CSVs name a law by its registry key (``law``, e.g. ``biftsmc``) and, beside it, by its
display label (``label``, e.g. ``BIFTSMC``). A ``runs.csv`` of an earlier version, whose one
``controller`` column held the label, is resumed: its labels are mapped back to the campaign's
keys (:data:`OLD_LAW_COLUMN`) and the file rewritten in today's layout.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import sys
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smcarm.analysis.metrics import (
    OPTIONAL_COLUMNS,
    RENAMED_COLUMNS,
    STATUSES,
    metric_columns,
)
from smcarm.engine.prepare import task_labels
from smcarm.errors import ScenarioError, SimulationDiverged, SmcarmError, WorkerDied
from smcarm.outputs.folders import (
    LOCK,
    MANIFEST,
    OutputExistsError,
    figure_files,
    figure_options,
    format_number,
    is_tmp,
    output_folder,
    remove_stale_tmp,
    write_run_json,
    write_text_atomic,
)
from smcarm.scenario.random import RandomEntry, apply_draw, draw, parse_random

BASE_COLUMNS = ["run", "law", "label", "status", "t_fail", "message"]
#: Where in a row of ``runs.csv`` its law key and status are.
_LAW, _STATUS = BASE_COLUMNS.index("law"), BASE_COLUMNS.index("status")
#: The column that named a run's law before it had a key and a label (0.2, 0.3 development
#: versions): the law's label, read back under ``label`` (the mechanism of
#: :data:`~smcarm.analysis.metrics.RENAMED_COLUMNS`), its key looked up in the campaign.
OLD_LAW_COLUMN = {"controller": "label"}


@dataclass
class Campaign:
    """A parsed campaign: the scenario document, its base scenarios and the random entries."""

    doc: dict
    source: str
    entries: list[RandomEntry]
    controllers: list[str]  # law keys, in file order
    labels: dict[str, str] = field(default_factory=dict)  # law key → display label

    @property
    def draw_columns(self) -> list[str]:
        """Columns of the drawn values, in table order."""
        return [c for e in self.entries for c in e.columns()]

    def digest(self) -> str:
        """Hash of the scenario document (a resume must see the same one)."""
        return hashlib.sha1(json.dumps(self.doc, sort_keys=True, default=str).encode()
                            ).hexdigest()[:16]


_BASE: dict[str, list] = {}


def _base_scenarios(doc: dict, source: str):
    """The file's scenarios, built once per process (the reference stays the same object, so its
    samples stay cached across runs)."""
    from smcarm.scenario import scenarios_from_dict

    key = hashlib.sha1(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()
    hit = _BASE.get(key)
    if hit is None:
        hit = _BASE[key] = scenarios_from_dict(doc, source, Path(source).parent)
    return hit


def load_campaign(path: str | Path, controllers: Sequence[str] | None = None) -> Campaign:
    """Read a scenario file with a ``[random]`` table (raises :class:`ScenarioError`)."""
    from smcarm.scenario.loader import _read_toml, laws_table

    path = Path(path)
    doc = _read_toml(path, str(path))
    table = laws_table(doc, str(path))
    if controllers:
        ctrl = doc.get(table, {})
        for c in controllers:
            if c not in ctrl:
                raise ScenarioError(f"law {c!r} is not in the file; it has "
                                    f"{sorted(ctrl)}", str(path), table)
        doc = {**doc, table: {k: v for k, v in ctrl.items() if k in controllers}}
    base = _base_scenarios(doc, str(path))
    if "random" not in doc:
        raise ScenarioError("missing required table [random] (the quantities to draw)",
                            str(path), "random")
    n_sines = base[0].plant.disturbance.amplitude.shape[0]
    entries = parse_random(doc["random"], base[0].n, n_sines, str(path))
    return Campaign(doc, str(path), entries, [sc.law.key for sc in base],
                    {sc.law.key: sc.law.label for sc in base})


def show_draw(camp: Campaign, seed: int, run: int) -> list[str]:
    """What run ``run`` of the campaign with ``seed`` draws, without running it: one line per
    drawn value (its ``runs.csv`` column, ``repr`` of the float: the exact value) and the run's
    sensor-noise seed (``[deployment] seed`` of the run's scenario), by the campaign's one
    :func:`~smcarm.scenario.random.draw`.

    Raises
    ------
    ScenarioError
        ``seed`` or ``run`` not an integer >= 0.
    """
    for name, v in (("--seed", seed), ("--show-draw", run)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
            raise ScenarioError(f"{name}: expected an integer >= 0, got {v!r}")
    values, noise_seed = draw(camp.entries, int(seed), int(run))
    lines = [f"run {run} of seed {seed} ({camp.source}):"]
    for e in camp.entries:
        for col, x in zip(e.columns(), np.atleast_1d(values[e.name]), strict=True):
            lines.append(f"{col} = {float(x)!r}")
    lines.append(f"noise_seed = {noise_seed}")
    return lines


def check_first_draw(camp: Campaign, seed: int) -> None:
    """Build and check run 0's scenarios before any folder or worker exists, so that a campaign
    that cannot run (a drawn scale <= 0, a bad seed, ...) is one line, not a table of error
    rows."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ScenarioError(f"the campaign seed must be an integer >= 0, got {seed!r}")
    values, noise_seed = draw(camp.entries, int(seed), 0)
    cache: dict = {}
    for sc in _base_scenarios(camp.doc, camp.source):
        try:
            apply_draw(sc, values, noise_seed, cache).check()
        except ScenarioError as err:
            raise ScenarioError(f"run 0 (seed {seed}): {err.message}", camp.source,
                                err.field) from None


#: Seconds a ``--scheduler`` is given to answer (``--scheduler-timeout``). Dask's own default
#: is 30 s of retries, too long to learn that an address is wrong; a scheduler that is up
#: answers within milliseconds on a local network.
SCHEDULER_TIMEOUT = 5.0


def _connect(scheduler: str, timeout: float | None = None):
    """A ``distributed.Client`` of ``scheduler``, given ``timeout`` seconds to connect (default
    :data:`SCHEDULER_TIMEOUT`; one-line errors: missing extra, bad address, no answer)."""
    timeout = SCHEDULER_TIMEOUT if timeout is None else float(timeout)
    try:
        from distributed import Client
    except ImportError:
        raise SmcarmError("--scheduler needs dask.distributed: pip install "
                          "'smcarm[dist]'") from None
    try:
        return Client(scheduler, timeout=timeout)
    except (OSError, ValueError, TypeError) as err:
        raise SmcarmError(f"--scheduler {scheduler}: cannot connect within {timeout:g} s "
                          f"({str(err).splitlines()[0] if str(err) else type(err).__name__}; "
                          "--scheduler-timeout gives it longer)") from None


def run_chunk(doc: dict, source: str, seed: int, todo: Sequence[tuple[int, Sequence[str]]],
              law_modules: Sequence[str] = (), batch: bool = True) -> list[list[str]]:
    """Simulate ``todo`` = [(run, [law keys])]; return formatted CSV rows.

    Runs in worker processes (local pool or Dask); everything it needs travels as plain data.
    ``law_modules`` are imported first: the modules whose laws the parent registered at run time
    (plugin laws from entry points are found by every process on its own).

    ``batch`` (default): each controller's draws run in one compiled call
    (:func:`smcarm.engine.batch.run_batch`) and are scored in one pass
    (:func:`~smcarm.engine.batch.finish_batch`). ``batch = False`` runs every draw through
    :func:`smcarm.simulate` and ``Result.metrics``, the plain definition the batched rows equal
    bit for bit (tests/test_studies_montecarlo.py). A MuJoCo plant always runs that way.
    """
    from smcarm.laws.registry import import_law_modules

    import_law_modules(law_modules)
    from smcarm.scenario.loader import _read_toml  # noqa: F401  (warm the import in workers)

    base = _base_scenarios(doc, source)
    n_sines = base[0].plant.disturbance.amplitude.shape[0]
    entries = parse_random(doc["random"], base[0].n, n_sines, source)
    cols = metric_columns(base[0].n, task_labels(base[0]))  # None: joint-space
    draws = {}
    for run, _ in todo:
        values, noise_seed = draw(entries, seed, run)
        draws[run] = (values, noise_seed, [format_number(x) for e in entries
                                           for x in values[e.name]], {})
    out: dict[tuple[int, str], list[str]] = {}
    batched = []
    for sc in base:
        if not batch or getattr(sc.plant, "engine", "smcarm") != "smcarm":
            for run, keys in todo:
                if sc.law.key in keys:
                    out[run, sc.law.key] = _simulate_row(sc, run, draws[run], cols)
        else:
            batched.append(sc)
    if batched:
        out.update(_batch_rows(batched, todo, draws, cols))
    return [out[run, sc.law.key] for run, keys in todo for sc in base
            if sc.law.key in keys]


def _simulate_row(sc, run: int, drawn, cols: list[str]) -> list[str]:
    """One run's row by :func:`smcarm.simulate` and ``Result.metrics`` (the plain path)."""
    from smcarm.sim import simulate

    values, noise_seed, cells, cache = drawn
    head = [str(run), sc.law.key, sc.law.label]
    try:
        res = simulate(apply_draw(sc, values, noise_seed, cache))
        m = res.metrics()
        bad = [c for c in cols if c not in OPTIONAL_COLUMNS
               and not math.isfinite(m.get(c, math.nan))]
        if bad:
            raise SmcarmError(f"non-finite metric {bad[0]}")
        return head + [res.status, "", res.status_detail] + cells + [_cell(m[c]) for c in cols]
    except SimulationDiverged as err:
        return head + ["diverged", format_number(err.t), str(err)] + cells + [""] * len(cols)
    except Exception as err:  # noqa: BLE001 - a failed run is a row, not a crash
        return _error_row(head, err, cells, cols)


def _error_row(head: list[str], err: BaseException, cells: list[str], cols) -> list[str]:
    msg = f"{type(err).__name__}: {err}".replace("\n", " ")
    return head + ["error", "", msg] + cells + [""] * len(cols)


def _batch_rows(controllers, todo: Sequence[tuple[int, Sequence[str]]], draws: dict,
                cols: list[str]) -> dict[tuple[int, str], list[str]]:
    """The rows of ``todo`` for the ``controllers`` (scenarios), each controller's loops in
    compiled batches.

    The runs are assembled run by run, every controller of a run after the other, so that
    they share the run's drawn plant and its disturbance samples (sampled once per run, as
    the plain path does); a batch holds what :data:`~smcarm.engine.batch.BATCH_BYTES` allows.
    """
    from smcarm.engine.batch import BATCH_BYTES, per_draw_bytes
    from smcarm.engine.prepare import exogenous_shape, prepare

    out: dict[tuple[int, str], list[str]] = {}
    todo = list(todo)
    cap = None
    shape = exogenous_shape(controllers[0])
    # drawn disturbances are sampled straight into the batch's stacked input, one row per
    # run (every controller of a run shares its row): no per-draw array, no stacking copy
    drawn = any(name.startswith("plant.disturbance") for run, _ in todo[:1]
                for name in draws[run][0])
    # draws per call before the first is assembled: per_draw_bytes without the small noise
    # (an upper bound), so that no more rows are allocated than a call takes
    nz = max(len(sc.law.initial_state(sc.plant.n)) for sc in controllers)
    first = max(1, BATCH_BYTES // (8 * (shape[0] * (6 * shape[2] + nz + 1) + math.prod(shape))))
    while todo:
        prepared: dict[int, list] = {id(sc): [] for sc in controllers}
        members: dict[int, list[int]] = {id(sc): [] for sc in controllers}
        size = 0
        rows = min(len(todo), cap or first) if drawn else 0
        # no NaN fill: a row enters a loop only as a draw's samples, which Disturbance.sample
        # writes whole (every element) before the draw's PreparedRun exists
        dist_rows = np.empty((rows, *shape))
        k = 0
        while todo and (cap is None or size < cap):
            run, keys = todo.pop(0)
            values, noise_seed, cells, cache = draws[run]
            row = dist_rows[k] if k < rows else None
            k += 1
            for sc in controllers:
                if sc.law.key not in keys:
                    continue
                try:
                    p = prepare(apply_draw(sc, values, noise_seed, cache), dist_out=row)
                except Exception as err:  # noqa: BLE001 - as the plain path records it
                    out[run, sc.law.key] = _error_row([str(run), sc.law.key, sc.law.label],
                                                      err, cells, cols)
                    continue
                prepared[id(sc)].append(p)
                members[id(sc)].append(run)
                if cap is None:  # memory per call: bounded whatever the chunk size
                    cap = max(1, BATCH_BYTES // per_draw_bytes(p))
            size = max(len(m) for m in members.values())
        for sc in controllers:
            if members[id(sc)]:
                out.update(_run_batch_rows(sc, prepared[id(sc)], members[id(sc)], draws,
                                           cols))
    return out


def _run_batch_rows(sc, prepared: list, runs: list[int], draws: dict, cols: list[str]
                    ) -> dict[tuple[int, str], list[str]]:
    """The rows of one controller's prepared runs, their loops in one batch."""
    from smcarm.engine.batch import finish_batch, run_batch

    key = sc.law.key
    out: dict[tuple[int, str], list[str]] = {}
    try:
        outcomes = finish_batch(prepared, run_batch(prepared))
    except Exception:  # noqa: BLE001 - e.g. a law that fails to compile: the plain path
        for run in runs:  # gives each run its own row, as it always has
            out[run, key] = _simulate_row(sc, run, draws[run], cols)
        return out
    for run, o in zip(runs, outcomes, strict=True):
        cells = draws[run][2]
        head = [str(run), key, sc.law.label]
        if o.diverged is not None:
            out[run, key] = (head + ["diverged", format_number(o.diverged.t), o.detail]
                             + cells + [""] * len(cols))
            continue
        if o.error is not None:
            out[run, key] = _error_row(head, o.error, cells, cols)
            continue
        m = o.metrics
        bad = [c for c in cols if c not in OPTIONAL_COLUMNS
               and not math.isfinite(m.get(c, math.nan))]
        if bad:
            out[run, key] = _error_row(head, SmcarmError(f"non-finite metric {bad[0]}"),
                                       cells, cols)
            continue
        out[run, key] = head + [o.status, "", o.detail] + cells + [_cell(m[c]) for c in cols]
    return out


def _cell(v: float) -> str:
    """A metric as written: empty for NaN (a limit the model does not declare)."""
    return format_number(v) if math.isfinite(v) else ""


def _init_worker(parent: int) -> None:
    """Pool-worker initializer: exit when the campaign process dies (e.g. SIGKILL), instead of
    lingering as an orphan; only the parent writes files, so nothing is lost."""
    from smcarm._procs import die_with_parent

    die_with_parent(parent)


def _csv_line(row: Sequence[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(row)
    return buf.getvalue()


#: Largest ``campaign.json`` read back (it holds a scenario path, a digest and a seed).
MAX_META_BYTES = 1 << 20
#: Bytes of ``runs.csv`` allowed per (run, controller) pair on top of :data:`_RUNS_CSV_BASE`
#: (a row is a few hundred bytes; its message, a diverged state or an exception text, may be
#: long), so a file far larger than its campaign can produce is refused before it is read.
MAX_ROW_BYTES = 64 << 10
_RUNS_CSV_BASE = 1 << 20
#: Most runs of a campaign whose ``runs.csv`` is read back (``smcarm.cli.MAX_RUNS``, the most
#: ``--runs`` takes).
MAX_RUNS_READ = 1_000_000
_RUN_NUMBER = re.compile(r"[0-9]{1,9}")


def _runs_csv_cap(pairs: int) -> int:
    """Largest ``runs.csv`` a campaign of ``pairs`` (run, controller) pairs reads back."""
    return _RUNS_CSV_BASE + max(int(pairs), 0) * MAX_ROW_BYTES


def _is_number(cell: str) -> bool:
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _read_existing(path: Path, header: list[str], controllers: Sequence[str] | None = None,
                   max_bytes: int | None = None,
                   labels: Mapping[str, str] | None = None) -> list[list[str]]:
    """Complete rows of an interrupted ``runs.csv``; the file is cut back to them.

    Only the last line can be torn by a kill (rows are appended whole, then fsync'ed); any other
    damage is reported in one line naming the file and the line (a row of the wrong length, an
    unknown status or law, a number that is not one). A header of an earlier version, whose
    limit columns were named ``tau_over`` / ``dq_over``, is read under today's names and the
    file rewritten with them. So is one whose law was a ``controller`` column holding its label
    (:data:`OLD_LAW_COLUMN`): each row gets the key of its label, from ``labels`` (key → label,
    the campaign's) or else the registry (:func:`~smcarm.laws.registry.law_of_label`); a label
    that names no law of ``controllers`` is refused in one line. The file must be a regular file
    of at most ``max_bytes`` (a resume passes :func:`_runs_csv_cap` of its campaign; the
    default is what the largest campaign of ``controllers``, :data:`MAX_RUNS_READ` runs, can
    fill).
    """
    from smcarm._files import read_regular

    if max_bytes is None:
        max_bytes = _runs_csv_cap(MAX_RUNS_READ * max(len(controllers or ()), 1))
    raw = read_regular(path, max_bytes, "a campaign's runs.csv", SmcarmError)
    end = raw.rfind(b"\n") + 1           # a torn last line has no newline yet
    if end == 0 and raw and not raw.startswith(_csv_line(header).encode()[:len(raw)]):
        raise SmcarmError(f"{path}: corrupted runs.csv (no complete line)")
    try:
        text = raw[:end].decode("utf-8")
        rows = list(csv.reader(io.StringIO(text)))
    except (UnicodeDecodeError, csv.Error) as err:
        raise SmcarmError(f"{path}: corrupted runs.csv ({type(err).__name__})") from None
    if not rows:  # killed while the header was being written
        write_text_atomic(path, _csv_line(header))
        return []
    first = rows[0]
    old = len(first) > _LAW and first[_LAW] in OLD_LAW_COLUMN
    if old:  # an earlier version's one label column where ``law, label`` are now
        first = [*first[:_LAW], "law", *(OLD_LAW_COLUMN.get(c, c) for c in first[_LAW:])]
    renamed = [RENAMED_COLUMNS.get(c, c) for c in first]
    if renamed != header:
        raise SmcarmError(f"{path}: not a runs.csv of this campaign (header differs)")
    key_of = _label_keys(labels) if old else {}
    statuses = set(STATUSES)
    numeric = range(len(BASE_COLUMNS), len(header))
    width = len(header) - old  # fields of a row as the file has them
    good = []
    for k, r in enumerate(rows[1:], start=2):
        if len(r) != width:
            raise SmcarmError(f"{path}: corrupted runs.csv at line {k} ({len(r)} fields, "
                              f"expected {width}); move it away to start again")
        if old:
            key = key_of(r[_LAW])
            if key is None or (controllers is not None and key not in controllers):
                raise SmcarmError(f"{path}: line {k}: controller {r[_LAW][:40]!r} is not a "
                                  "law of this campaign (an earlier version's runs.csv names "
                                  "each law by its label); move it away to start again")
            r = [*r[:_LAW], key, *r[_LAW:]]
        if not _RUN_NUMBER.fullmatch(r[0]) or (controllers is not None
                                               and r[_LAW] not in controllers):
            raise SmcarmError(f"{path}: corrupted runs.csv at line {k} (run {r[0][:40]!r}, "
                              f"law {r[_LAW][:40]!r})")
        if r[_STATUS] not in statuses:
            raise SmcarmError(f"{path}: corrupted runs.csv at line {k} (status "
                              f"{r[_STATUS][:40]!r}; expected one of {', '.join(STATUSES)})")
        bad = next((i for i in (_STATUS + 1, *numeric) if r[i] != "" and not _is_number(r[i])),
                   None)
        if bad is not None:
            raise SmcarmError(f"{path}: corrupted runs.csv at line {k} ({header[bad]} "
                              f"{r[bad][:40]!r} is not a number)")
        good.append(r)
    if end != len(raw) or len(good) != len(rows) - 1 or rows[0] != header:
        write_text_atomic(path, "".join(_csv_line(r) for r in [header, *good]))
    return good


def _label_keys(labels: Mapping[str, str] | None):
    """Label → law key, for an earlier version's ``runs.csv``: by ``labels`` (key → label)
    when given, else by the registry's labels; None for a label neither knows."""
    if labels is not None:
        by_label = {lab: key for key, lab in labels.items()}
        return by_label.get
    from smcarm.laws.registry import law_of_label

    def key_of(label: str) -> str | None:
        law = law_of_label(label)
        return None if law is None else law.key

    return key_of


def _read_meta(path: Path) -> dict:
    """``campaign.json``, or a one-line diagnosis naming it."""
    from smcarm._files import read_regular

    raw = read_regular(path, MAX_META_BYTES, "a campaign file (campaign.json)", SmcarmError)
    try:
        meta = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        what = "empty" if not raw else type(err).__name__
        raise SmcarmError(f"{path}: not a valid campaign file ({what}); move the folder away "
                          "to start the campaign again") from None
    if not isinstance(meta, dict) or "digest" not in meta or "seed" not in meta:
        raise SmcarmError(f"{path}: not a valid campaign file (no digest and seed)")
    if not isinstance(meta["digest"], str) or isinstance(meta["seed"], bool) \
            or not isinstance(meta["seed"], int):
        raise SmcarmError(f"{path}: not a valid campaign file (digest must be text, seed an "
                          "integer)")
    return meta


#: The files a campaign writes at the top of its folder, besides its figures.
CAMPAIGN_NAMES = ("campaign.json", "runs.csv", "summary.csv", "run.json", "scenario.toml")
#: Its figures' stems, in the formats being written.
CAMPAIGN_FIGURES = ("mc_errors", "mc_torque")
#: What a campaign writes into its folder (glob patterns).
CAMPAIGN_FILES = (*CAMPAIGN_NAMES, "mc_*.png", "mc_*.pdf", "mc_*.svg")


def _campaign_claims(figures: bool, formats: Sequence[str] | None) -> list[str]:
    """The names a campaign writes at the top of its folder."""
    with figure_options(formats):
        return [*CAMPAIGN_NAMES, *(figure_files(CAMPAIGN_FIGURES) if figures else [])]


def _only_leftovers(out: Path) -> bool:
    """Whether ``out`` holds nothing but what a campaign killed at its start leaves."""
    return all(p.is_file() and (is_tmp(p) or p.name in (MANIFEST, LOCK)) for p in out.iterdir())


def _append(fh, rows: list[list[str]]) -> None:
    fh.write("".join(_csv_line(r) for r in rows))
    fh.flush()
    os.fsync(fh.fileno())


def run_campaign(scenario: str | Path, out_dir: str | Path, runs: int, seed: int = 0,
                 workers: int = 1, resume: bool = False, scheduler: str | None = None,
                 controllers: Sequence[str] | None = None, progress: bool = True,
                 chunk: int | None = None, figures: bool = True,
                 formats: Sequence[str] | None = None, dpi: int | None = None,
                 command: Sequence[str] | None = None, force: bool = False,
                 batch: bool = True, scheduler_timeout: float | None = None) -> dict:
    """Run (or finish) a campaign and write ``runs.csv``, ``summary.csv`` and figures.

    Parameters
    ----------
    scenario : path
        Scenario file with a ``[random]`` table.
    out_dir : path
        Campaign directory. Refused if it holds files, unless ``resume``.
    runs, seed : int
        Number of draws and campaign seed.
    workers : int
        Local processes (1 = in this process). Ignored with ``scheduler``.
    resume : bool
        Continue the campaign in ``out_dir`` (same scenario and seed), running only missing pairs.
    scheduler : str, optional
        Address of a Dask distributed scheduler to run the chunks on.
    scheduler_timeout : float, optional
        Seconds the scheduler is given to answer each connection (default
        :data:`SCHEDULER_TIMEOUT`).
    controllers : sequence of str, optional
        Keys of the controllers to run (default: all in the file).
    chunk : int, optional
        Runs per task (default: enough tasks for about 4 per worker, at most 20 runs each).
    force : bool
        Start a new campaign in a folder holding smcarm's earlier outputs: the earlier
        campaign's files (listed in its ``manifest.json``) are removed first, files smcarm did
        not write are kept (one of them under a name the campaign writes is refused).
    formats, dpi : optional
        Figure formats and resolution (:func:`smcarm.outputs.folders.save_figure`).
    command : sequence of str, optional
        Command line recorded in ``run.json`` (default ``sys.argv``).
    batch : bool
        Run each chunk's draws of a controller in one compiled call (default). ``False`` runs
        every draw through :func:`smcarm.simulate`, the plain definition; the rows are the
        same, bit for bit (:func:`run_chunk`).

    Raises
    ------
    WorkerDied
        A local worker process died (killed, out of memory); the rows written so far stay in
        ``runs.csv`` and a ``resume`` finishes the campaign.

    Returns
    -------
    dict
        ``{"rows": sorted rows, "summary": summary rows, "columns": header}``.
    """
    camp = load_campaign(scenario, controllers)
    if runs < 1:
        raise ScenarioError(f"--runs must be >= 1, got {runs}")
    if resume and force:
        raise ScenarioError("--resume finishes the campaign, --force starts a new one: pass "
                            "one", "--force")
    check_first_draw(camp, seed)
    if scheduler:  # a wrong or dead address is one line before the folder exists
        _connect(scheduler, scheduler_timeout).close()
    out = Path(out_dir)
    base = _base_scenarios(camp.doc, camp.source)
    cols = metric_columns(base[0].n, task_labels(base[0]))  # None: joint-space
    header = BASE_COLUMNS + camp.draw_columns + cols
    meta = {"scenario": camp.source, "digest": camp.digest(), "seed": int(seed)}
    runs_csv, meta_path = out / "runs.csv", out / "campaign.json"
    cap = _runs_csv_cap(runs * len(camp.controllers))
    existing: list[list[str]] = []
    if out.is_dir():
        remove_stale_tmp(out)  # a kill during an atomic write leaves only its temporary file
    if resume and os.path.lexists(meta_path):
        old = _read_meta(meta_path)
        if old.get("digest") != meta["digest"] or old.get("seed") != meta["seed"]:
            raise SmcarmError(f"{out}: --resume with a different scenario or seed than the "
                              f"campaign there (seed {old.get('seed')})")
        if runs_csv.exists():
            existing = _read_existing(runs_csv, header, camp.controllers, cap, camp.labels)
    else:
        if resume and out.is_dir() and runs_csv.exists():
            raise SmcarmError(f"{meta_path}: missing; {out} is not a campaign folder smcarm "
                              "can resume")
        if out.exists() and (not out.is_dir() or not (_only_leftovers(out) and resume)
                             and not force and any(out.iterdir())):
            raise OutputExistsError(f"{out}: campaign directory exists and is not empty; pass "
                                    "--resume to continue it, or --force to start a new one")
        out.mkdir(parents=True, exist_ok=True)
    # a matching campaign.json makes the folder this campaign's: its files are ours to continue
    adopt = CAMPAIGN_FILES if resume and meta_path.exists() else ()
    # --force: the earlier campaign's runs.csv and campaign.json go first (runs.csv is appended
    # to), the rest of its outputs when the new one is written; a user's file is refused first
    opts: dict = {"fresh": False}
    if force:
        opts = {"fresh": True, "force": True, "claims": _campaign_claims(figures, formats),
                "clear": ("campaign.json", "runs.csv", "summary.csv")}
    with output_folder(out, adopt=adopt, **opts), figure_options(formats, dpi):
        if not meta_path.exists():
            write_text_atomic(meta_path, json.dumps(meta, indent=1) + "\n")
        if not runs_csv.exists():
            write_text_atomic(runs_csv, _csv_line(header))
        _write_provenance(out, camp, base, seed, runs, command, resumed=bool(existing))
        _execute(out, camp, base, header, existing, runs, seed, workers, scheduler, progress,
                 chunk, batch, scheduler_timeout)
        return finalize(out, header, camp, cols, figures)


def _write_provenance(out: Path, camp: Campaign, base, seed: int, runs: int, command,
                      resumed: bool) -> None:
    from smcarm.scenario.writer import scenario_toml

    write_text_atomic(out / "scenario.toml",
                      scenario_toml(base, random=camp.doc["random"], folder=out))
    write_run_json(out, command, {"campaign": int(seed)}, runs=int(runs), resumed=resumed,
                   scenario_file=camp.source)


def _execute(out: Path, camp: Campaign, base, header, existing, runs, seed, workers, scheduler,
             progress, chunk, batch: bool = True,
             scheduler_timeout: float | None = None) -> None:
    """Run the missing ``(run, law)`` pairs, appending their rows to ``runs.csv``."""
    runs_csv = out / "runs.csv"
    done = {(int(r[0]), r[_LAW]) for r in existing}
    todo = []
    for r in range(runs):
        missing = [c for c in camp.controllers if (r, c) not in done]
        if missing:
            todo.append((r, missing))
    n_pairs = runs * len(camp.controllers)
    nw = max(1, int(workers))
    size = chunk or max(1, min(20, math.ceil(len(todo) / (4 * nw))))
    tasks = [todo[i:i + size] for i in range(0, len(todo), size)]
    from tqdm import tqdm

    bar = tqdm(total=n_pairs, initial=n_pairs - sum(len(m) for _, m in todo), unit="sim",
               desc="runs x controllers",
               disable=not progress, file=sys.stderr, smoothing=0.1, dynamic_ncols=True)
    have = [n_pairs - sum(len(m) for _, m in todo)]  # a disabled bar does not count
    with open(runs_csv, "a", encoding="utf-8", newline="") as fh, bar:
        def take(rows):
            _append(fh, rows)
            bar.update(len(rows))
            have[0] += len(rows)

        from smcarm.laws import REGISTRY

        args = (camp.doc, camp.source, int(seed))
        mods = tuple(REGISTRY.runtime_modules)
        if scheduler:
            client = _connect(scheduler, scheduler_timeout)  # first: the missing-extra line
            from distributed import as_completed as d_completed
            from distributed.scheduler import KilledWorker

            with client:
                futs = [client.submit(run_chunk, *args, t, mods, batch, pure=False)
                        for t in tasks]
                try:
                    for f in d_completed(futs):
                        take(f.result())
                except KilledWorker:
                    raise WorkerDied(f"{out}: Dask workers died running a chunk, with "
                                     f"{have[0]} of {n_pairs} simulations done; their rows "
                                     "are kept in runs.csv: finish with --resume") from None
        elif nw == 1 or len(tasks) <= 1:
            for t in tasks:
                take(run_chunk(*args, t, mods, batch))
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(nw, mp_context=mp.get_context("spawn"),
                                     initializer=_init_worker,
                                     initargs=(os.getpid(),)) as pool:
                futs = [pool.submit(run_chunk, *args, t, mods, batch) for t in tasks]
                try:
                    for f in as_completed(futs):
                        take(f.result())
                except BrokenProcessPool:
                    for f in futs:
                        f.cancel()
                    raise WorkerDied(f"{out}: a worker process died (killed, or out of "
                                     f"memory) with {have[0]} of {n_pairs} simulations "
                                     "done; their rows are kept in runs.csv: finish with "
                                     "--resume (fewer --workers if memory ran out)") from None


def finalize(out: Path, header: list[str], camp: Campaign, cols: list[str],
             figures: bool = True) -> dict:
    """Sort ``runs.csv`` by (run, law) and write ``summary.csv`` and the figures."""
    rows = _read_existing(out / "runs.csv", header, camp.controllers, labels=camp.labels)
    order = {c: i for i, c in enumerate(camp.controllers)}
    rows = sorted({(r[0], r[_LAW]): r for r in rows}.values(),
                  key=lambda r: (int(r[0]), order.get(r[_LAW], 99)))
    write_text_atomic(out / "runs.csv", "".join(_csv_line(r) for r in [header, *rows]))
    summary = summarize(rows, header, camp.controllers, cols, camp.labels)
    shead = ["law", "label", "runs", "ok", "lost", "diverged", "error", "success_rate"]
    shead += [f"{c}_{s}" for c in cols for s in ("median", "p95", "worst")]
    text = _csv_line(shead) + "".join(_csv_line([s.get(k, "") for k in shead]) for s in summary)
    write_text_atomic(out / "summary.csv", text)
    if figures:
        from smcarm.outputs.figures import montecarlo_figure

        # the figure shows laws by label (its ticks and colours)
        data = {s["label"]: d for s, d in zip(summary, _metric_arrays(
            rows, header, camp.controllers, cols).values(), strict=True)}
        for group, names in (("errors", [c for c in cols if c.startswith("e_")]),
                             ("torque", ["tau_max", "tv_tau"])):
            montecarlo_figure(data, names, out / f"mc_{group}.png",
                              title=f"{camp.doc.get('name', 'campaign')}: "
                                    f"{len({r[0] for r in rows})} runs per controller",
                              counts={s["label"]: {k: int(s[k]) for k in
                                                        ("ok", "lost", "diverged", "error")}
                                      for s in summary})
    return {"rows": rows, "summary": summary, "columns": header}


#: Statuses whose rows hold metric values (a lost run finished: its errors are measured).
MEASURED = ("ok", "lost")


def _metric_arrays(rows, header, controllers, cols) -> dict:
    """Metric values of the runs that finished (``ok`` and ``lost``), per law key (in the
    order of ``controllers``)."""
    idx = {c: header.index(c) for c in cols}
    data = {key: {c: [] for c in cols} for key in controllers}
    for r in rows:
        if r[_STATUS] in MEASURED and r[_LAW] in data:
            for c in cols:
                if r[idx[c]] != "":
                    data[r[_LAW]][c].append(float(r[idx[c]]))
    return {key: {c: np.asarray(v) for c, v in d.items()} for key, d in data.items()}


#: What ``success_rate`` means, for the summaries.
SUCCESS_MEANING = ("success = ok runs / all runs (ok: finished with every window RMS error "
                   "below the lost thresholds); medians over ok and lost runs")


def summarize(rows, header, controllers, cols, labels: Mapping[str, str] | None = None
              ) -> list[dict]:
    """Per law (``law``: its key, of ``controllers``; ``label``: ``labels[key]``, default the
    label its rows carry, else the key): counts per status, success rate (``ok`` runs only, see
    ``SUCCESS_MEANING``), median / 95th percentile / worst of each metric over the runs that
    finished (``ok`` and ``lost``)."""
    data = _metric_arrays(rows, header, controllers, cols)
    out = []
    labels = labels or {}
    for key in controllers:
        mine = [r for r in rows if r[_LAW] == key]
        st = [r[_STATUS] for r in mine]
        label = labels.get(key, mine[0][_LAW + 1] if mine else key)
        s = {"law": key, "label": label, "runs": str(len(mine)), "ok": str(st.count("ok")),
             "lost": str(st.count("lost")), "diverged": str(st.count("diverged")),
             "error": str(st.count("error")),
             "success_rate": format_number(st.count("ok") / len(mine)) if mine else ""}
        for c in cols:
            v = data[key][c]
            if len(v):
                s[f"{c}_median"] = format_number(float(np.median(v)))
                s[f"{c}_p95"] = format_number(float(np.percentile(v, 95)))
                s[f"{c}_worst"] = format_number(float(np.max(v)))
        out.append(s)
    return out

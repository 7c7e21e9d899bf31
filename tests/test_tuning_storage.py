"""Tuning storages that refuse cleanly and tuning processes that end together: a damaged or
hostile storage is one line (exit 2), workers die with a killed parent, ``--trials N --workers
K`` ends with exactly N trials.

Studies run on paper case 1 shortened to 3 s with CTC (a trial costs a few ms)."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")

from short_cases import short_case  # noqa: E402
from smcarm.cli import main  # noqa: E402
from smcarm.studies.tuning import open_storage, trial_info, tune  # noqa: E402

BUDGET = {"tau_max": 120.0}


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    return lines[0]


def _tune_args(path: Path, out: Path, *extra: str) -> list[str]:
    return ["tune", str(path), "--law", "ctc", "--trials", "3", "--out", str(out), "--quiet",
            *extra]


# ---- storages that refuse cleanly --------------------------------------------------------------

def test_partly_overwritten_sqlite_study_is_one_line(tmp_path, capsys):
    path, db = short_case(tmp_path), tmp_path / "study.db"
    url = f"sqlite:///{db}"
    assert main(_tune_args(path, tmp_path / "a", "--storage", url)) == 0
    with sqlite3.connect(db) as con:  # the write-ahead log into the file, as at a process exit
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    b = bytearray(db.read_bytes())  # 8000 bytes past the middle overwritten, header intact
    for i in range(int(len(b) * 0.6), int(len(b) * 0.6) + 8000):
        b[i] = (i * 37) & 255
    db.write_bytes(bytes(b))
    capsys.readouterr()
    assert main(_tune_args(path, tmp_path / "a", "--storage", url, "--resume")) == 2
    line = _one_line_error(capsys)
    assert "--storage" in line and "damaged" in line


def test_in_memory_sqlite_url_is_refused(tmp_path, capsys):
    assert main(_tune_args(short_case(tmp_path), tmp_path / "a", "--storage", "sqlite://")) == 2
    assert "in-memory SQLite" in _one_line_error(capsys)


def test_journal_on_a_device_is_refused_before_it_is_read(tmp_path):
    """``journal:/dev/zero`` was read without end (killed for memory); here, in a child with
    its address space capped at 3 GiB, it must be one line naming the file, and quick."""
    code = ("import sys, resource; resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30));"
            "from smcarm.cli import main; sys.exit(main(sys.argv[1:]))")
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code,
                        *_tune_args(short_case(tmp_path), tmp_path / "a", "--storage",
                                    "journal:/dev/zero")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert "/dev/zero is not a regular file" in p.stderr
    assert time.perf_counter() - t0 < 60


def test_damaged_journal_is_one_line(tmp_path, capsys):
    path, out = short_case(tmp_path), tmp_path / "a"
    assert main(_tune_args(path, out)) == 0
    j = out / "study.journal"
    lines = j.read_bytes().splitlines(keepends=True)
    lines[1] = b'{"op_code": 5, "worker_id": \xff garbage\n'
    j.write_bytes(b"".join(lines))
    capsys.readouterr()
    assert main([*_tune_args(path, out, "--resume"), "--trials", "5"]) == 2
    assert "--storage" in _one_line_error(capsys)


_SUITE = """
suite = "one"
version = 3
[tuning]
trials = 2
seeds = [0]
draws = 1
[simulation]
control_period = 0.001
dt = 0.0005
t_end = 0.2
[conditions.montecarlo.random]
"nominal.scale" = { dist = "uniform", low = 0.8, high = 1.0 }
[[scenario]]
name = "arm"
file = "paper-case1"
budget = { tau_max = 100.0 }
metrics = { window = [0.1, 0.2] }
"""


@pytest.mark.parametrize("command", ["tune", "bench"])
def test_a_users_text_file_is_not_taken_for_a_journal(tmp_path, capsys, command):
    """``--storage journal:NOTES`` on a file that is not Optuna's: exit 2, one line, the file's
    bytes and its folder's listing as they were (no record appended, no ``.lock`` made)."""
    notes = tmp_path / "notes" / "a.txt"
    notes.parent.mkdir()
    text = b"shopping list\n- milk\n- tuning ideas: kp = 40?\n"
    notes.write_bytes(text)
    if command == "tune":
        args = _tune_args(short_case(tmp_path), tmp_path / "out")
    else:
        (tmp_path / "one.toml").write_text(_SUITE)
        args = ["bench", str(tmp_path / "one.toml"), "--laws", "ctc", "--out",
                str(tmp_path / "out"), "--quiet"]
    assert main([*args, "--storage", f"journal:{notes}"]) == 2
    line = _one_line_error(capsys)
    assert "--storage" in line and "is not an Optuna journal" in line, line
    assert "'shopping list'" in line, line
    assert notes.read_bytes() == text and os.listdir(notes.parent) == ["a.txt"]


def test_empty_and_real_journals_are_opened(tmp_path):
    """An empty file is a new journal; a journal Optuna wrote opens again with its study."""
    empty = tmp_path / "empty.journal"
    empty.touch()
    optuna.create_study(study_name="s", storage=open_storage(f"journal:{empty}"))
    assert empty.read_bytes().startswith(b"{") and b'"op_code"' in empty.read_bytes()
    names = [s.study_name for s in optuna.get_all_study_summaries(open_storage(f"journal:{empty}"))]
    assert names == ["s"]
    for bad in (b"{}\n", b'{"op_code": "0"}\n', b"[1, 2]\n", b"\xff\xfe\n", b"x" * 10):
        p = tmp_path / "bad.journal"
        p.write_bytes(bad)
        with pytest.raises(Exception, match="is not an Optuna journal"):
            open_storage(f"journal:{p}")
        assert p.read_bytes() == bad and not (tmp_path / "bad.journal.lock").exists()


def test_a_journal_is_opened_once_inside_reuse_journals(tmp_path):
    """Inside reuse_journals one storage serves every open of a journal file, and it sees what
    another storage appends meanwhile; outside, after the block, for a replaced file and for
    a file shorter than it was, each open is a new storage."""
    from smcarm.studies.tuning.storage import _JOURNALS, _FlockLock, reuse_journals

    j = tmp_path / "s.journal"
    url = f"journal:{j}"
    assert open_storage(url) is not open_storage(url)  # no block: a new one each time
    with reuse_journals():
        a = open_storage(url)
        optuna.create_study(study_name="one", storage=a)
        assert open_storage(url) is a
        other = optuna.storages.JournalStorage(  # another process's storage, appending
            optuna.storages.journal.JournalFileBackend(str(j), _FlockLock(str(j))))
        optuna.create_study(study_name="two", storage=other)
        assert {s.study_name for s in optuna.get_all_study_summaries(open_storage(url))} \
            == {"one", "two"}
        with reuse_journals():  # nested: the same storage
            assert open_storage(url) is a
        assert open_storage(url) is a
        j2 = tmp_path / "s2.journal"
        j2.write_bytes(j.read_bytes())
        j2.replace(j)  # replaced: another inode
        b = open_storage(url)
        assert b is not a and open_storage(url) is b
        with open(j, "r+b") as fh:  # shorter than when last handed out: not the same journal
            data = fh.read()
            fh.seek(0)
            fh.truncate()
            fh.write(data[:data.index(b"\n") + 1])
        assert open_storage(url) is not b
    assert not _JOURNALS  # forgotten with the outermost block
    assert open_storage(url) is not open_storage(url)


def test_a_servers_storage_is_opened_once_per_process(tmp_path, monkeypatch):
    """A database server's URL gets one storage (one engine, one pool of connections) per
    process, handed out again for every study; another process (another pid) opens its own.
    SQLite files are opened anew each time (a file replaced or damaged is checked again). A
    storage per study held its connections until a garbage collection, and ran a PostgreSQL
    server out of them in a bench (tests/test_scale_out.py counts them on a real server)."""
    from smcarm.studies.tuning import storage

    made = []

    class Fake:
        def __init__(self, url, **kw):
            made.append(url)

    monkeypatch.setattr(optuna.storages, "RDBStorage", Fake)
    monkeypatch.setattr(storage, "_SERVERS", {})
    url = "postgresql+psycopg2://u@/db?host=/tmp/x&port=1"
    a = open_storage(url)
    assert open_storage(url) is a and made == [url]
    assert open_storage(url + "1") is not a and len(made) == 2
    monkeypatch.setattr(os, "getpid", lambda: -1)  # as a forked or spawned process sees it
    assert open_storage(url) is not a and len(made) == 3
    monkeypatch.undo()
    db = f"sqlite:///{tmp_path / 's.db'}"
    assert open_storage(db) is not open_storage(db)


def test_storage_file_over_the_cap_is_refused(tmp_path, monkeypatch):
    from smcarm.errors import ScenarioError
    from smcarm.studies.tuning import storage

    big = tmp_path / "big.journal"
    big.write_bytes(b"x" * 2048)
    monkeypatch.setattr(storage, "MAX_STORAGE_BYTES", 1024)
    with pytest.raises(ScenarioError, match="over the"):
        open_storage(f"journal:{big}")


# ---- processes that end together ---------------------------------------------------------------

def _descendants(pid: int) -> set[int]:
    """Pids of every live descendant of ``pid`` (from /proc)."""
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z":
            kids.setdefault(int(fields[1]), []).append(int(d))
    out, todo = set(), [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _kill_parent_and_wait(cmd: list[str], ready, timeout: float = 120) -> list[int]:
    """Start ``cmd``, wait until ``ready()``, SIGKILL it, return the descendants still alive
    3 s later (they are then killed, so that no test leaves an orphan)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    kids: set[int] = set()
    try:
        t0 = time.time()
        while time.time() - t0 < timeout and not ready():
            time.sleep(0.2)
        assert ready(), "the workers did not start in time"
        kids = _descendants(proc.pid)
        assert kids, "no worker process found"
    finally:
        proc.kill()  # SIGKILL: the parent gets no chance to stop its workers
        proc.wait()
    t1 = time.time()
    while time.time() - t1 < 3 and any(_alive(k) for k in kids):
        time.sleep(0.1)
    left = [k for k in kids if _alive(k)]
    for k in left:
        os.kill(k, signal.SIGKILL)
    return left


@pytest.mark.slow  # about 10 s: two interpreters start and load the compiled loop
def test_tuning_workers_die_with_a_killed_parent(tmp_path):
    out, j = tmp_path / "k", tmp_path / "k.journal"
    cmd = [sys.executable, "-m", "smcarm.cli", *_tune_args(short_case(tmp_path), out),
           "--workers", "2", "--trials", "100000", "--storage", f"journal:{j}"]

    def ready() -> bool:  # the spawned worker has finished trials

        if not j.exists():
            return False
        try:
            st = open_storage(f"journal:{j}")
            studies = st.get_all_studies()
            trials = st.get_all_trials(studies[0]._study_id) if studies else []
        except Exception:  # noqa: BLE001 - a half-written file while the study starts
            return False
        return any(trial_info(t).get("worker") == 1 for t in trials)

    assert _kill_parent_and_wait(cmd, ready) == []


@pytest.mark.slow  # about 10 s: two pool workers start
def test_montecarlo_pool_workers_die_with_a_killed_parent(tmp_path):
    out = tmp_path / "mc"
    cmd = [sys.executable, "-m", "smcarm.cli", "montecarlo", "paper-case2-montecarlo",
           "--runs", "100000", "--workers", "2", "--chunk", "1", "--out", str(out), "--quiet"]

    def ready() -> bool:
        f = out / "runs.csv"
        return f.exists() and len(f.read_bytes().splitlines()) > 3

    assert _kill_parent_and_wait(cmd, ready, timeout=180) == []


def test_two_workers_end_with_exactly_the_trials_asked_for(tmp_path):
    res = tune(short_case(tmp_path), "ctc", 40, seed=3, out=tmp_path / "w", budget=BUDGET,
               workers=2, startup_trials=4)
    assert len(res.study.trials) == 40
    assert all(t.state.name in ("COMPLETE", "PRUNED") for t in res.study.trials)
    assert sorted(t.number for t in res.study.trials) == list(range(40))
    assert {trial_info(t)["worker"] for t in res.study.trials} == {0, 1}


# ---- the one-transaction trial write on a relational storage -----------------------------------


def _finished_trials() -> list:
    """Finished trials of every kind a study stores: log, linear, int and categorical
    parameters, one and two objectives, an infinite value, intermediate values, user and system
    attributes, a pruned trial without a value."""
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))

    def objective(trial):
        x = trial.suggest_float("x", 1e-3, 10.0, log=True)
        trial.suggest_float("y", -1.0, 1.0)
        trial.suggest_int("n", 1, 9)
        trial.suggest_categorical("c", ["a", "b"])
        trial.set_user_attr("smcarm", {"constraints": [x - 1.0, -1.0], "metrics": {"e": x}})
        trial.set_constraint("torque", x - 1.0)
        trial.report(x, 0)
        trial.report(float("nan"), 1)
        if trial.number == 2:
            raise optuna.TrialPruned()
        return float("inf") if trial.number == 3 else x

    study.enqueue_trial({"x": 1.0, "y": 0.0, "n": 3, "c": "a"})
    study.optimize(objective, n_trials=6)
    pareto = optuna.create_study(directions=["minimize", "minimize"])
    pareto.optimize(lambda t: (t.suggest_float("x", 0.0, 1.0), 2.0), n_trials=1)
    return [*study.trials, *pareto.trials]


def _stored(t) -> list[str]:
    # repr: a NaN intermediate value compares equal to itself; sorted: a storage keeps no order
    return [repr(sorted(x.items()) if isinstance(x, dict) else x)
            for x in (t.number, t.state, t.values, t.params, t.distributions, t.user_attrs,
                      t.system_attrs, t.intermediate_values, t.datetime_start,
                      t.datetime_complete)]


def test_one_transaction_write_stores_what_optunas_create_new_trial_stores(tmp_path):
    from smcarm.studies.tuning.storage import rdb_backend, write_finished_trial

    trials = _finished_trials()
    assert {t.state.name for t in trials} == {"COMPLETE", "PRUNED"}
    got = {}
    for way in ("optuna", "smcarm"):
        url = f"sqlite:///{tmp_path / way}.db"
        for directions in (["minimize"], ["minimize", "minimize"]):
            study = optuna.create_study(storage=open_storage(url), directions=directions,
                                        study_name=str(len(directions)))
            for t in trials:
                if len(t.values or [0]) != len(directions):
                    continue
                if way == "optuna":
                    study._storage.create_new_trial(study._study_id, template_trial=t)
                else:
                    tid, number = write_finished_trial(rdb_backend(study), study._study_id, t)
                    assert study._storage.get_trial_number_from_id(tid) == number
        got[way] = [[_stored(t) for t in optuna.load_study(study_name=n, storage=url).trials]
                    for n in ("1", "2")]
    assert len(got["optuna"][0]) == 6 and len(got["optuna"][1]) == 1
    assert got["smcarm"] == got["optuna"]
    # and the trials read back are the ones written (Optuna's write is not the only reference)
    assert [s[2:8] for s in got["smcarm"][0]] == [_stored(t)[2:8] for t in trials[:6]]


def test_sqlite_study_sees_trials_another_process_wrote(tmp_path):
    """The one-query check between trials finds a trial written by someone else (here Optuna
    itself, as another process would) and reads it before the next trial."""
    from smcarm.studies.tuning.storage import _sampler
    from smcarm.studies.tuning.study import _Mirror

    url = f"sqlite:///{tmp_path / 's.db'}"
    shared = optuna.create_study(storage=open_storage(url), study_name="s")

    def objective(trial):
        return trial.suggest_float("x", 0.0, 1.0)

    mirror = _Mirror(shared, _sampler(0))
    assert mirror.sync() == 0
    mirror.run(objective)
    mirror.run(objective)
    assert mirror.sync() == 2
    other = optuna.load_study(study_name="s", storage=open_storage(url))
    other.optimize(objective, n_trials=2)
    assert mirror.sync() == 4
    running = other.ask()  # a trial still running elsewhere: read again until it ends
    running.suggest_float("x", 0.0, 1.0)
    mirror.run(objective)
    assert mirror.sync() == 5
    other.tell(running, 0.5)
    assert mirror.sync() == 6
    stored = optuna.load_study(study_name="s", storage=url).trials
    assert sorted(t.number for t in stored) == list(range(6))
    assert sorted(t.params["x"] for t in mirror.local.trials) == sorted(t.params["x"]
                                                                        for t in stored)


def test_sqlite_study_runs_the_same_trials_as_in_memory(tmp_path):
    path = short_case(tmp_path)
    kw = {"seed": 4, "budget": BUDGET, "startup_trials": 4, "figures": False}
    mem = tune(path, "ctc", 12, out=tmp_path / "m", storage="memory", **kw)
    sql = tune(path, "ctc", 12, out=tmp_path / "s", storage=f"sqlite:///{tmp_path / 's.db'}",
               **kw)
    assert len(sql.study.trials) == 12
    assert [t.params for t in sql.study.trials] == [t.params for t in mem.study.trials]
    assert [t.values for t in sql.study.trials] == [t.values for t in mem.study.trials]
    scored = [[trial_info(t)[k] for k in ("constraints", "outcome")] for t in mem.study.trials]
    assert [[trial_info(t)[k] for k in ("constraints", "outcome")]
            for t in sql.study.trials] == scored
    assert sql.best_trial == mem.best_trial


def test_killed_sqlite_study_resumes_whole(tmp_path):
    """``kill -9`` of ``smcarm tune`` on SQLite leaves no part of a trial: every stored trial
    has all its parameters and values, the file passes SQLite's check, and a resume ends the
    study."""
    path = short_case(tmp_path)
    db = tmp_path / "k.db"
    url = f"sqlite:///{db}"
    cmd = [sys.executable, "-m", "smcarm.cli", "tune", str(path), "--law", "ctc", "--trials",
           "2000", "--out", str(tmp_path / "k"), "--storage", url, "--budget", "tau_max=120",
           "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    n, t0 = 0, time.time()
    try:
        while time.time() - t0 < 120:
            time.sleep(0.3)
            if db.exists():
                try:
                    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
                    n = con.execute("SELECT count(*) FROM trials").fetchone()[0]
                    con.close()
                except sqlite3.OperationalError:  # tables not made yet
                    n = 0
            if n >= 60:
                break
    finally:
        proc.kill()  # SIGKILL, most likely between or in the middle of trial writes
        proc.wait()
    assert n >= 60, "the study did not start in time"
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA quick_check").fetchone()[0] == "ok"
    con.close()
    study = optuna.load_study(study_name="paper-case1/ctc", storage=open_storage(url))
    kept = study.trials
    assert {t.state.name for t in kept} <= {"COMPLETE", "PRUNED"}
    n_params = len(kept[0].params)
    assert all(len(t.params) == n_params and "smcarm" in t.user_attrs for t in kept)
    assert all(t.values is not None for t in kept if t.state.name == "COMPLETE")
    res = tune(path, "ctc", len(kept) + 3, out=tmp_path / "k", storage=url, budget=BUDGET,
               resume=True, figures=False)
    assert [t.params for t in res.study.trials[:len(kept)]] == [t.params for t in kept]
    assert len(res.study.trials) == len(kept) + 3
    assert sorted(t.number for t in res.study.trials) == list(range(len(kept) + 3))


def test_two_workers_share_one_sqlite_study(tmp_path):
    """Two processes writing one SQLite file: exactly the trials asked for, one number
    sequence, every trial whole."""
    url = f"sqlite:///{tmp_path / 'w.db'}"
    res = tune(short_case(tmp_path), "ctc", 40, seed=3, out=tmp_path / "w", budget=BUDGET,
               workers=2, startup_trials=4, storage=url, figures=False)
    trials = optuna.load_study(study_name="paper-case1/ctc", storage=url).trials
    assert len(trials) == len(res.study.trials) == 40
    assert sorted(t.number for t in trials) == list(range(40))
    assert {trial_info(t)["worker"] for t in trials} == {0, 1}
    assert all(len(t.params) == len(trials[0].params) for t in trials)


def test_an_unchecked_schema_keeps_optunas_own_writes(tmp_path, monkeypatch):
    """The one-transaction write is used only on a schema it was checked against."""
    import optuna

    from smcarm.studies.tuning import storage

    st = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'a.db'}")
    study = optuna.create_study(storage=st)
    assert storage.rdb_backend(study) is st
    monkeypatch.setattr(storage, "CHECKED_SCHEMAS", frozenset({"v0.0.0"}))
    assert storage.rdb_backend(study) is None


class _DeletedMeanwhile(optuna.storages.JournalStorage):
    """A journal in which another process deletes study ``b`` while this one reads: its trials
    raise what Optuna raises for a study gone between listing and reading."""

    def get_all_trials(self, study_id, deepcopy=True, states=None):
        if study_id == self.get_study_id_from_name("b"):
            raise KeyError("Record does not exist.")
        return super().get_all_trials(study_id, deepcopy=deepcopy, states=states)


def test_a_study_is_found_without_reading_the_others(tmp_path, monkeypatch):
    """Whether a study exists is asked of that study alone, so another process deleting its own
    study meanwhile (a bench resuming on two processes) cannot fail this one's lookup or
    restart; listing every study's summary does fail."""
    from optuna.storages.journal import JournalFileBackend

    from smcarm.studies.bench import runner
    from smcarm.studies.tuning.storage import study_id

    path = tmp_path / "s.journal"
    st = _DeletedMeanwhile(JournalFileBackend(str(path)))
    a = optuna.create_study(study_name="a", storage=st)
    a.add_trial(optuna.trial.create_trial(params={}, distributions={}, value=1.0))
    optuna.create_study(study_name="b", storage=st)
    with pytest.raises(KeyError):
        optuna.get_all_study_summaries(st)  # what the lookup did before
    assert study_id(st, "a") == a._study_id and study_id(st, "nope") is None
    monkeypatch.setattr("smcarm.studies.tuning.open_storage", lambda url: st)
    runner._restart_unfinished("journal:x", "a", 1)  # done: kept
    assert study_id(st, "a") == a._study_id
    runner._restart_unfinished("journal:x", "a", 2)  # cut short: deleted
    assert study_id(st, "a") is None and study_id(st, "b") is not None

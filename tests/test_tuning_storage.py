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

from smcarm.cli import main  # noqa: E402
from smcarm.scenario import shipped_path  # noqa: E402
from smcarm.studies.tuning import open_storage, trial_info, tune  # noqa: E402

BUDGET = {"tau_max": 120.0}


def short_case(tmp_path: Path) -> Path:
    text = shipped_path("paper-case1").read_text()
    text = text.replace("t_end = 15.0", "t_end = 3.0").replace("window = [1.0, 15.0]",
                                                               "window = [1.0, 3.0]")
    p = tmp_path / "case1-short.toml"
    p.write_text(text)
    return p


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

"""Optuna's side: the storage URL a study lives in, the sampler, and the trial attributes smcarm
records."""

from __future__ import annotations

import contextlib
import math
import os
import random
import stat
import time
import warnings

from smcarm.errors import SmcarmError, StorageError

STUDY_ATTR = "smcarm"


TRIAL_ATTR = "smcarm"


_CONSTRAINTS = "constraints"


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


#: Largest storage file opened (journal or SQLite): a study of 10 000 trials is about 30 MB, and
#: a journal is replayed into memory whole.
MAX_STORAGE_BYTES = 512 << 20


class _FlockLock:
    """Lock of a journal file: ``flock`` on ``PATH.lock``, which the kernel releases when its
    holder dies, so a ``kill -9`` leaves no stale lock (Optuna's own file locks wait out a
    30 s grace period). Local file systems; the :class:`BaseJournalFileLock` interface."""

    def __init__(self, path: str):
        self.path = path + ".lock"
        self._fd: int | None = None

    def acquire(self) -> bool:
        import fcntl

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        fcntl.flock(fd, fcntl.LOCK_EX)
        self._fd = fd
        return True

    def release(self) -> None:
        import fcntl

        fd, self._fd = self._fd, None
        if fd is not None:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def _check_file(path: str, url: str) -> None:
    """An existing storage file must be a regular file under :data:`MAX_STORAGE_BYTES` (a
    device such as ``/dev/zero`` would be read without end)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return
    except OSError as err:
        raise StorageError(f"cannot open storage {url!r}: {err.strerror or err}",
                            "--storage") from None
    if not stat.S_ISREG(st.st_mode):
        raise StorageError(f"cannot open storage {url!r}: {path} is not a regular file",
                            "--storage")
    if st.st_size > MAX_STORAGE_BYTES:
        raise StorageError(f"cannot open storage {url!r}: {path} is {st.st_size} bytes, over "
                            f"the {MAX_STORAGE_BYTES >> 20} MiB that smcarm opens", "--storage")


#: Bytes of an existing journal read to check that it is one: its first record (Optuna's
#: records are a few hundred bytes; a study's creation record with a long name fits).
_JOURNAL_HEAD = 1 << 16


def _check_journal(path: str, url: str) -> None:
    """An existing non-empty journal file must start with Optuna journal records: JSON objects
    with an integer ``op_code``, one a line. Checked before Optuna opens it, so that a user's
    file named by mistake is left as it was (Optuna appends to any file and makes
    ``PATH.lock`` beside it)."""
    _check_file(path, url)
    try:
        with open(path, "rb") as f:
            head = f.read(_JOURNAL_HEAD)
    except FileNotFoundError:
        return
    except OSError as err:
        raise StorageError(f"cannot open storage {url!r}: {err.strerror or err}",
                            "--storage") from None
    if not head:
        return  # an empty file: a new journal
    lines = head.split(b"\n")
    # the complete lines read, or the whole head when it is the whole file without a newline
    whole = lines[:-1] or ([lines[0]] if len(head) < _JOURNAL_HEAD else [])
    first = whole[0] if whole else head[:80]
    why = "its first line is not an Optuna journal record (a JSON object with an 'op_code')"
    if whole:
        import json

        try:
            rec = json.loads(first)
        except (ValueError, UnicodeDecodeError):
            rec = None
        if isinstance(rec, dict) and isinstance(rec.get("op_code"), int):
            return
    else:
        why = f"its first {_JOURNAL_HEAD} bytes hold no line; Optuna journal records are lines"
    shown = first[:40].decode("utf-8", "replace")
    raise StorageError(f"cannot open storage {url!r}: {path} is not an Optuna journal ({why}; "
                        f"it starts {shown!r}); it is left untouched: name a new file or an "
                        "existing journal", "--storage")


def _sqlite_path(url: str) -> str | None:
    """The file of an ``sqlite:///PATH`` URL; ``None`` for an in-memory database."""
    rest = url.split("://", 1)[1] if "://" in url else ""
    path = rest[1:] if rest.startswith("/") else rest
    path = path.split("?", 1)[0]
    return None if path in ("", ":memory:") else path


def _check_sqlite(path: str, url: str) -> None:
    """A damaged SQLite file (partly overwritten, truncated, not SQLite at all) is found here,
    in one line, rather than as a traceback at the study's first commit."""
    import sqlite3

    _check_file(path, url)
    if not os.path.exists(path) or os.path.getsize(path) == 0:
        return
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=60)
        try:
            bad = [r[0] for r in con.execute("PRAGMA quick_check").fetchall() if r[0] != "ok"]
        finally:
            con.close()
    except sqlite3.Error as err:
        bad = [str(err)]
    if bad:
        raise StorageError(f"cannot open storage {url!r}: the SQLite file is damaged "
                            f"({' '.join(bad[0].split())[:160]}); restore it or start a new "
                            "study elsewhere",
                            "--storage")


#: Database servers' storages this process opened, by ``(url, pid)`` (:func:`open_storage`).
_SERVERS: dict[tuple[str, int], object] = {}

#: Journal storages this process opened inside :func:`reuse_journals`, by the file's
#: ``(device, inode)``: ``(storage, size when last handed out)``.
_JOURNALS: dict = {}
_REUSE = [0]


@contextlib.contextmanager
def reuse_journals():
    """Within this block, :func:`open_storage` hands out the journal storage it opened before
    for the same file, instead of a new one.

    A new :class:`optuna.storages.JournalStorage` replays the whole file, and a bench's one
    journal holds every study of the suite: opened once per study, the replays grew with the
    square of the studies (0.85 s per open at 116 studies of the quick suite). One storage per
    file and process reads each line once; it stays current, as it reads the lines that other
    processes append before every operation. A file replaced (another inode) or shorter than
    when last handed out (not the append-only journal it was) gets a new storage, and the
    storages are forgotten when the outermost block ends. A bench's pool processes keep one
    block open for their lifetime, which is the bench's (:func:`enter_reuse`).
    """
    _REUSE[0] += 1
    try:
        yield
    finally:
        _REUSE[0] -= 1
        if not _REUSE[0]:  # the outermost block: nothing is handed out after it
            _JOURNALS.clear()


def enter_reuse() -> None:
    """Open a :func:`reuse_journals` block for the rest of this process's life (a bench's pool
    process: it ends with the bench)."""
    reuse_journals().__enter__()


def _file_state(path: str) -> tuple[tuple[int, int], int] | None:
    """``((device, inode), size)`` of ``path``, or ``None`` when it cannot be read."""
    try:
        info = os.stat(path)
    except OSError:
        return None
    return (info.st_dev, info.st_ino), info.st_size


def _reused(path: str):
    """The storage handed out before for this file, when it is still the same journal."""
    state = _file_state(path)
    hit = None if state is None else _JOURNALS.get(state[0])
    if hit is None or state[1] < hit[1]:
        return None
    _JOURNALS[state[0]] = (hit[0], state[1])
    return hit[0]


def _remember(path: str, storage) -> None:
    state = _file_state(path)
    if state is not None:
        _JOURNALS[state[0]] = (storage, state[1])


def open_storage(url: str):
    """Optuna storage for ``url``: ``memory`` (nothing kept: no resume, one worker; the fast
    choice for short studies), ``journal:PATH`` (Optuna's journal file; the default in a tuning
    folder) or an SQLAlchemy URL (``sqlite:///PATH``, ``postgresql://…``).

    Raises
    ------
    StorageError
        The storage cannot be opened (named as ``--storage``): a missing driver, a damaged file,
        a storage file that is not a regular file or is over :data:`MAX_STORAGE_BYTES`, an
        existing journal file whose first line is not an Optuna journal record, an
        in-memory SQLite URL (``sqlite://``: private to one connection, so the study would
        vanish between two of Optuna's calls).

    Notes
    -----
    A database server's storage (an SQLAlchemy URL other than SQLite) is opened once per URL
    and process and handed out again after (:data:`_SERVERS`). Each storage holds an engine
    with its own pool of connections, kept open until a garbage collection finds the storage:
    opened once per study, a bench process held about two connections per study it had run,
    and PostgreSQL refused the next one ("too many clients already") part-way through the 2R
    tracks of the default suite.
    """
    optuna = _optuna()
    if url == "memory":
        return optuna.storages.InMemoryStorage()
    sqlite = url.startswith("sqlite")
    if url.startswith("journal:"):
        path = url[len("journal:"):]
        if not path:
            raise StorageError("journal:PATH needs a file path", "--storage")
        _check_journal(path, url)
    elif sqlite:
        path = _sqlite_path(url)
        if path is None:
            raise StorageError(f"{url!r} is an in-memory SQLite database, private to one "
                                "connection; use --storage memory, or sqlite:///PATH for a "
                                "file", "--storage")
        _check_sqlite(path, url)
    try:
        if url.startswith("journal:"):
            from optuna.storages.journal import JournalFileBackend

            if _REUSE[0]:
                hit = _reused(path)
                if hit is not None:
                    return hit
            st = optuna.storages.JournalStorage(JournalFileBackend(path, _FlockLock(path)))
            if _REUSE[0]:
                _remember(path, st)
            return st
        key = (url, os.getpid())  # a forked process opens its own: connections are not shared
        if not sqlite and key in _SERVERS:
            return _SERVERS[key]
        kw = {"connect_args": {"timeout": 60}} if sqlite else {}
        for attempt in range(3):
            try:
                st = optuna.storages.RDBStorage(url, engine_kwargs=kw, heartbeat_interval=5,
                                                grace_period=20)
                break
            except Exception as err:  # noqa: BLE001 - retried only when another won the race
                # two processes on a fresh server both create Optuna's tables: one of them
                # finds them made meanwhile; the next try uses them
                if attempt == 2 or "already exists" not in str(err):
                    raise
                time.sleep(0.2 * (attempt + 1))
        if sqlite:
            _fast_sqlite(st.engine)
        else:
            _SERVERS[key] = st
        return st
    except Exception as err:  # noqa: BLE001 - any driver error: one line for the user
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise StorageError(f"cannot open storage {url!r}: {first}", "--storage") from None


def storage_failed(url: str, err: BaseException) -> StorageError:
    """The one-line :class:`StorageError` for a storage that failed mid-study with ``err`` (the
    first line of its text: a driver's message can run to a traceback of SQL)."""
    first = (str(err).strip().splitlines() or [type(err).__name__])[0]
    return StorageError(f"storage {url!r} failed: {first}", "--storage")


def storage_errors() -> tuple[type[BaseException], ...]:
    """What a storage raises when its file or server goes bad mid-study (Optuna's internal
    error, SQLAlchemy's errors, a journal line that does not parse)."""
    import json

    errs: list[type[BaseException]] = [_optuna().exceptions.StorageInternalError,
                                       json.JSONDecodeError]
    try:
        from sqlalchemy.exc import SQLAlchemyError

        errs.append(SQLAlchemyError)
    except ImportError:
        pass
    return tuple(errs)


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


#: Optuna database schemas whose tables :func:`write_finished_trial` was checked against, row
#: for row (tests/test_tuning_storage.py); any other falls back to Optuna's own writes.
CHECKED_SCHEMAS = frozenset({"v3.2.0.a"})


def rdb_backend(study):
    """The :class:`optuna.storages.RDBStorage` under ``study`` (Optuna wraps one in a cache),
    for the one-transaction write; ``None`` for a journal or in-memory study, and for a
    database whose schema is not one of :data:`CHECKED_SCHEMAS` (the write uses Optuna's
    private table definitions: another schema keeps Optuna's public, slower path)."""
    optuna = _optuna()
    st = study._storage
    st = getattr(st, "_backend", st)
    if not isinstance(st, optuna.storages.RDBStorage):
        return None
    try:
        from optuna.storages._rdb import models  # noqa: F401 - private: may move
        return st if st.get_current_version() in CHECKED_SCHEMAS else None
    except (ImportError, AttributeError):
        return None


def write_finished_trial(rdb, study_id: int, trial) -> tuple[int, int]:
    """Write a finished trial into a study of a relational storage in one transaction; return
    its ``(trial_id, number)``.

    What ``RDBStorage.create_new_trial(study_id, template_trial=trial)`` stores, row for row,
    with one statement per table through Optuna's own table definitions: Optuna's call goes
    through SQLAlchemy's ORM and looks up the trial and the study's earlier use of each
    parameter before each row, about 40 statements (10 to 15 ms a trial on SQLite, more than
    the sampler; this is 1 to 2 ms). As Optuna's, it locks the study's row first on a server
    (SQLite locks the file at the first insert), which keeps the trial numbers one sequence,
    inserts the trial as ``RUNNING`` and sets its state in the same transaction, and tries
    again after a lock timeout or a deadlock (five tries). The parameters' distributions are
    not checked against the study's: the caller's in-memory copy of the study checked them when
    the trial suggested them (tests/test_tuning_storage.py compares the rows with Optuna's).

    Raises
    ------
    optuna.exceptions.StorageInternalError
        The database refused the transaction (rolled back: nothing of the trial is stored).
    """
    import sqlalchemy as sa
    from optuna.storages._rdb import models

    optuna = _optuna()
    trials = models.TrialModel.__table__
    studies = models.StudyModel.__table__
    utc = models.TrialModel()  # not stored: Optuna's own conversion to the naive UTC it stores
    utc.datetime_start, utc.datetime_complete = trial.datetime_start, trial.datetime_complete
    sqlite = rdb.engine.dialect.name == "sqlite"
    for attempt in range(_WRITE_TRIES):
        try:
            with rdb.engine.begin() as conn:
                if not sqlite:  # SQLite locks the whole file at the first insert instead
                    conn.execute(sa.select(studies.c.study_id)
                                 .where(studies.c.study_id == study_id).with_for_update()).one()
                tid = conn.execute(trials.insert().values(
                    study_id=study_id, number=None, state=optuna.trial.TrialState.RUNNING,
                    datetime_start=utc._datetime_start_utc,
                    datetime_complete=utc._datetime_complete_utc)).inserted_primary_key[0]
                for model, values in _child_rows(models, tid, trial).items():
                    if values:
                        conn.execute(model.__table__.insert(), values)
                # the trial's number as Optuna counts it: the study's trials created before it
                number = conn.execute(sa.select(sa.func.count(trials.c.trial_id)).where(
                    trials.c.study_id == study_id, trials.c.trial_id < tid)).scalar_one()
                conn.execute(trials.update().where(trials.c.trial_id == tid)
                             .values(number=number, state=trial.state))
            return int(tid), int(number)
        except sa.exc.OperationalError as err:  # rolled back; a lock or deadlock: try again
            if attempt == _WRITE_TRIES - 1:
                raise optuna.exceptions.StorageInternalError(
                    f"writing trial {trial.number} failed: {err}") from err
            time.sleep(random.random())  # as Optuna's create_new_trial, after a deadlock
        except sa.exc.SQLAlchemyError as err:
            raise optuna.exceptions.StorageInternalError(
                f"writing trial {trial.number} failed: {err}") from err
    raise AssertionError("unreachable")


#: Tries of :func:`write_finished_trial` (Optuna's ``create_new_trial`` makes five).
_WRITE_TRIES = 5


def _child_rows(models, tid: int, trial) -> dict:
    """The rows of a trial's parameters, values, attributes and intermediate values, per table
    (Optuna's stored forms: internal parameter values, JSON, non-finite values by type)."""
    import json

    from optuna.distributions import distribution_to_json

    dists = trial.distributions
    value_repr = models.TrialValueModel.value_to_stored_repr
    inter_repr = models.TrialIntermediateValueModel.intermediate_value_to_stored_repr
    return {
        models.TrialParamModel: [
            {"trial_id": tid, "param_name": k, "param_value": dists[k].to_internal_repr(v),
             "distribution_json": distribution_to_json(dists[k])}
            for k, v in trial.params.items()],
        models.TrialValueModel: [
            dict(zip(("value", "value_type"), value_repr(v), strict=True), trial_id=tid,
                 objective=k)
            for k, v in enumerate(trial.values or ())],
        models.TrialUserAttributeModel: [
            {"trial_id": tid, "key": k, "value_json": json.dumps(v)}
            for k, v in trial.user_attrs.items()],
        models.TrialSystemAttributeModel: [
            {"trial_id": tid, "key": k, "value_json": json.dumps(v)}
            for k, v in trial.system_attrs.items()],
        models.TrialIntermediateValueModel: [
            dict(zip(("intermediate_value", "intermediate_value_type"), inter_repr(v),
                     strict=True), trial_id=tid, step=step)
            for step, v in trial.intermediate_values.items()]}


def rdb_has_trial(rdb, study_id: int, number: int) -> bool:
    """Whether the study holds a trial numbered ``number``: one query (Optuna's
    ``get_trial_id_from_study_id_trial_number`` asks the same through its ORM, about 0.4 ms on
    SQLite against 0.06 ms)."""
    import sqlalchemy as sa
    from optuna.storages._rdb import models

    trials = models.TrialModel.__table__
    with rdb.engine.connect() as conn:
        return conn.execute(sa.select(trials.c.trial_id).where(
            trials.c.study_id == study_id, trials.c.number == number).limit(1)).first() is not None


def study_id(storage, name: str) -> int | None:
    """The id of the study ``name`` in ``storage``, or ``None`` where it has none. Asks for that
    study alone: listing every study (``get_all_study_summaries``) reads each one's trials in
    turn, and raises ``KeyError`` where another process deletes one of them meanwhile (a bench
    resuming on two processes deletes its cut-short studies)."""
    try:
        return storage.get_study_id_from_name(name)
    except KeyError:
        return None


def finished_trials(path) -> int:
    """Complete and pruned trials in a study file, read without writing to it: an Optuna
    journal (``*.journal``) through Optuna's API, or a SQLite file (``*.db``) opened read-only
    and counted in Optuna's ``trials`` table (opening it as an Optuna storage could upgrade its
    schema). Raises what reading the file raises (the caller decides what a failure means)."""
    from pathlib import Path

    path = Path(path)
    if path.suffix == ".db":
        import sqlite3

        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True, timeout=1)
        try:
            return con.execute("SELECT COUNT(*) FROM trials WHERE state IN ('COMPLETE', "
                               "'PRUNED')").fetchone()[0]
        finally:
            con.close()
    optuna = _optuna()
    from optuna.storages.journal import JournalFileBackend

    st = optuna.storages.JournalStorage(JournalFileBackend(str(path)))
    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    return sum(len(st.get_all_trials(s._study_id, deepcopy=False, states=done))
               for s in st.get_all_studies())


def _new_constraint_api() -> bool:
    """Optuna >= 5 takes constraints from ``Trial.set_constraint``; older ones from the
    sampler's ``constraints_func``."""
    return hasattr(_optuna().trial.Trial, "set_constraint")


def tpe_gamma(n: int) -> int:
    """How many of ``n`` trials form the TPE sampler's good group: ``min(ceil(n / 10), 25)``,
    Optuna's default ``gamma`` (which Optuna no longer takes as an argument). The exact early
    stop of :func:`~smcarm.studies.tuning.study.good_cutoff` relies on it; a test holds it
    equal to Optuna's own."""
    return min(math.ceil(0.1 * n), 25)


def _sampler(seed: int, startup: int | None = None):
    optuna = _optuna()
    kw = {} if startup is None else {"n_startup_trials": startup}
    if not _new_constraint_api():
        kw["constraints_func"] = _constraints_of
    return optuna.samplers.TPESampler(seed=seed, **kw)

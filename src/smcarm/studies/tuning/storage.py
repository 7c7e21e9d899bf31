"""Optuna's side: the storage URL a study lives in, the sampler, and the trial attributes smcarm
records."""

from __future__ import annotations

import warnings

from smcarm.errors import ScenarioError, SmcarmError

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


def open_storage(url: str):
    """Optuna storage for ``url``: ``memory`` (nothing kept: no resume, one worker; the fast
    choice for short studies), ``journal:PATH`` (Optuna's journal file) or an SQLAlchemy URL.

    Raises
    ------
    ScenarioError
        The storage cannot be opened (named as ``--storage``).
    """
    optuna = _optuna()
    if url == "memory":
        return optuna.storages.InMemoryStorage()
    try:
        if url.startswith("journal:"):
            from optuna.storages.journal import JournalFileBackend

            return optuna.storages.JournalStorage(JournalFileBackend(url[len("journal:"):]))
        sqlite = url.startswith("sqlite")
        kw = {"connect_args": {"timeout": 60}} if sqlite else {}
        st = optuna.storages.RDBStorage(url, engine_kwargs=kw, heartbeat_interval=5,
                                        grace_period=20)
        if sqlite:
            _fast_sqlite(st.engine)
        return st
    except Exception as err:  # noqa: BLE001 - any driver error: one line for the user
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ScenarioError(f"cannot open storage {url!r}: {first}", "--storage") from None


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


def _new_constraint_api() -> bool:
    """Optuna >= 5 takes constraints from ``Trial.set_constraint``; older ones from the
    sampler's ``constraints_func``."""
    return hasattr(_optuna().trial.Trial, "set_constraint")


def _sampler(seed: int, startup: int | None = None):
    optuna = _optuna()
    kw = {} if startup is None else {"n_startup_trials": startup}
    if not _new_constraint_api():
        kw["constraints_func"] = _constraints_of
    return optuna.samplers.TPESampler(seed=seed, **kw)

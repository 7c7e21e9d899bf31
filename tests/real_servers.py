"""Real servers for the scale-out tests and benchmarks: a Dask cluster started from the command
line (``dask scheduler`` and ``dask worker`` processes) and a PostgreSQL server in a temporary
folder (``initdb`` + ``pg_ctl``). Each is a context manager that tears everything down, also when
the body fails: every process starts in its own session and its whole group is killed.

Used by tests/test_scale_out.py and benchmarks/bench_scale_out.py.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path


def free_port() -> int:
    """A TCP port that nothing listens on now (the OS's choice)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    # the processes import smcarm from this checkout, as the test process does
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGTERM)
    t0 = time.time()
    for p in procs:
        try:
            p.wait(max(0.1, 5 - (time.time() - t0)))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def dask_missing() -> str | None:
    """Why a command-line Dask cluster cannot start here (``None`` when it can)."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return "dask.distributed is not installed (pip install 'smcarm[dist]')"
    return None


@contextlib.contextmanager
def dask_cluster(workers: int = 2, threads: int = 1, timeout: float = 60) -> Iterator[str]:
    """A scheduler and ``workers`` worker processes started with Dask's command line
    (``python -m dask scheduler``, ``python -m dask worker``: the ``dask`` command, run by this
    interpreter) on 127.0.0.1 at a free port; yields the scheduler's address."""
    from distributed import Client

    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    log = tempfile.mkdtemp(prefix="smcarm-dask-")
    procs: list[subprocess.Popen] = []

    def start(args: list[str], name: str) -> None:
        with open(os.path.join(log, name), "wb") as fh:
            procs.append(subprocess.Popen([sys.executable, "-m", *args], stdout=fh,
                                          stderr=subprocess.STDOUT, env=_env(),
                                          start_new_session=True, cwd=log))

    try:
        start(["dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
               "--no-dashboard", "--no-show"], "scheduler.log")
        for k in range(workers):
            start(["dask", "worker", addr, "--nthreads", str(threads),
                   "--nworkers", "1", "--no-dashboard", "--death-timeout", "30",
                   "--name", f"w{k}"], f"worker{k}.log")
        t0 = time.time()
        client = None
        while client is None:
            try:
                client = Client(addr, timeout=5)
            except OSError:
                if time.time() - t0 > timeout or procs[0].poll() is not None:
                    raise RuntimeError(f"the Dask scheduler did not start; see {log}") from None
                time.sleep(0.2)
        with client:
            client.wait_for_workers(workers, timeout=max(1.0, timeout - (time.time() - t0)))
        yield addr
    finally:
        _stop(procs[::-1])
        shutil.rmtree(log, ignore_errors=True)


# ---- PostgreSQL ------------------------------------------------------------------------------

def _pg_bin(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    for d in ("/usr/local/bin", "/usr/local/pgsql/bin", *sorted(Path("/usr/lib/postgresql")
                                                            .glob("*/bin"), reverse=True)):
        p = Path(d) / name
        if p.is_file():
            return str(p)
    return None


def postgres_missing() -> str | None:
    """Why a PostgreSQL server cannot be started here (``None`` when it can)."""
    if _pg_bin("initdb") is None or _pg_bin("pg_ctl") is None:
        return "PostgreSQL is not installed (no initdb and pg_ctl on PATH)"
    try:
        import psycopg2  # noqa: F401
    except ImportError:
        return "the PostgreSQL driver is missing: pip install 'smcarm[postgres]'"
    if os.geteuid() == 0 and shutil.which("runuser") is None:
        return "running as root and no runuser to start PostgreSQL as an unprivileged user"
    return None


@contextlib.contextmanager
def postgres_server(timeout: float = 60) -> Iterator[str]:
    """A PostgreSQL server on a free port, its data and unix socket in a temporary folder;
    yields an SQLAlchemy URL of its ``postgres`` database. As root, the server runs as
    ``nobody`` (PostgreSQL refuses to run as root)."""
    initdb, pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
    root = Path(tempfile.mkdtemp(prefix="smcarm-pg-", dir="/tmp"))
    data, sock = root / "data", root / "sock"
    sock.mkdir()
    as_user: list[str] = []
    if os.geteuid() == 0:
        import pwd

        nobody = pwd.getpwnam("nobody")
        for d in (root, sock):
            os.chown(d, nobody.pw_uid, nobody.pw_gid)
        as_user = ["runuser", "-u", "nobody", "--"]
    port = free_port()
    run = {"stdout": subprocess.PIPE, "stderr": subprocess.STDOUT, "text": True,
           "timeout": timeout, "cwd": root}
    started = False
    try:
        p = subprocess.run([*as_user, initdb, "-D", str(data), "-A", "trust", "-U", "smcarm",
                            "--no-sync"], **run)
        if p.returncode:
            raise RuntimeError(f"initdb failed: {p.stdout[-400:]}")
        opts = (f"-p {port} -k {sock} -c listen_addresses='' -c fsync=off "
                "-c max_connections=40")
        p = subprocess.run([*as_user, pg_ctl, "-D", str(data), "-l", str(root / "log"), "-w",
                            "-t", str(int(timeout)), "-o", opts, "start"], **run)
        if p.returncode:
            log = (root / "log").read_text() if (root / "log").exists() else p.stdout
            raise RuntimeError(f"pg_ctl start failed: {log[-400:]}")
        started = True
        yield f"postgresql+psycopg2://smcarm@/postgres?host={sock}&port={port}"
    finally:
        if started:
            subprocess.run([*as_user, pg_ctl, "-D", str(data), "-m", "immediate", "-w",
                            "stop"], **run)
        shutil.rmtree(root, ignore_errors=True)

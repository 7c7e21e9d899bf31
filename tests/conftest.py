"""Shared fixtures: the paper's scenarios and cached closed-loop runs.

A 15 s run costs 0.05-2 s (the first one per law includes loading Numba's compiled code), so the
paper runs are done once per test session and shared.

One compile cache serves the whole run, subprocesses included (they inherit the environment): a
(model, law) pair is compiled once, not once per test folder. It is ``$SMCARM_CACHE_DIR`` /
``$NUMBA_CACHE_DIR`` when either is set (point both at an empty folder to time a cold run), else
``.pytest_cache/smcarm-cache`` of this checkout, kept between runs. Tests of the cache itself
use their own folders.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Before smcarm (and so Numba, which reads NUMBA_CACHE_DIR once, at import) is imported.
if not (os.environ.get("SMCARM_CACHE_DIR") or os.environ.get("NUMBA_CACHE_DIR")):
    _CACHE = ROOT / ".pytest_cache" / "smcarm-cache"
    os.environ["NUMBA_CACHE_DIR"] = str(_CACHE / "numba")
    os.environ["SMCARM_CACHE_DIR"] = str(_CACHE / "smcarm")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import smcarm  # noqa: E402

# The compiled code most tests share, built once as the test workers start (pytest-xdist runs
# this in its controller process; no test starts before it ends) by two processes, so that no
# two workers compile the same code at the same time: one the 2R arm's loop and its batched loop
# (Monte Carlo and robust tuning), the other the URDF trees' loop, each with some of the paper's
# four laws' kernels (a law's kernels serve every model kind). The other laws compile in the
# tests that use them: in fresh clones here, warming them all too (5 min 23 s) and moving SMC
# to the 2R half (5 min 47 s) were slower than this list (5 min 12 s), one run each. Each
# entry: (scenario, law); a 2 ms run compiles what it needs.
_HALVES = ([("paper-case1", "ctc*batch"), ("paper-case1", "nftsmc")],
           [("paper-case1-urdf", "smc"), ("paper-case1-urdf", "biftsmc")])


_WARMING: list[tuple[subprocess.Popen, list]] = []  # emptied once waited for
_COLD: list = []  # the controller's thread making the cold compile, joined at the end
_LOW = 10  # the niceness of the cold compile, which no test waits for first


def _compile_bytecode() -> None:
    """Write the package's bytecode once, before any test process imports it. Where
    ``PYTHONDONTWRITEBYTECODE`` is set (as on this project's machines) no import writes it, so every
    subprocess a test starts (a CLI run, a pool worker, a Dask worker) would compile smcarm's
    sources again: 0.2 s of CPU each. ``compileall`` writes regardless of that setting; a
    checkout that cannot be written is left as it is."""
    import compileall

    try:
        compileall.compile_dir(ROOT / "src", quiet=2, workers=1)
    except OSError:
        pass


def pytest_sessionstart(session):
    if hasattr(session.config, "workerinput"):
        return  # a test worker: the controller did it
    _compile_bytecode()
    if not session.config.getoption("numprocesses", None):
        return  # a run without workers: tests compile as they go
    code = ROOT / "tests" / "warm_loops.py"
    _WARMING[:] = [(subprocess.Popen([sys.executable, str(code), json.dumps(half)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True), half)
                   for half in _HALVES]
    # The 2R half ends well before the URDF trees' loop (about 15 against 26 s of CPU): its
    # core then makes the cold compile that ``ctc_cold_compile`` hands the tests, instead of a
    # test worker making it later, and at a lower priority: the URDF half is the one the
    # tests wait for. The workers' temporary folders are inside this one.
    import threading

    base = session.config._tmp_path_factory.getbasetemp()
    first = _WARMING[0][0]

    def cold() -> None:
        first.wait()
        _ctc_cold_compile(base, _LOW)

    _COLD.append(threading.Thread(target=cold, daemon=True))
    _COLD[0].start()


def pytest_sessionfinish(session):
    for t in _COLD:
        t.join(timeout=600)


def _warmed() -> None:
    import warnings

    for p, half in _WARMING:
        err = p.communicate(timeout=900)[1]
        if p.returncode:  # the tests still compile what they need, later and maybe twice
            last = (err.strip().splitlines() or ["?"])[-1]
            warnings.warn(f"tests/warm_loops.py {half[0]}: exit {p.returncode}: {last}",
                          stacklevel=1)
    _WARMING.clear()


if importlib.util.find_spec("xdist") is not None:
    def pytest_xdist_node_collection_finished(node, ids):
        """The test workers start and collect while the loops compile (collecting compiles
        nothing); no test is handed out before the compiles end: pytest-xdist schedules once
        every worker's collection is in, and this runs before it takes each one in."""
        _warmed()


def _by_key(scenarios):
    return {sc.law.key: sc for sc in scenarios}


@pytest.fixture(scope="session")
def case1_scenarios():
    """Paper case 1 (exact model), one Scenario per controller, keyed by law."""
    return _by_key(smcarm.paper_scenarios(1))


@pytest.fixture(scope="session")
def case2_scenarios():
    """Paper case 2 (controller model = 0.7 x true), keyed by law."""
    return _by_key(smcarm.paper_scenarios(2))


@pytest.fixture(scope="session")
def case1_results(case1_scenarios):
    """Full 15 s runs of case 1, keyed by law."""
    return {k: smcarm.simulate(sc) for k, sc in case1_scenarios.items()}


@pytest.fixture(scope="session")
def case2_results(case2_scenarios):
    """Full 15 s runs of case 2, keyed by law."""
    return {k: smcarm.simulate(sc) for k, sc in case2_scenarios.items()}


@pytest.fixture(scope="session")
def sta_site():
    """examples/sta-plugin installed once per run (offline, no build isolation) into a folder of
    its own, as pip installs a user's plugin. The folder is the same in every run, so the
    compiled loops of the plugin's law (keyed by its source path and text) stay cached."""
    import fcntl
    import hashlib

    site = ROOT / ".pytest_cache" / "sta-site"
    plugin = ROOT / "examples" / "sta-plugin"
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sorted(plugin.rglob("*"))
                                     if p.is_file() and p.suffix in (".py", ".toml")))
    stamp = site / ".smcarm-test-stamp"
    site.parent.mkdir(parents=True, exist_ok=True)
    # pytest-xdist workers share the folder: one builds, the others wait and reuse it
    with open(site.parent / "sta-site.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (stamp.is_file() and stamp.read_text() == digest.hexdigest()):
            p = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                                "--no-index", "--no-build-isolation",
                                "--disable-pip-version-check", "--upgrade", "--target",
                                str(site), str(plugin)],
                               capture_output=True, text=True, timeout=300)
            assert p.returncode == 0, p.stderr
            stamp.write_text(digest.hexdigest())
    return site


# A paper-case-1 CTC run (2 ms, twice in the process) for the cold-compile tests.
CTC_RUN = ("import smcarm\n"
           "sc = smcarm.paper_scenario(1, 'ctc').with_sim(t_end=0.002, window=(0, 0.002))\n"
           "smcarm.simulate(sc); smcarm.simulate(sc)\n")


def own_cache_env(cache: Path, **extra: str) -> dict:
    """The environment of a subprocess whose compile cache is ``cache`` alone: Numba keeps its
    entries of the generated modules in ``cache/__pycache__``, so a copy of the folder (mtimes
    kept: ``shutil.copytree``) is a valid cache at its new place."""
    env = {**os.environ, "SMCARM_CACHE_DIR": str(cache), "PYTHONPATH": str(ROOT / "src"),
           **extra}
    env.pop("NUMBA_CACHE_DIR", None)
    return env


@pytest.fixture(scope="session")
def ctc_cold_compile(request, tmp_path_factory):
    """One cold compile of the 2R arm's closed loop and the CTC kernels, in a cache folder of
    its own (:func:`own_cache_env`), done once per test run and shared by its workers: two
    processes each running :data:`CTC_RUN` with ``SMCARM_COMPILE_NOTICE=1``, the first into
    the empty folder (made as the run starts, under ``-n``: :func:`pytest_sessionstart`).
    Returns the folder (read-only to tests: copy it) and the two processes' ``returncode``,
    ``stdout``, ``stderr``."""
    from types import SimpleNamespace

    base = tmp_path_factory.getbasetemp()
    if hasattr(request.config, "workerinput"):
        base = base.parent  # this run's folder, shared by its workers (and only by them)
    d, record = _ctc_cold_compile(base)
    return d, [SimpleNamespace(**r) for r in json.loads(record.read_text())]


def _ctc_cold_compile(base: Path, nice: int = 0) -> tuple[Path, Path]:
    """The cold compile of :func:`ctc_cold_compile` into ``base``, made once: by whichever
    comes first of the controller (as the warm compiles end; its processes at niceness
    ``nice``) and a test worker; the others wait on the lock and reuse it. Returns the cache
    folder and the record of the runs."""
    import fcntl

    d, record = base / "ctc-cold-cache", base / "ctc-cold-cache.json"
    with open(base / "ctc-cold-cache.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not record.is_file():
            runs = []
            for _ in range(2):
                p = subprocess.Popen([sys.executable, "-c", CTC_RUN],
                                     env=own_cache_env(d, SMCARM_COMPILE_NOTICE="1"),
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
                if nice:
                    os.setpriority(os.PRIO_PROCESS, p.pid, nice)
                try:
                    out, err = p.communicate(timeout=600)
                except subprocess.TimeoutExpired:  # as subprocess.run does: no process left
                    p.kill()
                    p.communicate()
                    raise
                runs.append({"returncode": p.returncode, "stdout": out, "stderr": err})
            record.write_text(json.dumps(runs))
    return d, record


def benchmark_module(name: str):
    """``benchmarks/<name>.py`` imported as a module (the folder is not a package), for tests of
    a benchmark's own arithmetic."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def rng():
    """A fixed-seed generator, so that random-state tests are reproducible."""
    return np.random.default_rng(20240611)


def same_metrics(a: dict, b: dict) -> bool:
    """Two metrics dicts hold the same keys and bit-identical values, NaN equal to NaN (the
    limit ratios ``tau_peak_ratio``, ``dq_peak_ratio`` are NaN for a model without limits)."""
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)

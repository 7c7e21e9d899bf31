"""Scale-out on real engines: a Monte Carlo campaign on a Dask cluster started from the command
line (a ``dask scheduler`` and two ``dask worker`` processes), and a tuning study shared by two
``smcarm tune`` processes on a PostgreSQL server that the test starts (``initdb`` + ``pg_ctl``).
Each skips with its reason where the engine is missing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from real_servers import dask_cluster, dask_missing, postgres_missing, postgres_server
from short_cases import short_case
from smcarm.scenario import shipped_path
from smcarm.studies.montecarlo import run_campaign


def short_campaign(tmp_path: Path, t_end: float = 1.0) -> Path:
    text = shipped_path("paper-case2-montecarlo").read_text().replace(
        "t_end = 15.0", f"t_end = {t_end}").replace("window = [1.0, 15.0]",
                                                     f"window = [0.5, {t_end}]")
    p = tmp_path / "mc.toml"
    p.write_text(text)
    return p


@pytest.mark.slow  # about 15 s: three Dask processes start and load the compiled loops
@pytest.mark.skipif(dask_missing() is not None, reason=str(dask_missing()))
def test_campaign_on_a_command_line_dask_cluster_gives_the_local_rows(tmp_path):
    scen = short_campaign(tmp_path)
    local = run_campaign(scen, tmp_path / "local", runs=6, seed=4, workers=1, progress=False,
                         figures=False)
    with dask_cluster(workers=2) as addr:
        run_campaign(scen, tmp_path / "dask", runs=6, seed=4, scheduler=addr, chunk=1,
                     progress=False, figures=False)
        from distributed import Client

        with Client(addr) as c:  # two worker processes, neither of them this one
            pids = c.run(os.getpid)
    assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()
    assert ((tmp_path / "dask" / "runs.csv").read_bytes()
            == (tmp_path / "local" / "runs.csv").read_bytes())
    assert len(local["rows"]) == 6 * len({r[1] for r in local["rows"]})


@pytest.mark.slow  # about 15 s: a PostgreSQL server and two smcarm processes start
@pytest.mark.skipif(postgres_missing() is not None, reason=str(postgres_missing()))
def test_two_tune_processes_share_one_study_on_postgresql(tmp_path):
    pytest.importorskip("optuna")
    import optuna

    from smcarm.studies.tuning import open_storage, trial_info

    path = short_case(tmp_path)
    # enough trials (about a second of work) that the process that starts second still finds
    # some left: with one write per trial, 30 took a quarter of a second
    trials = 150
    with postgres_server() as url:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        procs = [subprocess.Popen(
            [sys.executable, "-m", "smcarm.cli", "tune", str(path), "--law", "ctc", "--trials",
             str(trials), "--seed", "0", "--budget", "tau_max=120", "--storage", url,
             "--out", str(tmp_path / f"p{k}"), "--resume", "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
            for k in range(2)]
        outs = [p.communicate(timeout=240)[0] for p in procs]
        assert [p.returncode for p in procs] == [0, 0], outs
        study = optuna.load_study(study_name="paper-case1/ctc", storage=open_storage(url))
        done = [t for t in study.trials if t.state.name in ("COMPLETE", "PRUNED")]
        # each process stops when the study holds `trials`; two that both see trials - 1 both
        # run one more
        assert trials <= len(done) <= trials + 1
        assert len({trial_info(t)["process"] for t in done}) == 2
        assert sorted(t.number for t in study.trials) == list(range(len(study.trials)))
        # one storage per server and process: study after study, the connections stay as
        # many (a storage per study held two more each, until a garbage collection, and ran
        # a bench's server out of them: "too many clients already")
        import sqlalchemy as sa

        probe = sa.create_engine(url, poolclass=sa.pool.NullPool)

        def clients() -> int:
            with probe.connect() as c:
                return c.execute(sa.text("SELECT count(*) FROM pg_stat_activity WHERE "
                                         "backend_type = 'client backend'")).scalar()

        counts = []
        for i in range(8):
            s = optuna.create_study(study_name=f"more{i}", storage=open_storage(url))
            s.optimize(lambda t: t.suggest_float("x", 0.0, 1.0), n_trials=1)
            counts.append(clients())
        probe.dispose()
        assert max(counts) == counts[0], counts


# ---- an unreachable --scheduler: one line, in bounded time -----------------------------------

def _unused_port() -> int:
    import socket

    with socket.socket() as s:  # bound then closed: nothing listens there
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(dask_missing() is not None, reason=str(dask_missing()))
def test_an_unreachable_scheduler_gives_up_within_its_timeout(tmp_path, capsys, monkeypatch):
    """Dask alone retries for 30 s; the default gives up after SCHEDULER_TIMEOUT (5 s), and
    ``--scheduler-timeout`` sets it, for montecarlo and bench alike."""
    import time

    from smcarm.cli import main
    from smcarm.errors import SmcarmError
    from smcarm.studies import montecarlo as mc

    addr = f"tcp://127.0.0.1:{_unused_port()}"
    assert mc.SCHEDULER_TIMEOUT == 5.0  # the documented default
    # a call without a timeout takes the module's default, read when it is called: set to
    # 1 s here, so that the test waits 1 s, not 5
    monkeypatch.setattr(mc, "SCHEDULER_TIMEOUT", 1.0)
    t0 = time.perf_counter()
    with pytest.raises(SmcarmError, match="cannot connect within 1 s"):
        mc._connect(addr)
    assert time.perf_counter() - t0 < 1.0 + 2
    monkeypatch.undo()
    suite = tmp_path / "one.toml"
    suite.write_text('suite = "one"\nversion = 3\n[simulation]\ncontrol_period = 0.001\n'
                     '[[scenario]]\nname = "arm"\nfile = "paper-case1"\n'
                     'conditions = ["ideal"]\n')
    for args in (["montecarlo", str(short_campaign(tmp_path)), "--runs", "2"],
                 ["bench", str(suite), "--laws", "ctc", "--storage", f"sqlite:///{tmp_path}/s.db"]):
        out = tmp_path / f"out-{args[0]}"
        t0 = time.perf_counter()
        code = main([*args, "--out", str(out), "--quiet", "--scheduler", addr,
                     "--scheduler-timeout", "1"])
        took = time.perf_counter() - t0
        lines = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(lines) == 1, lines
        assert f"--scheduler {addr}: cannot connect within 1 s" in lines[0], lines
        assert took < 30, took  # Dask's own 30 s are not waited for
    assert main(["montecarlo", "x.toml", "--runs", "1", "--out", str(tmp_path / "o"),
                 "--scheduler-timeout", "0"]) == 2
    assert "--scheduler-timeout: expected seconds in (0, 3600], got 0" in capsys.readouterr().err

"""Monte Carlo campaigns: validation, determinism across workers, resume after a kill, Dask."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import smcarm
from smcarm.cli import main
from smcarm.errors import ScenarioError
from smcarm.scenario import shipped_path
from smcarm.scenario.random import draw, parse_random
from smcarm.studies.montecarlo import run_campaign

SHIPPED = shipped_path("paper-case2-montecarlo")


def _env():
    return {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}


def short_campaign(tmp_path: Path, t_end: float = 2.0) -> Path:
    """The shipped campaign file with a shorter run (same [random] table)."""
    text = SHIPPED.read_text().replace("t_end = 15.0", f"t_end = {t_end}").replace(
        "window = [1.0, 15.0]", f"window = [0.5, {t_end}]")
    p = tmp_path / "mc.toml"
    p.write_text(text)
    return p


def read_rows(path: Path) -> list[list[str]]:
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def test_shipped_campaign_file_is_case2_and_runs_nominally():
    (sc,) = [s for s in smcarm.load_scenarios(SHIPPED) if s.law.key == "biftsmc"]
    assert sc.nominal_scale == 0.7


@pytest.mark.parametrize("table,field", [
    ({"plant.mass": {"dist": "uniform", "low": 0, "high": 1}}, "random.plant.mass"),
    ({"nominal.scale": {"dist": "beta", "low": 0, "high": 1}}, "random.nominal.scale.dist"),
    ({"nominal.scale": {"dist": "uniform", "low": 1, "high": 0}}, "random.nominal.scale.high"),
    ({"nominal.scale": {"dist": "uniform", "low": [1, 2], "high": 3}},
     "random.nominal.scale.low"),
    ({"initial.q_offset": {"dist": "normal", "mean": 0, "std": -1}},
     "random.initial.q_offset.std"),
    ({"initial.q_offset": {"dist": "normal", "mean": 0}}, "random.initial.q_offset.std"),
    ({"plant.disturbance.sine[3].amplitude": {"dist": "normal", "mean": 0, "std": 1}},
     "random.plant.disturbance.sine[3].amplitude"),
    ({"nominal.scale": {"dist": "lognormal", "mean": 0, "sigma": 1, "x": 2}},
     "random.nominal.scale.x"),
])
def test_random_table_validation(table, field):
    with pytest.raises(ScenarioError) as ei:
        parse_random(table, 2, 1, "f.toml")
    assert f"field '{field}'" in str(ei.value) and "f.toml" in str(ei.value)


def test_draws_depend_on_seed_and_run_only():
    entries = parse_random({"nominal.scale": {"dist": "uniform", "low": 0.6, "high": 0.8},
                            "initial.q_offset": {"dist": "normal", "mean": 0, "std": [1, 2]}},
                           2, 1, "f")
    a, sa = draw(entries, 7, 3)
    b, sb = draw(entries, 7, 3)
    c, _ = draw(entries, 7, 4)
    assert sa == sb and all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["nominal.scale"], c["nominal.scale"])
    assert 0.6 <= a["nominal.scale"][0] <= 0.8


def test_campaign_outputs_and_determinism_across_workers(tmp_path):
    """Same seed: workers = 1 and workers = 2 give byte-identical runs.csv and summary.csv."""
    scen = short_campaign(tmp_path)
    r1 = run_campaign(scen, tmp_path / "w1", runs=6, seed=3, workers=1, progress=False)
    run_campaign(scen, tmp_path / "w2", runs=6, seed=3, workers=2, chunk=1, progress=False)
    for f in ("runs.csv", "summary.csv"):
        assert (tmp_path / "w1" / f).read_bytes() == (tmp_path / "w2" / f).read_bytes(), f
    rows = read_rows(tmp_path / "w1" / "runs.csv")
    head = rows[0]
    assert head[:6] == ["run", "law", "label", "status", "t_fail", "message"]
    assert "nominal.scale" in head and "tv_tau" in head and "initial.q_offset[1]" in head
    assert len(rows) == 1 + 6 * 4
    assert [tuple(r[:3]) for r in rows[1:5]] == [("0", "ctc", "CTC"), ("0", "smc", "SMC"),
                                                ("0", "nftsmc", "NFTSMC"),
                                                ("0", "biftsmc", "BIFTSMC")]
    assert all("nan" not in ",".join(r).lower() for r in rows[1:])
    # every run finished; it is 'lost' exactly when a joint's RMS error passes 0.1 rad (SMC and
    # NFTSMC on the draws whose model scale is too low for their Xi, docs/montecarlo.md)
    ie = [head.index(f"e_{j}") for j in (1, 2)]
    for r in rows[1:]:
        assert r[3] == ("lost" if max(float(r[j]) for j in ie) > 0.1 else "ok"), r[:6]
    assert any(r[3] == "lost" for r in rows[1:]) and any(r[3] == "ok" for r in rows[1:])
    # every controller sees the same draw in a run
    i = head.index("nominal.scale")
    assert len({r[i] for r in rows[1:5]}) == 1
    summ = read_rows(tmp_path / "w1" / "summary.csv")
    assert summ[0][:8] == ["law", "label", "runs", "ok", "lost", "diverged", "error",
                           "success_rate"]
    assert [s[:2] for s in summ[1:]] == [["ctc", "CTC"], ["smc", "SMC"], ["nftsmc", "NFTSMC"],
                                         ["biftsmc", "BIFTSMC"]]
    assert "e_1_median" in summ[0] and "e_1_p95" in summ[0] and "e_1_worst" in summ[0]
    assert [s["law"] for s in r1["summary"]] == ["ctc", "smc", "nftsmc", "biftsmc"]
    assert [s["label"] for s in r1["summary"]] == ["CTC", "SMC", "NFTSMC", "BIFTSMC"]
    assert (tmp_path / "w1" / "mc_errors.png").stat().st_size > 10_000
    # a different seed gives different draws
    run_campaign(scen, tmp_path / "s4", runs=2, seed=4, workers=1, progress=False,
                 figures=False)
    assert read_rows(tmp_path / "s4" / "runs.csv")[1][i] != rows[1][i]



def _rows_both_ways(p: Path, out: Path, runs: int, plans, **kw) -> list[list[str]]:
    """``runs.csv`` of the per-run path (``batch=False``, one worker) and of the batched path
    for each (workers, chunk) of ``plans``: all byte-identical; returns the rows."""
    run_campaign(p, out / "plain", runs=runs, progress=False, figures=False, batch=False,
                 workers=1, **kw)
    want = (out / "plain" / "runs.csv").read_bytes()
    for workers, chunk in plans:
        d = out / f"w{workers}c{chunk}"
        run_campaign(p, d, runs=runs, progress=False, figures=False, workers=workers,
                     chunk=chunk, **kw)
        assert (d / "runs.csv").read_bytes() == want, (workers, chunk)
    return read_rows(out / "plain" / "runs.csv")


@pytest.mark.slow  # five campaigns of four laws, two on worker pools: 6 s warm, 22 s compiling
def test_batched_rows_equal_the_per_run_rows(tmp_path):
    """A chunk's draws run in one compiled call per controller; the rows equal those of
    simulate run by run, bit for bit, whatever the chunk size and worker count (all four laws,
    lost and ok runs; ~15 s, most of it two worker pools' start-up)."""
    rows = _rows_both_ways(short_campaign(tmp_path, 1.0), tmp_path, 5,
                           [(1, None), (1, 2), (2, 1), (2, 3)], seed=3)
    assert len(rows) == 1 + 5 * 4 and {r[3] for r in rows[1:]} == {"ok", "lost"}


def test_batched_rows_equal_the_per_run_rows_joint_space_and_failures(tmp_path):
    """The same on a joint-space reference (no task-space columns), and with draws that fail:
    a drawn model scale <= 0 (error rows) and a disturbance that makes some runs diverge."""
    text = short_campaign(tmp_path, 1.0).read_text()
    ref = text[text.index("[reference]"):text.index("[initial]")]
    joint = text.replace(ref, '[reference]\ntype = "joint_sine"\noffset = [-0.5, 1.8]\n'
                         '[[reference.sine]]\namplitude = [0.2, 0.1]\nfrequency = [1.0, 1.5]'
                         '\n\n')
    p = tmp_path / "joint.toml"
    p.write_text(joint)
    rows = _rows_both_ways(p, tmp_path / "joint", 3, [(1, None), (1, 2)],
                           controllers=["ctc", "biftsmc"])
    assert "e_x" not in rows[0] and {r[3] for r in rows[1:]} == {"ok"}
    bad = text.replace('"nominal.scale" = { dist = "uniform", low = 0.6, high = 0.8 }',
                       '"nominal.scale" = { dist = "uniform", low = -0.4, high = 0.8 }')
    # 0 to 1e6 N m on joint 1: below about 3e5 the run finishes (lost), above it diverges
    bad += '"plant.disturbance.offset" = { dist = "uniform", low = [0, 0], high = [1e6, 0] }\n'
    p = tmp_path / "bad.toml"
    p.write_text(bad)
    rows = _rows_both_ways(p, tmp_path / "bad", 8, [(1, None), (1, 3)], seed=4,
                           controllers=["ctc"])
    assert {"error", "diverged", "lost"} <= {r[3] for r in rows[1:]}, [r[3] for r in rows]

def test_failed_draws_are_rows_with_messages(tmp_path):
    """A draw the scenario cannot take (nominal.scale <= 0) is an error row, never NaN."""
    text = short_campaign(tmp_path, 1.0).read_text().replace(
        '"nominal.scale" = { dist = "uniform", low = 0.6, high = 0.8 }',
        '"nominal.scale" = { dist = "uniform", low = -1.0, high = 0.8 }')
    p = tmp_path / "neg.toml"
    p.write_text(text)
    res = run_campaign(p, tmp_path / "neg", runs=4, seed=1, workers=1, progress=False,
                       controllers=["ctc"], figures=False)
    st = {r[3] for r in res["rows"]}
    assert "error" in st
    for r in res["rows"]:
        if r[3] == "error":
            assert "nominal.scale" in r[5] and all(v == "" for v in r[-8:])
    s = res["summary"][0]
    assert 0 <= float(s["success_rate"]) < 1


def test_existing_campaign_not_overwritten(tmp_path):
    scen = short_campaign(tmp_path, 1.0)
    out = tmp_path / "c"
    run_campaign(scen, out, runs=1, seed=0, workers=1, progress=False, figures=False)
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "montecarlo", str(scen), "--runs",
                        "2", "--out", str(out), "--quiet"], capture_output=True, text=True,
                       env=_env())
    assert p.returncode == 2 and "--resume" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "montecarlo", str(scen), "--runs",
                        "2", "--out", str(out), "--resume", "--seed", "9", "--quiet"],
                       capture_output=True, text=True, env=_env())
    assert p.returncode == 2 and "seed" in p.stderr


def test_kill_and_resume_loses_and_repeats_nothing(tmp_path):
    """SIGKILL the CLI mid-campaign, tear its last line, resume: the final runs.csv equals an
    uninterrupted campaign's with the same seed."""
    scen = short_campaign(tmp_path, 6.0)
    ref = tmp_path / "ref"
    run_campaign(scen, ref, runs=24, seed=5, workers=1, progress=False, figures=False)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "smcarm.cli", "montecarlo", str(scen), "--runs", "24",
           "--seed", "5", "--out", str(out), "--workers", "1", "--chunk", "1", "--quiet"]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    runs_csv = out / "runs.csv"
    deadline = time.time() + 60
    while time.time() < deadline:
        if runs_csv.exists() and runs_csv.read_text().count("\n") >= 1 + 4 * 3:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_before = runs_csv.read_text().count("\n") - 1
    assert 4 * 3 <= n_before < 24 * 4, n_before
    with open(runs_csv, "a") as fh:              # a write torn by the kill
        fh.write("17,smc,SMC,ok,,,0.7")
    p = subprocess.run(cmd + ["--resume"], env=_env(), capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert runs_csv.read_bytes() == (ref / "runs.csv").read_bytes()


def test_dask_local_cluster_gives_the_same_rows(tmp_path):
    distributed = pytest.importorskip("distributed")
    scen = short_campaign(tmp_path, 1.0)
    run_campaign(scen, tmp_path / "local", runs=4, seed=2, workers=1, progress=False,
                 figures=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        run_campaign(scen, tmp_path / "dask", runs=4, seed=2, scheduler=cluster.scheduler_address,
                     chunk=1, progress=False, figures=False)
    assert ((tmp_path / "dask" / "runs.csv").read_bytes()
            == (tmp_path / "local" / "runs.csv").read_bytes())


def test_draws_reuse_the_reference_samples():
    """A new disturbance (a Monte Carlo draw) keeps the cached reference array; the cached sine
    basis gives exactly Disturbance.__call__."""
    from smcarm.engine.integrators import DP5
    from smcarm.engine.simulator import exogenous_signals, time_grid
    from smcarm.plant.terms import Disturbance

    sc = smcarm.paper_scenario(2, "biftsmc")
    t = time_grid(1.0, 1e-3)
    ref1, _ = exogenous_signals(sc.reference, sc.plant.disturbance, t, 1e-3, DP5)
    d2 = Disturbance(np.array([[2.0, 0.7]]), np.ones((1, 2)), np.zeros((1, 2)), np.zeros(2))
    ref2, dist2 = exogenous_signals(sc.reference, d2, t, 1e-3, DP5)
    assert ref2 is ref1
    ts = (t[:, None] + DP5.c * 1e-3).ravel()
    np.testing.assert_allclose(dist2.reshape(-1, 2), d2(ts), rtol=0, atol=1e-14)
    d3 = Disturbance(np.array([[3.0, 1.0], [0.5, 0.2]]), np.array([[1.0, 1.0], [3.0, 2.0]]),
                     np.array([[0, 0.1], [0.2, 0]]), np.array([0.1, -0.2]))
    np.testing.assert_allclose(d3.sample(ts, key=("x",)), d3(ts), atol=1e-14)


def test_diverging_draws_are_rows_with_time_and_state(tmp_path):
    """A disturbance no controller can hold makes the run diverge: status, time and state."""
    text = short_campaign(tmp_path, 1.0).read_text() + (
        '"plant.disturbance.offset" = { dist = "uniform", low = 1e6, high = 2e6 }\n')
    p = tmp_path / "div.toml"
    p.write_text(text)
    res = run_campaign(p, tmp_path / "div", runs=2, seed=1, workers=1, progress=False,
                       controllers=["ctc"], figures=False)
    head = res["columns"]
    for r in res["rows"]:
        assert r[3] == "diverged"
        assert 0.0 <= float(r[head.index("t_fail")]) < 1.0
        assert "diverged at t =" in r[5] and "q = [" in r[5]
        assert r[head.index("e_1")] == ""
    assert res["summary"][0]["success_rate"] == "0"


def _cli(scen, out, *extra, runs=3, seed=5):
    return [sys.executable, "-m", "smcarm.cli", "montecarlo", str(scen), "--runs", str(runs),
            "--seed", str(seed), "--out", str(out), "--workers", "1", "--chunk", "1",
            "--quiet", *extra]


def test_resume_after_a_kill_at_any_instant(tmp_path):
    """Leftovers of a kill at each instant of a campaign's start (a 0-byte temporary file of
    the old naming, campaign.json alone, a torn header, a stale temporary runs.csv) resume to
    the uninterrupted campaign's runs.csv, byte for byte."""
    scen = short_campaign(tmp_path, 1.0)
    ref = tmp_path / "ref"
    run_campaign(scen, ref, runs=3, seed=5, workers=1, progress=False, figures=False)
    header = (ref / "runs.csv").read_text().splitlines(keepends=True)[0]
    meta = (ref / "campaign.json").read_text()
    instants = {
        "tmp-only": {"campaign.json.tmp": ""},
        "new-tmp-only": {".campaign.json.77.deadbeef.smcarm-tmp": "{", "manifest.json": "{"},
        "meta-only": {"campaign.json": meta},
        "torn-header": {"campaign.json": meta, "runs.csv": header[:7]},
        "header-and-tmp": {"campaign.json": meta, "runs.csv": header,
                           ".runs.csv.9.0badc0de.smcarm-tmp": header + "0,CTC"},
    }
    for name, files in instants.items():
        out = tmp_path / name
        out.mkdir()
        for f, text in files.items():
            (out / f).write_text(text)
        res = run_campaign(scen, out, runs=3, seed=5, workers=1, resume=True, progress=False,
                           figures=False)
        assert (out / "runs.csv").read_bytes() == (ref / "runs.csv").read_bytes(), name
        assert (out / "summary.csv").read_bytes() == (ref / "summary.csv").read_bytes(), name
        assert len(res["rows"]) == 12
        assert not [p.name for p in out.iterdir() if "tmp" in p.name], name
        assert {"run.json", "scenario.toml", "manifest.json"} <= {p.name for p in out.iterdir()}


def test_sigkill_before_any_row_then_resume(tmp_path):
    """SIGKILL the CLI as soon as its folder exists (0 rows), resume: nothing lost."""
    scen = short_campaign(tmp_path, 1.0)
    ref = tmp_path / "ref"
    run_campaign(scen, ref, runs=3, seed=5, workers=1, progress=False, figures=False)
    out = tmp_path / "k"
    proc = subprocess.Popen(_cli(scen, out), env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and not (out.is_dir() and any(out.iterdir())):
        time.sleep(0.001)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert out.is_dir()
    rows = (out / "runs.csv").read_text().count("\n") if (out / "runs.csv").exists() else 0
    assert rows <= 1  # killed before any row
    p = subprocess.run(_cli(scen, out, "--resume"), env=_env(), capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert (out / "runs.csv").read_bytes() == (ref / "runs.csv").read_bytes()


def test_worker_death_is_one_line_and_resumable(tmp_path):
    """A pool worker killed mid-campaign (as the OOM killer does): one line, exit status 4,
    and --resume finishes to the uninterrupted result."""
    from smcarm.cli import EXIT_WORKER

    scen = short_campaign(tmp_path, 1.0)
    ref = tmp_path / "ref"
    run_campaign(scen, ref, runs=8, seed=2, workers=1, progress=False, figures=False)
    out = tmp_path / "w"
    cmd = [sys.executable, "-m", "smcarm.cli", "montecarlo", str(scen), "--runs", "8", "--seed",
           "2", "--out", str(out), "--workers", "2", "--chunk", "1", "--quiet"]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    children: list[int] = []
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        try:
            kids = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        except OSError:
            kids = []
        # the spawn context starts a resource tracker first, then the workers
        children = [int(k) for k in kids if b"spawn_main" in Path(f"/proc/{k}/cmdline")
                    .read_bytes()] if kids else []
        if len(children) >= 2 and (out / "runs.csv").exists() and \
                (out / "runs.csv").read_text().count("\n") > 1:
            break
        time.sleep(0.05)
    if not children:
        proc.kill()
        proc.communicate(timeout=120)  # its pipes closed: none is left to warn in a later test
        pytest.skip("no pool worker seen (finished too fast or no /proc)")
    os.kill(children[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.skip("the campaign finished before the worker was killed")
    assert proc.returncode == EXIT_WORKER, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "worker process died" in lines[0] and "--resume" in lines[0], err
    assert "Traceback" not in err
    p = subprocess.run(cmd + ["--resume"], env=_env(), capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert (out / "runs.csv").read_bytes() == (ref / "runs.csv").read_bytes()


def test_damaged_campaign_files_get_a_one_line_diagnosis(tmp_path, capsys):
    """Each damage is diagnosed in one line, exit 2: the first from the console (a process of
    its own, so no traceback can hide), the others through the same ``main`` in this process
    (a process start each would cost more than the check)."""
    scen = short_campaign(tmp_path, 1.0)
    out = tmp_path / "c"
    run_campaign(scen, out, runs=2, seed=0, workers=1, progress=False, figures=False)
    good = (out / "runs.csv").read_bytes()
    lines = good.decode().splitlines(keepends=True)
    cases = {
        "campaign.json": [(b"", "campaign.json: not a valid campaign file (empty)"),
                          (b"{not json", "campaign.json: not a valid campaign file"),
                          (b"[1, 2]", "campaign.json: not a valid campaign file")],
        "runs.csv": [(b"\xff\xfe\x00garbage\n", "runs.csv: corrupted"),
                     ("".join([lines[0], "1,2,3\n", *lines[1:]]).encode(),
                      "runs.csv: corrupted runs.csv at line 2"),
                     ("".join([lines[0], lines[1].replace("0,", "x,", 1)]).encode(),
                      "runs.csv: corrupted runs.csv at line 2"),
                     (b"run,other\n", "runs.csv: not a runs.csv of this campaign")],
    }
    meta = (out / "campaign.json").read_bytes()
    for i, (name, data, msg) in enumerate((name, data, msg) for name, variants in cases.items()
                                          for data, msg in variants):
        (out / "campaign.json").write_bytes(meta)
        (out / "runs.csv").write_bytes(good)
        (out / name).write_bytes(data)
        argv = _cli(scen, out, "--resume", runs=2, seed=0)
        if i == 0:
            p = subprocess.run(argv, env=_env(), capture_output=True, text=True)
            code, err = p.returncode, p.stderr.strip()
        else:
            code = main(argv[3:])
            err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1, err
        assert msg in err and "Traceback" not in err, (msg, err)


def test_a_drawn_disturbance_keeps_the_files_steps():
    """Monte Carlo replaces the drawn terms of the disturbance; its steps stay as declared."""
    from smcarm.plant.terms import Disturbance
    from smcarm.scenario.random import apply_draw

    sc = smcarm.paper_scenario(2, "ctc")
    d = Disturbance(np.ones((1, 2)), np.ones((1, 2)), np.zeros((1, 2)), np.zeros(2),
                    np.array([0.5]), np.array([[2.0, -1.0]]))
    sc = sc.__class__(**{**sc.__dict__, "plant": sc.plant.__class__(sc.plant.model,
                                                                    sc.plant.friction, d)})
    values = {"plant.disturbance.sine[0].amplitude": np.array([3.0, 4.0]),
              "plant.disturbance.offset": np.array([0.1, 0.2])}
    got = apply_draw(sc, values, 0, {}).plant.disturbance
    np.testing.assert_array_equal(got.amplitude, [[3.0, 4.0]])
    np.testing.assert_array_equal(got.step_time, [0.5])
    np.testing.assert_array_equal(got.step_amplitude, [[2.0, -1.0]])
    np.testing.assert_allclose(got(0.7), 3 * np.sin(0.7) * np.array([1, 4 / 3]) + [2.1, -0.8],
                               atol=1e-14)


def test_lost_runs_are_rows_with_metrics_and_not_successes(tmp_path):
    """A run whose RMS error passes [metrics] lost_joint is 'lost': its metrics are measured and
    written, it counts in the medians, not in the success rate."""
    text = short_campaign(tmp_path, 1.0).read_text().replace(
        "[metrics]\n", "[metrics]\nlost_joint = 1e-12\n")
    assert "lost_joint" in text
    p = tmp_path / "lost.toml"
    p.write_text(text)
    res = run_campaign(p, tmp_path / "lost", runs=2, seed=1, workers=1, progress=False,
                       controllers=["ctc"], figures=False)
    head = res["columns"]
    for r in res["rows"]:
        assert r[3] == "lost" and "lost_joint = 1e-12" in r[5]
        assert float(r[head.index("e_1")]) > 1e-12
    s = res["summary"][0]
    assert s["lost"] == "2" and s["ok"] == "0" and s["success_rate"] == "0"
    assert float(s["e_1_median"]) > 1e-12


# --- readers that refuse cleanly (issue 15, item 3) ------------------------------------------

def _fifo(p: Path) -> None:
    p.unlink(missing_ok=True)
    os.mkfifo(p)


def _sparse(p: Path, size: int) -> None:
    p.unlink(missing_ok=True)
    with open(p, "wb") as fh:
        fh.truncate(size)


def _dir(p: Path) -> None:
    p.unlink(missing_ok=True)
    p.mkdir()


def _bytes(data: bytes):
    return lambda p: p.write_bytes(data)


def _runs_row(edit):
    """runs.csv with its first data row edited by ``edit(row, header) -> row``."""
    def apply(p: Path):
        rows = read_rows(p)
        rows[1] = edit(list(rows[1]), rows[0])
        with open(p, "w", newline="") as fh:
            csv.writer(fh, lineterminator="\n").writerows(rows)
    return apply


def _set(col, value):
    return lambda r, h: r[:h.index(col)] + [value] + r[h.index(col) + 1:]


HOSTILE = {
    "campaign.json": [
        ("fifo", _fifo, "not a regular file"),
        ("directory", _dir, "is a directory"),
        ("huge", lambda p: _sparse(p, 2 << 20), "limited to 1048576 bytes"),
        ("digest not text", _bytes(b'{"digest": 5, "seed": 0}'), "digest must be text"),
        ("seed not integer", _bytes(b'{"digest": "x", "seed": "0"}'), "seed an integer"),
        ("seed a boolean", _bytes(b'{"digest": "x", "seed": true}'), "seed an integer"),
        ("nested too deep", _bytes(b"[" * 200_000 + b"]" * 200_000),
         "not a valid campaign file"),
        ("binary", _bytes(b"\x00\xff\xfe" * 100), "not a valid campaign file"),
    ],
    "runs.csv": [
        ("fifo", _fifo, "not a regular file"),
        ("directory", _dir, "is a directory"),
        ("huge", lambda p: _sparse(p, 8 << 20), "a campaign's runs.csv is limited to"),
        ("missing column", _runs_row(lambda r, h: r[:-1]), "fields, expected"),
        ("unknown status", _runs_row(_set("status", "great")), "status 'great'"),
        ("metric not a number", _runs_row(_set("e_1", "abc")), "e_1 'abc' is not a number"),
        ("t_fail not a number", _runs_row(_set("t_fail", "soon")), "t_fail 'soon'"),
        ("drawn value not a number", _runs_row(_set("nominal.scale", "[1]")),
         "nominal.scale '[1]' is not a number"),
        ("run not a plain number", _runs_row(_set("run", "\u00b2")),
         "corrupted runs.csv at line 2"),
        ("header of another campaign", lambda p: p.write_text(
            p.read_text().replace("e_1", "e_9", 1)), "not a runs.csv of this campaign"),
    ],
}
_CASES = [(name, *c) for name, cases in HOSTILE.items() for c in cases]


@pytest.mark.parametrize("name,what,damage,needle", _CASES,
                         ids=[f"{c[0]}-{c[1]}" for c in _CASES])
def test_hostile_campaign_files_are_one_line_exit_2(tmp_path, capsys, name, what, damage,
                                                   needle):
    """Every damaged or hostile campaign.json / runs.csv: one line naming the file, exit 2,
    without blocking on a FIFO or reading a huge file, and before any run starts."""
    from smcarm.cli import EXIT_USAGE, main

    scen, out = short_campaign(tmp_path, 1.0), tmp_path / "c"
    run_campaign(scen, out, runs=2, seed=0, workers=1, progress=False, figures=False,
                 controllers=["ctc"])
    damage(out / name)
    argv = ["montecarlo", str(scen), "--runs", "3", "--seed", "0", "--workers", "1",
            "--laws", "ctc", "--out", str(out), "--resume", "--quiet"]
    t0 = time.perf_counter()
    assert main(argv) == EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("smcarm: error: "), err
    assert name in err and needle in err, err
    assert time.perf_counter() - t0 < 20  # never waits on a FIFO


def test_a_campaign_written_with_the_old_limit_column_names_resumes(tmp_path):
    """runs.csv of a version that called the limit ratios tau_over / dq_over: --resume reads
    it under today's names and finishes to the same file as an uninterrupted campaign."""
    scen = short_campaign(tmp_path, 1.0)
    ref, out = tmp_path / "ref", tmp_path / "old"
    kw = dict(seed=0, workers=1, progress=False, figures=False, controllers=["ctc"])
    run_campaign(scen, ref, runs=3, **kw)
    run_campaign(scen, out, runs=2, **kw)
    text = (out / "runs.csv").read_text()
    assert "tau_peak_ratio,dq_peak_ratio" in text.splitlines()[0]
    (out / "runs.csv").write_text(text.replace("tau_peak_ratio,dq_peak_ratio",
                                               "tau_over,dq_over", 1))
    res = run_campaign(scen, out, runs=3, resume=True, **kw)
    assert "tau_peak_ratio" in res["columns"] and len(res["rows"]) == 3
    assert (out / "runs.csv").read_bytes() == (ref / "runs.csv").read_bytes()


def _dict_rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_csvs_name_each_law_by_its_key_and_label(tmp_path):
    """runs.csv, summary.csv and smcarm run's metrics.csv: ``law`` holds the registry key
    (TS-CTC's is ``tsctc``, not its label lower-cased), ``label`` the law's label; no
    ``controller`` column is left."""
    from smcarm.laws import REGISTRY, get_law

    text = short_campaign(tmp_path, 0.6).read_text()
    head, rest = text.split("[laws.ctc]")
    text = head + "[laws.tsctc]\nkp = 400.0\nkd = 40.0\n\n[laws.ctc]" + rest
    scen = tmp_path / "two.toml"
    scen.write_text(text)
    out, run = tmp_path / "mc", tmp_path / "run"
    run_campaign(scen, out, runs=2, seed=1, progress=False, figures=False,
                 controllers=["ctc", "tsctc"])
    assert main(["run", str(scen), "--out", str(run), "--laws", "tsctc,ctc", "--quiet"]) == 0
    files = {out / "runs.csv": ["run", "law", "label"], out / "summary.csv": ["law", "label"],
             run / "metrics.csv": ["law", "label"]}
    for path, first in files.items():
        rows = _dict_rows(path)
        assert list(rows[0])[:len(first)] == first and "controller" not in rows[0], path
        assert {r["law"] for r in rows} == {"ctc", "tsctc"}, path
        for r in rows:
            assert r["law"] in REGISTRY and r["label"] == get_law(r["law"]).label, (path, r)
    assert [r["label"] for r in _dict_rows(out / "summary.csv")] == ["TS-CTC", "CTC"]


def _old_layout(path: Path) -> None:
    """Rewrite ``path`` (runs.csv) as an earlier version wrote it: one ``controller`` column
    holding the law's label where ``law, label`` are now."""
    rows = read_rows(path)
    assert rows[0][1:3] == ["law", "label"]
    with open(path, "w", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerows(
            [["run", "controller", *rows[0][3:]], *([r[0], *r[2:]] for r in rows[1:])])


def test_a_campaign_written_with_the_old_controller_column_resumes(tmp_path, capsys):
    """runs.csv of a version whose ``controller`` column held labels: --resume maps each label
    to the campaign's key and finishes to the same runs.csv and summary.csv as an uninterrupted
    campaign; a label that is no law of the campaign is one line, exit 2."""
    scen = short_campaign(tmp_path, 1.0)
    ref, out = tmp_path / "ref", tmp_path / "old"
    kw = dict(seed=0, workers=1, progress=False, figures=False, controllers=["ctc", "smc"])
    run_campaign(scen, ref, runs=3, **kw)
    run_campaign(scen, out, runs=2, **kw)
    _old_layout(out / "runs.csv")
    old = (out / "runs.csv").read_text()
    assert old.startswith("run,controller,status,") and "\n1,SMC," in old
    res = run_campaign(scen, out, runs=3, resume=True, **kw)
    assert len(res["rows"]) == 6 and [r[1] for r in res["rows"][:2]] == ["ctc", "smc"]
    for f in ("runs.csv", "summary.csv"):
        assert (out / f).read_bytes() == (ref / f).read_bytes(), f
    # a label of no law of this campaign (BIFTSMC is in the file, not in --laws ctc,smc)
    (out / "runs.csv").write_text(old.replace("\n1,SMC,", "\n1,BIFTSMC,", 1))
    argv = ["montecarlo", str(scen), "--runs", "3", "--seed", "0", "--workers", "1",
            "--laws", "ctc,smc", "--out", str(out), "--resume", "--quiet"]
    from smcarm.cli import EXIT_USAGE

    capsys.readouterr()
    assert main(argv) == EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "runs.csv: line 5: controller 'BIFTSMC' is not a law of this campaign" in err, err


def test_a_cap_far_above_the_file_allocates_nothing(tmp_path):
    """runs.csv's default cap (what a million-run campaign can fill) is tens of GB: reading a
    small file under it must read the file, not allocate the cap."""
    from smcarm._files import read_regular
    from smcarm.errors import SmcarmError

    p = tmp_path / "small.csv"
    p.write_bytes(b"run,controller\n" * 1000)
    assert read_regular(p, 1 << 40, "a file") == p.read_bytes()
    with pytest.raises(SmcarmError, match="limited to 100 bytes"):
        read_regular(p, 100, "a file")


def test_batched_draws_sample_their_disturbances_into_one_stacked_input(tmp_path, monkeypatch):
    """With drawn disturbance amplitudes, each batch's draws (two controllers sharing each
    run's samples) enter the loop with their samples as rows of one array, no stacking copy,
    each draw's own (no draw gets another's), and the rows equal the per-run path's."""
    from smcarm.engine import batch

    seen = []
    real = batch.consecutive_rows

    def spy(values):
        got = real(values)
        if len(values) > 1 and np.shape(values[0])[:1] == (601,):  # disturbance samples
            seen.append((got is not None, [v.copy() for v in values]))
        return got

    monkeypatch.setattr(batch, "consecutive_rows", spy)
    rows = _rows_both_ways(short_campaign(tmp_path, 0.6), tmp_path, 3, [(1, 3)],
                           controllers=["ctc", "biftsmc"])
    assert len(rows) == 1 + 3 * 2
    assert seen and all(ok for ok, _ in seen)
    for _, values in seen:  # three draws of the amplitudes: three different sample sets
        assert len({v.tobytes() for v in values}) == len(values)


def _ur5_with_random(tmp_path: Path, table: str, t_end: float = 0.3) -> Path:
    """The shipped UR5 scenario (per-link model error: scale 0.9, link_spread 0.1), CTC only,
    shortened, with a [random] table."""
    text = shipped_path("ur5-circle").read_text()
    text = text.replace("t_end = 15.0", f"t_end = {t_end}").replace(
        "window = [1.0, 15.0]", f"window = [0.1, {t_end}]")
    head, _, rest = text.partition("[laws.ctc]")
    ctc = "[laws.ctc]" + rest.split("\n\n")[0]
    p = tmp_path / "ur5-mc.toml"
    p.write_text(head + ctc + "\n\n[random]\n" + table + "\n")
    return p


def test_a_drawn_nominal_scale_keeps_the_per_link_model_error(tmp_path):
    """A drawn ``nominal.scale`` multiplies the file's per-link model error (UR5: scale 0.9 ×
    (1 + U(−0.1, 0.1)) per link): the drawn model is ``scale_links(true, s × f)`` with the file's
    own factors ``f``, and the resolved scenario written for it reloads to that model exactly."""
    pytest.importorskip("pinocchio")
    from smcarm.robots.urdf import link_factors, scale_links
    from smcarm.scenario.random import apply_draw
    from smcarm.scenario.writer import scenario_toml

    p = _ur5_with_random(tmp_path, '"nominal.scale" = { dist = "uniform", low = 0.7, '
                                   'high = 0.8 }')
    (sc,) = smcarm.load_scenarios(p)
    model = sc.plant.model
    f = np.asarray(link_factors(model, sc.nominal, 0.9))
    assert np.ptp(f) > 0.05  # the file's spread is really per link
    got = apply_draw(sc, {"nominal.scale": np.array([0.75])}, 0, {})
    np.testing.assert_array_equal(got.nominal.params, scale_links(model, 0.75 * f).params)
    assert not np.array_equal(got.nominal.params, model.scaled(0.75).params)
    assert got.nominal_scale == 0.75
    # the record is what ran: written, reloaded, the same nominal model bit for bit
    q = tmp_path / "drawn.toml"
    q.write_text(scenario_toml([got]))
    (again,) = smcarm.load_scenarios(q)
    np.testing.assert_array_equal(again.nominal.params, got.nominal.params)
    # the file's own scale drawn: the file's own model
    same = apply_draw(sc, {"nominal.scale": np.array([0.9])}, 0, {})
    assert same.nominal is sc.nominal


def test_a_ur5_campaign_at_the_files_own_scale_equals_smcarm_run(tmp_path):
    """UR5 with its per-link model error, ``nominal.scale`` drawn at the file's own 0.9: the
    campaign's row equals ``smcarm run``'s metrics to the last written digit."""
    pytest.importorskip("pinocchio")
    p = _ur5_with_random(tmp_path, '"nominal.scale" = { dist = "uniform", low = 0.9, '
                                   'high = 0.9 }')
    run_campaign(p, tmp_path / "mc", runs=1, seed=3, progress=False, figures=False)
    assert main(["run", str(p), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    (row,) = [dict(zip(r[0], r[1], strict=True)) for r in
              [read_rows(tmp_path / "mc" / "runs.csv")]]
    (ref,) = [dict(zip(r[0], r[1], strict=True)) for r in
              [read_rows(tmp_path / "run" / "metrics.csv")]]
    assert row["status"] == "ok", row
    common = [c for c in ref if c in row and c not in ("status", "scenario")]
    assert row["law"] == ref["law"] == "ctc" and row["label"] == ref["label"] == "CTC"
    assert len(common) >= 5, common
    for c in common:
        assert row[c] == ref[c], (c, row[c], ref[c])


def test_show_draw_prints_the_runs_values_and_noise_seed_without_running(tmp_path, capsys):
    """``--show-draw R``: draw R's values exactly (repr) and its sensor-noise seed; its values
    are the row of runs.csv a campaign with that seed wrote, and nothing is written."""
    from smcarm.scenario.random import apply_draw
    from smcarm.studies.montecarlo import load_campaign

    scen = short_campaign(tmp_path, 1.0)
    out = tmp_path / "camp"
    assert main(["montecarlo", str(scen), "--runs", "3", "--seed", "5", "--out", str(out),
                 "--workers", "1", "--laws", "ctc", "--quiet"]) == 0
    capsys.readouterr()
    before = set(tmp_path.rglob("*"))
    assert main(["montecarlo", str(scen), "--seed", "5", "--show-draw", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert set(tmp_path.rglob("*")) == before  # nothing run, nothing written
    shown = dict(ln.split(" = ") for ln in lines[1:])
    header, *rows = read_rows(out / "runs.csv")
    row = dict(zip(header, next(r for r in rows if r[0] == "2"), strict=True))
    camp = load_campaign(scen)
    assert list(shown) == [*camp.draw_columns, "noise_seed"]
    for col in camp.draw_columns:
        assert f"{float(shown[col]):.10g}" == row[col], col  # runs.csv writes ten digits
    values, noise = draw(camp.entries, 5, 2)
    flat = [float(x) for e in camp.entries for x in np.atleast_1d(values[e.name])]
    assert [float(shown[c]) for c in camp.draw_columns] == flat  # exact: repr round-trips
    assert int(shown["noise_seed"]) == noise
    sc = smcarm.load_scenarios(scen)[0]
    assert apply_draw(sc, values, noise, {}).deployment.seed == noise
    assert main(["montecarlo", str(scen), "--show-draw", "-1"]) == 2
    assert "--show-draw: expected a draw number >= 0" in capsys.readouterr().err
    assert main(["montecarlo", str(scen), "--seed", "5"]) == 2
    assert "required: --runs" in capsys.readouterr().err

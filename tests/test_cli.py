"""The command line: outputs written, exit codes, one-line errors without tracebacks."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from smcarm.cli import EXIT_DIVERGED, EXIT_USAGE, main
from smcarm.scenarios import shipped_path

HEADER = ["controller", "e_x", "e_y", "e_1", "e_2", "ev_1", "ev_2", "tau_max", "tv_tau"]


def _toml_value(v) -> str:
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _dump(d: dict, prefix: str = "") -> str:
    """Tiny TOML writer for the shapes our scenario files use (tables, arrays of tables)."""
    lines, subs = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            subs.append((k, v))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                subs.append((k, [item]))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    out = "\n".join(lines) + "\n"
    for k, v in subs:
        name = f"{prefix}{k}"
        if isinstance(v, list):
            out += f"\n[[{name}]]\n" + _dump(v[0], name + ".")
        else:
            out += f"\n[{name}]\n" + _dump(v, name + ".")
    return out


def short_case1(tmp_path: Path, edit=None, name="short.toml") -> Path:
    """Paper case 1 shortened to 2 s (window [1, 2] s), optionally edited, written to a file."""
    d = tomllib.loads(shipped_path("paper-case1").read_text())
    d["simulation"]["t_end"] = 2.0
    d["metrics"]["window"] = [1.0, 2.0]
    if edit:
        edit(d)
    p = tmp_path / name
    p.write_text(_dump(d))
    return p


def test_dump_round_trips_the_shipped_file():
    d = tomllib.loads(shipped_path("paper-case1").read_text())
    assert tomllib.loads(_dump(d)) == d


def test_run_writes_metrics_and_figures(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(short_case1(tmp_path)), "--out", str(out), "--quiet"]) == 0
    rows = list(csv.reader((out / "metrics.csv").open()))
    assert rows[0] == HEADER
    assert [r[0] for r in rows[1:]] == ["CTC", "SMC", "NFTSMC", "BIFTSMC"]
    assert all(float(x) >= 0 for r in rows[1:] for x in r[1:])
    for f in ("overview.png", "torque.png", "path.png"):
        assert (out / f).stat().st_size > 10_000


def test_run_refuses_non_empty_dir_without_force(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "mine.txt"
    keep.write_text("user data")
    scen = short_case1(tmp_path)
    assert main(["run", str(scen), "--out", str(out), "--quiet"]) == EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert "not empty" in err and "--force" in err and len(err.splitlines()) == 1
    assert not (out / "metrics.csv").exists()
    assert main(["run", str(scen), "--out", str(out), "--quiet", "--force"]) == 0
    assert keep.read_text() == "user data"  # --force replaces our files only
    assert (out / "metrics.csv").exists()


def _bad(d, path, value):
    t = d
    for k in path[:-1]:
        t = t[k]
    t[path[-1]] = value


BAD_INPUTS = [
    ("unknown key", lambda d: _bad(d, ["simulation", "stepsize"], 1e-3), "simulation.stepsize"),
    ("wrong type", lambda d: _bad(d, ["simulation", "dt"], "fast"), "simulation.dt"),
    ("out of range", lambda d: _bad(d, ["controllers", "biftsmc", "kappa"], 1.5),
     "controllers.biftsmc.kappa"),
    ("negative gain", lambda d: _bad(d, ["controllers", "smc", "c"], -5), "controllers.smc.c"),
    ("wrong length", lambda d: _bad(d, ["controllers", "ctc", "kp"], [1, 2, 3]),
     "controllers.ctc.kp"),
    ("unknown controller", lambda d: d["controllers"].update(pid={"kp": 1}), "controllers.pid"),
    ("unreachable path", lambda d: _bad(d, ["reference", "radius"], 0.5), "reference"),
]


@pytest.mark.parametrize("what,edit,field", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_bad_input_is_one_line_naming_file_and_field(tmp_path, capsys, what, edit, field):
    scen = short_case1(tmp_path, edit, name="bad.toml")
    out = tmp_path / "out"
    assert main(["run", str(scen), "--out", str(out), "--quiet"]) == EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "bad.toml" in err and f"'{field}'" in err, err
    assert not out.exists() or not any(out.iterdir())


def test_unwritable_output_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code = main(["run", str(short_case1(tmp_path)), "--out", str(blocker / "out"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == EXIT_USAGE and len(err.splitlines()) == 1 and "file" in err, err


def test_missing_file_and_syntax_error(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert "nope.toml" in err and "not found" in err
    broken = tmp_path / "broken.toml"
    broken.write_text("name = 'x'\n[simulation\nt_end = 2\n")
    assert main(["run", str(broken), "--out", str(tmp_path / "o")]) == EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert "broken.toml" in err and "TOML syntax error" in err and len(err.splitlines()) == 1


def test_divergence_is_reported_and_not_written(tmp_path, capsys):
    def blow_up(d):
        d["plant"]["disturbance"]["sine"][0]["amplitude"] = [1e6, 1e6]
        d["controllers"] = {"ctc": d["controllers"]["ctc"], "biftsmc": d["controllers"]["biftsmc"]}
        d["controllers"]["biftsmc"]["Lambda"] = 1e-3

    out = tmp_path / "out"
    code = main(["run", str(short_case1(tmp_path, blow_up)), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == EXIT_DIVERGED
    assert "diverged at t =" in err and "q = [" in err
    if (out / "metrics.csv").exists():
        text = (out / "metrics.csv").read_text().lower()
        assert "nan" not in text and "inf" not in text


def test_console_script_has_no_traceback(tmp_path):
    """The installed entry point (via ``python -m smcarm.cli``) exits 2 with one line."""
    scen = short_case1(tmp_path, lambda d: _bad(d, ["simulation", "method"], "ode45"), "m.toml")
    env = {**os.environ}
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "run", str(scen), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, env=env)
    assert p.returncode == EXIT_USAGE
    assert "Traceback" not in p.stderr
    assert "m.toml" in p.stderr and "'simulation.method'" in p.stderr


def test_reproduce_writes_both_tables_figures_and_report(tmp_path):
    out = tmp_path / "rep"
    assert main(["reproduce", "--out", str(out), "--quiet"]) == 0
    for table in ("table3.csv", "table5.csv"):
        rows = list(csv.reader((out / table).open()))
        assert rows[0] == HEADER
        assert [r[0] for r in rows[1:]] == ["CTC", "SMC", "NFTSMC", "BIFTSMC"]
    figs = sorted(p.name for p in out.glob("fig*.png"))
    assert len(figs) == 16 and figs[0].startswith("fig03") and figs[-1].startswith("fig18")
    report = (out / "report.md").read_text()
    assert "ratio" in report and "holds on every RMS column" in report
    assert all(f"({f})" in report for f in figs)
    for f in ("run.json", "scenario_case1.toml", "scenario_case2.toml", "manifest.json"):
        assert (out / f).is_file(), f
    import smcarm
    from smcarm.scenarios.writer import scenario_toml

    assert (out / "scenario_case2.toml").read_text() == scenario_toml(smcarm.paper_scenarios(2))
    # a second run without --force must not overwrite
    assert main(["reproduce", "--out", str(out), "--quiet"]) == EXIT_USAGE


def test_run_folder_is_self_describing_and_reruns(tmp_path):
    """run.json, scenario.toml, timeseries, report.md and manifest.json; running the written
    scenario.toml gives the same metrics.csv."""
    import json

    import numpy as np

    import smcarm

    out = tmp_path / "out"
    assert main(["run", str(short_case1(tmp_path)), "--out", str(out), "--quiet"]) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["smcarm"] == smcarm.__version__ and info["command"][:2] == ["smcarm", "run"]
    for k in ("python", "numpy", "numba", "date_utc", "seeds"):
        assert k in info
    listed = json.loads((out / "manifest.json").read_text())["files"]
    on_disk = sorted(p.relative_to(out).as_posix() for p in out.rglob("*")
                     if p.is_file() and p.name != "manifest.json")
    assert listed == on_disk
    for key in ("ctc", "smc", "nftsmc", "biftsmc"):
        assert f"timeseries/{key}.npz" in listed
    res = smcarm.load_result(out / "timeseries" / "biftsmc.npz")
    assert res.controller == "BIFTSMC" and res.window == (1.0, 2.0)
    rows = {r[0]: r for r in csv.reader((out / "metrics.csv").open())}
    assert f"{float(rows['BIFTSMC'][3]):.6e}" == f"{res.metrics()['e_1']:.6e}"
    report = (out / "report.md").read_text()
    assert "| BIFTSMC |" in report and "(torque.png)" in report
    again = tmp_path / "again"
    assert main(["run", str(out / "scenario.toml"), "--out", str(again), "--quiet"]) == 0
    assert (again / "metrics.csv").read_bytes() == (out / "metrics.csv").read_bytes()
    a = smcarm.load_result(again / "timeseries" / "smc.npz")
    assert np.array_equal(a.tau, smcarm.load_result(out / "timeseries" / "smc.npz").tau)


def test_force_leaves_nothing_stale_even_when_everything_diverges(tmp_path, capsys):
    def blow_up(d):
        d["plant"]["disturbance"]["sine"][0]["amplitude"] = [1e6, 1e6]
        d["controllers"] = {"ctc": d["controllers"]["ctc"]}

    out = tmp_path / "out"
    assert main(["run", str(short_case1(tmp_path)), "--out", str(out), "--quiet",
                 "--format", "png,pdf"]) == 0
    assert (out / "torque.pdf").exists() and (out / "timeseries" / "ctc.npz").exists()
    (out / "mine.txt").write_text("user data")
    code = main(["run", str(short_case1(tmp_path, blow_up, "div.toml")), "--out", str(out),
                 "--quiet", "--force"])
    assert code == EXIT_DIVERGED
    left = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    assert left == ["manifest.json", "mine.txt", "report.md", "run.json", "scenario.toml"]
    assert "diverged" in (out / "report.md").read_text()


def test_format_and_dpi_options(tmp_path, capsys):
    out = tmp_path / "out"
    scen = short_case1(tmp_path, lambda d: d.update(controllers={"ctc": {"kp": 500,
                                                                         "kd": 50}}))
    assert main(["run", str(scen), "--out", str(out), "--quiet", "--format", "svg",
                 "--dpi", "60"]) == 0
    assert (out / "overview.svg").exists() and not (out / "overview.png").exists()
    assert "(overview.svg)" in (out / "report.md").read_text()
    for bad in (["--format", "jpg"], ["--dpi", "0"]):
        assert main(["run", str(scen), "--out", str(tmp_path / "x"), "--quiet", *bad]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and bad[0] in err


def test_unwritable_scenario_toml_warns_and_runs(tmp_path, capsys, monkeypatch):
    """A setting the TOML writer cannot express costs the scenario.toml, not the run."""
    from smcarm.errors import SmcarmError
    from smcarm.scenarios import writer

    def cannot(*a, **k):
        raise SmcarmError("cannot write robot 'odd' as TOML")

    monkeypatch.setattr(writer, "scenario_toml", cannot)
    out = tmp_path / "out"
    scen = short_case1(tmp_path, lambda d: d.update(controllers={"ctc": {"kp": 500,
                                                                         "kd": 50}}))
    assert main(["run", str(scen), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["smcarm: warning: scenario.toml not written: cannot write robot 'odd' as "
                   "TOML"]
    assert (out / "metrics.csv").exists() and (out / "run.json").exists()
    assert not (out / "scenario.toml").exists()

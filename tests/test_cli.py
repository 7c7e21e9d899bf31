"""The command line: outputs written, exit codes, one-line errors without tracebacks."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from smcarm.cli import EXIT_DIVERGED, EXIT_USAGE, main
from smcarm.scenario import shipped_path

HEADER = ["law", "label", "status", "status_detail", "e_x", "e_y", "e_1", "e_2", "ev_1", "ev_2",
          "tau_max", "tv_tau", "tau_peak_ratio", "dq_peak_ratio", "step_err"]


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
    assert [r[0] for r in rows[1:]] == ["ctc", "smc", "nftsmc", "biftsmc"]  # registry keys
    assert [r[1] for r in rows[1:]] == ["CTC", "SMC", "NFTSMC", "BIFTSMC"]  # their labels
    assert all(r[2] == "ok" for r in rows[1:])
    # continuous-mode switching laws at 1 ms: their numbers are set by the step (numerics.md)
    assert [r[3].startswith("step-dependent: ") for r in rows[1:]] == [False, True, True, True]
    assert all(float(x) >= 0 for r in rows[1:] for x in r[4:-3] + r[-1:])
    assert all(r[-3:-1] == ["", ""] for r in rows[1:])  # the closed-form arm declares no limits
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
    ("out of range", lambda d: _bad(d, ["laws", "biftsmc", "kappa"], 1.5),
     "laws.biftsmc.kappa"),
    ("negative gain", lambda d: _bad(d, ["laws", "smc", "c"], -5), "laws.smc.c"),
    ("wrong length", lambda d: _bad(d, ["laws", "ctc", "kp"], [1, 2, 3]),
     "laws.ctc.kp"),
    ("unknown controller", lambda d: d["laws"].update(lqr={"kp": 1}), "laws.lqr"),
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
        d["laws"] = {"ctc": d["laws"]["ctc"], "biftsmc": d["laws"]["biftsmc"]}
        d["laws"]["biftsmc"]["Lambda"] = 1e-3

    out = tmp_path / "out"
    code = main(["run", str(short_case1(tmp_path, blow_up)), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == EXIT_DIVERGED
    assert "diverged at t =" in err and "q = [" in err
    text = (out / "metrics.csv").read_text().lower()
    assert "nan" not in text and "inf" not in text
    rows = list(csv.reader((out / "metrics.csv").open()))
    assert [r[0] for r in rows[1:]] == ["ctc", "biftsmc"]
    assert rows[1][2] == "diverged" and "diverged at t =" in rows[1][3]
    for r in rows[1:]:  # no run is an ok row; a diverged one has no metric values
        assert r[2] in ("diverged", "lost")
        assert (set(r[4:]) == {""}) == (r[2] == "diverged")


def test_console_script_has_no_traceback(tmp_path):
    """The installed entry point (via ``python -m smcarm.cli``) exits 2 with one line."""
    scen = short_case1(tmp_path, lambda d: _bad(d, ["simulation", "method"], "ode45"), "m.toml")
    env = {**os.environ}
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "run", str(scen), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, env=env)
    assert p.returncode == EXIT_USAGE
    assert "Traceback" not in p.stderr
    assert "m.toml" in p.stderr and "'simulation.method'" in p.stderr


@pytest.mark.slow  # both cases of the paper, 15 s runs, 16 figures
def test_reproduce_writes_both_tables_figures_and_report(tmp_path):
    out = tmp_path / "rep"
    assert main(["reproduce", "--out", str(out), "--quiet"]) == 0
    for table in ("table3.csv", "table5.csv"):
        rows = list(csv.reader((out / table).open()))
        assert rows[0] == HEADER
        assert [r[0] for r in rows[1:]] == ["ctc", "smc", "nftsmc", "biftsmc"]
    figs = sorted(p.name for p in out.glob("fig*.png"))
    assert len(figs) == 16 and figs[0].startswith("fig03") and figs[-1].startswith("fig18")
    # beside each table: the same runs at dt/2 and with a 1 kHz sampled controller
    e1 = {}
    for tag in ("", "_half_dt", "_sampled"):
        rows = list(csv.reader((out / f"table3{tag}.csv").open()))
        assert rows[0] == HEADER and (out / f"table5{tag}.csv").is_file()
        e1[tag] = {r[1]: float(r[HEADER.index("e_1")]) for r in rows[1:]}
    assert e1["_half_dt"]["CTC"] == pytest.approx(e1[""]["CTC"], rel=1e-4)
    assert e1["_half_dt"]["BIFTSMC"] < 0.5 * e1[""]["BIFTSMC"]  # 2.38e-8 -> 1.04e-8 rad
    assert e1["_sampled"]["BIFTSMC"] < e1["_sampled"]["NFTSMC"] < e1["_sampled"]["SMC"] \
        < e1["_sampled"]["CTC"]
    report = (out / "report.md").read_text()
    assert report.count("### Case at dt/2 = 0.5 ms") == 2
    assert report.count("Sampled: ordering BIFTSMC < NFTSMC < SMC < CTC holds") == 2
    assert "ratio" in report and "holds on every RMS column" in report
    assert all(f"({f})" in report for f in figs)
    for f in ("run.json", "scenario_case1.toml", "scenario_case2.toml", "manifest.json"):
        assert (out / f).is_file(), f
    import smcarm
    from smcarm.scenario.writer import scenario_toml

    assert (out / "scenario_case2.toml").read_text() == scenario_toml(smcarm.paper_scenarios(2))
    saved = sorted(p.name for p in (out / "timeseries").iterdir())
    assert saved == sorted(f"case{c}_{k}.npz" for c in (1, 2)
                           for k in ("ctc", "smc", "nftsmc", "biftsmc"))
    res = smcarm.load_result(out / "timeseries" / "case1_biftsmc.npz")
    e1 = float(next(r for r in csv.reader((out / "table3.csv").open()) if r[0] == "biftsmc")[
        HEADER.index("e_1")])
    assert res.controller == "BIFTSMC" and f"{res.metrics()['e_1']:.6e}" == f"{e1:.6e}"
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
    e1 = rows["law"].index("e_1")
    assert f"{float(rows['biftsmc'][e1]):.6e}" == f"{res.metrics()['e_1']:.6e}"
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
        d["laws"] = {"ctc": d["laws"]["ctc"]}

    out = tmp_path / "out"
    assert main(["run", str(short_case1(tmp_path)), "--out", str(out), "--quiet",
                 "--format", "png,pdf"]) == 0
    assert (out / "torque.pdf").exists() and (out / "timeseries" / "ctc.npz").exists()
    (out / "mine.txt").write_text("user data")
    code = main(["run", str(short_case1(tmp_path, blow_up, "div.toml")), "--out", str(out),
                 "--quiet", "--force"])
    assert code == EXIT_DIVERGED
    left = sorted(p.relative_to(out).as_posix() for p in out.rglob("*"))
    # every controller keeps a metrics.csv row with its status, even when all diverge
    assert left == ["manifest.json", "metrics.csv", "mine.txt", "report.md", "run.json",
                    "scenario.toml"]
    assert "diverged" in (out / "report.md").read_text()


def test_format_and_dpi_options(tmp_path, capsys):
    out = tmp_path / "out"
    scen = short_case1(tmp_path, lambda d: d.update(laws={"ctc": {"kp": 500,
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
    from smcarm.scenario import writer

    def cannot(*a, **k):
        raise SmcarmError("cannot write robot 'odd' as TOML")

    monkeypatch.setattr(writer, "scenario_toml", cannot)
    out = tmp_path / "out"
    scen = short_case1(tmp_path, lambda d: d.update(laws={"ctc": {"kp": 500,
                                                                         "kd": 50}}))
    assert main(["run", str(scen), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["smcarm: warning: scenario.toml not written: cannot write robot 'odd' as "
                   "TOML"]
    assert (out / "metrics.csv").exists() and (out / "run.json").exists()
    assert not (out / "scenario.toml").exists()


# ---- checks before any work, hostile input, small things (issue 7, sections 3 and 7) ---------

def _one_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


def _mc_file(tmp_path: Path, old: str = "", new: str = "", name: str = "mc.toml") -> Path:
    text = shipped_path("paper-case2-montecarlo").read_text(encoding="utf-8")
    text = text.replace("t_end = 15.0", "t_end = 1.0").replace("window = [1.0, 15.0]",
                                                               "window = [0.5, 1.0]")
    if old:
        assert old in text, old
        text = text.replace(old, new)
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_hostile_files_from_the_console_are_one_line(tmp_path):
    """Through the real entry point: exit 2, one line naming the file, no traceback, nothing
    written, in bounded time."""
    short = shipped_path("paper-case1").read_text(encoding="utf-8")
    files = {
        "binary.toml": b"\x7fELF\x02\x01\x01\x00\xff\xfe\x00\x00",
        "deep.toml": ("a = " + "[" * 50_000 + "]" * 50_000).encode(),
        "keys.toml": ("a" + ".a" * 50_000 + " = 1\n").encode(),
        "huge.toml": short.replace("t_end = 15.0", "t_end = 1e9").encode(),
        "tiny.toml": short.replace("dt = 0.001", "dt = 1e-300").encode(),
        "far.toml": short.replace("t_end = 15.0", "t_end = 1e308").encode(),
        "int.toml": short.replace("t_end = 15.0", "t_end = " + "7" * 400).encode(),
    }
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    targets = [str(tmp_path / n) for n in files] + ["/dev/zero"]
    for target in targets:
        out = tmp_path / "o"
        p = subprocess.run([sys.executable, "-m", "smcarm.cli", "run", target, "--out", str(out),
                            "--quiet"], capture_output=True, text=True, timeout=60)
        assert p.returncode == EXIT_USAGE, (target, p.stderr)
        line = _one_line(p.stderr)
        assert line.startswith(f"smcarm: error: {target}"), line
        assert "np.float64" not in line and not out.exists() and p.stdout == "", line


def test_urdf_parser_output_does_not_leak(tmp_path):
    pytest.importorskip("pinocchio")
    (tmp_path / "arm.urdf").write_text(
        '<robot name="r"><link name="a"/><joint name="j" type="revolute"><parent link="a"/>'
        '<child link="b"/></joint></robot>')
    scen = tmp_path / "arm.toml"
    scen.write_text('[robot]\nurdf = "arm.urdf"\n[reference]\ntype = "joint_sine"\n'
                    '[[reference.sine]]\namplitude = 0.1\n[laws.ctc]\nkp = 1\nkd = 1\n')
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "run", str(scen), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert p.returncode == EXIT_USAGE and p.stdout == ""
    line = _one_line(p.stderr)
    assert "arm.toml" in line and "'robot.urdf'" in line and "does not specify limits" in line


def test_captured_fds_restores_and_returns_the_text(capfd):
    from smcarm._stdio import captured_fds, first_error_line

    with captured_fds() as got:
        os.write(1, b"noise on stdout\n")
        os.write(2, b"Error:   the thing\n   at line 3\n")
    os.write(1, b"after\n")
    assert "noise on stdout" in got[0] and "the thing" in got[0]
    assert first_error_line(got[0]) == "the thing"
    assert capfd.readouterr().out == "after\n"
    with pytest.raises(ValueError), captured_fds() as got:
        os.write(2, b"Error: boom\n")
        raise ValueError
    assert first_error_line(got[0]) == "boom"
    os.write(2, b"visible\n")
    assert capfd.readouterr().err == "visible\n"


def test_bad_timing_refused_before_the_output_folder(tmp_path, capsys):
    scen = short_case1(tmp_path, lambda d: _bad(d, ["simulation", "control_period"], 0.0015),
                       name="cp.toml")
    out = tmp_path / "out"
    assert main(["run", str(scen), "--out", str(out), "--quiet"]) == EXIT_USAGE
    line = _one_line(capsys.readouterr().err)
    assert "cp.toml" in line and "'simulation.control_period'" in line and not out.exists()


def test_montecarlo_checks_file_and_first_draw_before_any_work(tmp_path, capsys):
    out = tmp_path / "camp"
    bad = [
        (_mc_file(tmp_path, "t_end = 1.0", "t_end = 1.0005", "steps.toml"), "simulation.t_end"),
        (_mc_file(tmp_path, "[random]", '[random]\n"nominal.scale" = { dist = "uniform", low = '
                  '-2.0, high = -1.0 }\n', "scale.toml"), "nominal.scale"),
    ]
    for scen, field in bad:
        if field == "nominal.scale":  # the file has its own entry for it: drop that one
            text = scen.read_text()
            first = text.index('"nominal.scale"', text.index("[random]") + 40)
            scen.write_text(text[:first] + "#" + text[first:])
        code = main(["montecarlo", str(scen), "--runs", "3", "--out", str(out), "--quiet",
                     "--workers", "1"])
        line = _one_line(capsys.readouterr().err)
        assert code == EXIT_USAGE and scen.name in line and field in line, line
        assert not out.exists()


@pytest.mark.parametrize("args,words", [
    (["--seed", "-1"], "--seed: expected an integer >= 0, got -1"),
    (["--scheduler", "not-an-address"], "--scheduler: expected an address"),
    (["--scheduler", "http://host:8786"], "unknown protocol 'http'"),
    (["--scheduler", "tcp://host:99999"], "port 1 to 65535"),
    (["--runs", "1000000000"], "--runs: expected 1 to 1000000"),
    (["--runs", "0"], "--runs: expected 1 to"),
    (["--workers", "100000"], "--workers: expected 1 to"),
    (["--chunk", "0"], "--chunk: expected 1 to"),
    (["--laws", " , "], "--laws: expected comma-separated"),
])
def test_montecarlo_arguments_checked_first(tmp_path, capsys, args, words):
    out = tmp_path / "camp"
    argv = ["montecarlo", str(tmp_path / "absent.toml"), "--runs", "2", "--out", str(out),
            "--quiet", *args]
    assert main(argv) == EXIT_USAGE
    line = _one_line(capsys.readouterr().err)
    assert words in line, line
    assert not out.exists()


def test_scheduler_addresses_accepted():
    from smcarm.cli import _check_scheduler

    for ok in ["tcp://127.0.0.1:8786", "localhost:8786", "tls://[::1]:8786", "inproc://x/1"]:
        _check_scheduler(ok)


@pytest.mark.parametrize("command", [["run", "paper-case1"], ["reproduce"],
                                     ["montecarlo", "paper-case2-montecarlo", "--runs", "1"]])
def test_empty_out_is_refused(tmp_path, capsys, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    assert main([*command, "--out", "", "--quiet"]) == EXIT_USAGE
    assert "--out: expected a directory" in _one_line(capsys.readouterr().err)
    assert not any(tmp_path.iterdir())


def test_run_controllers_selects_rows(tmp_path, capsys):
    out = tmp_path / "out"
    scen = short_case1(tmp_path)
    assert main(["run", str(scen), "--out", str(out), "--quiet", "--laws",
                 "biftsmc, SMC"]) == 0
    rows = list(csv.reader((out / "metrics.csv").open()))
    assert [r[0] for r in rows[1:]] == ["smc", "biftsmc"]  # file order
    capsys.readouterr()
    out2 = tmp_path / "out2"
    assert main(["run", str(scen), "--out", str(out2), "--laws", "smk"]) == EXIT_USAGE
    line = _one_line(capsys.readouterr().err)
    assert "did you mean 'smc'?" in line and "short.toml" in line and not out2.exists()


def _old_spelling(d):
    """The 0.2 spelling of a scenario document: ``[controllers.*]`` for ``[laws.*]``."""
    d["controllers"] = d.pop("laws")


def test_old_spellings_run_with_one_notice_and_name_their_fields(tmp_path, capsys):
    """``--controllers`` and ``[controllers.*]`` (0.2) are read as before until 0.4: each prints
    one deprecation line on stderr; errors name the option and the field as written."""
    out = tmp_path / "out"
    scen = short_case1(tmp_path, _old_spelling)
    assert main(["run", str(scen), "--out", str(out), "--quiet", "--controllers",
                 "biftsmc,smc"]) == 0
    rows = list(csv.reader((out / "metrics.csv").open()))
    assert [r[0] for r in rows[1:]] == ["smc", "biftsmc"]
    err = capsys.readouterr().err.splitlines()
    notes = [ln for ln in err if "DeprecatedSpelling" in ln]
    assert len(notes) == 2, err  # one line each (SMC also warns of its step dependence)
    assert any("'--controllers' is the old spelling of '--laws'" in ln for ln in notes)
    assert any("[controllers.<key>] is the old spelling of [laws.<key>]" in ln for ln in notes)
    # the written scenario.toml is in the new spelling, and runs again
    assert "[laws.smc]" in (out / "scenario.toml").read_text()
    assert "[controllers." not in (out / "scenario.toml").read_text()
    assert main(["run", str(scen), "--out", str(tmp_path / "o2"), "--controllers", "smk"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "short.toml: --controllers: 'smk' is not in the file" in line, line
    bad = short_case1(tmp_path, lambda d: (_old_spelling(d),
                                           d["controllers"]["smc"].update(c=-5)), "bad.toml")
    assert main(["run", str(bad), "--out", str(tmp_path / "o3")]) == 2
    assert "field 'controllers.smc.c'" in _one_line(capsys.readouterr().err)
    both = short_case1(tmp_path, lambda d: d.update(controllers={"ctc": d["laws"]["ctc"]}),
                       "both.toml")
    assert main(["run", str(both), "--out", str(tmp_path / "o4")]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "field 'controllers'" in line and "got both" in line, line


def test_smcarm_controllers_is_the_old_name_of_smcarm_laws(capsys):
    assert main(["laws", "ctc"]) == 0
    new = capsys.readouterr()
    assert main(["controllers", "ctc"]) == 0
    old = capsys.readouterr()
    assert old.out == new.out and new.err == ""
    assert _one_line(old.err) == ("smcarm: warning: DeprecatedSpelling: 'controllers' is the old "
                                  "spelling of 'laws' (accepted until 0.4)")
    assert main(["controllers", "--check"]) == 2
    assert "controllers --check: name the law" in _one_line(capsys.readouterr().err)


def test_laws_option_on_every_command_that_selects_laws():
    """--laws picks laws on run, montecarlo, compare and bench (tune's one law: --law);
    --controllers, its old spelling, on the three that picked a file's laws in 0.2."""
    subs = _subparsers()
    opts = {c: {o for a in p._actions for o in a.option_strings} for c, p in subs.items()}
    assert {c for c, o in opts.items() if "--laws" in o} == {"run", "montecarlo", "compare",
                                                              "bench"}
    assert {c for c, o in opts.items() if "--controllers" in o} == {"run", "montecarlo",
                                                                     "compare"}
    assert "--law" in opts["tune"] and "--laws" not in opts["tune"]


def test_run_check_step_prints_each_metrics_ratio(tmp_path, capsys):
    """--check-step re-runs at dt/2: SMC's errors halve (ratio 0.5), CTC's stay (1.000); one
    warning line names SMC's step dependence."""
    out = tmp_path / "out"
    assert main(["run", str(short_case1(tmp_path)), "--out", str(out), "--quiet",
                 "--laws", "ctc,smc", "--check-step"]) == 0
    cap = capsys.readouterr()
    lines = cap.out.splitlines()
    head = [ln for ln in lines if ln.startswith("paper-case1/")]
    assert [h.split(":")[0] for h in head] == ["paper-case1/CTC", "paper-case1/SMC"]
    assert "dt = 0.001 s against dt/2 = 0.0005 s" in head[0]

    def ratio(law, metric):
        block = lines[lines.index(next(h for h in head if h.startswith(f"paper-case1/{law}:"))):]
        row = next(ln for ln in block[1:] if ln.split()[0] == metric)
        return float(row.split("ratio")[1])

    assert ratio("CTC", "e_1") == pytest.approx(1.0, abs=1e-3)
    assert ratio("SMC", "e_1") == pytest.approx(0.5, abs=0.02)
    assert ratio("SMC", "tv_tau") == pytest.approx(2.0, abs=0.05)
    warn = [ln for ln in cap.err.splitlines() if "step-dependent" in ln]
    assert len(warn) == 1 and warn[0].startswith("smcarm: warning: paper-case1/SMC: ok: ")


def test_run_accepts_shipped_names_and_suggests(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", "paper-cas1", "--out", str(out)]) == EXIT_USAGE
    line = _one_line(capsys.readouterr().err)
    assert "paper-cas1" in line and "did you mean 'paper-case1'?" in line and not out.exists()


def test_version_and_help_texts(capsys):
    import smcarm
    from smcarm.cli import _parser

    with pytest.raises(SystemExit) as ei:
        main(["--version"])
    assert ei.value.code == 0 and capsys.readouterr().out.strip() == f"smcarm {smcarm.__version__}"
    sub = next(a for a in _parser()._actions if isinstance(a, type(_parser()._subparsers
                                                                    ._group_actions[0])))
    assert {"run", "reproduce", "montecarlo", "scenarios", "laws", "controllers", "robots"} <= set(
        sub.choices)
    for name, parser in sub.choices.items():
        assert parser.description and len(parser.description) > 20, name
        with pytest.raises(SystemExit):
            main([name, "--help"])
        assert parser.description.split(".")[0][:30] in " ".join(capsys.readouterr().out.split())


def test_controllers_lists_meaning_unit_and_range(capsys):
    from smcarm.laws import REGISTRY

    assert main(["laws"]) == 0
    out = capsys.readouterr().out
    for law in REGISTRY.values():
        for p in law.params:
            assert p.unit, (law.key, p.name)
            line = next(ln for ln in out.splitlines() if ln.split()[:1] == [p.name]
                        and p.unit in ln and p.describe_range() in ln)
            assert ("required" in line) == (p.default is None), line


def test_library_warnings_do_not_join_the_error_line(capsys, monkeypatch):
    import warnings

    import smcarm.cli as cli
    from smcarm.errors import ScenarioError

    def noisy(args):
        warnings.warn("overflow encountered in multiply", RuntimeWarning, stacklevel=1)
        raise ScenarioError("the real problem", "x.toml", "simulation.dt")

    monkeypatch.setattr(cli, "_dispatch", noisy)
    assert main(["scenarios"]) == EXIT_USAGE
    assert _one_line(capsys.readouterr().err) == (
        "smcarm: error: x.toml: field 'simulation.dt': the real problem")

    def noisy_ok(args):
        for _ in range(3):
            warnings.warn("overflow encountered in multiply", RuntimeWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(cli, "_dispatch", noisy_ok)
    assert main(["scenarios"]) == 0
    assert _one_line(capsys.readouterr().err) == (
        "smcarm: warning: RuntimeWarning: overflow encountered in multiply")


def test_scheduler_is_reached_before_the_campaign_folder(tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    import smcarm.studies.montecarlo as mc
    from smcarm.errors import SmcarmError

    with pytest.raises(SmcarmError, match="cannot connect"):
        mc._connect("not-an-address")  # distributed's own ValueError becomes one line

    def dead(addr, timeout=None):
        raise SmcarmError(f"--scheduler {addr}: cannot connect (Timed out)")

    monkeypatch.setattr(mc, "_connect", dead)
    out = tmp_path / "camp"
    code = main(["montecarlo", str(_mc_file(tmp_path)), "--runs", "2", "--out", str(out),
                 "--quiet", "--scheduler", "tcp://127.0.0.1:1"])
    assert code == EXIT_USAGE and "cannot connect" in _one_line(capsys.readouterr().err)
    assert not out.exists()


def test_a_suites_bad_scenario_file_names_the_suite_and_the_field(tmp_path, capsys):
    """docs/bench.md's promise: ``suite.toml: field 'scenario[0].file': ...``, then the
    scenario file's own words; exit 2, one line, nothing written."""
    (tmp_path / "bad.toml").write_text('name = "x"\n[simulation]\ndt = "fast"\n')
    (tmp_path / "dir.toml").mkdir()
    cases = {"nope/missing.toml": "nope/missing.toml: file not found",
             "paper-case9": "paper-case9: file not found, and no shipped scenario of that name "
                            "(did you mean 'paper-case2'?)",
             "bad.toml": f"{tmp_path / 'bad.toml'}: field 'reference': missing required table",
             "dir.toml": f"{tmp_path / 'dir.toml'}: is a directory"}
    suite = tmp_path / "suite.toml"
    for file, msg in cases.items():
        suite.write_text(f'suite = "one"\nversion = 3\n[[scenario]]\nname = "arm"\n'
                         f'file = "{file}"\n')
        assert main(["bench", str(suite), "--out", str(tmp_path / "o")]) == EXIT_USAGE
        line = _one_line(capsys.readouterr().err)
        assert line.startswith(f"smcarm: error: {suite}: field 'scenario[0].file': {msg}"), line
        assert not (tmp_path / "o").exists()


# --- folders smcarm owns: files it did not write stay byte-identical (issue 15) --------------

def _tiny(folder: Path, name: str = "tiny.toml") -> Path:
    """Paper case 1 with CTC alone, 0.5 s, a comment of the user's on top."""
    def edit(d):
        d["simulation"]["t_end"] = 0.5
        d["metrics"]["window"] = [0.1, 0.5]
        d["laws"] = {"ctc": d["laws"]["ctc"]}
    p = short_case1(folder, edit, name)
    p.write_text("# my own notes on this scenario\n" + p.read_text())
    return p


def _snapshot(root: Path) -> dict:
    """Every entry under ``root``: a file's bytes, a link's target (links are not followed)."""
    snap = {}
    for dirpath, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(dirpath, name)
            snap[p.relative_to(root).as_posix()] = (
                "link:" + os.readlink(p) if p.is_symlink() else
                p.read_bytes() if p.is_file() else "dir")
    return snap


def test_force_leaves_a_projects_own_manifest_and_files(tmp_path, capsys, monkeypatch):
    (tmp_path / "src").mkdir()
    (tmp_path / "manifest.json").write_text('{"name": "my-web-app", "files": ["src/app.py", '
                                            '"index.html"]}')
    (tmp_path / "src" / "app.py").write_text("print('app')\n")
    (tmp_path / "index.html").write_text("<html></html>\n")
    _tiny(tmp_path)
    before = _snapshot(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert main(["run", "tiny.toml", "--out", ".", "--force", "--quiet"]) == EXIT_USAGE
    assert "manifest.json: was not written by smcarm" in _one_line(capsys.readouterr().err)
    assert _snapshot(tmp_path) == before


def test_run_never_overwrites_the_scenario_being_run(tmp_path, capsys, monkeypatch):
    _tiny(tmp_path, "scenario.toml")
    before = _snapshot(tmp_path)
    monkeypatch.chdir(tmp_path)
    assert main(["run", "scenario.toml", "--out", ".", "--force", "--quiet"]) == EXIT_USAGE
    assert "would overwrite the input scenario.toml" in _one_line(capsys.readouterr().err)
    assert _snapshot(tmp_path) == before
    # a file of the user's under a name smcarm writes: refused, not replaced
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "report.md").write_text("# mine\n")
    mine = _snapshot(tmp_path / "out")
    assert main(["run", "scenario.toml", "--out", "out", "--force", "--quiet"]) == EXIT_USAGE
    assert "report.md: exists and smcarm did not write it" in _one_line(capsys.readouterr().err)
    after = _snapshot(tmp_path / "out")
    assert {k: after[k] for k in mine} == mine


def test_forced_run_does_not_write_through_a_linked_subfolder(tmp_path, capsys):
    scen, out, elsewhere = _tiny(tmp_path), tmp_path / "out", tmp_path / "elsewhere"
    assert main(["run", str(scen), "--out", str(out), "--quiet"]) == 0
    elsewhere.mkdir()
    (elsewhere / "ctc.npz").write_bytes(b"the user's own file")
    for p in (out / "timeseries").iterdir():
        p.unlink()
    (out / "timeseries").rmdir()
    (out / "timeseries").symlink_to(elsewhere, target_is_directory=True)
    before = _snapshot(elsewhere)
    capsys.readouterr()
    assert main(["run", str(scen), "--out", str(out), "--force", "--quiet"]) == EXIT_USAGE
    assert "symbolic link leads out of the output folder" in _one_line(capsys.readouterr().err)
    assert _snapshot(elsewhere) == before


_HOLD = """
import sys
from smcarm.outputs.folders import lock_folder
with lock_folder(sys.argv[1]):
    print("locked", flush=True)
    sys.stdin.readline()
"""


def test_a_second_writer_gets_one_line_naming_the_holder(tmp_path, capsys):
    scen, out = _tiny(tmp_path), tmp_path / "out"
    assert main(["run", str(scen), "--out", str(out), "--quiet"]) == 0
    before = _snapshot(out)
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        assert holder.stdout.readline().strip() == "locked"
        capsys.readouterr()
        assert main(["run", str(scen), "--out", str(out), "--force", "--quiet"]) == EXIT_USAGE
        err = _one_line(capsys.readouterr().err)
        assert f"being written by smcarm (pid {holder.pid})" in err
        after = _snapshot(out)
        assert {k: after[k] for k in before if k != ".smcarm-lock"} == {
            k: v for k, v in before.items() if k != ".smcarm-lock"}
    finally:
        holder.stdin.close()
        assert holder.wait(timeout=60) == 0
        holder.stdout.close()  # a pipe left open warns when the Popen is freed, in a later test
    assert main(["run", str(scen), "--out", str(out), "--force", "--quiet"]) == 0


def _user_tuning_folder(folder: Path) -> dict:
    folder.mkdir()
    (folder / "best.toml").write_text("# my best gains\n[laws.ctc]\nkp = 1\n")
    (folder / "tune.json").write_text('{"mine": true}\n')
    (folder / "notes.txt").write_text("notes\n")
    return _snapshot(folder)


@pytest.mark.parametrize("command", [["tune", "--law", "ctc"], ["compare", "--tuned"]])
def test_resume_only_continues_a_study_of_its_own(tmp_path, capsys, command):
    pytest.importorskip("optuna")
    scen, out = _tiny(tmp_path), tmp_path / "it"
    before = _user_tuning_folder(out)
    args = [command[0], str(scen), *command[1:], "--trials", "2", "--out", str(out), "--quiet"]
    assert main(args) == EXIT_USAGE  # not empty
    assert "--force" in _one_line(capsys.readouterr().err)
    assert main([*args, "--resume"]) == EXIT_USAGE
    assert f"holds no study of smcarm {command[0]}" in _one_line(capsys.readouterr().err)
    assert main([*args, "--force"]) == EXIT_USAGE  # best.toml is the user's
    assert "best.toml: exists and smcarm did not write it" in _one_line(
        capsys.readouterr().err)
    assert _snapshot(out) == before


def test_tune_force_starts_a_new_study_and_keeps_the_users_files(tmp_path, capsys):
    pytest.importorskip("optuna")
    scen, out = _tiny(tmp_path), tmp_path / "t"
    args = ["tune", str(scen), "--law", "ctc", "--trials", "2", "--out", str(out), "--quiet"]
    assert main(args) == 0
    listed = json.loads((out / "manifest.json").read_text())
    assert listed["kind"] == "tune" and {"study.journal", "best.toml", "trials.csv",
                                         "tune.json"} <= set(listed["files"])
    (out / "notes.txt").write_text("mine\n")
    assert main([*args, "--trials", "3", "--resume"]) == 0  # its own study: continued
    assert len((out / "trials.csv").read_text().splitlines()) == 1 + 3
    capsys.readouterr()
    assert main([*args, "--force"]) == 0  # a new study of 2 trials, the earlier one removed
    assert len((out / "trials.csv").read_text().splitlines()) == 1 + 2
    assert (out / "notes.txt").read_text() == "mine\n"
    assert not (out / ".smcarm-lock").exists()


@pytest.mark.parametrize("command", [
    ["run", "TINY", "--force"], ["reproduce", "--force"],
    ["montecarlo", "paper-case2-montecarlo", "--runs", "1", "--resume", "--workers", "1"],
    ["tune", "TINY", "--law", "ctc", "--trials", "1", "--resume"],
    ["compare", "TINY", "--tuned", "--trials", "1", "--resume"]])
def test_every_writing_command_waits_for_no_one(tmp_path, capsys, command):
    """A folder held by another process: every command that writes folders stops before any
    work with one line naming the holder's pid, exit 2, and writes nothing there."""
    if command[0] in ("tune", "compare"):
        pytest.importorskip("optuna")
    out = tmp_path / "held"
    command = [str(_tiny(tmp_path)) if c == "TINY" else c for c in command]
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert main([*command, "--out", str(out), "--quiet"]) == EXIT_USAGE
        assert f"(pid {holder.pid})" in _one_line(capsys.readouterr().err)
        assert [p.name for p in out.iterdir()] == [".smcarm-lock"]
    finally:
        holder.stdin.close()
        assert holder.wait(timeout=60) == 0
        holder.stdout.close()  # a pipe left open warns when the Popen is freed, in a later test


def test_a_lock_file_that_is_a_link_stops_a_command_with_one_line(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / ".smcarm-lock").symlink_to(out / ".smcarm-lock")  # a loop: ELOOP if followed
    assert main(["run", str(_tiny(tmp_path)), "--out", str(out), "--quiet"]) == EXIT_USAGE
    line = _one_line(capsys.readouterr().err)
    assert "is a symbolic link, not smcarm's lock file; remove it" in line
    assert "Too many levels" not in line
    assert [p.name for p in out.iterdir()] == [".smcarm-lock"]


# --- every message is one line (issue 15, item 8) --------------------------------------------

def test_a_name_with_a_newline_stays_on_one_line(tmp_path, capsys):
    def evil(d):
        d["name"] = "two\\nlines"  # TOML escape: the name holds a newline
        d["plant"]["disturbance"]["sine"][0]["amplitude"] = [1e6, 1e6]
        d["laws"] = {"ctc": d["laws"]["ctc"]}

    scen = short_case1(tmp_path, evil, "evil.toml")
    assert main(["run", str(scen), "--out", str(tmp_path / "o"), "--quiet"]) == EXIT_DIVERGED
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and err[0].startswith("smcarm: two\\nlines/CTC: diverged"), err
    # a file name with a newline in an error
    bad = tmp_path / "a\nb.toml"
    bad.write_text("name = [\n")
    assert main(["run", str(bad), "--out", str(tmp_path / "p"), "--quiet"]) == EXIT_USAGE
    assert "a\\nb.toml" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize("args", [["run", "paper-case1", "--out"], ["run", "--out", "x"],
                                  ["tune", "paper-case1", "--law"], ["nosuchcommand"]])
def test_argument_errors_are_one_line_not_the_usage_block(capsys, args):
    with pytest.raises(SystemExit) as ei:
        main(args)
    assert ei.value.code == EXIT_USAGE
    line = _one_line(capsys.readouterr().err)
    assert "error:" in line and "--help" in line and "usage:" not in line


# --- one exit-status table for every command (issue 15, item 6; docs/status.md) -------------

def test_montecarlo_exit_status_follows_the_runs(tmp_path, capsys):
    ok = main(["montecarlo", str(_mc_file(tmp_path)), "--runs", "2", "--workers", "1",
               "--laws", "biftsmc", "--out", str(tmp_path / "ok"), "--quiet"])
    assert ok == 0
    capsys.readouterr()
    div = _mc_file(tmp_path, "[random]", '[random]\n"plant.disturbance.offset" = { dist = '
                   '"uniform", low = 1e6, high = 2e6 }', "div.toml")
    code = main(["montecarlo", str(div), "--runs", "2", "--workers", "1", "--laws",
                 "ctc", "--out", str(tmp_path / "div"), "--quiet"])
    assert code == EXIT_DIVERGED  # 0 before: a campaign whose every run diverged "succeeded"
    assert "2 run(s) diverged, 0 failed" in _one_line(capsys.readouterr().err)


@pytest.mark.parametrize("command", [
    ["run", "TINY"], ["reproduce"], ["montecarlo", "paper-case2-montecarlo", "--runs", "1"],
    ["tune", "TINY", "--law", "ctc", "--trials", "1"], ["compare", "TINY", "--tuned",
                                                         "--trials", "1"]])
def test_interrupted_is_130_and_bad_input_is_2_for_every_command(tmp_path, capsys, monkeypatch,
                                                                 command):
    import smcarm.cli as cli
    from smcarm.cli import EXIT_INTERRUPTED

    if command[0] in ("tune", "compare"):
        pytest.importorskip("optuna")
    command = [str(_tiny(tmp_path)) if c == "TINY" else c for c in command]
    assert main([*command, "--out", str(tmp_path / "o"), "--dpi", "0"] if command[0] in (
        "run", "reproduce", "montecarlo") else [*command, "--out", str(tmp_path / "o"),
                                                "--budget", "peak=1"]) == EXIT_USAGE
    _one_line(capsys.readouterr().err)

    def interrupt(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_dispatch_command", interrupt)
    argv = [*command, "--out", str(tmp_path / "o2"), "--quiet"]
    assert main(argv) == EXIT_INTERRUPTED
    line = _one_line(capsys.readouterr().err)
    assert line.startswith("smcarm: interrupted; ")
    # the exact command that goes on from what is kept
    import shlex

    follow = "--resume" if command[0] in ("montecarlo", "tune", "compare") else "--force"
    assert line.endswith(shlex.join(["smcarm", *argv, follow]))
    if command[0] == "montecarlo":
        assert "no run had finished" in line


def test_interrupted_campaign_counts_the_runs_it_keeps(tmp_path, capsys, monkeypatch):
    import smcarm.cli as cli
    from smcarm.cli import EXIT_INTERRUPTED

    out = tmp_path / "camp"

    def interrupt(args):
        out.mkdir()
        # a torn last line
        (out / "runs.csv").write_text("run,law,label\n0,ctc,CTC\n1,ctc,CTC\n2,ct")
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_dispatch_command", interrupt)
    argv = ["montecarlo", "paper-case2-montecarlo", "--runs", "5", "--out", str(out)]
    assert main(argv) == EXIT_INTERRUPTED
    line = _one_line(capsys.readouterr().err)
    assert f"2 finished runs are kept in {out / 'runs.csv'}" in line
    assert line.endswith("--resume")


def test_tune_and_compare_exit_3_when_no_trial_meets_the_budget(tmp_path, capsys):
    pytest.importorskip("optuna")
    scen = _tiny(tmp_path)
    for cmd in (["tune", str(scen), "--law", "ctc"], ["compare", str(scen), "--tuned"]):
        code = main([*cmd, "--trials", "1", "--budget", "tau_max=1e-3",
                     "--out", str(tmp_path / cmd[0]), "--quiet"])
        assert code == EXIT_DIVERGED, cmd
        assert "met the budget" in capsys.readouterr().err


# --- a user's file under an output name stops run and reproduce before any run --------------

@pytest.mark.parametrize("command,mine", [
    (["run", "TINY"], "report.md"),
    (["run", "TINY"], "timeseries/ctc.npz"),
    (["run", "TINY", "--format", "png,pdf"], "torque.pdf"),
    (["reproduce"], "table5_sampled.csv"),
    (["reproduce"], "timeseries/case2_biftsmc.npz"),
    (["reproduce", "--format", "svg"], "fig18_case2_torque.svg"),
    (["reproduce", "--realistic"], "table3_ideal.csv"),
    (["reproduce", "--realistic"], "scenario_case1_realistic.toml"),
])
def test_a_users_file_under_an_output_name_is_refused_before_anything_runs(
        tmp_path, capsys, monkeypatch, command, mine):
    """Found when the folder opens, not at the write after every run: exit 2, one line naming
    the file, the file byte-identical and no simulation started."""
    import smcarm.studies.compare as cmp
    import smcarm.studies.comparison as comparison
    import smcarm.studies.run as run

    def no_run(*a, **k):
        raise AssertionError("a simulation started")

    for module in (cmp, run, comparison):  # where reproduce and run call compare
        monkeypatch.setattr(module, "compare", no_run)
    monkeypatch.setattr(comparison, "simulate", no_run)
    out = tmp_path / "out"
    (out / mine).parent.mkdir(parents=True, exist_ok=True)
    (out / mine).write_bytes(b"the user's own \x00 bytes\n")
    command = [str(_tiny(tmp_path)) if c == "TINY" else c for c in command]
    before = _snapshot(out)
    assert main([*command, "--out", str(out), "--force", "--quiet"]) == EXIT_USAGE
    line = _one_line(capsys.readouterr().err)
    assert f"{mine}: exists and smcarm did not write it" in line, line
    assert _snapshot(out) == before  # nothing written there either (no manifest, no lock)


# --- the shared options, one table across commands (issue 15, item 10) ----------------------

SHARED = ("--force", "--format", "--dpi", "--storage", "--pareto")
#: Which command takes which shared option: every command that writes a folder takes --force,
#: every one that writes figures --format and --dpi, every one that runs tuning studies
#: --storage and --pareto.
TAKES = {
    "run": {"--force", "--format", "--dpi"},
    "reproduce": {"--force", "--format", "--dpi"},
    "montecarlo": {"--force", "--format", "--dpi"},
    "tune": set(SHARED),
    "compare": set(SHARED),
}


def _subparsers() -> dict:
    import argparse

    from smcarm.cli import _parser

    (sub,) = [a for a in _parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def test_shared_options_are_on_every_command_where_they_make_sense():
    subs = _subparsers()
    helps: dict[str, set] = {}
    for command, wanted in TAKES.items():
        actions = {o: a for a in subs[command]._actions for o in a.option_strings}
        assert {o for o in SHARED if o in actions} == wanted, command
        for o in wanted:
            # one helper adds each: the same default and, but for --force's noun, the same help
            text = actions[o].help if o != "--force" else actions[o].help.split(" in ", 1)[1]
            helps.setdefault(o, set()).add((text, actions[o].default))
    assert all(len(v) == 1 for v in helps.values()), helps
    # the commands that write nothing take none of them
    for command in ("scenarios", "laws", "robots", "cache"):
        assert not {o for a in subs[command]._actions for o in a.option_strings} & set(SHARED)


#: The commands that look laws up by key, and so take --plugin (docs/own-law.md).
#: ("controllers" is the old name of "laws": argparse lists the alias with the same parser.)
TAKES_PLUGIN = {"run", "montecarlo", "tune", "compare", "bench", "laws", "controllers"}


def test_plugin_is_on_every_command_that_resolves_laws():
    subs = _subparsers()
    have = {c for c, p in subs.items() for a in p._actions if "--plugin" in a.option_strings}
    assert have == TAKES_PLUGIN
    import argparse

    acts = [a for c in have for a in subs[c]._actions if "--plugin" in a.option_strings]
    assert all(isinstance(a, argparse._AppendAction) and a.default == [] for a in acts)
    assert len({a.help for a in acts}) == 1  # one helper adds it everywhere


def test_montecarlo_force_starts_a_new_campaign_and_keeps_the_users_files(tmp_path, capsys):
    scen, out = _mc_file(tmp_path), tmp_path / "camp"
    args = ["montecarlo", str(scen), "--runs", "2", "--workers", "1", "--laws", "ctc",
            "--out", str(out), "--quiet"]
    assert main([*args, "--seed", "1"]) == 0
    first = (out / "runs.csv").read_bytes()
    (out / "notes.txt").write_text("mine\n")
    mine = _snapshot(out)["notes.txt"]
    assert main([*args, "--seed", "2"]) == EXIT_USAGE  # not empty: --resume or --force
    assert "--force to start a new one" in _one_line(capsys.readouterr().err)
    assert main([*args, "--seed", "2", "--force", "--resume"]) == EXIT_USAGE
    _one_line(capsys.readouterr().err)
    assert main([*args, "--seed", "2", "--force", "--format", "svg"]) == 0
    capsys.readouterr()
    assert (out / "runs.csv").read_bytes() != first
    assert json.loads((out / "campaign.json").read_text())["seed"] == 2
    assert len((out / "runs.csv").read_text().splitlines()) == 1 + 2
    assert (out / "mc_errors.svg").is_file() and not (out / "mc_errors.png").exists()
    assert _snapshot(out)["notes.txt"] == mine
    # a file of the user's under a name the campaign writes: refused before any run
    (out / "mc_torque.pdf").write_bytes(b"my own figure")
    before = _snapshot(out)
    assert main([*args, "--seed", "3", "--force", "--format", "pdf"]) == EXIT_USAGE
    assert "mc_torque.pdf: exists and smcarm did not write it" in _one_line(
        capsys.readouterr().err)
    assert _snapshot(out) == before


def test_tune_and_compare_take_format_dpi_storage_and_pareto(tmp_path, capsys):
    pytest.importorskip("optuna")
    scen = _tiny(tmp_path)
    out = tmp_path / "t"
    assert main(["tune", str(scen), "--law", "ctc", "--trials", "2", "--out", str(out),
                 "--format", "svg,pdf", "--dpi", "50", "--quiet"]) == 0
    assert "convergence.svg, convergence.pdf" in capsys.readouterr().out
    names = {p.name for p in out.iterdir()}
    assert {"convergence.svg", "convergence.pdf", "importance.svg", "importance.pdf"} <= names
    assert not {n for n in names if n.endswith(".png")}
    listed = json.loads((out / "manifest.json").read_text())["files"]
    assert "convergence.pdf" in listed
    # a figure of the user's in a format the study will write: refused before the study
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "importance.svg").write_bytes(b"<svg>mine</svg>")
    before = _snapshot(mine)
    assert main(["tune", str(scen), "--law", "ctc", "--trials", "1", "--out", str(mine),
                 "--format", "svg", "--force", "--quiet"]) == EXIT_USAGE
    assert "importance.svg: exists and smcarm did not write it" in _one_line(
        capsys.readouterr().err)
    assert _snapshot(mine) == before
    assert main(["tune", str(scen), "--law", "ctc", "--trials", "1", "--out",
                 str(tmp_path / "bad"), "--dpi", "0", "--quiet"]) == EXIT_USAGE
    assert "--dpi" in _one_line(capsys.readouterr().err)
    cmp_out, journal = tmp_path / "c", tmp_path / "studies.journal"
    assert main(["compare", str(scen), "--tuned", "--trials", "2", "--out", str(cmp_out),
                 "--storage", f"journal:{journal}", "--pareto", "--format", "svg",
                 "--quiet"]) == 0
    assert journal.stat().st_size > 0 and not (cmp_out / "ctc" / "study.db").exists()
    assert (cmp_out / "ctc" / "pareto.svg").is_file()
    assert (cmp_out / "ctc" / "convergence.svg").is_file()
    # the objective carries its unit on the console and in the report
    row = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("CTC "))
    assert " rad  tau_max " in row and " N m  tv_tau " in row, row
    assert "| e_joint [rad] |" in (cmp_out / "report.md").read_text()


# --- the exit-status table, per command (docs/status.md; issue 15, item 6) -------------------
# 2 (bad input) and 130 (interrupted) for every command:
# test_interrupted_is_130_and_bad_input_is_2_for_every_command. Below: 0, 3 and 4 (0 for
# reproduce: test_reproduce_writes_both_tables_figures_and_report, its 16 figures cost 30 s).
# `run` and `reproduce` start no worker process, so 4 does not apply to them.

def _killed_worker(*args):
    """Stands in for a tuning worker process: it joins the start barrier, then dies as the OOM
    killer would kill it (SIGKILL)."""
    import signal

    for a in args:
        if hasattr(a, "wait"):
            a.wait(120)
    os.kill(os.getpid(), signal.SIGKILL)


def _diverging(d):
    d["plant"]["disturbance"]["sine"][0]["amplitude"] = [1e6, 1e6]


def _short_paper(tmp_path, edit=None):
    """``paper_scenarios`` stand-in for reproduce: each case as 0.3 s of CTC alone (``edit``
    applied to both)."""
    from smcarm.scenario import load_scenarios

    def cases(c):
        def short(d):
            d["simulation"]["t_end"] = 0.3
            d["metrics"]["window"] = [0.1, 0.3]
            d["laws"] = {"ctc": d["laws"]["ctc"]}
            if edit:
                edit(d)
        return load_scenarios(short_case1(tmp_path, short, f"case{c}.toml"))
    return cases


EXIT_TABLE = [
    ("run", 0, None), ("run", 3, "diverges"),
    ("reproduce", 3, "diverges"),
    ("montecarlo", 0, None), ("montecarlo", 3, "diverges"), ("montecarlo", 3, "error rows"),
    ("tune", 0, None), ("tune", 3, "no trial meets the budget"), ("tune", 4, "worker killed"),
    ("compare", 0, None), ("compare", 3, "no trial meets the budget"),
    ("compare", 4, "worker killed"),
]


@pytest.mark.parametrize("command,status,trigger", EXIT_TABLE,
                         ids=[f"{c}-{s}-{t}" for c, s, t in EXIT_TABLE])
def test_exit_status_table(tmp_path, capsys, monkeypatch, command, status, trigger):
    from smcarm.cli import EXIT_WORKER

    out = ["--out", str(tmp_path / "o"), "--quiet"]
    if command == "run":
        argv = ["run", str(short_case1(tmp_path, lambda d: (
            d["simulation"].update(t_end=0.3), d["metrics"].update(window=[0.1, 0.3]),
            d.update(laws={"ctc": d["laws"]["ctc"]}),
            _diverging(d) if status == 3 else None)))]
    elif command == "reproduce":  # the paper's cases, cut short (one real run of each)
        import smcarm.studies.compare as cmp

        monkeypatch.setattr(cmp, "paper_scenarios",
                            _short_paper(tmp_path, _diverging if status == 3 else None))
        argv = ["reproduce", "--format", "svg"]
    elif command == "montecarlo":
        scen, runs = _mc_file(tmp_path), "1"
        if trigger == "diverges":
            scen = _mc_file(tmp_path, "[random]", '[random]\n"plant.disturbance.offset" = { '
                            'dist = "uniform", low = 1e6, high = 2e6 }')
        elif trigger == "error rows":  # a model scale <= 0 drawn after run 0 (seed 1)
            scen, runs = _mc_file(tmp_path, 'low = 0.6, high = 0.8', 'low = -1.0, high = 0.8'), "4"
        argv = ["montecarlo", str(scen), "--runs", runs, "--seed", "1", "--workers", "1",
                "--laws", "ctc"]
    else:
        pytest.importorskip("optuna")
        argv = [command, str(_tiny(tmp_path)), *(["--law", "ctc"] if command == "tune"
                                                 else ["--tuned"]), "--trials", "2"]
        if status == 3:
            argv += ["--budget", "tau_max=1e-3"]
        if status == 4:
            import smcarm.studies.tuning.study as study

            monkeypatch.setattr(study, "_worker_main", _killed_worker)
            argv += ["--workers", "2"]
    code = main([*argv, *out])
    err = capsys.readouterr().err
    assert code == status, (trigger, err)
    if status:
        assert "Traceback" not in err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert lines and all(ln.startswith("smcarm: ") for ln in lines), err
    if trigger == "error rows":
        assert "0 run(s) diverged" in err and "failed (error)" in err, err
    if status == EXIT_WORKER:
        assert "worker" in err and "--resume" in err, err


def test_interrupted_study_counts_the_trials_it_keeps(tmp_path, capsys, monkeypatch):
    """Ctrl-C during tune: the line gives the finished trials kept in the study (read from its
    file) and the command that resumes them; an in-memory study keeps none and says so."""
    pytest.importorskip("optuna")
    import smcarm.cli as cli
    from smcarm.cli import EXIT_INTERRUPTED

    scen, out = _tiny(tmp_path), tmp_path / "t"
    argv = ["tune", str(scen), "--law", "ctc", "--trials", "2", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    capsys.readouterr()

    def interrupt(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_dispatch_command", interrupt)
    assert main([*argv, "--trials", "5", "--resume"]) == EXIT_INTERRUPTED
    line = _one_line(capsys.readouterr().err)
    assert "; 2 finished trials are kept in the study; resume with: " in line, line
    assert main([*argv[:-3], "--out", str(tmp_path / "m"), "--storage", "memory"]) \
        == EXIT_INTERRUPTED
    line = _one_line(capsys.readouterr().err)
    assert "keeps no trial; run again with: " in line and "--resume" not in line, line

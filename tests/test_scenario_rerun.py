"""Every written scenario re-runs from anywhere: ``scenario.toml`` of ``run`` and
``montecarlo``, ``best.toml`` of ``tune`` and ``bench``, for an arm of the user's own (a URDF
file next to the scenario, named relative to it), each run again from another working folder
to the same numbers, bit for bit."""

from __future__ import annotations

import csv
import tomllib
from pathlib import Path

import pytest

import smcarm
from conftest import same_metrics
from smcarm.cli import main
from smcarm.robots.urdf import shipped_urdf
from smcarm.scenario import load_scenarios, shipped_path

pytest.importorskip("pinocchio")


@pytest.fixture
def user_case(tmp_path, monkeypatch) -> Path:
    """The user's folder: ``arm2.urdf`` (a copy of the shipped planar arm) and ``case.toml``
    (paper case 1 on it, 0.4 s, a Monte Carlo table), the working folder of the test."""
    user = tmp_path / "user"
    user.mkdir()
    (user / "arm2.urdf").write_bytes(shipped_urdf("planar2r.urdf").read_bytes())
    text = shipped_path("paper-case1-urdf").read_text()
    for old, new in (('"smcarm:planar2r.urdf"', '"arm2.urdf"'), ("t_end = 15.0", "t_end = 0.4"),
                     ("window = [1.0, 15.0]", "window = [0.1, 0.4]")):
        assert old in text
        text = text.replace(old, new)
    text += '\n[random]\n"nominal.scale" = { dist = "uniform", low = 0.8, high = 1.0 }\n'
    (user / "case.toml").write_text(text)
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(user)
    return user


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _urdf(path: Path) -> str:
    return tomllib.loads(path.read_text())["robot"]["urdf"]


def test_run_scenario_toml_reruns_from_another_folder(user_case, monkeypatch):
    args = ["--laws", "ctc", "--quiet"]
    assert main(["run", "case.toml", "--out", "../r1", *args]) == 0
    written = user_case.parent / "r1" / "scenario.toml"
    assert _urdf(written) == "../user/arm2.urdf"  # relative to scenario.toml's own folder
    monkeypatch.chdir(user_case.parent / "elsewhere")
    assert main(["run", "../r1/scenario.toml", "--out", "r2", *args]) == 0
    assert _rows(Path("r2/metrics.csv")) == _rows(user_case.parent / "r1" / "metrics.csv")


def test_montecarlo_scenario_toml_reruns_from_another_folder(user_case, monkeypatch):
    args = ["--runs", "2", "--seed", "4", "--workers", "1", "--laws", "ctc", "--quiet"]
    assert main(["montecarlo", "case.toml", "--out", "../m1", *args]) == 0
    assert _urdf(user_case.parent / "m1" / "scenario.toml") == "../user/arm2.urdf"
    monkeypatch.chdir(user_case.parent / "elsewhere")
    assert main(["montecarlo", "../m1/scenario.toml", "--out", "m2", *args]) == 0
    assert _rows(Path("m2/runs.csv")) == _rows(user_case.parent / "m1" / "runs.csv")


def test_tune_best_toml_reruns_from_another_folder(user_case, monkeypatch):
    pytest.importorskip("optuna")
    from smcarm.studies.tuning import tune

    res = tune("case.toml", "ctc", 3, seed=2, out="../t1", budget={"tau_max": 200.0},
               figures=False)
    best = user_case.parent / "t1" / "best.toml"
    assert _urdf(best) == "../user/arm2.urdf"
    monkeypatch.chdir(user_case.parent / "elsewhere")
    (sc,) = load_scenarios("../t1/best.toml")
    assert sc.gains_input == {k: float(v) for k, v in res.best_gains.items()}
    assert same_metrics(smcarm.simulate(sc).metrics(), res.best_metrics)


BENCH = """
suite = "mine"
version = 1
[tuning]
trials = 2
seeds = [0]
[scoring]
seed = 5
draws = 1
[simulation]
control_period = 0.001
t_end = 0.4
[[scenario]]
name = "arm"
file = "case.toml"
conditions = ["ideal"]
budget = { tau_max = 200.0 }
metrics = { window = [0.1, 0.4] }
"""


def test_bench_best_toml_reruns_from_another_folder(user_case, monkeypatch):
    pytest.importorskip("optuna")
    (user_case / "mine.toml").write_text(BENCH)
    assert main(["bench", "mine.toml", "--laws", "ctc", "--out", "../b1", "--quiet"]) == 0
    lawdir = user_case.parent / "b1" / "arm-ideal" / "ctc"
    assert _urdf(lawdir / "best.toml") == "../../../user/arm2.urdf"
    here = smcarm.simulate(load_scenarios(lawdir / "best.toml")[0]).metrics()
    monkeypatch.chdir(user_case.parent / "elsewhere")
    (sc,) = load_scenarios("../b1/arm-ideal/ctc/best.toml")
    assert same_metrics(smcarm.simulate(sc).metrics(), here)
    for f in lawdir.glob("tune-seed*/best.toml"):  # the tuning studies' records too
        assert load_scenarios(f)[0].law.key == "ctc"

"""What each command writes is declared once, where the command writes it; the CLI's guard
against an ``--out`` holding the input reads those declarations (``cli._writes``), and a real
short run of each command writes nothing at the top of its folder outside them. The study files'
trial count lives in the tuning storage's API, not in cli.py."""

from __future__ import annotations

import fnmatch
import json

import pytest

from smcarm import cli
from smcarm.cli import EXIT_USAGE, main
from test_cli import _mc_file, _tiny


def _top_level_written(out) -> list[str]:
    listed = json.loads((out / "manifest.json").read_text())["files"]
    return sorted({f.split("/")[0] for f in listed if "/" not in f})


@pytest.mark.parametrize("command", ["run", "montecarlo", "tune"])
def test_every_file_a_command_writes_is_declared(tmp_path, command):
    if command == "tune":
        pytest.importorskip("optuna")
    out = tmp_path / "o"
    argv = {"run": ["run", str(_tiny(tmp_path)), "--format", "png,svg"],
            "montecarlo": ["montecarlo", str(_mc_file(tmp_path)), "--runs", "1", "--workers",
                           "1"],
            "tune": ["tune", str(_tiny(tmp_path)), "--law", "ctc", "--trials", "2"]}[command]
    assert main([*argv, "--out", str(out), "--quiet"]) == 0
    written = _top_level_written(out)
    patterns = cli._writes(command)
    assert written and patterns
    assert [f for f in written if not any(fnmatch.fnmatchcase(f, p) for p in patterns)] == []
    if command == "run":  # figures in every format asked for are covered by a figure's glob
        assert {"overview.png", "overview.svg", "metrics.csv"} <= set(written)


def test_an_input_named_like_an_output_is_refused_before_running(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    scen = _tiny(out, "metrics.csv")  # the input is where run writes its metrics
    assert main(["run", str(scen), "--out", str(out), "--quiet"]) == EXIT_USAGE
    assert "would overwrite the input metrics.csv" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["metrics.csv"]


def test_cli_holds_no_sql():
    text = (cli.__file__ and open(cli.__file__, encoding="utf-8").read())
    assert "SELECT" not in text and "sqlite3" not in text


@pytest.mark.parametrize("kind", ["journal", "db"])
def test_finished_trials_counts_complete_and_pruned_only(tmp_path, kind):
    optuna = pytest.importorskip("optuna")
    from optuna.storages.journal import JournalFileBackend

    from smcarm.studies.tuning.storage import finished_trials

    path = tmp_path / f"study.{kind}"
    storage = (optuna.storages.JournalStorage(JournalFileBackend(str(path))) if kind == "journal"
               else f"sqlite:///{path}")
    study = optuna.create_study(storage=storage, study_name="s")

    def objective(trial):
        x = trial.suggest_float("x", 0.0, 1.0)
        if trial.number == 1:
            raise optuna.TrialPruned
        if trial.number == 2:
            raise ValueError("a failed trial is not finished")
        return x

    study.optimize(objective, n_trials=4, catch=(ValueError,))
    before = path.read_bytes()
    assert finished_trials(path) == 3  # trials 0 and 3 complete, 1 pruned, 2 failed
    assert path.read_bytes() == before  # read only

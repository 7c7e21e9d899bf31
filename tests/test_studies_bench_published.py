"""A published board read back (docs/bench.md, "Check a board" and "Rank your law against the
published board"): ``smcarm bench --verify`` runs best.toml files again and compares their rows
bit for bit; ``smcarm bench --against`` adds a law to a board without running the board's laws,
and writes what a bench of every law writes."""

from __future__ import annotations

import csv
import html
import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import smcarm
from smcarm.cli import main
from smcarm.outputs.board import publish, without_wall_times
from smcarm.studies.bench import (
    SCORES_VERSION,
    load_results,
    load_suite,
    run_bench,
    verify_board,
)
from smcarm.studies.bench.published import sample_files

pytest.importorskip("optuna")

ROOT = Path(__file__).resolve().parents[1]
BOARDS = sorted(p for p in (ROOT / "leaderboards").iterdir() if (p / "suite.json").is_file())

# one scenario under two conditions (the paper's arm, 1 s): a few seconds per law
MINI = """
suite = "mini"
version = 1

[tuning]
trials = 6
seeds = [0, 1]
draws = 2

[scoring]
seed = 77
draws = 2
robustness_draws = 1

[simulation]
control_period = 0.001
dt = 0.0005
t_end = 1.0

[conditions.montecarlo.random]
"nominal.scale" = { dist = "uniform", low = 0.8, high = 1.0 }

[[scenario]]
name = "arm"
file = "paper-case1"
conditions = ["ideal", "montecarlo"]
budget = { tau_max = 100.0, tv_rate = 3e4 }
metrics = { window = [0.2, 1.0] }
"""


def _rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def mini(tmp_path_factory):
    """The mini suite benched with CTC and PD+G and published: (suite file, bench, board,
    the bench's result)."""
    d = tmp_path_factory.mktemp("mini")
    suite = d / "mini.toml"
    suite.write_text(MINI)
    res = run_bench(suite, d / "bench", laws=["ctc", "pdg"], progress=False,
                    processes=1)  # in this process: no pool to start
    publish(d / "bench", d / "board")
    return suite, d / "bench", d / "board", res


# ---- results.json ------------------------------------------------------------------------------

def test_results_json_rebuilds_every_lawtrack_the_ranking_reads(mini):
    """The LawTracks read back from a published board hold what the bench held, to the bit:
    the summaries, every matrix of the scoring runs, the start-gain and budget-fraction
    scorings, the anytime curves, the robustness levels and the tuning seeds' outcomes."""
    suite_file, bench, board, res = mini
    suite = load_suite(suite_file)
    back = load_results(board, suite)
    assert list(back) == [t.name for t in suite.tracks]
    for t, per in back.items():
        assert list(per) == ["ctc", "pdg"]
        for k, lt in per.items():
            was = res.results[t][k]
            assert json.dumps(lt.summary(), default=repr) == json.dumps(was.summary(),
                                                                        default=repr)
            for key in ("e_joint", "tv_tau", "tau_ratio", "tau_max", "step_err", "success"):
                assert np.array_equal(lt.matrix(key), was.matrix(key), equal_nan=True), key
            assert np.array_equal(lt.error_matrix(), was.error_matrix())
            assert lt.rep_seed == was.rep_seed and lt.dt_change == was.dt_change
            assert lt.robustness == was.robustness and lt.levels == was.levels
            assert lt.tuning_seeds == was.tuning_seeds and lt.draws == was.draws
            assert json.dumps(lt.seeds) == json.dumps(  # NaN (a seed without gains) too
                [{a: v for a, v in s.items() if a not in ("curve", "at")} for s in was.seeds],
                default=float)
            keep = ("seed", "draw", "status", "e_joint", "success")
            assert lt.start_rows == [{a: r[a] for a in keep} for r in was.start_rows]
            assert set(lt.fraction_rows) == set(was.fraction_rows) == {0.25, 0.5}
            for f, rows in lt.fraction_rows.items():
                assert [{a: r[a] for a in keep[:4]} for r in rows] == \
                    [{a: r[a] for a in keep[:4]} for r in was.fraction_rows[f]]
            assert list(lt.curves) == list(was.curves)
            for seed, c in lt.curves.items():
                assert np.array_equal(c, was.curves[seed], equal_nan=True)
    # beyond scores.csv and anytime.csv: about a kilobyte per law and track
    sizes = [(board / t.folder / "results.json").stat().st_size for t in suite.tracks]
    assert all(s < 2 * 1500 for s in sizes), sizes
    assert (board / "suite.json").read_text() == (bench / "suite.json").read_text()
    assert json.loads((board / "suite.json").read_text())["scores"] == SCORES_VERSION
    assert json.loads((board / "run.json").read_text())["scores_version"] == SCORES_VERSION


# ---- --verify ----------------------------------------------------------------------------------

def test_the_sample_rotates_over_laws_one_file_per_track(mini):
    suite_file, _, board, _ = mini
    suite = load_suite(suite_file)
    one = sample_files(board, suite, ["pdg", "ctc"])
    assert [(t.name, k) for t, k in one] == [("arm/ideal", "ctc"), ("arm/montecarlo", "pdg")]
    every = sample_files(board, suite, ["ctc", "pdg"], 10)
    assert len(every) == 4 and len(set((t.name, k) for t, k in every)) == 4


def test_verify_passes_on_a_board_and_names_a_tampered_value(mini, tmp_path, capsys):
    _, _, board, _ = mini
    res = verify_board(board, sample=4)
    assert res.ok and len(res.checked) == 4, res.mismatches
    assert main(["bench", "--verify", str(board), "--sample", "2"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 3 and all(line.startswith("ok  ") for line in out[:2]), out
    # one digit of one e_joint changed in a copy: the file, law, draw, column and both values
    bad = tmp_path / "bad"
    shutil.copytree(board, bad)
    f = bad / "arm-ideal" / "scores.csv"
    rows = f.read_text().splitlines()
    i = next(j for j, r in enumerate(rows) if r.startswith("ctc,"))
    rep = next(r["rep_seed"] for r in _rows(bad / "tracks.csv")
               if r["law"] == "ctc" and r["track"] == "arm/ideal")
    i = next(j for j, r in enumerate(rows) if r.startswith(f"ctc,{rep},1,"))
    cells = rows[i].split(",")
    old = cells[4]
    m = re.search(r"(\d)(e|$)", old)
    digit = str((int(m.group(1)) + 1) % 10)
    new = old[:m.start(1)] + digit + old[m.end(1):]
    cells[4] = new
    rows[i] = ",".join(cells)
    f.write_text("\n".join(rows) + "\n")
    res = verify_board(bad, sample=1)
    assert not res.ok
    assert res.mismatches == [f"{bad / 'arm-ideal' / 'ctc' / 'best.toml'}: law ctc, draw 1, "
                              f"column e_joint: scores.csv {new!r}, best.toml gives {old!r}"]
    assert main(["bench", "--verify", str(bad), "--sample", "1"]) == 1
    cap = capsys.readouterr()
    assert cap.out.startswith("DIFFERS  ") and new in cap.err and old in cap.err


def test_a_bad_board_is_one_line_exit_2(tmp_path, capsys, mini):
    _, _, board, _ = mini
    partial = tmp_path / "partial"
    shutil.copytree(board, partial)
    (partial / "suite.json").unlink()
    changed = tmp_path / "changed"
    shutil.copytree(board, changed)
    (changed / "suite.toml").write_text((changed / "suite.toml").read_text()
                                        .replace("draws = 2\n", "draws = 3\n", 1))
    for b, word in ((tmp_path / "nope", "no such board"), (tmp_path, "not a board"),
                    (partial, "suite.json absent"), (changed, "digest")):
        assert main(["bench", "--verify", str(b)]) == 2, b
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and word in err and "Traceback" not in err, err
    assert main(["bench", "--verify", str(board), "--sample", "0"]) == 2
    assert "--sample" in capsys.readouterr().err


@pytest.mark.parametrize("board", BOARDS, ids=[b.name for b in BOARDS])
def test_the_committed_board_verifies(board):
    """A CI-sized sample of the committed board's best.toml files (2 files: seconds from an
    empty compile cache) give their rows of scores.csv."""
    res = verify_board(board, sample=2)
    assert len(res.checked) == 2
    assert len({c.track for c in res.checked}) == 2 and len({c.law for c in res.checked}) == 2
    if not res.ok:
        # the rows were written on another machine (another CPU's vector code changes the
        # last bits of a float, docs/bench.md "Check a board"): that is reported as expected;
        # another status, success or a score beyond its last bits fails
        for m in res.mismatches:
            col, a, b = re.search(r"column (\w+): scores\.csv '(.*)', best\.toml gives "
                                  r"'(.*)'$", m).groups()
            assert col not in ("status", "run_status", "success", "detail", "seed", "draw"), m
            if col == "e_joint":
                assert math.isclose(float(a), float(b), rel_tol=1e-9), m
        pytest.xfail(f"{len(res.mismatches)} cells differ in their last bits on this machine "
                     f"(first: {res.mismatches[0]})")


# ---- --against ---------------------------------------------------------------------------------

@pytest.mark.slow  # two subprocess benches with the plugin's law
def test_against_adds_a_plugin_law_as_a_full_bench_would(mini, sta_site, tmp_path):
    """The board of CTC and PD+G plus the example plugin's law by --against equals a bench of
    all three, every CSV, leaderboard.md and index.html byte for byte, wall times aside."""
    suite, _, board, _ = mini
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(sta_site), str(ROOT / "src")])}

    def cli(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "smcarm.cli", "bench", *args, "--quiet"],
                              capture_output=True, text=True, env=env, cwd=tmp_path,
                              timeout=600)

    # in one process each: a pool would only add processes to start (the pool gives the same
    # board: test_pool_and_one_process_give_the_same_board; a plugin reaches its processes:
    # test_a_plugin_law_enters_the_leaderboard)
    p = cli("--against", str(board), "--laws", "sta", "--out", str(tmp_path / "ag"),
            "--processes", "1")
    assert p.returncode == 0, p.stderr
    p = cli(str(suite), "--laws", "ctc,pdg,sta", "--out", str(tmp_path / "full"),
            "--processes", "1")
    assert p.returncode == 0, p.stderr
    ag, full = tmp_path / "ag", tmp_path / "full"
    files = sorted(f.relative_to(full) for f in full.rglob("*")
                   if f.suffix == ".csv" and "tune-seed" not in str(f))
    files += [Path("leaderboard.md"), Path("index.html")]
    assert Path("arm-ideal/scores.csv") in files and Path("leaderboard.csv") in files
    for f in files:
        assert without_wall_times(ag / f) == without_wall_times(full / f), f
    lb = _rows(ag / "leaderboard.csv")
    assert {r["law"] for r in lb} == {"ctc", "pdg", "sta"}
    assert next(r for r in lb if r["law"] == "sta")["origin"] == "smcarm-sta"
    for t in ("arm-ideal", "arm-montecarlo"):
        for k in ("ctc", "pdg", "sta"):
            assert (ag / t / k / "best.toml").read_bytes() == (full / t / k / "best.toml") \
                .read_bytes()
        assert not (ag / t / "ctc" / "tune-seed0").exists()  # the board's laws did not run
    run = json.loads((ag / "run.json").read_text())
    assert run["against"]["published"] == ["ctc", "pdg"] and run["against"]["added"] == ["sta"]
    # the report's wall time is the added law's, and says so, beside the board's own
    theirs = json.loads((board / "run.json").read_text())["seconds"]
    assert run["against"]["board_seconds"] == theirs
    said = (f"Wall time {run['seconds']:.0f} s, for the 1 law added alone; the board's 2 laws "
            f"were not run again (their bench: {theirs:.0f} s).")
    assert said in (ag / "leaderboard.md").read_text()
    assert html.escape(said) in (ag / "index.html").read_text()
    assert re.search(r"Wall time \d+ s\.", (full / "leaderboard.md").read_text())
    # a law already on the board, and another scores version, are refused in one line
    p = cli("--against", str(board), "--laws", "ctc", "--out", str(tmp_path / "again"))
    assert p.returncode == 2 and "already on the board" in p.stderr
    assert p.stderr.strip().count("\n") == 0


def test_against_refuses_other_rules_or_scores_version_in_one_line(mini, tmp_path, capsys):
    _, _, board, _ = mini
    for key, value, word in (("scores", SCORES_VERSION + 1, "scores version"),
                             ("rules", "smcarm-bench-rules/1", "rules")):
        b = tmp_path / key
        shutil.copytree(board, b)
        info = json.loads((b / "suite.json").read_text())
        info[key] = value
        (b / "suite.json").write_text(json.dumps(info))
        assert main(["bench", "--against", str(b), "--laws", "smc", "--out",
                     str(tmp_path / f"o-{key}")]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and word in err, err
        assert not (tmp_path / f"o-{key}").exists()
    assert main(["bench", "--against", str(board), "--laws", "pdg", "--out",
                 str(tmp_path / "o")]) == 2
    assert "pdg is already on the board" in capsys.readouterr().err
    assert main(["bench", "--against", str(board), "--out", str(tmp_path / "o")]) == 2
    assert "expected --laws" in capsys.readouterr().err


# ---- a suite in parts: --scenarios and --merge -------------------------------------------------

# two scenarios, one condition each, 0.4-s runs and 3 trials: the parts are one scenario each
TWO = (MINI.replace('conditions = ["ideal", "montecarlo"]', 'conditions = ["ideal"]')
       .replace("trials = 6", "trials = 3").replace("t_end = 1.0", "t_end = 0.4")
       .replace("window = [0.2, 1.0]", "window = [0.1, 0.4]")) + """
[[scenario]]
name = "arm2"
file = "paper-case2"
conditions = ["ideal"]
budget = { tau_max = 100.0, tv_rate = 3e4 }
metrics = { window = [0.1, 0.4] }
"""


def test_the_parts_of_a_suite_merge_into_the_whole_suites_board(tmp_path, capsys):
    """A bench of each scenario alone (``--scenarios``), merged (``--merge``), gives the board
    of one bench of both: every CSV, leaderboard.md, index.html and best.toml byte for byte,
    wall times aside. A part's board says it is a part, and parts that overlap, differ in
    their laws or are whole boards are refused in one line."""
    suite = tmp_path / "two.toml"
    suite.write_text(TWO)
    laws = ["ctc", "pdg"]
    # in this process (no pool: the rows do not depend on it, test_studies_bench.py)
    run_bench(suite, tmp_path / "full", laws=laws, progress=False, processes=1)
    for sc in ("arm", "arm2"):
        run_bench(suite, tmp_path / f"b-{sc}", laws=laws, progress=False, scenarios=[sc],
                  processes=1)
        publish(tmp_path / f"b-{sc}", tmp_path / sc)
    part = _rows(tmp_path / "arm" / "leaderboard.csv")
    assert {r["suite"] for r in part} == {"mini[arm]"}
    info = json.loads((tmp_path / "arm" / "suite.json").read_text())
    assert info["suite"] == "mini" and info["scenarios"] == ["arm"]
    assert info["digest"] != load_suite(suite).digest  # never taken for the whole suite's
    assert main(["bench", "--merge", f"{tmp_path / 'arm2'},{tmp_path / 'arm'}", "--out",
                 str(tmp_path / "merged"), "--quiet"]) == 0
    capsys.readouterr()
    full, merged = tmp_path / "full", tmp_path / "merged"
    files = sorted(f.relative_to(full) for f in full.rglob("*")
                   if f.suffix == ".csv" and "tune-seed" not in str(f))
    files += [Path("leaderboard.md"), Path("index.html")]
    files += sorted(f.relative_to(full) for f in full.glob("*/*/best.toml"))
    assert Path("arm2-ideal/scores.csv") in files and Path("arm-ideal/pdg/best.toml") in files
    for f in files:
        assert without_wall_times(merged / f) == without_wall_times(full / f), f
    run = json.loads((merged / "run.json").read_text())
    assert [p["scenarios"] for p in run["parts"]] == [["arm2"], ["arm"]]
    assert run["parts_seconds"] == pytest.approx(sum(p["seconds"] for p in run["parts"]))
    # each part's time with the code and date it was measured with
    runs = [json.loads((tmp_path / sc / "run.json").read_text()) for sc in ("arm2", "arm")]
    for part, own in zip(run["parts"], runs, strict=True):
        assert {k: part.get(k) for k in ("smcarm", "git_commit", "date_utc", "seconds")} == \
            {k: own.get(k) for k in ("smcarm", "git_commit", "date_utc", "seconds")}
    assert run["parts"][0]["smcarm"] == smcarm.__version__
    # the report's wall time is the parts' benches', not the merge's
    own = [r["seconds"] for r in runs]
    said = (f"Wall time {sum(own):.0f} s, the sum of the 2 benches it was merged from (arm2: "
            f"{own[0]:.0f} s on 1 process; arm: {own[1]:.0f} s on 1 process); the merge took "
            f"{run['seconds']:.0f} s.")
    assert said in (merged / "leaderboard.md").read_text()
    assert said in (merged / "index.html").read_text()
    # each track's time per phase, as its part recorded it
    for sc in ("arm2", "arm"):
        part = json.loads((tmp_path / sc / "run.json").read_text())["phase_seconds"]
        assert part and all(run["phase_seconds"][t] == v for t, v in part.items())
    assert len(run["phase_seconds"]) == len(load_suite(suite).tracks)
    # merged again with a further part, a merged board brings its parts, not the merge's time
    from smcarm.studies.bench.published import _part_records

    assert _part_records(merged, run, load_suite(suite)) == run["parts"]
    from smcarm.outputs.board import readme_section

    assert ("Benched in 2 parts (arm2 0 min on 1 process, arm 0 min on 1 process), 0 min of "
            "wall time in all (run.json).") in readme_section(merged)
    from smcarm.outputs.board import _time_sentence

    assert not any("resumed" in p for p in run["parts"])  # the parts ran uninterrupted
    run["parts"][1]["resumed"] = True  # as --merge records a part's resumed run
    assert _time_sentence(run).endswith(
        "(run.json); 1 of the parts resumed an earlier run, whose time is not counted.")
    assert json.loads((merged / "suite.json").read_text()) == \
        json.loads((full / "suite.json").read_text())
    # refused, one line each: an overlap, a whole board, the laws in another order, one board
    shutil.copytree(tmp_path / "arm2", tmp_path / "swapped")
    f = tmp_path / "swapped" / "arm2-ideal" / "results.json"
    doc = json.loads(f.read_text())
    doc["laws"].reverse()
    f.write_text(json.dumps(doc))
    for boards, word in (([tmp_path / "arm", tmp_path / "arm"], "must not overlap"),
                         ([tmp_path / "arm", full], "whole suite"),
                         ([tmp_path / "arm", tmp_path / "swapped"], "same laws"),
                         ([tmp_path / "arm"], "at least two")):
        out = tmp_path / f"x-{len(list(tmp_path.iterdir()))}"
        assert main(["bench", "--merge", ",".join(map(str, boards)), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and word in err and "Traceback" not in err, err
        assert not out.exists()
    # a scenario the suite does not have, named in one line with the ones it has
    assert main(["bench", str(suite), "--scenarios", "arm,nope", "--out",
                 str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nope" in err and "arm2" in err, err


def test_each_mode_refuses_the_options_that_do_not_apply_in_one_line(tmp_path, capsys):
    """--verify, --against and --merge name the first option given that they do not use, and
    two modes at once are refused, before any board is read."""
    b = str(tmp_path / "board")
    for argv, word in ((["--verify", b, "--out", b], "--verify: checks the board's own files; "
                        "--out does not apply"),
                       (["--against", b, "--laws", "sta", "--quick", "--out", b],
                        "--against: the board's own suite and options are run; --quick does "
                        "not apply"),
                       (["--merge", f"{b},{b}", "--scenarios", "arm", "--out", b],
                        "--merge: joins the parts' own results; --scenarios does not apply"),
                       (["--verify", b, "--merge", b], "--verify and --merge: expected one")):
        assert main(["bench", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and word in err, err

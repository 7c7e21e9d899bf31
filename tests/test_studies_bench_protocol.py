"""The bench's protocol, rules 2 (docs/bench.md): one start policy, the same information and
per-second budgets for every law, held-out scoring, graded robustness, and a suite checked whole
before anything runs."""

from __future__ import annotations

import csv
import tomllib
from pathlib import Path

import numpy as np
import pytest

import smcarm
from smcarm.cli import main
from smcarm.errors import ScenarioError
from smcarm.scenario import shipped_path
from smcarm.studies.bench import load_suite, run_bench
from smcarm.studies.bench.suite import ROBUSTNESS, ROBUSTNESS_LEVELS, check_suite, start_gains

pytest.importorskip("optuna")

# one track (the paper's arm, ideal, 0.4 s), two laws: seconds per bench
SMALL = """
suite = "small"
version = 1

[tuning]
trials = 5
seeds = [0, 1]
draws = 2

[scoring]
seed = 77
draws = 2
robustness_draws = 1

[simulation]
control_period = 0.001
dt = 0.0005
t_end = 0.4

[[scenario]]
name = "arm"
file = "FILE"
conditions = ["ideal"]
budget = { tau_max = 100.0, tv_rate = 3e4 }
metrics = { window = [0.1, 0.4] }
"""


def _suite(tmp_path: Path, text: str = SMALL, scenario: str | Path = "paper-case1",
           name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text.replace('"FILE"', f'"{scenario}"'))
    return p


def _read(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _bare_case1(tmp_path: Path) -> Path:
    """Paper case 1 without any [laws.*] table."""
    text = shipped_path("paper-case1").read_text()
    p = tmp_path / "bare.toml"
    p.write_text(text.split("[laws.")[0])
    return p


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small suite benched once for the module (CTC and PD+G): its result and folder (the
    tests only read it)."""
    d = tmp_path_factory.mktemp("small")
    return run_bench(_suite(d), d / "o", laws=["ctc", "pdg"], progress=False,
                     processes=1), d / "o"  # in this process: no pool to start


def test_the_scenario_files_gains_do_not_enter_the_leaderboard(small, tmp_path):
    """Rules 2: the same leaderboard, byte for byte, whether or not the suite's scenario file
    configures the laws (paper case 1 configures CTC at the paper's gains; PD+G it does not)."""
    a, a_dir = small
    b = run_bench(_suite(tmp_path, scenario=_bare_case1(tmp_path), name="t.toml"),
                  tmp_path / "b", laws=["ctc", "pdg"], progress=False, processes=1)
    assert [r["law"] for r in a.ranking] == [r["law"] for r in b.ranking]
    for f in ("arm-ideal/scores.csv", "arm-ideal/anytime.csv"):
        assert (a_dir / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    # trial 0 is the rule's start for every law: CTC's declared mid-range, not the paper's 500
    first = tomllib.loads((a_dir / "arm-ideal" / "ctc" / "tune-seed0.toml").read_text())
    law = smcarm.LAWS["ctc"]
    assert first["laws"]["ctc"] == pytest.approx(start_gains(law, a.suite))
    assert first["laws"]["ctc"]["kp"] != 500
    # what tuning bought: the start gains scored on the same draws, beside the tuned score
    lt = a.results["arm/ideal"]["ctc"]
    assert len(lt.start_rows) == a.suite.draws
    assert {r["draw"] for r in lt.start_rows} == set(range(a.suite.draws))
    # every ranked best.toml estimates q̈; none reads the plant's
    for best in a_dir.rglob("best.toml"):
        assert tomllib.loads(best.read_text())["deployment"]["acceleration"] == "levant"


def test_a_bench_records_anytime_curves_budget_fractions_and_graded_robustness(small, tmp_path):
    res, out = small
    lt = res.results["arm/ideal"]["ctc"]
    # the anytime curve: best feasible objective after each trial, never increasing
    for seed, curve in lt.curves.items():
        assert len(curve) == res.suite.trials, seed
        c = np.asarray(curve, float)
        fin = c[np.isfinite(c)]
        assert fin.size and np.all(np.diff(fin) <= 0)
    # anytime.csv holds the curves' steps: a row where a seed's best first exists or improves
    rows = [r for r in _read(out / "arm-ideal" / "anytime.csv") if r["law"] == "ctc"]
    for seed, curve in lt.curves.items():
        mine = [(int(r["trial"]), float(r["best"])) for r in rows if r["seed"] == str(seed)]
        c = np.asarray(curve, float)
        steps = [(k + 1, c[k]) for k in range(len(c)) if np.isfinite(c[k])
                 and (k == 0 or not np.isfinite(c[k - 1]) or c[k] < c[k - 1])]
        assert mine == steps, seed
    # the budget fractions: the best within ceil(f T) trials, scored on the same draws
    assert set(lt.fraction_rows) == {0.25, 0.5}
    # every robustness condition at its five graded levels
    assert set(lt.levels) == set(ROBUSTNESS)
    for c in ROBUSTNESS:
        assert [lv for lv, _, _ in lt.levels[c]] == list(ROBUSTNESS_LEVELS[c])
        assert all(n == res.suite.robustness_draws for _, _, n in lt.levels[c])


def test_scoring_runs_are_held_out_and_checked_against_both_budgets(small, tmp_path):
    """Scoring draws start from drawn initial offsets (never the tuning run's own start), and a
    scoring run over the chattering budget per second is a counted failure."""
    res, out = small
    best = out / "arm-ideal" / "ctc" / "best.toml"
    doc = tomllib.loads(best.read_text())
    assert doc["random"]["initial.q_offset"]["std"] == res.suite.heldout_offset
    rows = [r for r in _read(out / "arm-ideal" / "scores.csv") if r["law"] == "ctc"]
    e = {float(r["e_joint"]) for r in rows if r["seed"] == "0"}
    assert len(e) == res.suite.draws  # the draws differ: their offsets do
    rate = [float(r["tv_rate"]) for r in rows]
    # the same gains under a budget below what they chatter: every run is over_budget
    tight = SMALL.replace("tv_rate = 3e4", f"tv_rate = {min(rate) / 2:.6g}")
    from smcarm.studies.bench.runner import score_run

    suite = load_suite(_suite(tmp_path, tight, name="tight.toml"))
    (sc,) = smcarm.load_scenarios(best)
    row = score_run(sc, suite.tracks[0])
    assert row["status"] == "over_budget" and row["run_status"] == "ok" and not row["success"]


def test_quick_tuned_gains_keep_the_per_second_budget_over_a_full_window(small, tmp_path):
    """The chattering budget is per second of the window: gains scored on a short run keep
    their N·m/s over a window six times longer, within the spread between the scoring draws."""
    res, out = small
    rows = [r for r in _read(out / "arm-ideal" / "scores.csv") if r["law"] == "ctc"]
    rates = np.array([float(r["tv_rate"]) for r in rows])
    (sc,) = smcarm.load_scenarios(out / "arm-ideal" / "ctc" / "best.toml")
    from smcarm.studies.bench.runner import score_run

    track = res.suite.tracks[0]
    long = score_run(sc.with_sim(t_end=2.0, window=(0.1, 2.0)), track)
    assert long["tv_rate"] <= track.tv_rate
    spread = max(rates.max() - rates.min(), 0.05 * rates.mean())
    assert abs(long["tv_rate"] - np.median(rates)) <= 3 * spread + 0.5 * np.median(rates), (
        long["tv_rate"], rates)


@pytest.mark.parametrize("change, field", [
    (('tv_rate = 3e4', 'tv_tau = 3e4'), "scenario[0].budget.tv_tau"),
    (('[simulation]\ncontrol_period = 0.001\ndt = 0.0005\n', '[simulation]\n'),
     "simulation.control_period"),
    (('seed = 77', 'seed = 0'), "tuning.seeds"),  # the scoring seed is a tuning seed
    (('seeds = [0, 1]', 'seeds = [0, 78]'), "tuning.seeds"),  # 78 = 77 + 1: a robustness seed
    (('seeds = [0, 1]', 'seeds = [0, 81]'), "tuning.seeds"),  # the fourth condition's
    (('[[scenario]]', '[conditions.ideal.deployment]\nacceleration = "plant"\n\n[[scenario]]'),
     "conditions.ideal.deployment.acceleration"),
    (('[[scenario]]', '[robustness.delay]\nlevels = [1, 2]\n\n[[scenario]]'),
     "robustness.delay.levels"),
    (('[[scenario]]', '[robustness.noise.random]\n"deployment.noise_q" = { dist = "uniform", '
      'low = 0.0, high = 1e-4 }\n\n[[scenario]]'), "robustness.noise"),
    (('conditions = ["ideal"]', 'conditions = ["deployed"]\ndeployed = { torque_limit = [60.0] }'),
     "scenario[0].deployed.torque_limit"),
    (('[[scenario]]', '[start.ctc]\nkp = 400.0\n\n[[scenario]]'), "start.ctc.kp"),
])
def test_suite_mistakes_exit_2_in_one_line_before_anything_runs(tmp_path, capsys, change,
                                                                field):
    p = _suite(tmp_path, SMALL.replace(*change))
    assert change[0] in SMALL
    out = tmp_path / "out"
    assert main(["bench", str(p), "--laws", "ctc,smc" if "smc" in field else "ctc",
                 "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"field '{field}'" in err and str(p) in err, err
    assert not out.exists()  # nothing written


def test_a_law_without_start_values_is_refused_before_any_study(tmp_path, capsys):
    """SMC's ``ν`` has no range and no default: without ``[start.smc]`` the suite is refused
    whole (rules 2), not run as a row of failures."""
    p = _suite(tmp_path)
    assert main(["bench", str(p), "--laws", "ctc,smc", "--out", str(tmp_path / "o"),
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "start.smc.nu" in err and len(err.splitlines()) == 1
    with pytest.raises(ScenarioError, match="start.smc.nu"):
        check_suite(load_suite(p), [smcarm.LAWS["smc"]])


def test_resume_refuses_another_suite_and_touches_nothing(small, tmp_path, capsys):
    out = small[1]
    before = {f: f.read_bytes() for f in out.rglob("*") if f.is_file()}
    other = _suite(tmp_path, SMALL.replace("trials = 5", "trials = 6"), name="other.toml")
    assert main(["bench", str(other), "--laws", "ctc,pdg", "--out", str(out), "--resume",
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--resume" in err and "SCENARIO" not in err, err
    after = {f: f.read_bytes() for f in out.rglob("*") if f.is_file()}
    assert after == before


def test_the_default_suite_follows_rules_2():
    s = load_suite()
    assert len(s.seeds) >= 5 and not (set(s.seeds) & s.reserved_seeds)
    from smcarm.studies.bench.suite import startup_trials
    from smcarm.studies.tuning.space import search_space

    most = max(len(search_space(law)[0]) for law in smcarm.LAWS.values() if "+" not in law.key)
    assert s.trials >= 3 * startup_trials(most)
    q = load_suite(quick=True)
    assert q.trials >= 2 * startup_trials(most) and len(q.seeds) >= 5
    for t in s.tracks + q.tracks:
        assert t.deployment["acceleration"] != "plant"
        # the chattering budget per second: the same N·m/s in the quick and the full suite
        assert t.budget["tv_tau"] == pytest.approx(t.tv_rate * t.window)
    full = {t.name: t for t in s.tracks}
    for t in q.tracks:
        assert t.tv_rate == full[t.name].tv_rate
    dep = {t.name: t for t in s.tracks if t.condition == "deployed"}
    assert dep["2r-case1/deployed"].torque_limit == [60.0, 20.0]
    assert dep["ur5-circle/deployed"].deployment["delay_samples"] == 1  # the rules' condition


def test_the_leaderboard_carries_start_scores_signals_budget_and_robustness_boards(small, tmp_path):
    res, out = small
    lb = _read(out / "leaderboard.csv")
    for r in lb:
        law = smcarm.LAWS[r["law"]]
        assert r["signals"] == law.describe_signals() and r["signals"].startswith("q, q̇")
        assert float(r["start_score"]) > 0 and 0.0 <= float(r["robustness"]) <= 1.0
    assert "q̈" not in {r["law"]: r for r in lb}["pdg"]["signals"]
    # the robustness board: the mean success over every track, condition and level
    lt = {k: res.results["arm/ideal"][k] for k in ("ctc", "pdg")}
    for r in lb:
        per = [k / n for c in lt[r["law"]].levels.values() for _, k, n in c]
        assert float(r["robustness"]) == pytest.approx(np.mean(per))
    # budget sensitivity: the full budget's row is the ranking itself (tau = 1)
    bud = _read(out / "budget.csv")
    assert sorted({float(r["fraction"]) for r in bud}) == [0.25, 0.5, 1.0]
    full = [r for r in bud if float(r["fraction"]) == 1.0]
    assert {r["law"]: int(r["rank"]) for r in full} == {r["law"]: int(r["rank"]) for r in lb}
    assert all(float(r["kendall_tau"]) == 1.0 for r in full)
    assert {int(r["trials"]) for r in bud if float(r["fraction"]) == 0.25} == {2}
    levels = _read(out / "robustness_levels.csv")
    assert len(levels) == 2 * sum(len(v) for v in ROBUSTNESS_LEVELS.values())


def test_run_exact_prints_the_e_joint_the_bench_scored(small, tmp_path, capsys):
    """``smcarm run --exact`` on best.toml's draw 0 (written out as a scenario file) prints the
    e_joint of scores.csv's row (the representative seed, draw 0): one definition, the bench's."""
    from smcarm.scenario.writer import scenario_toml
    from smcarm.studies.bench.runner import scoring_draws

    res, out = small
    track = res.suite.tracks[0]
    lt = res.results[track.name]["ctc"]
    best = out / "arm-ideal" / "ctc" / "best.toml"
    (sc,) = smcarm.load_scenarios(best)
    d0 = scoring_draws(sc, res.suite.score_seed, 1, tomllib.loads(best.read_text())["random"])[0]
    p = tmp_path / "draw0.toml"
    p.write_text(scenario_toml([d0], folder=tmp_path))
    assert main(["run", str(p), "--out", str(tmp_path / "r"), "--quiet", "--exact"]) == 0
    lines = capsys.readouterr().out.splitlines()
    (e,) = [float(ln.split(" = ")[1]) for ln in lines if ln.startswith("CTC e_joint = ")]
    row = next(r for r in _read(out / "arm-ideal" / "scores.csv")
               if r["law"] == "ctc" and r["seed"] == str(lt.rep_seed) and r["draw"] == "0")
    assert e == float(row["e_joint"])  # scores.csv writes repr: the same float, exactly
    # every metric of metrics.csv, exact: ten digits of the printed value are the cell
    exact = {ln.split(" = ")[0].split()[1]: float(ln.split(" = ")[1]) for ln in lines
             if ln.startswith("CTC ")}
    (cells,) = _read(tmp_path / "r" / "metrics.csv")
    for k, v in exact.items():
        if k != "e_joint":
            assert (f"{v:.10g}" if v == v else "") == cells[k], k  # NaN: an empty cell

"""Tests of smcarm.studies.tuning: search space, budget, pruning, storage, determinism, outputs,
CLI.

Studies run on paper case 1 shortened to 3 s (window [1, 3] s) so that a trial costs ~10 ms.
"""

from __future__ import annotations

import csv
import math
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

optuna = pytest.importorskip("optuna")

import smcarm  # noqa: E402
from conftest import same_metrics  # noqa: E402
from short_cases import short_case  # noqa: E402
from smcarm.cli import main  # noqa: E402
from smcarm.errors import ScenarioError, SmcarmError  # noqa: E402
from smcarm.laws import REGISTRY  # noqa: E402
from smcarm.scenario import load_scenarios, shipped_path  # noqa: E402
from smcarm.studies.tuning import (  # noqa: E402
    PREFIX,
    NoFeasibleTrial,
    Problem,
    compare_tuned,
    pareto_front,
    parse_budget,
    replace_controllers,
    search_space,
    trial_info,
    tune,
)

BUDGET = {"tau_max": 120.0}


# ---- search space and budget -------------------------------------------------------------------

@pytest.mark.parametrize("key", sorted(REGISTRY))
def test_declared_ranges_are_valid_gains(key):
    law = REGISTRY[key]
    dims, fixed = search_space(law)
    assert dims and not fixed
    for d in dims:
        p = next(q for q in law.params if q.name == d.name)
        assert p.ok(d.low) and p.ok(d.high) and d.low < d.high
        assert not d.log or d.low > 0
    names = {d.name for d in dims}
    # margins that only add to another gain, and safeguards, are not searched
    assert "nu" not in names and "e_floor" not in names and "de_floor" not in names


def test_space_overrides_and_errors():
    law = REGISTRY["biftsmc"]
    dims, fixed = search_space(law, {"xi1": {"low": 1.0, "high": 10.0, "log": False},
                                     "kappa": 0.5, "alpha2": False,
                                     "e_floor": {"low": 1e-8, "high": 1e-4}})
    by = {d.name: d for d in dims}
    assert (by["xi1"].low, by["xi1"].high, by["xi1"].log) == (1.0, 10.0, False)
    assert fixed == {"kappa": 0.5} and "alpha2" not in by and "e_floor" in by
    for bad, fld in (({"xi9": {"low": 1, "high": 2}}, "biftsmc.xi9"),
                     ({"xi1": {"low": 5, "high": 5}}, "biftsmc.xi1"),
                     ({"xi1": {"low": 5, "high": 1}}, "biftsmc.xi1"),
                     ({"kappa": {"low": 0.5, "high": 1.5}}, "biftsmc.kappa"),
                     ({"nu": {"low": 0.0, "high": 1.0}}, "biftsmc.nu"),
                     ({"nu": {}}, "biftsmc.nu")):
        with pytest.raises(ScenarioError) as ei:
            search_space(law, bad)
        assert ei.value.field == fld


def test_parse_budget():
    assert parse_budget("tau_max=100, tv_tau=2.5e3") == {"tau_max": 100.0, "tv_tau": 2500.0}
    for bad in ("tau=1", "tau_max", "tau_max=x", "tau_max=-1", "tv_tau=inf"):
        with pytest.raises(ScenarioError) as ei:
            parse_budget(bad)
        assert ei.value.source == "--budget"


# ---- best.toml text --------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["paper-case1", "paper-case2-montecarlo", "ur5-circle"])
def test_replace_controllers_round_trips(name):
    text = shipped_path(name).read_text()
    new = {"smc": {"c": 12.345678901234567, "Xi": 0.1 + 0.2, "nu": 0.1}}
    out = replace_controllers(text, new)
    doc, old = tomllib.loads(out), tomllib.loads(text)
    assert doc["laws"] == new  # exact floats
    assert {k: v for k, v in doc.items() if k != "laws"} == \
        {k: v for k, v in old.items() if k != "laws"}
    assert "[reference]" in out and out.count("[laws.") == 1
    kept = [ln for ln in text.splitlines() if ln.startswith("#")]
    assert all(ln in out for ln in kept)


def test_replace_controllers_refuses_inline_tables():
    text = 'name = "x"\ncontrollers = { smc = { c = 1 } }\n'
    with pytest.raises(SmcarmError):
        replace_controllers(text, {"smc": {"c": 2.0}})


# ---- trials ----------------------------------------------------------------------------------

def test_prefix_run_is_the_start_of_the_full_run():
    """Pruning is sound only if the prefix's torque is the full run's first samples."""
    sc = smcarm.paper_scenario(1, "smc").with_sim(t_end=2.0)
    full = smcarm.simulate(sc)
    k = int(round(PREFIX * 2.0 / sc.sim.dt))
    pre = smcarm.simulate(sc.with_sim(t_end=k * sc.sim.dt))
    np.testing.assert_array_equal(pre.tau, full.tau[:k + 1])


def test_evaluate_matches_plain_definition(tmp_path):
    pb = Problem(short_case(tmp_path), "biftsmc", budget={"tau_max": 100.0, "tv_tau": 500.0})
    ev = pb.evaluate({"xi1": 30.0})
    res = smcarm.simulate(pb.base.with_gains(xi1=30.0))
    m = res.metrics()
    e = math.sqrt((m["e_1"] ** 2 + m["e_2"] ** 2) / 2)
    assert ev.value == e and same_metrics(ev.metrics, m) and ev.outcome == "ok"
    assert ev.constraints == [np.max(np.abs(res.tau)) / 100.0 - 1, m["tv_tau"] / 500.0 - 1, 0.0]
    # a budget the prefix already breaks: stopped there, and the full run agrees it is infeasible
    # (the prefix, 0.6 s, ends before the window: only the torque peak can decide here)
    pb2 = Problem(short_case(tmp_path, "b.toml"), "smc", budget={"tau_max": 10.0})
    ev2 = pb2.evaluate({})
    assert ev2.stopped_early and not ev2.feasible and ev2.seconds_full == 0.0
    pb2.prune = False
    assert not pb2.evaluate({}).feasible


def test_robust_uses_the_campaign_draws(tmp_path):
    from smcarm.scenario.random import apply_draw, draw
    from smcarm.studies.montecarlo import load_campaign

    path = short_case(tmp_path, "mc.toml", "paper-case2-montecarlo")
    pb = Problem(path, "ctc", robust=3, seed=7)
    camp = load_campaign(path)
    errs = []
    for r in range(3):
        values, ns = draw(camp.entries, 7, r)
        sc = apply_draw(pb.base, values, ns, {})
        np.testing.assert_array_equal(sc.q0_offset, pb.scenarios[r].q0_offset)
        m = smcarm.simulate(sc).metrics()
        errs.append(math.sqrt((m["e_1"] ** 2 + m["e_2"] ** 2) / 2))
    assert pb.evaluate({}).value == float(np.percentile(errs, 95))



@pytest.mark.parametrize("law,budget", [("ctc", None), ("smc", None),
                                        ("ctc", {"tv_tau": 9.0})])
def test_robust_batch_evaluates_as_the_runs_one_by_one(tmp_path, monkeypatch, law, budget):
    """A robust trial's first draws run in one compiled batch, the others one at a time while
    the trial can still matter; its evaluation (outcome, value, constraints, tv_tau, the first
    draw's metrics) equals every draw in one batch, and the draws run one by one through
    simulate, bit for bit: all draws feasible (CTC), lost draws (SMC below its model scale),
    and a budget that a draw breaks, which stops the trial early."""
    from smcarm.studies.tuning import objective

    path = short_case(tmp_path, "mc.toml", "paper-case2-montecarlo")
    kw = dict(robust=4, seed=2, budget=budget, prune=False)
    batched, plain = Problem(path, law, **kw), Problem(path, law, batch=False, **kw)
    assert batched.batch and not plain.batch and objective.FIRST_DRAWS < 4
    for gains in ({}, {"kp": 400.0} if law == "ctc" else {"Xi": 12.0}):
        a, b = batched.evaluate(gains), plain.evaluate(gains)
        with monkeypatch.context() as m:
            m.setattr(objective, "FIRST_DRAWS", 4)  # every draw in one batch
            one = batched.evaluate(gains)
        for x in (b, one):
            assert (a.outcome, a.constraints) == (x.outcome, x.constraints)
            assert same_metrics(a.metrics, x.metrics)
            assert a.value == x.value or (math.isnan(a.value) and math.isnan(x.value))
            assert a.tv_tau == x.tv_tau or (math.isnan(a.tv_tau) and math.isnan(x.tv_tau))
    if budget:
        assert not a.feasible and a.outcome.startswith("draw")

def test_percentile_bound_is_a_lower_bound_and_tight():
    """percentile_bound of any known subset is at most NumPy's 95th percentile of all the
    values, whatever the unknown ones are, and equals it where the unknown ones are lowest."""
    from smcarm.studies.tuning.objective import percentile_bound

    rng = np.random.default_rng(3)
    for n in (2, 3, 5, 8, 13, 40):
        for m in range(n + 1):
            for _ in range(40):
                vals = rng.lognormal(size=n)
                known = list(vals[:m])
                lb = percentile_bound(known, n)
                assert lb <= np.percentile(vals, 95)
                if math.isfinite(lb):  # tight: the unknown values below every known one
                    low = np.concatenate([known, np.full(n - m, min(known) * 0.5)])
                    assert lb == np.percentile(low, 95) or lb < np.percentile(low, 95)
    # n = 8: the second largest of at least two known draws; nothing from one
    assert percentile_bound([3.0, 1.0, 2.0], 8) == 2.0
    assert percentile_bound([3.0], 8) == -math.inf


def test_tpe_gamma_is_optunas_default():
    """The good group's size that the exact stop relies on is the sampler's own."""
    from optuna.samplers._tpe.sampler import default_gamma

    from smcarm.studies.tuning.storage import tpe_gamma

    assert [tpe_gamma(n) for n in range(600)] == [default_gamma(n) for n in range(600)]
    # single objective, no gamma given: the sampler splits with default_gamma (Optuna 5)
    assert optuna.samplers.TPESampler()._gamma in (None, default_gamma)


def test_evaluate_stops_at_the_cutoff_and_runs_the_same_draws_otherwise(tmp_path):
    """With a cutoff below the trial's bound the draws stop after the first two (outcome
    ``bound``, the bound recorded); with one above it the evaluation equals the plain one."""
    path = short_case(tmp_path, "mc.toml", "paper-case2-montecarlo")
    pb = Problem(path, "ctc", robust=8, seed=2)
    full = pb.evaluate({})
    assert full.outcome == "ok" and math.isfinite(full.value)
    same = pb.evaluate({}, cutoff=full.value * 10)
    assert (same.outcome, same.value, same.constraints, same.tv_tau) == \
        (full.outcome, full.value, full.constraints, full.tv_tau)
    stopped = pb.evaluate({}, cutoff=0.0)
    assert stopped.outcome == "bound" and math.isnan(stopped.value)
    assert 0.0 < stopped.bound <= full.value
    assert stopped.seconds_full < full.seconds_full


def test_exact_stop_changes_no_suggestion_and_no_best(tmp_path, monkeypatch):
    """A study whose trials stop once they cannot enter TPE's good group suggests the same
    gains, trial after trial, and ends with the same best trial and value as the study run
    without stopping; some trials did stop."""
    from smcarm.studies.tuning import study as st

    path = short_case(tmp_path, "mc.toml", "paper-case2-montecarlo")
    kw = dict(budget=BUDGET, robust=8, startup_trials=6)
    a = tune(path, "ctc", 36, seed=4, out=tmp_path / "a", **kw)
    monkeypatch.setattr(st, "good_cutoff", lambda trials, total: None)
    b = tune(path, "ctc", 36, seed=4, out=tmp_path / "b", **kw)
    assert _params(a) == _params(b)
    assert (a.best_trial, a.best_value, a.best_gains) == (b.best_trial, b.best_value,
                                                           b.best_gains)
    outcomes = [trial_info(t).get("outcome") for t in a.study.trials]
    assert "bound" in outcomes and "bound" not in [trial_info(t).get("outcome")
                                                   for t in b.study.trials]
    # every stopped trial's bound is above the completed value it was cut against
    done = sorted(t.value for t in b.study.trials if t.value is not None)
    for t, u in zip(a.study.trials, b.study.trials, strict=True):
        if trial_info(t).get("outcome") == "bound":
            assert trial_info(t)["bound"] <= u.value  # the full run's value is above it
            assert u.value > done[0]  # never the best


# ---- studies ---------------------------------------------------------------------------------

def _params(res):
    return [(t.number, t.params) for t in res.study.trials]


def test_best_toml_reproduces_best_trial(tmp_path):
    path = short_case(tmp_path)
    res = tune(path, "smc", 12, seed=3, out=tmp_path / "t", budget=BUDGET)
    assert res.feasible and res.best_trial is not None
    rows = list(csv.DictReader(open(tmp_path / "t" / "trials.csv")))
    assert len(rows) == 12 and float(rows[0]["c"]) == 5.0  # trial 0: the scenario's own gains
    feas = [float(r["value"]) for r in rows if r["feasible"] == "True" and r["value"]]
    assert res.best_value == min(feas)
    for f in ("best.toml", "convergence.png", "importance.png", "tune.json", "study.journal"):
        assert (tmp_path / "t" / f).is_file()
    # Python API: same numbers, to the last bit
    sc = load_scenarios(tmp_path / "t" / "best.toml")
    assert len(sc) == 1 and sc[0].law.key == "smc"
    assert same_metrics(smcarm.simulate(sc[0]).metrics(), res.best_metrics)
    # CLI: smcarm run DIR/best.toml writes the same metrics
    assert main(["run", str(tmp_path / "t" / "best.toml"), "--out", str(tmp_path / "r"),
                 "--quiet"]) == 0
    got = next(csv.DictReader(open(tmp_path / "r" / "metrics.csv")))
    from smcarm.outputs.tables import _cell  # how metrics.csv writes a value (NaN: empty cell)
    assert {k: got[k] for k in res.best_metrics} == \
        {k: _cell(v) for k, v in res.best_metrics.items()}


def test_same_seed_same_sequence(tmp_path):
    path = short_case(tmp_path)
    a = tune(path, "nftsmc", 14, seed=5, out=tmp_path / "a", budget=BUDGET, startup_trials=4)
    b = tune(path, "nftsmc", 14, seed=5, out=tmp_path / "b", budget=BUDGET, startup_trials=4)
    c = tune(path, "nftsmc", 14, seed=6, out=tmp_path / "c", budget=BUDGET, startup_trials=4)
    assert _params(a) == _params(b)
    assert [t.values for t in a.study.trials] == [t.values for t in b.study.trials]
    assert _params(a) != _params(c)


def test_two_workers_share_one_study_file(tmp_path):
    path = short_case(tmp_path)
    res = tune(path, "ctc", 24, seed=1, out=tmp_path / "w", budget=BUDGET, workers=2)
    done = [t for t in res.study.trials if t.state.name in ("COMPLETE", "PRUNED")]
    assert len(done) >= 24
    assert {trial_info(t)["worker"] for t in done} == {0, 1}
    assert len({trial_info(t)["process"] for t in done}) == 2
    # one trial-number sequence in one file
    assert sorted(t.number for t in res.study.trials) == list(range(len(res.study.trials)))


def _n_counted(journal: Path) -> int:
    """Finished (complete or pruned) trials in a journal file another process is writing."""
    if not journal.exists():
        return 0
    from smcarm.studies.tuning import open_storage

    st = open_storage(f"journal:{journal}")
    studies = st.get_all_studies()
    if not studies:
        return 0
    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    return len(st.get_all_trials(studies[0]._study_id, deepcopy=False, states=states))


def test_killed_study_resumes(tmp_path):
    path = short_case(tmp_path)
    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "smcarm.cli", "tune", str(path), "--law", "biftsmc",
           "--trials", "400", "--out", str(out), "--budget", "tau_max=120", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    n, t0 = 0, time.time()
    try:
        while time.time() - t0 < 120:
            time.sleep(0.5)
            n = _n_counted(out / "study.journal")
            if n >= 6:
                break
    finally:
        proc.kill()  # SIGKILL: no chance to tidy up
        proc.wait()
    assert n >= 6, "the study did not start in time"
    res = tune(path, "biftsmc", 20, out=out, budget=BUDGET, resume=True)
    states = [t.state.name for t in res.study.trials]
    assert "RUNNING" not in states
    assert states.count("COMPLETE") + states.count("PRUNED") >= 20
    assert res.feasible and (out / "best.toml").is_file()
    with pytest.raises(ScenarioError) as ei:  # another seed: refused, named
        tune(path, "biftsmc", 20, seed=9, out=out, budget=BUDGET, resume=True)
    assert ei.value.source == "--seed"


def test_pareto_study_and_front(tmp_path):
    pts = np.array([[1, 5], [2, 2], [3, 3], [5, 1], [2, 2.5]], float)
    want = [i for i, p in enumerate(pts) if not any(
        (q <= p).all() and (q < p).any() for q in pts)]
    assert list(pareto_front(pts)) == want == [0, 1, 3]
    res = tune(short_case(tmp_path), "biftsmc", 10, out=tmp_path / "p", budget=BUDGET,
               pareto=True)
    assert len(res.study.directions) == 2
    assert (tmp_path / "p" / "pareto.png").is_file()
    done = [t for t in res.study.trials if t.state.name == "COMPLETE"]
    assert all(t.values[1] == trial_info(t)["metrics"]["tv_tau"] for t in done)


def test_no_feasible_trial_raises_and_keeps_study(tmp_path):
    out = tmp_path / "n"
    with pytest.raises(NoFeasibleTrial):
        tune(short_case(tmp_path), "ctc", 4, out=out, budget={"tau_max": 1.0})
    assert (out / "study.journal").is_file() and (out / "trials.csv").is_file()
    assert not (out / "best.toml").exists()


def test_compare_tuned(tmp_path):
    out = compare_tuned(short_case(tmp_path), 6, out=tmp_path / "c", budget=BUDGET,
                        laws=["ctc", "biftsmc"])
    rows = out["rows"]
    assert [(r["law"], r["label"], r["gains"]) for r in rows] == [
        ("ctc", "CTC", "scenario"), ("ctc", "CTC", "tuned"), ("biftsmc", "BIFTSMC", "scenario"),
        ("biftsmc", "BIFTSMC", "tuned")]
    with open(tmp_path / "c" / "compare.csv", newline="") as fh:  # keys, labels beside them
        assert [(r["law"], r["label"]) for r in csv.DictReader(fh)][::2] == [
            ("ctc", "CTC"), ("biftsmc", "BIFTSMC")]
    for law in ("ctc", "biftsmc"):
        tuned = next(r for r in rows if r["law"] == law and r["gains"] == "tuned")
        paper = next(r for r in rows if r["law"] == law and r["gains"] == "scenario")
        # trial 0 is the scenario's gains, so tuning never ends worse when they are feasible
        assert tuned["e_joint"] <= paper["e_joint"]
    doc = tomllib.loads((tmp_path / "c" / "best.toml").read_text())
    assert set(doc["laws"]) == {"ctc", "biftsmc"}
    assert "| BIFTSMC | tuned |" in (tmp_path / "c" / "report.md").read_text()


# ---- CLI -------------------------------------------------------------------------------------

@pytest.mark.parametrize("extra, needle", [
    (["--law", "pid"], "--law"),
    (["--law", "smc", "--trials", "0"], "--trials"),
    (["--law", "smc", "--budget", "peak=3"], "--budget"),
    (["--law", "smc", "--storage", "postgresql://u@127.0.0.1:1/none"], "--storage"),
    (["--law", "smc", "--space", "SPACE"], "biftsmc.xi1"),
])
def test_cli_bad_input_one_line_exit_2(tmp_path, capsys, extra, needle):
    path = short_case(tmp_path)
    if "--trials" not in extra:
        extra = [*extra, "--trials", "3"]
    (tmp_path / "space.toml").write_text("[biftsmc]\nxi1 = { low = 9.0, high = 1.0 }\n")
    extra = [str(tmp_path / "space.toml") if x == "SPACE" else x for x in extra]
    if "--space" in extra:
        extra[extra.index("smc")] = "biftsmc"
    rc = main(["tune", str(path), "--out", str(tmp_path / "o"), "--quiet", *extra])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_cli_law_not_in_scenario_and_existing_study(tmp_path, capsys):
    path = short_case(tmp_path)
    text = path.read_text()
    cut = text.index("[laws.nftsmc]")
    path.write_text(text[:cut])
    assert main(["tune", str(path), "--law", "nftsmc", "--trials", "2", "--out",
                 str(tmp_path / "o"), "--quiet"]) == 2
    assert "--law" in capsys.readouterr().err
    args = ["tune", str(path), "--law", "ctc", "--trials", "2", "--out", str(tmp_path / "o2"),
            "--quiet"]
    assert main(args) == 0
    capsys.readouterr()
    assert main(args) == 2  # exists, no --resume
    assert main([*args, "--seed", "1", "--resume"]) == 2  # exists with another seed
    assert "--seed" in capsys.readouterr().err
    # a budget no trial meets: exit 3, study kept
    assert main(["tune", str(path), "--law", "ctc", "--trials", "2", "--out",
                 str(tmp_path / "o3"), "--budget", "tau_max=1", "--quiet"]) == 3
    assert "met the budget" in capsys.readouterr().err
    assert (tmp_path / "o3" / "study.journal").is_file()


def test_cli_says_when_no_trial_beat_the_scenario_gains(tmp_path, capsys):
    """One trial is trial 0, the scenario's own gains: the console says nothing beat them, and
    the objective carries its unit."""
    path = short_case(tmp_path)
    assert main(["tune", str(path), "--law", "ctc", "--trials", "1", "--out",
                 str(tmp_path / "o"), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "best trial 0, e_joint = " in out and " rad; kp = " in out
    assert "no later trial beat trial 0, the scenario's own gains" in out


def test_cli_compare_needs_tuned(tmp_path, capsys):
    rc = main(["compare", str(short_case(tmp_path)), "--trials", "2", "--out",
               str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "--tuned" in err and len(err.strip().splitlines()) == 1

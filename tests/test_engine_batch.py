"""Batched closed loops (smcarm.engine.batch): every draw of a batch equals its own run.

The reference is the per-run path, run independently: ``run_prepared`` for the records (the
compiled ``loop`` called from Python on one draw) and ``finish`` + ``Result.metrics`` for the
status and the metrics. Runs are 0.3-0.6 s of paper case 2 (CTC and BIFTSMC, whose loops the
conftest warm list compiles; ``loop_batch`` adds about 2 s of compile per law, once).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import same_metrics
from smcarm.engine.batch import finish_batch, run_batch
from smcarm.engine.prepare import finish, prepare
from smcarm.engine.simulator import run_prepared
from smcarm.errors import SimulationDiverged, SmcarmError
from smcarm.scenario import scenarios_from_dict, shipped_path
from smcarm.scenario.loader import _read_toml
from smcarm.scenario.random import apply_draw, draw, parse_random

RANDOM = {
    "nominal.scale": {"dist": "uniform", "low": 0.6, "high": 0.8},
    "plant.disturbance.sine[0].amplitude": {"dist": "uniform", "low": [1.5, 0.5],
                                            "high": [4.5, 1.5]},
    "plant.friction.viscous": {"dist": "uniform", "low": -0.6, "high": -0.4},
    "initial.q_offset": {"dist": "normal", "mean": 0.0, "std": 0.002},
    "initial.dq": {"dist": "normal", "mean": 0.0, "std": 0.01},
}


def _doc(t_end=0.3, window=(0.1, 0.3), **edit) -> dict:
    d = _read_toml(shipped_path("paper-case2-montecarlo"), "mc")
    d["simulation"]["t_end"] = t_end
    d["metrics"]["window"] = list(window)
    d["random"] = dict(RANDOM)
    for k, v in edit.items():
        d.setdefault(k, {}).update(v)
    return d


def _draws(doc: dict, law: str, runs: int, seed: int = 1) -> list:
    """The prepared runs of ``runs`` draws of ``doc`` for ``law`` (as a campaign draws)."""
    (sc,) = [s for s in scenarios_from_dict(doc, "mc") if s.law.key == law]
    entries = parse_random(doc["random"], sc.n, sc.plant.disturbance.amplitude.shape[0], "mc")
    out = []
    for r in range(runs):
        values, noise_seed = draw(entries, seed, r)
        out.append(prepare(apply_draw(sc, values, noise_seed, {})))
    return out


def _check_against_single_runs(prepared) -> list:
    batch = run_batch(prepared)
    outcomes = finish_batch(prepared, batch)
    for r, p in enumerate(prepared):
        try:
            rec = run_prepared(p)
        except SimulationDiverged as err:
            assert batch.status[r] >= 0
            assert outcomes[r].status == "diverged" and outcomes[r].detail == str(err)
            assert outcomes[r].diverged.t == err.t
            continue
        assert batch.status[r] == -1
        for k, v in rec.items():  # NaN-filled where the loop writes nothing, as one run's
            np.testing.assert_array_equal(batch.rec[k][r], v, err_msg=f"draw {r}: {k}")
        res = finish(p, rec)
        o = outcomes[r]
        assert (o.status, o.detail) == (res.status, res.status_detail), r
        assert same_metrics(o.metrics, res.metrics()), r
    return outcomes


@pytest.mark.parametrize("law", ["ctc", "biftsmc"])
def test_batch_equals_single_runs_task_space(law):
    """Drawn model scale, disturbance, friction, initial position and velocity: the stacked
    records, status and metrics are each draw's own, bit for bit."""
    prepared = _draws(_doc(), law, 5)
    assert len({float(p.nom_scale) for p in prepared}) == 5  # the draws differ
    outcomes = _check_against_single_runs(prepared)
    assert {o.status for o in outcomes} == {"ok"}


def test_batch_equals_single_runs_joint_space_lost_and_limits():
    """A joint-space reference (no task-space metrics), a lost threshold every draw passes,
    and torque limits some draws exceed (their detail names it)."""
    doc = _doc(metrics={"lost_joint": 1e-12})
    doc["reference"] = {"type": "joint_sine", "offset": [-0.5, 1.8],
                        "sine": [{"amplitude": [0.2, 0.1], "frequency": [1.0, 1.5]}]}
    doc["robot"]["torque_limit"] = [50.0, 8.0]
    prepared = _draws(doc, "ctc", 4)
    assert prepared[0].task is None
    outcomes = _check_against_single_runs(prepared)
    assert {o.status for o in outcomes} == {"lost"}
    assert all("e_x" not in o.metrics for o in outcomes)
    over = ["torque" in o.detail and "its limit" in o.detail for o in outcomes]
    assert any(over) and not all(over)


def test_batch_with_diverging_draws_and_a_sampled_noisy_controller():
    """Draws that diverge (a huge drawn offset) beside draws that finish, on a sampled
    controller with drawn sensor noise (per-draw deployment and noise arrays)."""
    doc = _doc(simulation={"control_period": 0.002}, deployment={"seed": 3})
    doc["random"]["deployment.noise_q"] = {"dist": "uniform", "low": 1e-5, "high": 1e-4}
    doc["random"]["plant.disturbance.offset"] = {"dist": "uniform", "low": [1e6, 0.0],
                                                 "high": [2e6, 0.0]}
    prepared = _draws(doc, "ctc", 6)
    # keep the offset on half of the draws only: the others finish
    for r in (0, 2, 4):
        sc = prepared[r].scenario
        dist = sc.plant.disturbance
        plant = replace(sc.plant, disturbance=replace(dist, offset=np.zeros(2)))
        prepared[r] = prepare(replace(sc, plant=plant))
    assert len({p.noise.tobytes() for p in prepared}) == 6
    outcomes = _check_against_single_runs(prepared)
    st = [o.status for o in outcomes]
    assert "diverged" in st and "ok" in st


def test_batch_splits_draws_that_share_less():
    """Draws on two time grids run in two calls; each is still its own run."""
    a = _draws(_doc(), "ctc", 2)
    b = _draws(_doc(t_end=0.4, window=(0.1, 0.4)), "ctc", 2)
    with pytest.raises(SmcarmError, match="one grid"):
        run_batch(a + b)
    c = _draws(_doc(metrics={"lost_joint": 1e-12}), "ctc", 2)
    outcomes = _check_against_single_runs(a + c)  # other lost thresholds: the per-run path
    assert [o.status for o in outcomes] == ["ok", "ok", "lost", "lost"]


def test_batch_refuses_what_it_cannot_run():
    with pytest.raises(SmcarmError, match="at least one"):
        run_batch([])
    ctc, bif = _draws(_doc(), "ctc", 1), _draws(_doc(), "biftsmc", 1)
    with pytest.raises(SmcarmError, match="one law"):
        run_batch(ctc + bif)


def test_consecutive_rows_are_the_stack_without_a_copy():
    """Values that are consecutive rows of one C-ordered array stack as a view of them (equal
    to np.stack); anything else (a gap, another order, another base, a copy) gives None."""
    from smcarm.engine.batch import consecutive_rows

    base = np.arange(5 * 4 * 3, dtype=float).reshape(5, 4, 3).copy()  # owns its data
    rows = [base[1], base[2], base[3]]
    got = consecutive_rows(rows)
    assert got is not None and np.shares_memory(got, base)
    np.testing.assert_array_equal(got, np.stack(rows))
    ro = [r[...] for r in rows]
    for r in ro:
        r.flags.writeable = False  # read-only views of the rows (as the samples cache keeps)
    assert consecutive_rows(ro) is not None
    for bad in ([base[1], base[3]], [base[2], base[1]], [base[1], base[2].copy()],
                [base[1], np.arange(12.0).reshape(4, 3)], [base[0, 0], base[0, 1]],
                [base[:, 0][0], base[:, 0][1]]):
        assert consecutive_rows(bad) is None


def _from_definitions(p, rec) -> tuple[str, dict]:
    """Status and metrics of one run in plain NumPy, written from their definitions
    (smcarm.analysis.metrics' docstring), sharing no code with the engine's scoring."""
    sc = p.scenario
    model = sc.plant.model
    t = p.t
    w0, w1 = sc.window
    eps = 1e-9 * max(1.0, w1)
    win = (t >= w0 - eps) & (t <= w1 + eps)
    q_ref, dq_ref = p.ref[:, 0, 0], p.ref[:, 0, 1]
    out = {}
    if p.task is not None:
        x = np.stack([model.fk(q, model.params) for q in rec["q"]])
        x_ref = np.asarray(sc.reference.task(t), float)
        for k, lab in enumerate(model.task_labels):
            out[f"e_{lab}"] = np.sqrt(np.mean((x_ref[win, k] - x[win, k]) ** 2))
    for i in range(p.n):
        out[f"e_{i + 1}"] = np.sqrt(np.mean((q_ref[win, i] - rec["q"][win, i]) ** 2))
    for i in range(p.n):
        out[f"ev_{i + 1}"] = np.sqrt(np.mean((dq_ref[win, i] - rec["dq"][win, i]) ** 2))
    tau = rec["tau"]
    out["tau_max"] = np.abs(tau).max()
    out["tv_tau"] = sum(np.abs(tau[win][k + 1] - tau[win][k]).sum() for k in range(win.sum() - 1))
    lim = model.torque_limit
    out["tau_peak_ratio"] = np.nan if lim is None else (np.abs(tau) / np.asarray(lim)).max()
    vlim = model.velocity_limit
    out["dq_peak_ratio"] = np.nan if vlim is None else (np.abs(rec["dq"]) / np.asarray(vlim)).max()
    est = rec["err"][win]
    est = est[~np.isnan(est)]
    joint = max(out[f"e_{i + 1}"] for i in range(p.n))
    out["step_err"] = np.nan if est.size == 0 else est.mean() / joint
    lost_joint, lost_task = sc.lost or (0.1, 0.05)
    task = [v for k, v in out.items() if k.startswith("e_") and not k[2:].isdigit()]
    lost = joint > lost_joint or any(v > lost_task for v in task)
    return ("lost" if lost else "ok"), out


@pytest.mark.parametrize("edit", [{}, {"metrics": {"lost_joint": 1e-12}}])
def test_batch_scores_match_an_independent_computation(edit):
    """finish_batch's status and every metric against plain NumPy from the definitions (to
    1e-12 relative: the sums here group their terms in another order)."""
    prepared = _draws(_doc(**edit), "ctc", 3)
    batch = run_batch(prepared)
    for r, o in enumerate(finish_batch(prepared, batch)):
        status, expect = _from_definitions(prepared[r], batch.records(r))
        assert o.status == status
        assert o.metrics.keys() == expect.keys()
        for k, v in expect.items():
            np.testing.assert_allclose(o.metrics[k], v, rtol=1e-12, atol=0, err_msg=k)

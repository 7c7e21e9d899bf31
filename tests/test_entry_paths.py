"""Every way into a closed loop gives the same run: one table, entry paths x scenario features.

The entries: :func:`smcarm.simulate` (the smcarm plant), the MuJoCo plant, a
:class:`smcarm.Controller` stepped by a Python loop written here, a Monte Carlo worker
(:func:`smcarm.studies.montecarlo.run_chunk`) and a tuning trial's objective
(:meth:`smcarm.studies.tuning.Problem.evaluate`). The features: saturation, lost thresholds, a
joint-space reference, a task-space reference, a disturbance observer, deployment conditions and
model error. Each entry must agree with ``simulate`` on the status, the limit columns and the
metrics: to 1e-12 (the Monte Carlo rows: to the ten digits they are written with), MuJoCo to the
cross-engine tolerance of docs/mujoco.md (5 %: its integrator is not smcarm's).

Before the one assembly (``smcarm.engine.prepare``), MuJoCo ignored ``saturate``, the lost
thresholds and the status (``ok`` and a 53 N·m peak against ``lost`` and 40 N·m), and a Monte
Carlo campaign with a joint-space reference gave every run ``error: non-finite metric e_x``.
"""

from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest

import smcarm
from smcarm.engine.deployment import measure
from smcarm.linalg import lu_solve
from smcarm.plant.terms import friction_kernel
from smcarm.scenario import scenarios_from_dict, shipped_path

pytest.importorskip("pinocchio")

T_END = 1.0


def _base_doc() -> dict:
    """Paper case 1 on the URDF arm, sampled every 1 ms, 1 s long, CTC only."""
    d = tomllib.loads(shipped_path("paper-case1-mujoco").read_text())
    d["simulation"]["t_end"] = T_END
    d["metrics"].pop("window")
    d["laws"] = {"ctc": dict(d["laws"]["ctc"])}
    d["plant"]["engine"] = "smcarm"
    d["plant"].pop("integrator")
    return d


def _saturate(d):
    d["robot"]["torque_limit"] = 40.0
    d["simulation"]["saturate"] = True


def _lost(d):
    d["metrics"]["lost_joint"] = 1e-12


def _joint_space(d):
    d["reference"] = {"type": "joint_sine", "offset": [-0.5, 1.8],
                      "sine": [{"amplitude": [0.2, 0.1], "frequency": [1.0, 1.5]}]}


def _observer(d):
    d["laws"]["ctc"].update(observer="ndob", l=20.0)
    d["plant"]["disturbance"]["sine"][0]["amplitude"] = [30.0, 10.0]


def _deployment(d):
    d["deployment"].update(delay_samples=1, noise_q=1e-5, noise_dq=1e-3,
                           counts_per_rev=2 ** 17, torque_rate_limit=[5000.0, 2000.0])


def _model_error(d):
    d["nominal"]["scale"] = 0.7


FEATURES = {"saturate": _saturate, "lost": _lost, "joint_space": _joint_space,
            "task_space": lambda d: None, "observer": _observer, "deployment": _deployment,
            "model_error": _model_error}


def _doc(feature: str) -> dict:
    d = _base_doc()
    FEATURES[feature](d)
    return d


def _scenario(doc: dict):
    (sc,) = scenarios_from_dict(copy.deepcopy(doc), "entry.toml")
    return sc


_REFERENCE: dict = {}


def reference(feature: str):
    """``simulate`` on the smcarm plant: what every other entry must give."""
    if feature not in _REFERENCE:
        _REFERENCE[feature] = smcarm.simulate(_scenario(_doc(feature)))
    return _REFERENCE[feature]


# ---- the entries -------------------------------------------------------------------------------

def via_simulate(doc):
    return smcarm.simulate(_scenario(doc))


def via_mujoco(doc):
    pytest.importorskip("mujoco")
    d = copy.deepcopy(doc)
    d["plant"].update(engine="mujoco", integrator="RK4")
    return smcarm.simulate(_scenario(d))


def via_controller(doc):
    """A robot's loop written here: the plant stepped by the scenario's Runge–Kutta method,
    :class:`smcarm.Controller` called every period on what the sensors give; its records
    finished into a Result."""
    from smcarm.engine.prepare import finish, prepare

    sc = _scenario(doc)
    p = prepare(sc)
    ctrl = smcarm.Controller.from_scenario(sc)
    h, tab, n, S = sc.sim.dt, p.tableau, sc.n, p.tableau.stages
    model = sc.plant.model
    rec = p.records()
    q, dq = p.q0.copy(), p.dq0.copy()
    ctrl.reset(q, 0.0)
    qm, dqm, fr, qdd = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    Kq, Kdq = np.zeros((S, n)), np.zeros((S, n))
    for k in range(len(p.t)):
        rec["q"][k], rec["dq"][k] = q, dq
        if k % p.hold == 0:
            rec["z"][k] = ctrl.state.z
            measure(q, dq, p.noise, k // p.hold, p.dep_f, qm, dqm)
            tau = ctrl.update(p.t[k], qm, dqm, p.ref[k, 0, 0].copy(), p.ref[k, 0, 1].copy(),
                              p.ref[k, 0, 2].copy()).copy()
        for j in range(1 if k == len(p.t) - 1 else S):
            qs, dqs = q.copy(), dq.copy()
            for m in range(j):
                qs += h * tab.A[j, m] * Kq[m]
                dqs += h * tab.A[j, m] * Kdq[m]
            friction_kernel(dqs, p.fric, fr)
            rhs = tau - model.bias(qs, dqs) - fr - p.dist[k, j]
            assert lu_solve(model.mass_matrix(qs), rhs, qdd)
            Kq[j], Kdq[j] = dqs, qdd
            if j == 0:
                rec["tau"][k], rec["qdd"][k] = tau, qdd
        if k == len(p.t) - 1:
            break
        q = q + h * sum(tab.b[j] * Kq[j] for j in range(S))
        dq = dq + h * sum(tab.b[j] * Kdq[j] for j in range(S))
    return finish(p, rec)


def via_montecarlo(doc):
    """One Monte Carlo row (run 0), its drawn quantity held at the file's value."""
    from smcarm.scenario.random import draw, parse_random
    from smcarm.studies.montecarlo import BASE_COLUMNS, run_chunk

    d = copy.deepcopy(doc)
    d["random"] = {"initial.q_offset": {"dist": "uniform", "low": 0.0, "high": 0.0}}
    (row,) = run_chunk(d, "entry.toml", 7, [(0, [_scenario(doc).law.key])])
    entries = parse_random(d["random"], 2, 1, "entry.toml")
    _, noise_seed = draw(entries, 7, 0)
    cols = row[len(BASE_COLUMNS) + 2:]
    return {"status": row[BASE_COLUMNS.index("status")],
            "detail": row[BASE_COLUMNS.index("message")], "cells": cols,
            "noise_seed": noise_seed}


def via_tuning(doc, tmp_path):
    """A tuning trial at the file's own gains: its outcome and metrics."""
    from smcarm.scenario.writer import dumps
    from smcarm.studies.tuning import Problem

    path = tmp_path / "entry.toml"
    path.write_text(dumps(doc), encoding="utf-8")
    sc = _scenario(doc)
    if "+" in sc.law.key:
        pytest.skip("a tuning problem names a plain law of the file (no observer)")
    prob = Problem(path, sc.law.key, prune=False)
    ev = prob.evaluate(dict(sc.gains_input))
    return ev


# ---- the table -------------------------------------------------------------------------------

def _same_metrics(got: dict, want: dict, rtol: float) -> None:
    assert got.keys() == want.keys()
    for k in want:
        a, b = got[k], want[k]
        if math.isnan(b):
            assert math.isnan(a), k
        else:
            assert abs(a - b) <= rtol * abs(b), (k, a, b)


@pytest.mark.parametrize("feature", list(FEATURES))
@pytest.mark.parametrize("entry", ["simulate", "mujoco", "controller", "montecarlo", "tuning"])
def test_every_entry_agrees(entry, feature, tmp_path):
    doc = _doc(feature)
    want = reference(feature)
    wm = want.metrics()
    if entry == "montecarlo":
        from smcarm.analysis.metrics import metric_columns
        from smcarm.studies.montecarlo import _cell

        got = via_montecarlo(doc)
        if feature == "deployment":  # a campaign seeds each run's sensor noise
            sc = _scenario(doc).with_deployment(seed=got["noise_seed"])
            want = smcarm.simulate(sc)
            wm = want.metrics()
        cols = metric_columns(want.n, want.task_labels if want.x is not None else None)
        assert (got["status"], got["detail"]) == (want.status, want.status_detail)
        assert got["cells"] == [_cell(wm[c]) for c in cols]
        return
    if entry == "tuning":
        ev = via_tuning(doc, tmp_path)
        assert ev.outcome == ("ok" if want.status == "ok" else "lost")
        _same_metrics(ev.metrics, wm, 1e-12)
        return
    got = {"simulate": via_simulate, "mujoco": via_mujoco, "controller": via_controller}[
        entry](doc)
    if entry != "simulate":
        # the step-error estimate comes from smcarm's own integrator: a plant stepped by MuJoCo
        # or by the user's loop has none (docs/numerics.md), the rest must agree
        gm = got.metrics()
        assert math.isnan(gm.pop("step_err")) and not math.isnan(wm.pop("step_err"))
        got.metrics = lambda gm=gm: gm
    assert got.status == want.status
    np.testing.assert_array_equal(got.torque_limit, want.torque_limit)
    if entry == "mujoco":
        # the detail names the same worst error; its numbers are MuJoCo's
        assert got.status_detail.split("=")[0] == want.status_detail.split("=")[0]
        _same_metrics(got.metrics(), wm, 0.05)
    else:
        assert got.status_detail == want.status_detail
        _same_metrics(got.metrics(), wm, 1e-12)


def test_the_features_reach_the_runs():
    """The table tests something: each feature changes what ``simulate`` gives."""
    assert reference("saturate").metrics()["tau_max"] == pytest.approx(40.0, rel=1e-12)
    assert reference("task_space").metrics()["tau_max"] > 50.0
    assert reference("lost").status == "lost"
    assert reference("task_space").status == "ok"
    assert reference("joint_space").x is None and "e_x" not in reference("joint_space").metrics()
    assert "e_x" in reference("task_space").metrics()
    for f in ("observer", "deployment", "model_error"):
        assert reference(f).metrics()["e_1"] != reference("task_space").metrics()["e_1"], f

"""MuJoCo as the plant: its dynamics equal smcarm's model, the loop applies the plant's own
friction and disturbance, the closed loop agrees with smcarm's plant, errors are one line."""

from __future__ import annotations

import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pinocchio")
pytest.importorskip("mujoco")

import smcarm  # noqa: E402
from smcarm.cli import EXIT_USAGE, main  # noqa: E402
from smcarm.errors import ScenarioError  # noqa: E402
from smcarm.plant import mujoco as mujoco_plant  # noqa: E402
from smcarm.plant.mujoco import MujocoPlant, mujoco_urdf  # noqa: E402
from smcarm.robots.urdf import urdf_model  # noqa: E402
from smcarm.scenario.loader import load_scenarios, scenarios_from_dict, shipped_path  # noqa: E402
from smcarm.sim.mujoco import simulate_mujoco  # noqa: E402


def _short(name: str, key: str, t_end: float = 1.0, **plant):
    sc = next(s for s in load_scenarios(shipped_path(name)) if s.law.key == key)
    sc = sc.with_sim(t_end=t_end, window=(0.5, t_end) if t_end > 0.5 else None)
    return replace(sc, plant=replace(sc.plant, **plant)) if plant else sc


def _rms(r) -> np.ndarray:
    w = r.t >= r.window[0]
    return np.sqrt(np.mean((r.q - r.q_ref)[w] ** 2, axis=0))


@pytest.mark.parametrize("robot", ["planar2r-urdf", "ur5", "panda"])
def test_mass_matrix_and_bias_equal_pinocchio(robot):
    """The inertia-convention check: mj_fullM and qfrc_bias equal smcarm's M and C q̇ + G."""
    model = urdf_model(name=robot)
    mp = MujocoPlant(model, 1e-3)
    rng = np.random.default_rng(3)
    for _ in range(10):
        q, dq = rng.uniform(-2.5, 2.5, model.n), rng.uniform(-3, 3, model.n)
        M = model.mass_matrix(q)
        np.testing.assert_allclose(mp.mass_matrix(q), M, rtol=0, atol=1e-10 * np.abs(M).max())
        h = model.bias(q, dq)
        np.testing.assert_allclose(mp.bias(q, dq), h, rtol=0, atol=1e-10 * np.abs(h).max())


def test_urdf_for_mujoco_has_no_meshes_and_locks_fingers():
    model = urdf_model(name="panda")
    from smcarm.robots.urdf import info

    text = mujoco_urdf(info(model).path, model.joint_names)
    assert "<visual" not in text and "<collision" not in text and "mesh" not in text
    mp = MujocoPlant(model, 1e-3)
    assert mp.model.nv == 7  # the two finger joints are fixed
    assert [mp.model.joint(int(i)).name for i in range(mp.model.njnt)] == list(model.joint_names)
    assert not np.any(mp.model.dof_damping) and not np.any(mp.model.dof_armature)


def test_options_reach_mujoco():
    mp = MujocoPlant(urdf_model(name="planar2r-urdf"), 2e-4, "implicitfast")
    import mujoco

    assert mp.model.opt.timestep == 2e-4
    assert mp.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    np.testing.assert_array_equal(mp.model.opt.gravity, [0.0, -9.81, 0.0])


def test_applied_force_is_the_plants_friction_and_disturbance(monkeypatch):
    """Every force the loop hands MuJoCo is τ − F(q̇) − τ_d(t), with F and τ_d written out here
    from the scenario's coefficients (Eqs. (52), (53)); and the recorded q̈ is Eq. (1)."""
    sc = _short("paper-case1-mujoco", "ctc", t_end=0.05)
    applied = []
    orig = MujocoPlant.apply
    monkeypatch.setattr(MujocoPlant, "apply",
                        lambda self, f: (applied.append(np.array(f)), orig(self, f))[1])
    r = simulate_mujoco(sc)
    # per sample: the force for q̈ at t_k, then the one for the step (τ_d at t_k + dt/2)
    assert len(applied) == 2 * len(r.t) - 1
    dt = sc.sim.dt
    for k in range(len(r.t) - 1):
        dq = r.dq[k]
        fr = -0.5 * dq + np.array([-0.5, -0.1]) * np.sin(dq)
        for f, tt in ((applied[2 * k], r.t[k]), (applied[2 * k + 1], r.t[k] + dt / 2)):
            dist = np.array([3.0, 1.0]) * np.sin(tt)
            np.testing.assert_allclose(f, r.tau[k] - fr - dist, rtol=0, atol=1e-12)
        a = sc.plant.acceleration(r.t[k], r.q[k], r.dq[k], r.tau[k])
        np.testing.assert_allclose(r.qdd[k], a, rtol=1e-9, atol=1e-9)


def test_external_force_is_plant_objects():
    sc = _short("ur5-circle-mujoco", "ctc")
    dq = np.linspace(-1, 1, 6)
    got = mujoco_plant.external_force(sc.plant, 5.2, dq)
    want = sc.plant.friction(dq) + sc.plant.disturbance(5.2)
    np.testing.assert_array_equal(got, want)
    assert np.all(got != 0)


@pytest.mark.parametrize("integrator", ["RK4", "implicitfast"])
def test_ctc_tracks_and_agrees_with_smcarm_plant(integrator):
    """CTC's error is a linear response to the disturbance: the two engines agree closely."""
    sc = _short("paper-case1-mujoco", "ctc", integrator=integrator)
    r = smcarm.simulate(sc)  # dispatches to MuJoCo
    assert r.scenario == "paper-case1-mujoco" and np.all(np.isfinite(r.q))
    e_mj = _rms(r)
    ref = smcarm.simulate(replace(sc, plant=replace(sc.plant, engine="smcarm")))
    e_sm = _rms(ref)
    assert np.all(e_mj < 1e-2)
    np.testing.assert_allclose(e_mj, e_sm, rtol=0.02)
    assert r.x is not None and r.x.shape == (len(r.t), 2)


def test_ur5_ctc_agrees_with_smcarm_plant():
    sc = _short("ur5-circle-mujoco", "ctc", t_end=0.6)
    e_mj = _rms(smcarm.simulate(sc))
    e_sm = _rms(smcarm.simulate(replace(sc, plant=replace(sc.plant, engine="smcarm"))))
    np.testing.assert_allclose(e_mj, e_sm, rtol=0.02)


def test_biftsmc_with_plant_acceleration_agrees(monkeypatch):
    """acceleration = "plant": MuJoCo's q̈ under the new torque feeds the states, as smcarm's
    sampled mode does (``update`` twice per instant, the state restored in between)."""
    sc = _short("paper-case1-mujoco", "biftsmc").with_deployment(acceleration="plant")
    calls = []
    orig = smcarm.Controller.update

    def spy(self, t, q, dq, qr, dqr, ddqr, qdd=None):
        tau = orig(self, t, q, dq, qr, dqr, ddqr, qdd)
        calls.append((t, np.array(qdd), tau.copy()))
        return tau

    monkeypatch.setattr(smcarm.Controller, "update", spy)
    r = smcarm.simulate(sc)
    assert len(calls) == 2 * len(r.t)
    for k in range(len(r.t)):
        (t1, _, tau1), (t2, qdd2, tau2) = calls[2 * k], calls[2 * k + 1]
        assert t1 == t2 == r.t[k]
        np.testing.assert_array_equal(tau1, tau2)  # the torque does not depend on q̈
        np.testing.assert_allclose(qdd2, r.qdd[k], rtol=1e-12, atol=1e-12)
    monkeypatch.setattr(smcarm.Controller, "update", orig)
    ref = smcarm.simulate(replace(sc, plant=replace(sc.plant, engine="smcarm")))
    np.testing.assert_allclose(_rms(r), _rms(ref), rtol=0.05)


def test_continuous_scenario_runs_at_dt():
    sc = _short("paper-case1-mujoco", "ctc", t_end=0.01).with_sim(control_period=0.0)
    sc = sc.with_deployment(acceleration="plant")
    assert mujoco_plant.control_period(sc) == sc.sim.dt
    r = simulate_mujoco(sc)
    assert len(np.unique(r.tau[:, 0])) == len(r.t)  # a new torque every step


def test_divergence_is_reported():
    sc = _short("paper-case1-mujoco", "ctc")
    d = sc.plant.disturbance
    sc = replace(sc, plant=replace(sc.plant, disturbance=replace(d, offset=d.offset + 1e6)))
    with pytest.raises(smcarm.errors.SimulationDiverged) as err:
        simulate_mujoco(sc)
    assert 0.0 < err.value.t < 0.5 and np.all(np.isfinite(err.value.q))


def _case1_mujoco(edit=None) -> dict:
    d = tomllib.loads(shipped_path("paper-case1-mujoco").read_text())
    if edit:
        edit(d)
    return d


def test_loader_reads_engine_and_integrator():
    sc = scenarios_from_dict(_case1_mujoco(lambda d: d["plant"].update(
        integrator="implicitfast")))[0]
    assert (sc.plant.engine, sc.plant.integrator) == ("mujoco", "implicitfast")
    plain = load_scenarios(shipped_path("paper-case1"))[0]
    assert plain.plant.engine == "smcarm"


@pytest.mark.parametrize("edit, field", [
    (lambda d: d["plant"].update(integrator="rk45"), "plant.integrator"),
    (lambda d: d["plant"].update(engine="bullet"), "plant.engine"),
    (lambda d: d["plant"].update(engine="smcarm"), "plant.integrator"),
    (lambda d: d.update(robot={"model": "planar2r"}), "plant.engine"),
])
def test_loader_errors_name_the_field(edit, field):
    with pytest.raises(ScenarioError) as err:
        scenarios_from_dict(_case1_mujoco(edit), "x.toml")
    assert err.value.field == field and err.value.source == "x.toml"


def test_missing_mujoco_is_one_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco -> ImportError
    with pytest.raises(ScenarioError, match=r"smcarm\[mujoco\]") as err:
        simulate_mujoco(_short("paper-case1-mujoco", "ctc", t_end=0.01))
    assert err.value.field == "plant.engine"
    rc = main(["run", str(shipped_path("paper-case1-mujoco")), "--out", str(tmp_path / "o"),
               "--quiet"])
    out = capsys.readouterr().err.strip().splitlines()
    assert rc == EXIT_USAGE
    assert len(out) == 1 and "paper-case1-mujoco.toml" in out[0] and "plant.engine" in out[0]


def test_urdf_mujoco_cannot_load_is_one_line(tmp_path, capsys):
    """A URDF Pinocchio reads but MuJoCo rejects (a moving body with mass but no rotational
    inertia)."""
    src = Path(shipped_path("paper-case1-mujoco")).parent.parent / "robots" / "planar2r.urdf"
    text = src.read_text()
    text = text.replace('ixx="0.0780917067" ixy="0" ixz="0" iyy="0.0780917067" iyz="0" '
                        'izz="0.0780917067"', 'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"')
    (tmp_path / "bad.urdf").write_text(text)
    d = tomllib.loads(shipped_path("paper-case1-mujoco").read_text())
    scen = shipped_path("paper-case1-mujoco").read_text().replace(
        'urdf = "smcarm:planar2r.urdf"', f'urdf = "{tmp_path / "bad.urdf"}"')
    assert d["robot"]["urdf"] == "smcarm:planar2r.urdf"
    p = tmp_path / "bad.toml"
    p.write_text(scen)
    rc = main(["run", str(p), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == EXIT_USAGE and len(err) == 1 and "bad.toml" in err[0]


def test_the_engine_refuses_a_mujoco_scenario_that_smcarm_simulate_runs():
    """The engine never imports the MuJoCo loop: its own simulate refuses such a scenario with
    one line, and smcarm.simulate (smcarm.sim) runs it with MuJoCo, as simulate_mujoco does."""
    from smcarm.engine.simulator import simulate as engine_simulate

    sc = _short("paper-case1-mujoco", "ctc", t_end=0.02)
    with pytest.raises(ScenarioError, match="engine = 'mujoco' runs through smcarm.simulate") \
            as err:
        engine_simulate(sc)
    assert err.value.field == "plant.engine" and "\n" not in str(err.value)
    a, b = smcarm.simulate(sc), simulate_mujoco(sc)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.tau, b.tau)

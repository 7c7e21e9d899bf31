"""Shipped URDF scenarios, the CLI on them, and bad input (exit status 2)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

import smcarm
from smcarm.cli import main
from smcarm.scenario import load_scenarios, shipped_path

pin = pytest.importorskip("pinocchio")


def test_paper_case1_urdf_matches_closed_form(case1_results):
    """15 s: CTC to 6 significant digits, the sliding-mode laws within 1 %."""
    scs = {sc.law.key: sc for sc in load_scenarios(shipped_path("paper-case1-urdf"))}
    assert scs["ctc"].plant.model.compiled
    for key, sc in scs.items():
        a, b = case1_results[key].metrics(), smcarm.simulate(sc).metrics()
        assert list(a) == list(b)
        for col, v in a.items():
            if col in ("tau_peak_ratio", "dq_peak_ratio"):
                continue  # the limits' ratios: a URDF declares limits, the closed form none
            rel = abs(b[col] - v) / abs(v)
            # step_err is a difference of stage values (CTC's: 3e-15 rad near 1 rad), far more
            # sensitive to last-bit changes of the dynamics than the metrics: held to 1 %
            tol = 5e-7 if key == "ctc" and col != "step_err" else 1e-2
            assert rel < tol, (key, col, v, b[col])


def _short(name, t_end=2.5):
    return [sc.with_sim(t_end=t_end) for sc in load_scenarios(shipped_path(name))]


@pytest.mark.parametrize("name,n,task", [("ur5-circle", 6, ["e_x", "e_y", "e_z"]),
                                         ("panda-joint-sine", 7, [])])
def test_shipped_robot_scenarios_write_metrics_and_figures(tmp_path, name, n, task):
    import dataclasses

    from smcarm.studies.run import run_file

    scs = [dataclasses.replace(sc, window=(1.5, 2.5)) for sc in _short(name)]
    comp = run_file(scs, tmp_path, progress=False)
    assert not comp.diverged and len(comp.results) == 4
    rows = list(csv.reader((tmp_path / "metrics.csv").open()))
    expect = (["law", "label", "status", "status_detail", *task]
              + [f"e_{i}" for i in range(1, n + 1)] + [f"ev_{i}" for i in range(1, n + 1)]
              + ["tau_max", "tv_tau", "tau_peak_ratio", "dq_peak_ratio", "step_err"])
    assert rows[0] == expect
    assert [r[0] for r in rows[1:]] == ["ctc", "smc", "nftsmc", "biftsmc"]
    assert all(r[2] == "ok" for r in rows[1:])
    # tau_peak_ratio / dq_peak_ratio are empty until the model carries the URDF's limits
    assert all(np.isfinite(float(v)) for r in rows[1:] for v in r[4:-3] + r[-1:])
    assert all(v == "" or float(v) >= 0 for r in rows[1:] for v in r[-3:-1])
    for fig in ("overview.png", "torque.png") + (("path.png",) if task else ()):
        assert (tmp_path / fig).stat().st_size > 10_000
    # every controller tracks: joint errors well below the reference's own motion
    for m in comp.metrics:
        assert max(m[f"e_{i}"] for i in range(1, n + 1)) < 0.02


def test_cli_robots(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    assert "ur5" in out and " 6 joints" in out and "panda" in out and " 7 joints" in out


BASE = """
[robot]
{robot}
[reference]
{reference}
[laws.ctc]
kp = {kp}
kd = 40
"""
GOOD_REF = """type = "joint_sine"
offset = [0.0, -1.2, 1.5, -1.9, -1.57, 0.0]
[[reference.sine]]
amplitude = 0.1"""


@pytest.mark.parametrize("robot,reference,kp,field", [
    ('urdf = "missing.urdf"', GOOD_REF, 400, "robot.urdf"),
    ('urdf = "bad.urdf"', GOOD_REF, 400, "robot.urdf"),
    ('name = "kuka"', GOOD_REF, 400, "robot.name"),
    ('name = "ur5"', GOOD_REF, "[1, 2]", "laws.ctc.kp"),
    ('name = "ur5"', 'type = "circle3d"\ncenter = [3.0, 0, 0.3]\nradius = 0.1\n'
                     'q_init = [0.0, -1.2, 1.5, -1.9, -1.57, 0.0]', 400, "reference"),
    ('name = "ur5"', 'type = "circle3d"\ncenter = [0.5, 0, 0.3]\nradius = 0.1', 400,
     "reference.q_init"),
    ('name = "ur5"\ncolour = "red"', GOOD_REF, 400, "robot.colour"),
])
def test_bad_input_exit_2(tmp_path, capsys, robot, reference, kp, field):
    (tmp_path / "bad.urdf").write_text("<robot name='x'><link name='a'></robot>")
    f = tmp_path / "s.toml"
    f.write_text(BASE.format(robot=robot, reference=reference, kp=kp))
    assert main(["run", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"field '{field}'" in err and str(f) in err


def _on_python_path(sc):
    """The same scenario with Pinocchio's kernels for plant and nominal (Python-path loop)."""
    import dataclasses

    from smcarm.robots.urdf import pinocchio_dynamics

    plant = dataclasses.replace(sc.plant, model=pinocchio_dynamics(sc.plant.model))
    return dataclasses.replace(sc, plant=plant, nominal=pinocchio_dynamics(sc.nominal))


def _assert_same_metrics(a, b):
    ma, mb = a.metrics(), b.metrics()
    assert list(ma) == list(mb)
    for col, v in ma.items():
        # step_err is a difference of stage values: its last-bit sensitivity is ~1e3 times the
        # metrics' (1e-9 relative observed on Panda's CTC)
        tol = 1e-6 if col == "step_err" else 1e-9
        assert abs(mb[col] - v) <= tol * max(abs(v), 1e-300), (col, v, mb[col])


@pytest.mark.parametrize("name", ["paper-case1-urdf", "ur5-circle", "panda-joint-sine"])
def test_compiled_loop_equals_python_path(name):
    """Every shipped URDF scenario: the compiled loop (rbd kernels) gives the metrics of the
    Python-path loop over Pinocchio to 1e-9 relative, for the four laws (0.5 s)."""
    import dataclasses

    for sc in _short(name, 0.5):
        sc = dataclasses.replace(sc, window=(0.1, 0.5))
        py = _on_python_path(sc)
        assert sc.plant.model.compiled and not py.plant.model.compiled
        _assert_same_metrics(smcarm.simulate(py), smcarm.simulate(sc))


def test_compiled_loop_equals_python_path_under_deployment():
    """Sampled control with noise, delay, saturation and an acceleration estimate: same."""
    import dataclasses

    for sc in _short("ur5-circle", 0.3)[1::2]:   # SMC and BIFTSMC (internal states)
        sc = dataclasses.replace(sc, window=(0.05, 0.3)).with_sim(control_period=0.002)
        sc = sc.with_deployment(delay_samples=1, noise_q=1e-4, noise_dq=1e-3,
                                torque_limit=np.full(6, 100.0),
                                acceleration="filtered_difference", seed=3)
        _assert_same_metrics(smcarm.simulate(_on_python_path(sc)), smcarm.simulate(sc))


def test_kinova_scenario_runs():
    """The shipped Kinova scenario (three continuous joints) runs in the compiled loop and
    every law tracks on a short horizon."""
    import dataclasses

    scs = _short("kinova-joint-sine", 2.0)
    assert [sc.law.key for sc in scs] == ["ctc", "smc", "nftsmc", "biftsmc"]
    assert scs[0].plant.model.compiled and scs[0].plant.model.n == 6
    for sc in scs:
        r = smcarm.simulate(dataclasses.replace(sc, window=(1.0, 2.0)))
        m = r.metrics()
        assert max(m[f"e_{i}"] for i in range(1, 7)) < 0.02, (sc.law.key, m)


def test_cli_robots_show(capsys, tmp_path):
    """--show lists joints with type and limits, and the frames; an unknown robot is one line."""
    assert main(["robots", "--show", "kinova"]) == 0
    out = capsys.readouterr().out
    assert "j2s6s200_joint_1             continuous" in out
    assert "j2s6s200_joint_2             revolute      0.8203     5.463    0.6283        80" in out
    assert "frames (26):" in out and "j2s6s200_end_effector" in out
    urdf = str(smcarm.robots.urdf.shipped_urdf("planar2r.urdf"))
    assert main(["robots", "--show", urdf]) == 0
    assert "revolute" in capsys.readouterr().out
    assert main(["robots", "--show", "kuka"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'kuka'" in err and "ur5" in err


def _scenario_with_urdf(tmp_path, urdf_value: str) -> Path:
    text = shipped_path("paper-case1-urdf").read_text().replace(
        'urdf = "smcarm:planar2r.urdf"', f'urdf = "{urdf_value}"')
    p = tmp_path / "arm.toml"
    p.write_text(text)
    return p


def test_missing_user_urdf_is_an_error_not_the_shipped_file(tmp_path, capsys):
    """``urdf = "planar2r.urdf"`` beside a scenario that has no such file is refused (the old
    loader silently loaded smcarm's own arm of that name); the shipped one needs its prefix."""
    p = _scenario_with_urdf(tmp_path, "planar2r.urdf")
    with pytest.raises(smcarm.ScenarioError) as ei:
        load_scenarios(p)
    msg = str(ei.value)
    assert "arm.toml" in msg and "robot.urdf" in msg and "URDF file not found" in msg
    assert 'urdf = "smcarm:planar2r.urdf"' in msg and "\n" not in msg
    assert main(["run", str(p), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    assert not (tmp_path / "o").exists()
    with pytest.raises(smcarm.ScenarioError, match="smcarm ships no URDF 'nope.urdf'"):
        load_scenarios(_scenario_with_urdf(tmp_path, "smcarm:nope.urdf"))
    # the user's own file of that name, beside the scenario, is the one used
    own = (tmp_path / "planar2r.urdf")
    own.write_text(smcarm.robots.urdf.shipped_urdf("planar2r.urdf").read_text().replace(
        '<mass value="7.401"/>', '<mass value="9.0"/>'))
    sc = load_scenarios(_scenario_with_urdf(tmp_path, "planar2r.urdf"))[0]
    m2 = smcarm.robots.urdf.info(sc.plant.model).backend.model.inertias[2].mass
    assert m2 == pytest.approx(9.0)


def test_resolved_scenario_names_the_shipped_urdf_portably(tmp_path):
    from smcarm.scenario.writer import scenario_toml

    sc = load_scenarios(shipped_path("paper-case1-urdf"))[0]
    assert 'urdf = "smcarm:planar2r.urdf"' in scenario_toml([sc])


@pytest.mark.parametrize("edit, words", [
    (('izz="0.0780917067"', 'izz="-0.25"'), "link 'link2': inertia is not positive semidefinite"),
    (('<mass value="7.401"/>', '<mass value="-7.401"/>'), "link 'link2': mass -7.401 kg"),
    (('ixx="0.0780917067" ixy="0"', 'ixx="0.0780917067" ixy="0.5"'),
     "link 'link2': inertia is not positive semidefinite"),
])
def test_unphysical_inertia_is_one_line_exit_2(tmp_path, capsys, edit, words):
    """A link with an indefinite inertia or a negative mass makes M(q) indefinite: refused
    with one line naming the link (the old loader ran it and every law reported ok)."""
    bad = tmp_path / "bad.urdf"
    bad.write_text(smcarm.robots.urdf.shipped_urdf("planar2r.urdf").read_text().replace(*edit))
    p = _scenario_with_urdf(tmp_path, str(bad))
    assert main(["run", str(p), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and "bad.urdf" in err[0], err
    with pytest.raises(smcarm.ScenarioError, match=words):
        smcarm.robots.urdf.urdf_model(bad)


def test_triangle_inequality_is_a_warning_with_an_independent_check(tmp_path):
    """Principal moments that break I1 + I2 >= I3 give one warning naming the link; the
    check agrees with a direct computation of the moments (here a diagonal tensor)."""
    from smcarm.errors import PhysicsWarning

    text = smcarm.robots.urdf.shipped_urdf("planar2r.urdf").read_text().replace(
        'ixx="0.0780917067" ixy="0" ixz="0" iyy="0.0780917067" iyz="0" izz="0.0780917067"',
        'ixx="0.01" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.0780917067"')
    bad = tmp_path / "tri.urdf"
    bad.write_text(text)
    assert 0.01 + 0.02 < 0.0780917067  # the moments, read off the diagonal
    with pytest.warns(PhysicsWarning, match="link 'link2'.*triangle inequality"):
        smcarm.robots.urdf.urdf_model(bad)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")   # the shipped arm and the built-in arms are consistent
        for name in ("planar2r-urdf", "ur5", "panda", "kinova"):
            smcarm.robots.urdf.urdf_model(name=name)

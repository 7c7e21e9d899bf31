"""Scenario files (scenarios/loader.py): the shipped files load, and every error path gives a
ScenarioError naming the source and the dotted field."""

from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest

import smcarm
from smcarm.scenarios import shipped_names, shipped_path

SRC = "case.toml"


@pytest.fixture(scope="module")
def case1_doc():
    with open(shipped_path("paper-case1"), "rb") as fh:
        return tomllib.load(fh)


@pytest.fixture
def doc(case1_doc):
    """A fresh mutable copy of the parsed paper-case1.toml."""
    return copy.deepcopy(case1_doc)


def _error(data, source=SRC):
    with pytest.raises(smcarm.ScenarioError) as ei:
        smcarm.scenarios_from_dict(data, source)
    return ei.value


def _assert_names(err, field, *words):
    s = str(err)
    assert SRC in s, s
    assert f"field '{field}'" in s, s
    assert err.field == field
    for w in words:
        assert w in s, s


def test_shipped_files_load():
    assert {"paper-case1", "paper-case2"} <= set(shipped_names())
    for case, scale, kp in [(1, 1.0, 500.0), (2, 0.7, 1000.0)]:
        scs = smcarm.paper_scenarios(case)
        assert [sc.law.key for sc in scs] == ["ctc", "smc", "nftsmc", "biftsmc"]
        assert all(sc.nominal_scale == scale and sc.name == f"paper-case{case}" for sc in scs)
        np.testing.assert_array_equal(scs[0].gains, [[kp, kp], [kp / 10, kp / 10]])
        assert scs[0].sim.t_end == 15.0 and scs[0].sim.dt == 1e-3 and scs[0].window == (1, 15)
        np.testing.assert_array_equal(scs[0].plant.friction.viscous, [-0.5, -0.5])
        np.testing.assert_array_equal(scs[0].plant.friction.sine, [-0.5, -0.1])
        np.testing.assert_allclose(scs[0].plant.disturbance(np.pi / 2), [3.0, 1.0], rtol=1e-15)
        np.testing.assert_allclose(scs[0].nominal.mass_matrix([0.1, 0.2]),
                                   scale * scs[0].plant.model.mass_matrix([0.1, 0.2]),
                                   rtol=1e-14)
    sc = smcarm.paper_scenario(1, "BIFTSMC")
    np.testing.assert_array_equal(sc.gains[4], [0.8, 0.8])


def test_from_dict_equals_file(doc):
    a = smcarm.scenarios_from_dict(doc, "x.toml")
    b = smcarm.paper_scenarios(1)
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa.gains, sb.gains)
        assert sa.sim == sb.sim


def test_unknown_top_level_key(doc):
    doc["bogus"] = 1
    _assert_names(_error(doc), "bogus", "unknown key")


def test_unknown_simulation_key(doc):
    doc["simulation"]["step"] = 0.001
    _assert_names(_error(doc), "simulation.step", "unknown key")


def test_wrong_type_for_dt(doc):
    doc["simulation"]["dt"] = "0.001"
    _assert_names(_error(doc), "simulation.dt", "expected a number", "str")


def test_kappa_out_of_range(doc):
    doc["controllers"]["biftsmc"]["kappa"] = 1.2
    _assert_names(_error(doc), "controllers.biftsmc.kappa", "(0, 1)", "1.2")


def test_negative_gain(doc):
    doc["controllers"]["smc"]["c"] = -5
    _assert_names(_error(doc), "controllers.smc.c", "-5")


def test_nftsmc_b2_out_of_range(doc):
    doc["controllers"]["nftsmc"]["b2"] = 2.5
    _assert_names(_error(doc), "controllers.nftsmc.b2", "(1, 2)", "2.5")


def test_gain_list_wrong_length(doc):
    doc["controllers"]["ctc"]["kp"] = [500, 500, 500]
    _assert_names(_error(doc), "controllers.ctc.kp", "list of 2 numbers")


def test_unknown_gain_name(doc):
    doc["controllers"]["ctc"]["ki"] = 1.0
    _assert_names(_error(doc), "controllers.ctc.ki", "unknown gain")


def test_unknown_controller(doc):
    doc["controllers"]["pid"] = {"kp": 1.0}
    _assert_names(_error(doc), "controllers.pid", "unknown controller", "'pid'")


def test_missing_reference(doc):
    del doc["reference"]
    _assert_names(_error(doc), "reference", "missing required table")


def test_unreachable_circle(doc):
    doc["reference"]["radius"] = 1.0
    err = _error(doc)
    assert err.field == "reference"
    assert "field 'reference'" in str(err) and "out of reach" in str(err)
    assert "at t = 0 s" in str(err)


@pytest.mark.parametrize("center, radius, words", [
    ([0.3, 0.15], 1.0, ("out of reach", "at t = ")),
    ([0.3, 0.0], 0.3 - 1e-13, ("singular", "at t = ")),
])
def test_reference_errors_from_dict_name_the_source(doc, center, radius, words):
    """Like every other error of scenarios_from_dict(data, source), a path error names the
    source. (Fails at the time of writing: the final reference.sample() check in
    scenarios_from_dict raises without the source; only load_scenarios adds it back.)"""
    doc["reference"]["center"] = center
    doc["reference"]["radius"] = radius
    _assert_names(_error(doc), "reference", *words)


def test_bad_elbow(doc):
    doc["reference"]["elbow"] = "left"
    _assert_names(_error(doc), "reference.elbow")


def test_window_outside_run(doc):
    doc["metrics"]["window"] = [1.0, 20.0]
    _assert_names(_error(doc), "metrics.window", "t_end = 15")
    doc["metrics"]["window"] = [-1.0, 10.0]
    _assert_names(_error(doc), "metrics.window")


def test_robot_parameter_and_disturbance_fields(doc):
    doc["robot"]["params"] = {"m1": -2.0}
    _assert_names(_error(doc), "robot.params.m1", "> 0")
    bad = copy.deepcopy(doc)
    del bad["robot"]["params"]
    bad["plant"]["disturbance"]["sine"][0]["amp"] = 1.0
    _assert_names(_error(bad), "plant.disturbance.sine[0].amp", "unknown key")


def _write(tmp_path, text, name="case.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_file_errors_name_the_file(tmp_path):
    """Through load_scenarios the source is the file path (mutated copy of the shipped text)."""
    text = shipped_path("paper-case1").read_text(encoding="utf-8")
    assert "kappa = 0.8" in text
    p = _write(tmp_path, text.replace("kappa = 0.8", "kappa = 1.2"))
    with pytest.raises(smcarm.ScenarioError) as ei:
        smcarm.load_scenarios(p)
    assert str(p) in str(ei.value) and "controllers.biftsmc.kappa" in str(ei.value)
    # unreachable circle: the reference's error gains the file name too
    p = _write(tmp_path, text.replace("radius = 0.05", "radius = 1.0"), "far.toml")
    with pytest.raises(smcarm.ScenarioError) as ei:
        smcarm.load_scenarios(p)
    assert str(p) in str(ei.value) and "field 'reference'" in str(ei.value)
    assert "at t = " in str(ei.value)
    ok = smcarm.load_scenarios(_write(tmp_path, text, "ok.toml"))
    assert len(ok) == 4 and ok[0].source == str(tmp_path / "ok.toml")


def test_toml_syntax_error(tmp_path):
    p = _write(tmp_path, "name = \"x\"\n[simulation\ndt = 0.001\n")
    with pytest.raises(smcarm.ScenarioError) as ei:
        smcarm.load_scenarios(p)
    assert str(p) in str(ei.value) and "TOML syntax error" in str(ei.value)


def test_missing_file(tmp_path):
    p = tmp_path / "nope.toml"
    with pytest.raises(smcarm.ScenarioError) as ei:
        smcarm.load_scenarios(p)
    assert str(p) in str(ei.value) and "file not found" in str(ei.value)


def test_unknown_shipped_and_paper_case():
    with pytest.raises(smcarm.ScenarioError, match="no shipped scenario"):
        shipped_path("paper-case9")
    with pytest.raises(smcarm.ScenarioError, match="cases 1 and 2"):
        smcarm.paper_scenarios(3)
    with pytest.raises(smcarm.ScenarioError, match="unknown controller"):
        smcarm.paper_scenario(1, "pid")

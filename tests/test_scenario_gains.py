"""A scenario holds its gains once: every documented way to set them gives a scenario whose
written ``scenario.toml`` runs again to the same metrics, bit for bit; an inconsistent one is
refused with one clear line."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

import smcarm
from conftest import same_metrics
from short_cases import short_case
from smcarm.errors import ScenarioError
from smcarm.laws import get_law
from smcarm.scenario import load_scenarios
from smcarm.scenario.writer import scenario_toml


@pytest.fixture(scope="module")
def case1():
    """Paper case 1, 0.3 s (window [0.1, 0.3] s): by law key."""
    scs = {sc.law.key: sc.with_sim(t_end=0.3, window=(0.1, 0.3))
           for sc in smcarm.paper_scenarios(1)}
    return scs


def _reruns(sc, tmp_path):
    """Run ``sc``, write its scenario.toml, load and run that: the same gains and metrics."""
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_toml([sc], folder=tmp_path))
    (back,) = load_scenarios(path)
    assert back.law.key == sc.law.key
    np.testing.assert_array_equal(back.gains, sc.gains)
    assert back.gains_input == sc.gains_input
    assert same_metrics(smcarm.simulate(back).metrics(), smcarm.simulate(sc).metrics())
    return back


def test_with_gains_keeps_every_other_gain(case1, tmp_path):
    sc = case1["biftsmc"].with_gains(e_floor=2e-6)  # a gain with a default, changed
    sc = sc.with_gains(alpha1=12.0)
    assert sc.gains_input["e_floor"] == 2e-6 and sc.gains_input["alpha1"] == 12.0
    assert sc.gains_input["xi1"] == 40.0
    back = _reruns(sc, tmp_path)
    assert back.gains_input["e_floor"] == 2e-6


def test_with_law_writes_the_new_laws_gains(case1, tmp_path):
    sc = case1["ctc"].with_law("smc", c=5, Xi=9.0, nu=[0.1, 0.2])
    assert sc.gains_input == {"c": 5.0, "Xi": 9.0, "nu": [0.1, 0.2]}
    _reruns(sc, tmp_path)


@pytest.mark.parametrize("form", ["mapping", "array"])
def test_replace_with_law_and_gains(case1, tmp_path, form):
    law = get_law("nftsmc")
    g = {"a1": 10, "a2": 1.5, "b1": 1.7, "b2": 5 / 3, "Xi": 8.0, "nu": 0.1}
    gains = g if form == "mapping" else law.pack(g, 2)
    sc = dataclasses.replace(case1["smc"], law=law, gains=gains)
    assert sc.gains_input["Xi"] == 8.0 and sc.gains_input["de_floor"] == 0.0  # default filled in
    back = _reruns(sc, tmp_path)
    # and from the written record, a replace of another field keeps the gains
    assert dataclasses.replace(back, name="x").gains_input == sc.gains_input


def test_tuning_starts_from_the_scenarios_gains(tmp_path):
    from smcarm.studies.tuning import Problem

    path = short_case(tmp_path)
    prob = Problem(path, "biftsmc", budget={"tau_max": 200.0})
    gains = prob.gains({"alpha1": 11.0})
    assert gains == {**prob.base.gains_input, "alpha1": 11.0}  # the file's gains, one changed
    sc = prob.base.with_gains(**gains).with_sim(t_end=0.3, window=(0.1, 0.3))
    _reruns(sc, tmp_path)


def test_gains_input_is_derived_and_complete(case1):
    sc = case1["biftsmc"]
    law = sc.law
    assert list(sc.gains_input) == list(law.gain_names)  # defaults included, in row order
    np.testing.assert_array_equal(law.pack(sc.gains_input, sc.n), sc.gains)
    with pytest.raises(AttributeError):
        sc.gains_input = {}  # noqa: B018 - derived, not a field of its own


def test_inconsistent_gains_are_refused(case1):
    smc = case1["smc"]
    with pytest.raises(ScenarioError, match="packed for law 'smc'") as ei:
        dataclasses.replace(smc, law=get_law("ctc"))  # the SMC gains kept under CTC
    assert ei.value.field == "laws.ctc" and "\n" not in str(ei.value)
    with pytest.raises(ScenarioError, match="packed for law 'smc'"):  # also in a worker
        dataclasses.replace(pickle.loads(pickle.dumps(smc)), law=get_law("ctc"))
    with pytest.raises(ScenarioError, match=r"shape \(2, 2\)"):
        dataclasses.replace(case1["ctc"], gains=np.ones((3, 2)))
    with pytest.raises(ScenarioError, match="laws.ctc.kd"):
        dataclasses.replace(case1["ctc"], gains=np.array([[500.0, 500.0], [-1.0, 50.0]]))
    bif = case1["biftsmc"]
    bad = bif.gains.copy()
    bad[-1] += 1.0  # a derived row that does not follow from the gains
    with pytest.raises(ScenarioError, match="derived rows"):
        dataclasses.replace(bif, gains=bad)
    with pytest.raises(ScenarioError, match="laws.ctc.kq"):
        case1["ctc"].with_gains(kq=1.0)


def test_a_variant_of_the_law_keeps_its_gains(case1):
    """Same gains by name (the law with other kernels): the array is kept, checked."""
    sc = case1["ctc"]
    alt = dataclasses.replace(sc.law, key="ctc_variant")
    got = dataclasses.replace(sc, law=alt)
    np.testing.assert_array_equal(got.gains, sc.gains)

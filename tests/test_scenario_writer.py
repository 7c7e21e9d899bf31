"""scenario.toml: the resolved scenario written back as TOML runs to the same numbers."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest

import smcarm
from smcarm.scenario import scenarios_from_dict, shipped_names, shipped_path
from smcarm.scenario.writer import dumps, scenario_document, scenario_toml
from smcarm.studies.compare import realistic_scenario


def _short(scs, t_end):
    return [dataclasses.replace(sc.with_sim(t_end=t_end), window=(0.0, t_end)) for sc in scs]


def _reload(scs, random=None):
    return scenarios_from_dict(tomllib.loads(scenario_toml(scs, random)), "scenario.toml")


@pytest.mark.parametrize("name", shipped_names())
def test_dumps_round_trips_every_shipped_file(name):
    doc = tomllib.loads(shipped_path(name).read_text())
    assert tomllib.loads(dumps(doc)) == doc


def test_dumps_strings_keys_and_special_floats():
    doc = {"a b": 'q"uo\\te\n\tü', "x": [1, 2.5, -0.0, 1e-300, 1.7976931348623157e308],
           "inf": [math.inf, -math.inf], "t": {"u": {"v": True}},
           "random": {"nominal.scale": {"dist": "uniform", "low": 0.5, "high": [0.9, 1]}},
           "arr": [{"k": 1}, {"k": 2, "sub": {"z": "1"}}], "empty": {}}
    back = tomllib.loads(dumps(doc, "header\nline 2"))
    assert back == doc
    assert math.copysign(1, back["x"][2]) == -1.0


@pytest.mark.parametrize("name,t_end", [("paper-case1", 1.0), ("ur5-circle", 0.3),
                                        ("panda-joint-sine", 0.3)])
def test_resolved_scenario_gives_the_same_metrics(name, t_end):
    if name != "paper-case1":
        pytest.importorskip("pinocchio")
    scs = _short(smcarm.load_scenarios(shipped_path(name)), t_end)
    again = _reload(scs)
    assert [s.law.key for s in again] == [s.law.key for s in scs]
    for a, b in zip(scs, again, strict=True):
        assert np.array_equal(a.nominal.params, b.nominal.params)  # the drawn link error too
        assert np.array_equal(a.gains, b.gains)
        ma, mb = smcarm.simulate(a).metrics(), smcarm.simulate(b).metrics()
        assert ma.keys() == mb.keys()
        for k in ma:
            assert mb[k] == pytest.approx(ma[k], rel=1e-12, abs=0, nan_ok=True), (a.law.key, k)


def test_resolved_document_is_explicit_and_stable():
    """Defaults are written out, and writing the reloaded scenarios gives the same text."""
    scs = smcarm.load_scenarios(shipped_path("ur5-circle"))
    doc = scenario_document(scs)
    assert "link_spread" not in doc["nominal"] and len(doc["nominal"]["link_scale"]) == 6
    assert doc["simulation"]["method"] == "dp5" and "control_period" in doc["simulation"]
    assert doc["plant"]["disturbance"]["step"][0]["time"] == 5.0
    assert doc["laws"]["biftsmc"]["e_floor"] == 1e-6  # a default made explicit
    assert scenario_toml(_reload(scs)).split("\n", 2)[2] == scenario_toml(scs).split("\n", 2)[2]


def test_deployment_and_random_tables_round_trip(case1_scenarios):
    real = _short([realistic_scenario(case1_scenarios["biftsmc"])], 0.2)
    (back,) = _reload(real)
    for f in dataclasses.fields(real[0].deployment):
        a, b = getattr(real[0].deployment, f.name), getattr(back.deployment, f.name)
        if isinstance(a, str):
            assert a == b, f.name
        else:  # a number given for every joint is read back as the per-joint list
            assert np.array_equal(np.broadcast_to(a, np.shape(b)), b), f.name
    assert back.sim == real[0].sim
    ma, mb = smcarm.simulate(real[0]).metrics(), smcarm.simulate(back).metrics()
    assert all(mb[k] == pytest.approx(ma[k], rel=1e-12, abs=0, nan_ok=True) for k in ma)
    rnd = tomllib.loads(shipped_path("paper-case2-montecarlo").read_text())["random"]
    scs = smcarm.load_scenarios(shipped_path("paper-case2-montecarlo"))
    assert tomllib.loads(scenario_toml(scs, rnd))["random"] == rnd

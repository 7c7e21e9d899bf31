"""Scenario files (scenarios/loader.py): the shipped files load, and every error path gives a
ScenarioError naming the source and the dotted field."""

from __future__ import annotations

import copy
import time
import tomllib

import numpy as np
import pytest

import smcarm
from smcarm.scenario import shipped_names, shipped_path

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
    doc["laws"]["biftsmc"]["kappa"] = 1.2
    _assert_names(_error(doc), "laws.biftsmc.kappa", "(0, 1)", "1.2")


def test_negative_gain(doc):
    doc["laws"]["smc"]["c"] = -5
    _assert_names(_error(doc), "laws.smc.c", "-5")


def test_nftsmc_b2_out_of_range(doc):
    doc["laws"]["nftsmc"]["b2"] = 2.5
    _assert_names(_error(doc), "laws.nftsmc.b2", "(1, 2)", "2.5")


def test_gain_list_wrong_length(doc):
    doc["laws"]["ctc"]["kp"] = [500, 500, 500]
    _assert_names(_error(doc), "laws.ctc.kp", "list of 2 numbers")


def test_unknown_gain_name(doc):
    doc["laws"]["ctc"]["ki"] = 1.0
    _assert_names(_error(doc), "laws.ctc.ki", "unknown gain")


def test_unknown_controller(doc):
    doc["laws"]["lqr"] = {"kp": 1.0}
    _assert_names(_error(doc), "laws.lqr", "unknown controller", "'lqr'")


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
    assert str(p) in str(ei.value) and "laws.biftsmc.kappa" in str(ei.value)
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
        smcarm.paper_scenario(1, "lqr")


def test_robot_limits_metrics_thresholds_and_saturate(doc):
    doc["robot"]["torque_limit"] = [50, 20]
    doc["robot"]["velocity_limit"] = 4
    doc["metrics"]["lost_joint"] = 0.02
    doc["metrics"]["lost_task"] = 0.01
    doc["simulation"]["saturate"] = True
    sc = smcarm.scenarios_from_dict(doc, SRC)[0]
    np.testing.assert_array_equal(sc.plant.model.torque_limit, [50.0, 20.0])
    np.testing.assert_array_equal(sc.nominal.velocity_limit, [4.0, 4.0])
    assert sc.lost == (0.02, 0.01) and sc.sim.saturate is True


@pytest.mark.parametrize("path,value,field,words", [
    (("robot", "torque_limit"), [50, -1], "robot.torque_limit", ("> 0", "-1.0")),
    (("robot", "velocity_limit"), [1, 2, 3], "robot.velocity_limit", ("list of 2",)),
    (("metrics", "lost_joint"), 0, "metrics.lost_joint", ("> 0",)),
    (("simulation", "saturate"), "yes", "simulation.saturate", ("true or false",)),
    (("simulation", "saturate"), True, "simulation.saturate", ("torque limits",)),
])
def test_limit_and_status_fields_are_checked(doc, path, value, field, words):
    doc[path[0]][path[1]] = value
    _assert_names(_error(doc), field, *words)


def test_default_lost_thresholds(doc):
    from smcarm.analysis.metrics import DEFAULT_LOST

    assert smcarm.scenarios_from_dict(doc, SRC)[0].lost == DEFAULT_LOST == (0.1, 0.05)


# ---- checks before any work (issue 7, section 3) ---------------------------------------------

def _case1_text(**sim) -> str:
    """paper-case1.toml with [simulation] keys replaced (and the [metrics] table dropped when
    ``window=None``)."""
    text = shipped_path("paper-case1").read_text(encoding="utf-8")
    head, rest = text.split("[simulation]", 1)
    rest = rest.split("\n[", 1)[1]
    window = sim.pop("window", [1.0, 15.0])
    body = "".join(f"{k} = {v}\n" for k, v in {"t_end": 15.0, "dt": 0.001, **sim}.items())
    out = head + "[simulation]\n" + body + "\n[" + rest
    if window is None:
        out = out.replace("[metrics]\nwindow = [1.0, 15.0]", "")
        assert "[metrics]" not in out.split("# Eq. (51)")[0]
    else:
        out = out.replace("window = [1.0, 15.0]", f"window = {window}")
    return out


def _load_error(tmp_path, text, name="case.toml") -> smcarm.ScenarioError:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    with pytest.raises(smcarm.ScenarioError) as ei:
        smcarm.load_scenarios(p)
    assert str(p) in str(ei.value)
    return ei.value


@pytest.mark.parametrize("sim,field,words", [
    ({"t_end": 1.0005}, "simulation.t_end", ["whole number of steps", "1000.5 steps"]),
    ({"t_end": 0.05, "dt": 0.1, "window": [0.0, 0.05]}, "simulation.dt", ["longer than t_end"]),
    ({"control_period": 0.0005}, "simulation.control_period", ["shorter than dt"]),
    ({"control_period": 0.0015}, "simulation.control_period", ["not a whole multiple"]),
    ({"control_period": 16.0}, "simulation.control_period", ["longer than t_end"]),
    ({"t_end": 1e9}, "simulation", ["would need", "GiB", "limit is 4 GiB"]),
    ({"dt": 1e-300}, "simulation", ["would need", "GiB"]),
    ({"t_end": 1e308}, "simulation", ["would need more than 1e308 GiB"]),
])
def test_timing_and_size_checked_in_the_loader(tmp_path, sim, field, words):
    err = _load_error(tmp_path, _case1_text(**sim))
    assert err.field == field, str(err)
    for w in words:
        assert w in str(err), str(err)


def test_run_size_estimate_is_the_documented_formula():
    from smcarm.scenario.core import MAX_RUN_BYTES

    sc = smcarm.paper_scenario(1, "biftsmc")
    steps = 15000 + 1
    n, nz, stages = 2, 6, 6
    assert sc.record_bytes() == pytest.approx(steps * (4 * n + nz) * 8 + steps * stages * 4 * n * 8)
    assert MAX_RUN_BYTES == 4 * 2 ** 30
    # just under and just over the cap: dt chosen so that the bytes straddle 4 GiB
    per_step = (4 * n + nz) * 8 + stages * 4 * n * 8
    big = sc.with_sim(t_end=1.0, dt=1.0 / (MAX_RUN_BYTES // per_step + 100))
    with pytest.raises(smcarm.ScenarioError, match="would need"):
        big.check()
    with pytest.raises(smcarm.ScenarioError, match="would need"):
        smcarm.simulate(big)  # refused before a byte is allocated
    sc.with_sim(t_end=1.0, dt=1.0 / (MAX_RUN_BYTES // per_step - 100)).check()


def test_default_window_follows_the_duration(tmp_path):
    from smcarm.scenario.loader import default_window

    for t_end, want in [(15.0, (1.0, 15.0)), (10.0, (10.0 / 15.0, 10.0)), (20.0, (1.0, 20.0))]:
        p = tmp_path / f"w{t_end:g}.toml"
        p.write_text(_case1_text(t_end=t_end, window=None), encoding="utf-8")
        scs = smcarm.load_scenarios(p)
        assert scs[0].window == pytest.approx(want)
        assert tuple(default_window(t_end)) == pytest.approx(want)


def test_shipped_files_keep_the_paper_window():
    """Every shipped file writes its window; all are the paper's [1, 15] s over 15 s runs, which
    the default also gives, so their metrics do not depend on the default."""
    from smcarm.scenario.loader import _read_toml, default_window

    for name in shipped_names():
        doc = _read_toml(shipped_path(name), name)
        assert doc["metrics"]["window"] == [1.0, 15.0], name
        assert default_window(doc["simulation"]["t_end"]) == [1.0, 15.0], name


def test_window_needs_two_samples(tmp_path):
    err = _load_error(tmp_path, _case1_text(window=[1.0, 1.0005]))
    assert err.field == "metrics.window" and "at least one step" in str(err)


def test_hostile_files_are_one_error_naming_the_file(tmp_path):
    cases = {
        "binary.toml": (b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", "not a UTF-8 text file"),
        "nul.toml": (b'name = "x"\x00\n', "NUL byte"),
        "latin1.toml": ('name = "caf\u00e9"\n'.encode("latin-1"), "byte 0xe9 at offset 11"),
        "deep_arrays.toml": (("a = " + "[" * 50_000 + "]" * 50_000).encode(), "nested too"),
        "deep_tables.toml": (("a = " + "{b = " * 50_000 + "1" + "}" * 50_000).encode(),
                             "nested too"),
        "deep_keys.toml": (("a" + ".a" * 50_000 + " = 1\n").encode(), "more than 16 levels"),
        "deep_header.toml": (("[" + ".".join(["t"] * 400_000) + "]\n").encode(),
                             "more than 16 levels"),
        "bigint.toml": (b"[simulation]\nt_end = " + b"9" * 400 + b"\n",
                        "integer too large (400 digits)"),
        "hugeint.toml": (b"[simulation]\nt_end = " + b"9" * 5000 + b"\n", "cannot be read"),
        "big.toml": (b"#" * (2 ** 20) + b"\n", "limited to 1048576 bytes"),
        "deep20.toml": (("a = " + "[" * 20 + "]" * 20).encode(), "nested more than 16"),
    }
    for name, (data, words) in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        start = time.monotonic()
        with pytest.raises(smcarm.ScenarioError) as ei:
            smcarm.load_scenarios(p)
        assert time.monotonic() - start < 5.0, name  # bounded time, whatever the input
        s = str(ei.value)
        assert s.startswith(str(p)) and words in s and "\n" not in s, (name, s)
    with pytest.raises(smcarm.ScenarioError, match="integer too large") as ei:
        smcarm.load_scenarios(tmp_path / "bigint.toml")
    assert ei.value.field == "simulation.t_end"


def test_devices_fifos_and_folders_are_not_read(tmp_path):
    import os

    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)  # opening it for reading would block: it must be refused before that
    for p, words in [("/dev/zero", "not a regular file"), (fifo, "not a regular file"),
                     (tmp_path, "is a directory")]:
        with pytest.raises(smcarm.ScenarioError, match=words) as ei:
            smcarm.load_scenarios(p)
        assert str(p) in str(ei.value)


def test_file_cap_is_exact(tmp_path):
    from smcarm.scenario.loader import MAX_FILE_BYTES

    text = shipped_path("paper-case1").read_text(encoding="utf-8")
    p = tmp_path / "padded.toml"
    p.write_text(text + "#" * (MAX_FILE_BYTES - len(text.encode()) - 1) + "\n", encoding="utf-8")
    assert p.stat().st_size == MAX_FILE_BYTES
    assert len(smcarm.load_scenarios(p)) == 4
    p.write_text(text + "#" * (MAX_FILE_BYTES - len(text.encode())) + "\n", encoding="utf-8")
    with pytest.raises(smcarm.ScenarioError, match="limited to"):
        smcarm.load_scenarios(p)


def test_overflowing_reference_is_one_error(doc):
    doc["reference"]["omega"] = 1e200
    err = _error(doc)
    _assert_names(err, "reference", "overflows")


def test_messages_name_whole_fields_with_plain_numbers_and_suggestions(doc):
    bad = copy.deepcopy(doc)
    bad["simulation"]["t_ned"] = 2.0
    _assert_names(_error(bad), "simulation.t_ned", "did you mean 't_end'?")
    bad = copy.deepcopy(doc)
    bad["simulation"]["method"] = "dp4"
    _assert_names(_error(bad), "simulation.method", "did you mean 'dp5'?")
    bad = copy.deepcopy(doc)
    bad["robot"]["params"] = {"lc3": 1.0}
    _assert_names(_error(bad), "robot.params.lc3", "unknown planar2r parameter", "did you mean")
    bad = copy.deepcopy(doc)
    bad["laws"]["biftsmc"]["kapa"] = 0.5
    _assert_names(_error(bad), "laws.biftsmc.kapa", "did you mean 'kappa'?")
    bad = copy.deepcopy(doc)
    bad["laws"]["biftsmk"] = bad["laws"].pop("biftsmc")
    _assert_names(_error(bad), "laws.biftsmk", "did you mean 'biftsmc'?")
    bad = copy.deepcopy(doc)
    bad["deployment"] = {"torque_limit": [1.0, -2.5]}
    bad["simulation"]["control_period"] = 0.001
    err = _error(bad)
    _assert_names(err, "deployment.torque_limit", "got [1, -2.5]")
    assert "np." not in str(err) and "float64" not in str(err)
    bad = copy.deepcopy(doc)
    bad["laws"]["smc"]["c"] = [1.0, 2.0, 3.0]
    err = _error(bad)
    _assert_names(err, "laws.smc.c", "got [1, 2, 3]")


def test_show_and_suggest_are_plain():
    from smcarm.errors import show, suggest

    assert show([np.float64(1.5), np.int64(2)]) == "[1.5, 2]"
    assert show(np.array([0.25, 3.0])) == "[0.25, 3]"
    assert len(show(list(range(10_000)))) < 80
    nested: list = []
    for _ in range(10_000):
        nested = [nested]
    assert len(show(nested)) < 80  # bounded depth: no recursion error
    assert suggest("ur5-circel", ["ur5-circle", "paper-case1"]) == " (did you mean 'ur5-circle'?)"
    assert suggest("zzz", ["ur5-circle"]) == ""


def test_load_scenarios_accepts_shipped_names(tmp_path, monkeypatch):
    by_name = smcarm.load_scenarios("paper-case1")
    by_path = smcarm.load_scenarios(shipped_path("paper-case1"))
    assert [s.law.key for s in by_name] == [s.law.key for s in by_path]
    assert smcarm.load_scenarios("paper-case1.toml")[0].source == by_path[0].source
    with pytest.raises(smcarm.ScenarioError, match="did you mean 'paper-case1'"):
        smcarm.load_scenarios("paper-cse1")
    # a file of that name in the working folder wins over the shipped one
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper-case1.toml").write_text(
        shipped_path("paper-case1").read_text().replace("kappa = 0.8", "kappa = 0.7"))
    assert smcarm.load_scenarios("paper-case1.toml")[3].gains_input["kappa"] == 0.7


def test_compact_reprs():
    sc = smcarm.paper_scenario(2, "biftsmc")
    for obj, words in [(sc, ["paper-case2", "BIFTSMC", "nominal_scale=0.7", "window=[1, 15]"]),
                       (sc.plant.model, ["planar2r", "n=2"]),
                       (smcarm.LAWS, ["laws: ctc,", "biftsmc"]),
                       (sc.law, ["biftsmc", "kappa"])]:
        r = repr(obj)
        assert "\n" not in r and len(r) <= 200 and "Dispatcher" not in r, r
        for w in words:
            assert w in r, r
    from collections.abc import Mapping

    assert isinstance(smcarm.LAWS, Mapping)


def test_old_spelling_controllers_tables_still_load(doc, tmp_path):
    """``[controllers.*]``, the 0.2 spelling of ``[laws.*]``: read as before, its fields named
    the way the file writes them, one deprecation notice per file read."""
    text = shipped_path("paper-case1").read_text().replace("[laws.", "[controllers.")
    p = tmp_path / "old.toml"
    p.write_text(text)
    with pytest.warns(smcarm.errors.DeprecatedSpelling, match=r"\[controllers.<key>\]"):
        old = smcarm.load_scenarios(p)
    new = smcarm.paper_scenarios(1)
    assert [sc.law.key for sc in old] == [sc.law.key for sc in new]
    for a, b in zip(old, new, strict=True):
        np.testing.assert_array_equal(a.gains, b.gains)
    doc["controllers"] = doc.pop("laws")
    doc["controllers"]["biftsmc"]["kappa"] = 1.2
    _assert_names(_error(doc), "controllers.biftsmc.kappa", "(0, 1)", "1.2")
    doc["controllers"]["biftsmc"]["kappa"] = 0.5
    doc["controllers"]["lqr"] = {"kp": 1.0}
    _assert_names(_error(doc), "controllers.lqr", "'lqr'")


def test_laws_and_controllers_tables_together_are_refused(doc):
    doc["controllers"] = {"ctc": dict(doc["laws"]["ctc"])}
    err = _error(doc)
    _assert_names(err, "controllers", "[laws.<key>]", "both")
    assert "\n" not in str(err)


def test_a_later_check_names_the_field_as_the_file_spells_it(doc):
    """The law's first-run check and TDC's delay check name ``laws.<key>``; an old-spelling
    file reads ``controllers.<key>`` in the same message."""
    doc["simulation"]["control_period"] = 1e-3
    doc["laws"] = {"tdc": {"mbar": 0.4, "kp": 400.0, "kd": 40.0, "L": 1e-4}}
    _assert_names(_error(doc), "laws.tdc.L")
    doc["controllers"] = doc.pop("laws")
    _assert_names(_error(doc), "controllers.tdc.L")

"""The law registry: built-in laws, register_law, entry-point plugins, named gain rows."""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import smcarm
from smcarm.errors import ScenarioError
from smcarm.laws import get_law, register_law, smc
from smcarm.laws.base import ControlLaw, Param, gain_rows, no_states

ROOT = Path(__file__).resolve().parents[1]
BUILTIN_MODULES = ["ctc", "smc", "nftsmc", "biftsmc", "asmc", "abiftsmc", "pid", "stsmc",
                   "pdg"]


@pytest.mark.parametrize("mod", BUILTIN_MODULES)
def test_law_modules_read_gains_and_states_by_name(mod):
    """No raw row index in a law module; every named row constant is its declared row."""
    m = importlib.import_module(f"smcarm.laws.{mod}")
    src = Path(m.__file__).read_text(encoding="utf-8")
    assert not re.search(r"\b[gzw]\[\s*\d", src), "raw index into g, z or w"
    assert not re.search(r"\b[zw]\[\s*\d*\s*\*?\s*n\s*\+", src), "raw block offset into z or w"
    law = m.LAW
    for k, name in enumerate(law.rows):
        assert getattr(m, name.upper()) == k == law.row(name)


def test_gain_rows_rejects_a_mismatched_unpacking():
    with pytest.raises(ValueError):
        a, b = gain_rows((Param("a", "a"),))  # noqa: F841


@pytest.fixture(autouse=True)
def _registry_restored():
    """Laws a test registers stay in this module: other tests list the registry's laws."""
    smcarm.laws.registry.REGISTRY._load_plugins()  # plugins in the snapshot, loaded once
    saved = dict(smcarm.laws.registry.REGISTRY._laws)
    modules = list(smcarm.laws.registry.REGISTRY.runtime_modules)
    yield
    smcarm.laws.registry.REGISTRY._laws.clear()
    smcarm.laws.registry.REGISTRY._laws.update(saved)
    smcarm.laws.registry.REGISTRY.runtime_modules[:] = modules


def _toy(key="toylaw"):
    params = (Param("k", "gain"),)
    return ControlLaw(key, "TOY", params, (), smcarm.laws.registry.ctc.torque, no_states)


def test_register_law_makes_a_law_visible_by_name_and_keeps_builtins():
    law = register_law(_toy())
    assert get_law("TOYLAW") is law and law.origin == "smcarm.laws.ctc"
    with pytest.raises(ValueError, match="clashes"):
        register_law(ControlLaw("ctc", "X", (), (), smc.torque, no_states))
    assert get_law("ctc").origin == "smcarm"


def test_a_label_maps_back_to_its_law():
    """``law_of_label``: the law of a display label (what CSVs of earlier versions named a
    law by), a label that is not its key in capitals included; None for no law's label."""
    from smcarm.laws import REGISTRY
    from smcarm.laws.registry import law_of_label

    for key, law in list(REGISTRY.items()):
        assert law_of_label(law.label) is law, key
    assert law_of_label("TS-CTC").key == "tsctc" and law_of_label("PD+G").key == "pdg"
    assert law_of_label("BIFTSMC+ESO").key == "biftsmc+eso"  # composed on demand
    assert law_of_label("ctc") is None  # a key is not a label
    assert law_of_label("NOSUCHLAW") is None


def test_unknown_law_suggests_the_nearest_name():
    with pytest.raises(ScenarioError, match="did you mean 'biftsmc'"):
        get_law("bifsmc")


def _fake_dist(site: Path, name: str, entry: str) -> None:
    """What pip leaves behind for a distribution declaring one smcarm.laws entry point."""
    info = site / f"{name}-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[smcarm.laws]\n{entry}\n")


def _run(args, site, tmp_path, timeout=600):
    # the session's compile cache (conftest): loops of the built-in laws are compiled once
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT / "src")])}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=timeout)


def test_a_broken_plugin_is_reported_not_fatal(tmp_path):
    site = tmp_path / "site"
    _fake_dist(site, "broken_plugin", "nolaw = no_such_module_xyz:LAW")
    p = _run(["-c", "import smcarm; from smcarm.laws import REGISTRY, get_law\n"
              "print(sorted(REGISTRY)); print(REGISTRY.failures['nolaw'])\n"
              "get_law('nolaw')"], site, tmp_path)
    assert "'biftsmc'" in p.stdout and "broken_plugin" in p.stdout
    assert "could not be loaded" in p.stderr and "ModuleNotFoundError" in p.stderr


@pytest.mark.slow  # two subprocess runs of 15 s and a campaign (the plugin: conftest.sta_site)
def test_installed_plugin_runs_through_the_cli_and_a_two_worker_campaign(sta_site, tmp_path):
    scen = ROOT / "examples" / "sta-plugin" / "sta-case1.toml"
    p = _run(["-m", "smcarm.cli", "laws"], sta_site, tmp_path)
    assert p.returncode == 0 and re.search(r"^sta\b.*smcarm-sta", p.stdout, re.M), p.stdout
    p = _run(["-m", "smcarm.cli", "run", str(scen), "--out", str(tmp_path / "run"), "--quiet"],
             sta_site, tmp_path)
    assert p.returncode == 0, p.stderr
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    sta = next(r for r in rows if r.startswith("sta,STA,"))
    e1 = float(sta.split(",")[rows[0].split(",").index("e_x")])
    assert 0 < e1 < 1e-4  # super-twisting tracks case 1 (2.7e-6 rad measured)
    p = _run(["-m", "smcarm.cli", "montecarlo", str(scen), "--runs", "4", "--workers", "2",
              "--laws", "sta", "--out", str(tmp_path / "mc"), "--quiet"],
             sta_site, tmp_path)
    assert p.returncode == 0, p.stderr
    runs = (tmp_path / "mc" / "runs.csv").read_text().splitlines()
    assert len(runs) == 5 and all(",sta,STA,ok," in r for r in runs[1:])


# ---- plugin modules: --plugin and SMCARM_PLUGINS -----------------------------------------------

_PLUGIN = '''"""A law registered from Python at import: CTC's kernels under the key {key!r}."""
import dataclasses

import smcarm
from smcarm.laws import ctc

smcarm.register_law(dataclasses.replace(ctc.LAW, key={key!r}, label={label!r}))
'''


def _plugin(folder: Path, name: str, key: str) -> Path:
    folder.mkdir(exist_ok=True)
    p = folder / f"{name}.py"
    p.write_text(_PLUGIN.format(key=key, label=key.upper()))
    return p


def _with_law(text: str, key: str, t_end: float = 1.0) -> str:
    """A shipped scenario shortened to ``t_end`` with ``key`` (CTC's gains) for its CTC."""
    return (text.replace("[laws.ctc]", f"[laws.{key}]")
            .replace("t_end = 15.0", f"t_end = {t_end}")
            .replace("window = [1.0, 15.0]", f"window = [0.5, {t_end}]"))


def test_a_plugin_file_makes_its_law_visible_to_every_command(tmp_path, capsys, monkeypatch):
    """``--plugin FILE.py`` on controllers, run and tune (in process); the law is unknown
    without it, and the caller's environment is left as it was."""
    from smcarm.cli import main
    from smcarm.scenario import shipped_path

    monkeypatch.delenv("SMCARM_PLUGINS", raising=False)
    plug = _plugin(tmp_path, "pdsat_plugin_file", "pdsat1")
    assert main(["laws", "pdsat1"]) == 2
    assert "unknown controller 'pdsat1'" in capsys.readouterr().err
    assert main(["laws", "pdsat1", "--plugin", str(plug)]) == 0
    assert re.search(r"^pdsat1 \(PDSAT1,", capsys.readouterr().out, re.M)
    assert "SMCARM_PLUGINS" not in os.environ
    scen = tmp_path / "s.toml"
    scen.write_text(_with_law(shipped_path("paper-case1").read_text(), "pdsat1"))
    assert main(["run", str(scen), "--out", str(tmp_path / "run"), "--quiet", "--laws",
                 "pdsat1", "--plugin", str(plug)]) == 0
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("pdsat1,PDSAT1,ok,"), rows
    pytest.importorskip("optuna")
    assert main(["tune", str(scen), "--law", "pdsat1", "--trials", "2", "--out",
                 str(tmp_path / "tune"), "--quiet", "--plugin", str(plug)]) == 0
    assert "PDSAT1: best trial" in capsys.readouterr().out


@pytest.mark.parametrize("how", ["--plugin", "SMCARM_PLUGINS"])
def test_a_bad_plugin_is_one_line_naming_it(tmp_path, capsys, monkeypatch, how):
    from smcarm.cli import main

    (tmp_path / "syntax_plug.py").write_text("def (:\n")
    (tmp_path / "raises_plug.py").write_text("raise RuntimeError('no robot here\\nsecond')\n")
    empty = f"empty_plug_{how.strip('-').lower()}"  # a name of its own: modules stay imported
    (tmp_path / f"{empty}.py").write_text("x = 1\n")
    (tmp_path / "bad-name.py").write_text("x = 1\n")
    (tmp_path / "json.py").write_text("x = 1\n")
    cases = {"no_such_module_xyz": "cannot import it (ModuleNotFoundError",
             str(tmp_path / "missing.py"): "file not found",
             str(tmp_path / "syntax_plug.py"): "cannot import it (SyntaxError",
             str(tmp_path / "raises_plug.py"): "cannot import it (RuntimeError: no robot here)",
             str(tmp_path / f"{empty}.py"): "registered no law",
             str(tmp_path / "bad-name.py"): "the file's name 'bad-name' is not a Python module",
             str(tmp_path / "json.py"): "its name 'json' is already the module",
             "a b": "expected a module name"}
    for spec, msg in cases.items():
        if how == "--plugin":
            args = ["laws", "--plugin", spec]
        else:
            monkeypatch.setenv("SMCARM_PLUGINS", spec)
            args = ["laws"]
        assert main(args) == 2, spec
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err, err
        assert f"field '{how}': plugin {spec!r}: {msg}" in err, err


@pytest.mark.slow  # a two-worker campaign and the checking process: three fresh processes
def test_plugins_reach_spawned_workers_and_the_checking_process(tmp_path):
    """By module name in ``SMCARM_PLUGINS`` a two-worker campaign (spawned processes) runs the
    law; ``--plugin FILE.py`` reaches ``controllers --check``'s fresh process."""
    from smcarm.scenario import shipped_path

    plug = _plugin(tmp_path / "mods", "pdsat_plugin_env", "pdsat2")
    mc = tmp_path / "mc.toml"
    mc.write_text(_with_law(shipped_path("paper-case2-montecarlo").read_text(), "pdsat2"))
    env = {**os.environ, "SMCARM_PLUGINS": "pdsat_plugin_env",
           "PYTHONPATH": os.pathsep.join([str(plug.parent), str(ROOT / "src")])}
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "montecarlo", str(mc), "--runs", "2",
                        "--workers", "2", "--chunk", "1", "--laws", "pdsat2", "--out",
                        str(tmp_path / "mc"), "--quiet"], capture_output=True, text=True,
                       env=env, cwd=tmp_path, timeout=600)
    assert p.returncode == 0, p.stderr
    runs = (tmp_path / "mc" / "runs.csv").read_text().splitlines()
    assert len(runs) == 3 and all(",pdsat2,PDSAT2,ok," in r for r in runs[1:]), runs
    env.pop("SMCARM_PLUGINS")
    p = subprocess.run([sys.executable, "-m", "smcarm.cli", "laws", "--check", "pdsat2",
                        "--plugin", os.path.relpath(plug, tmp_path)], capture_output=True,
                       text=True, env=env, cwd=tmp_path, timeout=600)
    assert p.returncode == 0 and p.stdout.strip().endswith("ok"), (p.stdout, p.stderr)

"""The on-disk cache of compiled loops (engine/cache.py): generated modules, fallbacks,
equal results, keys that follow the code."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numba import njit

import smcarm
from smcarm.engine import cache as _loopcache
from smcarm.laws import ctc


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    """An empty cache directory and an empty in-process memo (restored afterwards)."""
    monkeypatch.setenv("SMCARM_CACHE_DIR", str(tmp_path / "cache"))
    saved = dict(_loopcache._LOADED)
    _loopcache._LOADED.clear()
    yield tmp_path / "cache"
    _loopcache._LOADED.clear()
    _loopcache._LOADED.update(saved)


def _short(key="ctc"):
    return smcarm.paper_scenario(1, key).with_sim(t_end=0.5)


def test_generated_module_is_written_and_gives_the_generic_result(fresh_cache):
    sc = _short()
    res = smcarm.simulate(sc)
    files = sorted(p.name for p in fresh_cache.glob("smcarm_loop_*.py"))
    assert len(files) == 1
    assert "from smcarm.laws.ctc import torque as torque_k" in \
        (fresh_cache / files[0]).read_text()
    # same kernels -> the same compiled function, no second file
    m = sc.plant.model
    assert _loopcache.loop_module(m.mass_matrix_kernel, m.bias_kernel, sc.law.torque,
                                  sc.law.zdot) is _loopcache.loop_module(
        m.mass_matrix_kernel, m.bias_kernel, sc.law.torque, sc.law.zdot)
    assert len(list(fresh_cache.glob("smcarm_loop_*.py"))) == 1
    # the generic (kernels-as-arguments) compile gives the same numbers
    local_torque = njit(ctc.torque.py_func)  # not importable by name -> generic path
    generic = smcarm.simulate(dataclasses.replace(sc, law=dataclasses.replace(
        sc.law, torque=local_torque)))
    np.testing.assert_array_equal(generic.q, res.q)
    np.testing.assert_array_equal(generic.tau, res.tau)


def test_kernels_that_cannot_be_named_fall_back(fresh_cache):
    sc = _short()
    local = njit(lambda t, e, de, qdd_ref, z, Mh, hh, g, w, out: ctc.torque(
        t, e, de, qdd_ref, z, Mh, hh, g, w, out))
    m = sc.plant.model
    mod = _loopcache.loop_module(m.mass_matrix_kernel, m.bias_kernel, local, sc.law.zdot)
    assert mod.__name__.startswith("smcarm_loop_mem_")
    assert not fresh_cache.exists() or not list(fresh_cache.glob("smcarm_loop_*.py"))


def test_cache_dir_that_is_a_file_falls_back(fresh_cache):
    """A cache location that cannot be written (here a file) means an in-memory compile."""
    fresh_cache.parent.mkdir(parents=True, exist_ok=True)
    fresh_cache.write_text("not a directory")
    sc = _short()
    m = sc.plant.model
    mod = _loopcache.loop_module(m.mass_matrix_kernel, m.bias_kernel, sc.law.torque,
                                 sc.law.zdot)
    assert mod.__name__.startswith("smcarm_loop_mem_")
    res = smcarm.simulate(sc)
    assert np.isfinite(res.q).all()


def test_key_covers_the_code_the_loop_contains_and_nothing_else():
    """The digest reads the loop's module, the kernels' modules and the compiled helpers they
    call; code outside the loop (plots, reports, CLI) does not invalidate compiled loops."""
    from smcarm.engine import template
    from smcarm.laws import biftsmc

    files = {p.name for p in _loopcache.dependency_files(
        [template.loop, biftsmc.torque, biftsmc.zdot])}
    assert {"template.py", "biftsmc.py", "base.py", "deployment.py", "linalg.py",
            "terms.py"} <= files
    assert not files & {"figures.py", "report.py", "cli.py", "compare.py", "metrics.py"}


_LAW_SRC = """
from smcarm.laws.base import ControlLaw, Param, gain_rows, kernel, no_states
PARAMS = (Param("k", "a torque [N m]"),)
(K,) = gain_rows(PARAMS)


@kernel
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    for i in range(e.shape[0]):
        out[i] = OFFSET * g[K, i]


LAW = ControlLaw("constlaw", "CONST", PARAMS, (), torque, no_states)
"""

_RUN = """
import dataclasses, smcarm, constlaw
sc = smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.01)
law = smcarm.register_law(constlaw.LAW)
sc = sc.with_law(law, k=1.0)
print(repr(float(smcarm.simulate(sc).tau[-1, 0])))
"""


@pytest.mark.slow  # two cold compiles in subprocesses, in a cache folder of its own
def test_an_edited_external_law_is_never_served_stale(tmp_path):
    """Edit a law outside smcarm, start a new process: the new kernel runs (issue 8)."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "SMCARM_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    got = []
    for offset in (2.0, 5.0):
        (tmp_path / "constlaw.py").write_text(_LAW_SRC.replace("OFFSET", repr(offset)))
        p = subprocess.run([sys.executable, "-c", _RUN], capture_output=True, text=True,
                           env=env, cwd=tmp_path, timeout=300)
        assert p.returncode == 0, p.stderr
        got.append(float(p.stdout.split()[-1]))
    assert got == [2.0, 5.0]
    assert len(list((tmp_path / "cache").glob("smcarm_loop_*.py"))) == 2


_HELPER_SRC = """
from numba import njit


@njit
def gain(x):
    return 3.0 * x
"""

_KERNEL_SRC = """
from numba import njit

import cachehelper_mod


@njit
def torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    for i in range(e.shape[0]):
        out[i] = cachehelper_mod.gain(e[i])
"""


def test_the_key_follows_functions_reached_as_module_attributes(tmp_path, monkeypatch):
    """A kernel that calls ``module.fn`` (not imported by name) has ``module``'s file in its
    key: an edit there changes the digest."""
    import importlib
    import sys

    (tmp_path / "cachehelper_mod.py").write_text(_HELPER_SRC)
    (tmp_path / "cachekernel_mod.py").write_text(_KERNEL_SRC)
    monkeypatch.syspath_prepend(str(tmp_path))
    for m in ("cachehelper_mod", "cachekernel_mod"):
        monkeypatch.delitem(sys.modules, m, raising=False)
    kern = importlib.import_module("cachekernel_mod").torque
    files = _loopcache.dependency_files([kern])
    assert (tmp_path / "cachehelper_mod.py").resolve() in files
    before = _loopcache._code_digest([kern])
    (tmp_path / "cachehelper_mod.py").write_text(_HELPER_SRC.replace("3.0", "4.0"))
    assert _loopcache._code_digest([kern]) != before


def test_an_edit_to_biftsmc_changes_the_abiftsmc_loop_key(monkeypatch):
    """ABIFTSMC calls ``biftsmc.torque`` through its module: biftsmc.py's text is in the key."""
    from pathlib import Path

    from smcarm.laws import abiftsmc, biftsmc

    law = abiftsmc.LAW
    target = Path(biftsmc.__file__).resolve()
    assert target in _loopcache.dependency_files([law.torque, law.zdot])
    before = _loopcache._code_digest([law.torque, law.zdot])
    real = Path.read_bytes

    def edited(self):
        data = real(self)
        return data + b"\n# edited\n" if self.resolve() == target else data

    monkeypatch.setattr(Path, "read_bytes", edited)
    assert _loopcache._code_digest([law.torque, law.zdot]) != before

"""The on-disk cache of compiled loops: generated modules, fallbacks, equal results."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numba import njit

import smcarm
from smcarm import _loopcache
from smcarm.controllers import ctc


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
    assert "from smcarm.controllers.ctc import torque as torque_k" in \
        (fresh_cache / files[0]).read_text()
    # same kernels -> the same compiled function, no second file
    m = sc.plant.model
    assert _loopcache.compiled_loop(m.mass_matrix_kernel, m.bias_kernel, sc.law.torque,
                                    sc.law.zdot) is _loopcache.compiled_loop(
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
    assert _loopcache.compiled_loop(m.mass_matrix_kernel, m.bias_kernel, local,
                                    sc.law.zdot) is None
    assert not fresh_cache.exists() or not list(fresh_cache.glob("smcarm_loop_*.py"))


def test_cache_dir_that_is_a_file_falls_back(fresh_cache):
    """A cache location that cannot be written (here a file) means an in-memory compile."""
    fresh_cache.parent.mkdir(parents=True, exist_ok=True)
    fresh_cache.write_text("not a directory")
    sc = _short()
    m = sc.plant.model
    assert _loopcache.compiled_loop(m.mass_matrix_kernel, m.bias_kernel, sc.law.torque,
                                    sc.law.zdot) is None
    res = smcarm.simulate(sc)
    assert np.isfinite(res.q).all()


def test_module_name_changes_with_the_package_source(fresh_cache, monkeypatch):
    """An edited smcarm (another source digest) never loads an older generated module."""
    sc = _short()
    smcarm.simulate(sc)
    monkeypatch.setattr(_loopcache, "_PKG_DIGEST", "0" * 16)
    _loopcache._LOADED.clear()
    smcarm.simulate(sc)
    assert len(list(fresh_cache.glob("smcarm_loop_*.py"))) == 2

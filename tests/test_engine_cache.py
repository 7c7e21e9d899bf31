"""The on-disk cache of compiled loops (engine/cache.py and the modules it re-exports):
generated modules, fallbacks, equal results, keys that follow the code."""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numba import njit

import smcarm
from conftest import own_cache_env
from smcarm.engine import cache as _loopcache
from smcarm.engine import integrity, lawcompile, listing
from smcarm.laws import ctc


@contextlib.contextmanager
def _empty_cache(folder, own_layout: bool = False):
    """``folder`` as the cache and an empty in-process memo (restored afterwards).
    ``own_layout``: Numba keeps the entries of the generated modules imported meanwhile in
    ``folder/__pycache__``, not under ``$NUMBA_CACHE_DIR`` (conftest's ``own_cache_env``, in
    process; Numba's locator reads ``numba.config.CACHE_DIR`` when a dispatcher is made)."""
    import sys

    import numba.core.config

    generated = {k: v for k, v in sys.modules.items() if k.startswith(listing._PREFIXES)}
    memos = (integrity._LOADED, lawcompile._LAW_CODE, integrity._GENERATED)
    saved = [dict(m) for m in memos]
    for memo in memos:
        memo.clear()
    for k in generated:
        del sys.modules[k]
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("SMCARM_CACHE_DIR", str(folder))
            if own_layout:
                mp.setattr(numba.core.config, "CACHE_DIR", "")
            yield folder
    finally:
        for memo, kept in zip(memos, saved, strict=True):
            memo.clear()
            memo.update(kept)
        sys.modules.update(generated)


@pytest.fixture
def fresh_cache(tmp_path):
    """An empty cache directory and an empty in-process memo (restored afterwards)."""
    with _empty_cache(tmp_path / "cache") as d:
        yield d


@dataclasses.dataclass
class FirstRun:
    """A cache written by a first CTC run into an empty folder, its files right after it, and
    a short run loading it."""

    cache: Path
    result: smcarm.Result
    loops: list[str]
    laws: list[str]
    entries: list[tuple[str, str]]


@pytest.fixture(scope="module")
def ctc_compiled(ctc_cold_compile, tmp_path_factory) -> FirstRun:
    """A copy of conftest's ``ctc_cold_compile`` (a first CTC run's cache, in a subprocess:
    the 2R loop compiled once for the run's tests of a first run), its files, and a short run
    loading it in this process."""
    import shutil

    folder, (first, _) = ctc_cold_compile
    assert first.returncode == 0, first.stderr
    d = tmp_path_factory.mktemp("ctc-first") / "cache"
    shutil.copytree(folder, d)
    with _empty_cache(d, own_layout=True):
        loops = sorted(p.name for p in d.glob("smcarm_loop_*.py"))
        laws = sorted(p.name for p in d.glob("smcarm_law_*.py"))
        entries = sorted((e["kind"], e["what"]) for e in _loopcache.cache_entries())
        return FirstRun(d, smcarm.simulate(_short()), loops, laws, entries)


@pytest.fixture
def ctc_first_run(ctc_compiled):
    """``ctc_compiled``'s cache as the cache, with an empty in-process memo: its modules are
    imported again and their compiled code loaded from the folder. Tests may add laws to it,
    not loops."""
    with _empty_cache(ctc_compiled.cache, own_layout=True):
        yield ctc_compiled


def _short(key="ctc"):
    return smcarm.paper_scenario(1, key).with_sim(t_end=0.5)


def test_generated_module_is_written_and_gives_the_generic_result(ctc_first_run):
    """A first run writes the model kind's loop and the law's kernels as modules of their
    own, which ``smcarm cache`` names; a process loading them runs them."""
    first = ctc_first_run
    sc, res, loops, laws = _short(), first.result, first.loops, first.laws
    assert len(loops) == 1 and len(laws) == 1
    # the loop is the model kind's (no law in it); the law's kernels have a module of their own
    loop_text = (first.cache / loops[0]).read_text()
    assert "from smcarm.robots.planar2r import mass_matrix_kernel as M_k" in loop_text
    assert "import torque as" not in loop_text and "smcarm.laws.ctc" not in loop_text
    assert "from smcarm.laws.ctc import torque as law_torque" in \
        (first.cache / laws[0]).read_text()
    # smcarm cache says what each compiles
    assert first.entries == [("law", "CTC"), ("loop", "planar2r")]
    # same kernels -> the same compiled function, no second file
    m = sc.plant.model
    assert _loopcache.loop_module(m.mass_matrix_kernel, m.bias_kernel) is \
        _loopcache.loop_module(m.mass_matrix_kernel, m.bias_kernel)
    assert len(list(first.cache.glob("smcarm_loop_*.py"))) == 1
    # a law whose kernel cannot be named is compiled in memory and gives the same numbers
    local_torque = njit(ctc.torque.py_func)
    law = dataclasses.replace(sc.law, torque=local_torque)
    assert _loopcache.law_module(law).__name__.startswith("smcarm_law_mem_")
    law_files = sorted(first.cache.glob("smcarm_law_*.py"))  # another test may have added one
    generic = smcarm.simulate(dataclasses.replace(sc, law=law))
    np.testing.assert_array_equal(generic.q, res.q)
    np.testing.assert_array_equal(generic.tau, res.tau)
    assert sorted(first.cache.glob("smcarm_law_*.py")) == law_files


def test_a_second_law_reuses_the_model_kinds_loop(ctc_first_run):
    """One loop per model kind: a second law adds no loop module; both laws run in the one
    compiled loop, with their own kernels' addresses."""
    cache = ctc_first_run.cache
    smcarm.simulate(_short("ctc"))
    loops = sorted(cache.glob("smcarm_loop_*.py"))
    res = smcarm.simulate(_short("biftsmc"))
    assert sorted(cache.glob("smcarm_loop_*.py")) == loops
    m = _short().plant.model
    a, b = (_loopcache.closed_loop(m.mass_matrix_kernel, m.bias_kernel, smcarm.LAWS[k])
            for k in ("ctc", "biftsmc"))
    assert a.module is b.module and a.law != b.law
    assert np.isfinite(res.q).all() and res.status == "ok"


def test_kernels_that_cannot_be_named_fall_back(fresh_cache):
    """Model kernels that cannot be imported by name: the loop compiles in memory."""
    sc = _short()
    m = sc.plant.model
    local = njit(lambda q, p, out: m.mass_matrix_kernel(q, p, out))
    mod = _loopcache.loop_module(local, m.bias_kernel)
    assert mod.__name__.startswith("smcarm_loop_mem_")
    assert not fresh_cache.exists() or not list(fresh_cache.glob("smcarm_loop_*.py"))


def test_cache_dir_that_is_a_file_falls_back(fresh_cache):
    """A cache location that cannot be written (here a file) means an in-memory compile."""
    fresh_cache.parent.mkdir(parents=True, exist_ok=True)
    fresh_cache.write_text("not a directory")
    sc = _short()
    m = sc.plant.model
    mod = _loopcache.loop_module(m.mass_matrix_kernel, m.bias_kernel)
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


@pytest.mark.slow  # subprocesses compiling two laws' kernels (the loop is conftest's, copied)
def test_an_edited_external_law_is_never_served_stale(ctc_cold_compile, tmp_path):
    """Edit a law outside smcarm, start a new process: the new kernel runs (issue 8)."""
    import os
    import shutil
    import subprocess
    import sys

    cache = tmp_path / "cache"
    shutil.copytree(ctc_cold_compile[0], cache)  # the 2R loop compiled: no loop compile here
    laws = set(cache.glob("smcarm_law_*.py"))
    loops = sorted(cache.glob("smcarm_loop_*.py"))
    assert len(loops) == 1
    env = own_cache_env(cache)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env["PYTHONPATH"], *sys.path])
    got = []
    for offset in (2.0, 5.0):
        (tmp_path / "constlaw.py").write_text(_LAW_SRC.replace("OFFSET", repr(offset)))
        p = subprocess.run([sys.executable, "-c", _RUN], capture_output=True, text=True,
                           env=env, cwd=tmp_path, timeout=300)
        assert p.returncode == 0, p.stderr
        got.append(float(p.stdout.split()[-1]))
    assert got == [2.0, 5.0]
    # the edit gave the law a new kernel module; the model kind's loop stayed the one
    assert len(set(cache.glob("smcarm_law_*.py")) - laws) == 2
    assert sorted(cache.glob("smcarm_loop_*.py")) == loops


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
    before = _loopcache.law_digest(law)
    real = Path.read_bytes

    def edited(self):
        data = real(self)
        return data + b"\n# edited\n" if self.resolve() == target else data

    monkeypatch.setattr(Path, "read_bytes", edited)
    assert _loopcache.law_digest(law) != before


def test_the_loop_key_covers_its_compiled_code_and_not_the_caches_own_modules(monkeypatch):
    """The loop's key reads the template, the intrinsics its header imports (firstclass.py,
    smcarm/_numba.py) and the model kernels: an edit to any changes it. The cache's own Python
    modules (split by concept: keys, codegen, integrity, ...) compile into no loop: an edit to
    one keeps every compiled loop."""
    import sys
    from pathlib import Path

    from smcarm import _numba
    from smcarm.engine import codegen, estimates, firstclass, keys, pythonpath, template

    m = _short().plant.model
    kernels = [m.mass_matrix_kernel, m.bias_kernel]
    model = sys.modules[m.mass_matrix_kernel.py_func.__module__]  # robots/planar2r.py
    before = _loopcache._code_digest(kernels)
    real = Path.read_bytes
    edited_file = []

    def edited(self):
        data = real(self)
        return data + b"\n# edited\n" if self.resolve() in edited_file else data

    monkeypatch.setattr(Path, "read_bytes", edited)
    covered = (template, firstclass, _numba, model)
    own = (_loopcache, keys, codegen, integrity, lawcompile, pythonpath, estimates, listing)
    for mod in (*covered, *own):
        edited_file[:] = [Path(mod.__file__).resolve()]
        changed = _loopcache._code_digest(kernels) != before
        assert changed == (mod in covered), mod.__name__

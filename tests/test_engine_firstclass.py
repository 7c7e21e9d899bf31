"""A law's kernels enter the model kind's compiled loop as addresses (engine/firstclass.py and
engine/cache.law_addresses): compiled without reference counting where they can be, with it
where they allocate, and on the Python path where they break the kernel contract."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numba import njit

import smcarm
from smcarm.engine import cache
from smcarm.laws import ctc
from smcarm.laws.base import apply_nominal_inverse_dynamics


@njit(error_model="numpy")
def allocating_torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """CTC with its scratch allocated at every call (needs Numba's reference counting)."""
    n = e.shape[0]
    v = np.empty(n)
    for i in range(n):
        v[i] = qdd_ref[i] - g[ctc.KP, i] * e[i] - g[ctc.KD, i] * de[i]
    apply_nominal_inverse_dynamics(v, Mh, hh, out)


@njit(error_model="numpy")
def returning_torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """CTC that also returns a number: not the kernel contract."""
    ctc.torque(t, e, de, qdd_ref, z, Mh, hh, g, w, out)
    return out[0]


def _short():
    return smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.3)


def test_an_allocating_kernel_runs_compiled_with_reference_counting(capsys):
    sc = _short()
    law = dataclasses.replace(sc.law, key="ctc_alloc", torque=allocating_torque)
    res = smcarm.simulate(dataclasses.replace(sc, law=law))
    assert capsys.readouterr().err == ""  # no Python-path notice
    ref = smcarm.simulate(sc)
    np.testing.assert_array_equal(res.tau, ref.tau)
    np.testing.assert_array_equal(res.q, ref.q)
    mod = cache.law_module(law)
    assert mod.torque_counted.signatures and not mod.torque.signatures  # lean refused it
    assert mod.zdot.signatures  # the other kernel stayed lean


def test_a_kernel_that_returns_a_value_runs_on_the_python_path(capsys):
    sc = _short()
    law = dataclasses.replace(sc.law, key="ctc_returns", torque=returning_torque)
    res = smcarm.simulate(dataclasses.replace(sc, law=law))
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "torque returns float64" in err
    np.testing.assert_allclose(res.tau, smcarm.simulate(sc).tau, rtol=0, atol=1e-12)


def test_laws_share_one_loop_and_keep_their_own_numbers():
    """Two laws in one compiled module, called alternately, each give the run of a fresh
    prepare: nothing of one law's call leaks into the other's (addresses, scratch)."""
    a_sc, b_sc = (smcarm.paper_scenario(2, k).with_sim(t_end=0.3) for k in ("ctc", "biftsmc"))
    first = [smcarm.simulate(s) for s in (a_sc, b_sc)]
    again = [smcarm.simulate(s) for s in (b_sc, a_sc)][::-1]
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x.tau, y.tau)
    m = a_sc.plant.model
    loops = [cache.closed_loop(m.mass_matrix_kernel, m.bias_kernel, s.law) for s in (a_sc, b_sc)]
    assert loops[0].module is loops[1].module and loops[0].law != loops[1].law
    assert np.max(np.abs(first[0].tau - first[1].tau)) > 1.0  # two different laws ran


def test_an_address_must_be_an_integer():
    from numba.core.errors import TypingError

    from smcarm.engine.firstclass import torque_at

    @njit
    def bad(x):
        return torque_at(x)

    with pytest.raises(TypingError):
        bad(1.5)


def test_the_numba_internals_the_engine_uses_are_as_tested():
    """Every internal of _numba.py (the FunctionType struct's slots, compile
    results' addresses, the _nrt option, the disk cache's classes) is as on the Numba release
    it was verified on; a release that changes one fails here by name."""
    from smcarm import _numba as numba_internals

    bad = numba_internals.problems()
    assert bad == [], "Numba's internals changed: " + "; ".join(bad)
    assert numba_internals.problem() is None


def test_the_guard_names_what_changed(monkeypatch):
    import numba

    from smcarm import _numba as numba_internals

    check = numba_internals.problem.__wrapped__  # uncached
    monkeypatch.setattr(numba_internals, "FUNCTION_SLOTS", ("addr", "py_addr", "jit_addr"))
    assert "FunctionModel no longer holds the void* slots addr, py_addr" in check()
    monkeypatch.undo()
    monkeypatch.setattr(numba, "__version__", "0.70.0")
    assert check().startswith("Numba 0.70.0 is outside the tested range 0.59-0.68")
    monkeypatch.setattr(numba_internals, "problem", lambda: "forced")
    plain = numba_internals.cached_jit()(lambda x: x)  # no healing cache on another Numba
    assert type(plain._cache).__name__ == "FunctionCache"


def test_the_public_path_when_the_guard_fails(monkeypatch, capsys):
    """With the guard failing (forced), a run takes the public dispatcher path with one
    notice, and its records equal the address path's bit for bit (the same operations in the
    same order; no fast-math, so inlining changes no rounding)."""
    from smcarm import _numba as numba_internals

    sc = _short()
    ref = smcarm.simulate(sc)
    capsys.readouterr()
    monkeypatch.setattr(numba_internals, "problem", lambda: "forced: FunctionModel changed")
    monkeypatch.setattr(cache, "_NOTICED_PUBLIC", set())
    res = smcarm.simulate(sc)
    again = smcarm.simulate(sc)
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["smcarm: notice: forced: FunctionModel changed; the closed loop runs on "
                   "Numba's public dispatcher path instead (compiled per law in every process, "
                   "not kept on disk)"]
    m = sc.plant.model
    assert cache.closed_loop(m.mass_matrix_kernel, m.bias_kernel,
                             sc.law).module.__name__.startswith("smcarm_loop_pub_")
    for r in (res, again):
        for k in ("q", "dq", "tau", "z"):
            np.testing.assert_array_equal(getattr(r, k), getattr(ref, k), err_msg=k)
    with pytest.raises(RuntimeError, match="forced"):
        cache.law_addresses(sc.law)

"""A law's layout from its declaration alone: the work buffer sized from ``work``, the first-run
check of every law's kernels against its declaration (once per digest), declared signals."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import smcarm
from smcarm._jit import kernel
from smcarm.engine import boundscheck
from smcarm.errors import ScenarioError
from smcarm.laws import REGISTRY, get_law, pdg, register_law
from smcarm.laws.base import ControlLaw, Param, blocks, gain_rows, input_blocks, no_states

PARAMS = (Param("kp", "proportional gain", unit="1/s^2", default=10.0),)
(KP,) = gain_rows(PARAMS)
WORK = ("a",)
(W_A,) = blocks(WORK)
STATES = ("s1", "s2")
S1, S2 = blocks(STATES)


@kernel
def over_read(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Reads a second scratch block it never declared."""
    n = e.shape[0]
    for i in range(n):
        w[W_A * n + i] = e[i]
        out[i] = -g[KP, i] * w[(W_A + 1) * n + i]


@kernel
def over_write(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Writes a second scratch block it never declared."""
    n = e.shape[0]
    for i in range(n):
        w[(W_A + 1) * n + i] = e[i]
        out[i] = -g[KP, i] * e[i]


@kernel
def negative(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``w[i - 1]`` at ``i = 0``: wraps to the end, silently, in NumPy and Numba."""
    n = e.shape[0]
    for i in range(n):
        w[W_A * n + i - 1] = e[i]
        out[i] = -g[KP, i] * e[i]


@kernel
def sqrt_over_write(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``sqrt`` of a negative number (a Python error, NaN compiled) and a write past ``w``: the
    check runs it compiled, on fenced arrays."""
    n = e.shape[0]
    for i in range(n):
        w[(W_A + 1) * n + i] = math.sqrt(-1.0 - abs(e[i]))
        out[i] = -g[KP, i] * e[i]


@kernel
def sqrt_of_negative(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """A correct law that takes ``sqrt`` of a negative number (a Python error, NaN compiled)
    and does not use the NaN: passes, run compiled on fenced arrays."""
    n = e.shape[0]
    for i in range(n):
        r = math.sqrt(e[i] * e[i] - 1.0)
        w[W_A * n + i] = -g[KP, i] * e[i]
        out[i] = w[W_A * n + i] if r > 0.0 else 0.0


@kernel
def unwritten(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Forgets joint 0."""
    for i in range(1, e.shape[0]):
        out[i] = -g[KP, i] * e[i]


@kernel
def good(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """``τ = −K_p e`` through its one declared block."""
    n = e.shape[0]
    for i in range(n):
        w[W_A * n + i] = -g[KP, i] * e[i]
        out[i] = w[W_A * n + i]


@kernel
def with_model(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """Reads ``ĥ``."""
    for i in range(e.shape[0]):
        out[i] = -g[KP, i] * e[i] + hh[i]


@kernel
def half_zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """Forgets the second state's derivative."""
    n = e.shape[0]
    for i in range(n):
        out[S1 * n + i] = e[i]


@kernel
def qdd_zdot(t, e, de, qdd_ref, qdd, z, g, w, out):
    """Both states' derivatives, from ``q̈``."""
    n = e.shape[0]
    for i in range(n):
        out[S1 * n + i] = qdd[i]
        out[S2 * n + i] = e[i]


def _law(key, torque, zdot=no_states, states=(), **kw):
    kw.setdefault("work", WORK)
    kw.setdefault("reads", ())
    return ControlLaw(key, key.upper(), PARAMS, states, torque, zdot, "test", **kw)


@pytest.fixture(autouse=True)
def _fresh(tmp_path, monkeypatch):
    """Markers in a folder of the test's own; the registry and the in-process memo restored."""
    monkeypatch.setattr(boundscheck, "_marker", lambda law: tmp_path / "law-checks" /
                        f"{boundscheck.check_digest(law)}.ok")
    saved = dict(REGISTRY._laws)
    yield
    boundscheck._DONE.clear()
    REGISTRY._laws.clear()
    REGISTRY._laws.update(saved)


@pytest.mark.parametrize("key, torque, zdot, states, kw, words", [
    ("bc_over_read", over_read, no_states, (), {},
     "torque reads w[2]: past the end of the work buffer (2 floats for n = 2: work=('a',)); "
     "declare every block the kernels use in ControlLaw(work=...)"),
    ("bc_over_write", over_write, no_states, (), {}, "torque writes w[2]: past the end"),
    ("bc_compiled_over_write", sqrt_over_write, no_states, (), {},
     "torque writes outside w (n = 2; run compiled: the guard past its ends was overwritten)"),
    ("bc_negative", negative, no_states, (), {}, "torque writes w[-1]: a negative index"),
    ("bc_unwritten", unwritten, no_states, (), {},
     "torque leaves tau[0] (joint 0) unwritten or not finite"),
    ("bc_half_zdot", good, half_zdot, STATES, {},
     "zdot leaves dz[2] (state 's2', joint 0) unwritten or not finite"),
    ("bc_undeclared_h", with_model, no_states, (), {"reads": ("M",)},
     "torque leaves tau[0] (joint 0) unwritten or not finite (it was NaN-filled; reading an "
     "argument the law does not declare, given NaN, shows so too: reads=('M',))"),
    ("bc_undeclared_qdd", good, qdd_zdot, STATES, {"reads": ()},
     "zdot leaves dz[0] (state 's1', joint 0) unwritten"),
])
def test_broken_plugin_law_is_refused_in_one_line_naming_law_and_block(key, torque, zdot,
                                                                       states, kw, words):
    law = register_law(_law(key, torque, zdot, states, **kw))
    sc = smcarm.paper_scenario(1, "ctc").with_law(law).with_sim(t_end=0.01)
    with pytest.raises(ScenarioError) as err:
        smcarm.simulate(sc)  # refused before the loop runs: no result is written
    msg = str(err.value)
    assert "\n" not in msg and f"field 'laws.{key}'" in msg
    assert f"law {key!r} ({law.origin}) failed its first-run check" in msg
    assert words in msg, msg


def test_declared_laws_pass_and_the_check_runs_once_per_digest(monkeypatch):
    calls = []
    real = boundscheck.find_problem
    monkeypatch.setattr(boundscheck, "find_problem", lambda law: calls.append(law.key)
                        or real(law))
    law = register_law(_law("bc_good", good, qdd_zdot, STATES, reads=("qdd",)))
    for _ in range(2):
        boundscheck.ensure_checked(law)
    assert calls == ["bc_good"]
    boundscheck._DONE.clear()  # a new process: the marker file vouches for the digest
    boundscheck.ensure_checked(law)
    assert calls == ["bc_good"]
    assert real(_law("bc_sqrt", sqrt_of_negative)) is None
    # another declaration is another digest: checked again
    boundscheck.ensure_checked(dataclasses.replace(law, reads=("qdd", "M")))
    assert calls == ["bc_good", "bc_good"]


@pytest.mark.parametrize("key", [k for k in REGISTRY if "+" not in k]
                         + ["biftsmc+ndob", "tdc+eso", "slotine_li+ndob"])
def test_every_builtin_law_passes_with_its_honest_reads(key):
    law = get_law(key)
    assert boundscheck.find_problem(law) is None
    if law.states:  # its q̈ declaration is what its zdot does: NaN for q̈ shows in zdot
        flipped = dataclasses.replace(law, reads=tuple(x for x in law.reads if x != "qdd"))
        assert (boundscheck.find_problem(flipped) is None) == (not law.reads_qdd)
    for x in ("M", "h"):  # so is its M̂/ĥ declaration, for the torque
        if x in law.reads and "+" not in key:
            less = dataclasses.replace(law, reads=tuple(r for r in law.reads if r != x))
            assert "unwritten or not finite" in boundscheck.find_problem(less)


def test_which_laws_read_what():
    rows = {k: get_law(k).describe_signals() for k in ("ctc", "biftsmc", "itsmc", "tdc", "pid",
                                                       "pdg", "slotine_li", "tsctc")}
    assert rows == {"ctc": "q, q̇, M̂, ĥ", "biftsmc": "q, q̇, q̈, M̂, ĥ", "itsmc": "q, q̇, M̂, ĥ",
                    "tdc": "q, q̇, q̈", "pid": "q, q̇", "pdg": "q, q̇, Ĝ",
                    "slotine_li": "q, q̇, M̂, ĥ, Ĉ", "tsctc": "q, q̇, M̂, ĥ, x, J, J̇q̇"}
    readers = sorted(k for k in REGISTRY if "+" not in k and get_law(k).reads_qdd)
    assert readers == ["abiftsmc", "biftsmc", "tdc"]
    # an observer reads M̂ and ĥ; q̈ only where its base law does
    assert get_law("tdc+eso").signals == ("q", "dq", "qdd", "M", "h")
    assert not get_law("itsmc+ndob").reads_qdd


def test_work_per_joint_is_derived_from_the_declared_blocks():
    two = ("a", "b")
    (w_g,) = input_blocks(two, pdg.INPUTS)
    law = dataclasses.replace(pdg.LAW, work=two)
    assert law.work_per_joint == 2 and w_g == 2
    assert list(law.input_offsets(3)) == [-1, -1, 2 * 3, -1, -1] and law.work_size(3) == 9
    with pytest.raises(ValueError, match="distinct block names"):
        _law("x", good, work=("a", "a"))
    with pytest.raises(ValueError, match="reads must be"):
        _law("x", good, reads=("tau",))


@kernel
def pdg_two_blocks(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
    """PD+G written with two scratch blocks before its gravity input (issue 22's layout)."""
    n = e.shape[0]
    for i in range(n):
        w[W_1 * n + i] = -g[pdg.KP, i] * e[i]
        w[W_2 * n + i] = -g[pdg.KD, i] * de[i]
        out[i] = w[W_1 * n + i] + w[W_2 * n + i] + w[W_G2 * n + i]


TWO = ("p", "d")
W_1, W_2 = blocks(TWO)
(W_G2,) = input_blocks(TWO, pdg.INPUTS)


def test_a_law_with_two_blocks_runs_as_pdg_does():
    """The layout follows the declaration: PD+G with two blocks of its own before Ĝ is the
    same law as pdg (before, the engine placed Ĝ after one block: a read past the buffer)."""
    law = register_law(ControlLaw("pdg2", "PD+G 2", pdg.PARAMS, (), pdg_two_blocks, no_states,
                                  "test", work=TWO, inputs=pdg.INPUTS, reads=()))
    gains = {"kp": 2000.0, "kd": 100.0}
    base = smcarm.paper_scenario(1, "ctc").with_sim(t_end=0.2)
    a = smcarm.simulate(base.with_law("pdg", **gains))
    b = smcarm.simulate(base.with_law(law, **gains))
    assert np.isfinite(a.q).all() and np.abs(a.e).max() < 0.1
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)

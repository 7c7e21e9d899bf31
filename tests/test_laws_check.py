"""``smcarm controllers --check``: a law's kernels under bounds checking, NaN-filled outputs
and allocation counters, in a fresh process, for every shipped robot size."""

from __future__ import annotations

import os
import sys
import textwrap

import pytest

from smcarm.cli import main
from smcarm.laws import REGISTRY
from smcarm.laws.check import check_law, robot_sizes

# Three faulty laws in one plugin-like module; each torque is CTC's P term with one mistake.
BAD = textwrap.dedent('''
    import numpy as np
    from smcarm import register_law
    from smcarm._jit import kernel
    from smcarm.laws.base import ControlLaw, Param, gain_rows, no_states

    PARAMS = (Param("kp", "proportional gain", unit="1/s^2", default=10.0),)
    (KP,) = gain_rows(PARAMS)

    @kernel
    def oob(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
        n = e.shape[0]
        for i in range(n + 1):          # writes one past the end
            out[i] = -g[KP, 0] * e[i % n]

    @kernel
    def unwritten(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
        for i in range(1, e.shape[0]):  # forgets joint 0
            out[i] = -g[KP, i] * e[i]

    @kernel
    def allocating(t, e, de, qdd_ref, z, Mh, hh, g, w, out):
        v = np.empty(e.shape[0])        # an allocation per call
        for i in range(e.shape[0]):
            v[i] = -g[KP, i] * e[i]
            out[i] = v[i]

    for key, fn in (("bad_oob", oob), ("bad_unwritten", unwritten),
                    ("bad_alloc", allocating)):
        register_law(ControlLaw(key, key.upper(), PARAMS, (), fn, no_states, "test"))
''')


@pytest.fixture(scope="module")
def bad_laws(tmp_path_factory):
    d = tmp_path_factory.mktemp("badlaws")
    (d / "smcarm_badlaws_test.py").write_text(BAD)
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(d)] + ([old] if old else []))
    sys.path.insert(0, str(d))
    import smcarm_badlaws_test  # noqa: F401  (registers the three laws)

    yield
    sys.path.remove(str(d))
    if old is None:
        os.environ.pop("PYTHONPATH")
    else:
        os.environ["PYTHONPATH"] = old
    for key in ("bad_oob", "bad_unwritten", "bad_alloc"):
        REGISTRY._laws.pop(key, None)
    if "smcarm_badlaws_test" in REGISTRY.runtime_modules:  # later pool workers import these
        REGISTRY.runtime_modules.remove("smcarm_badlaws_test")


def test_sizes_are_the_shipped_robots():
    assert robot_sizes() == [2, 6, 7]  # the paper's arm; UR5 and Kinova; Panda


@pytest.mark.parametrize("key, words", [
    ("bad_oob", "torque, n = 2: out-of-bounds access"),
    ("bad_unwritten", "torque, n = 2: output entries [0] left unwritten"),
    ("bad_alloc", "torque allocates (1 NRT allocations in one call)"),
])
def test_faulty_kernel_is_named(bad_laws, key, words):
    report = check_law(key, samples=3)
    assert not report.ok
    assert any(words in p for p in report.problems), report.problems


def test_builtin_law_passes_and_cli_exit_status(bad_laws, capsys):
    assert main(["laws", "--check", "ctc"]) == 0
    out = capsys.readouterr().out
    assert "checked n = 2, 6, 7 joints" in out and "torque 0" in out and out.rstrip().endswith(
        "ok")
    assert main(["laws", "--check", "bad_oob"]) == 3
    assert "out-of-bounds" in capsys.readouterr().out
    assert main(["laws", "--check"]) == 2
    assert main(["laws", "--check", "nosuchlaw"]) == 2


def test_one_law_listing_and_bracketed_unit(capsys):
    assert main(["laws", "ctc"]) == 0
    out = capsys.readouterr().out
    assert "ctc (CTC" in out and "smc (" not in out
    from smcarm.laws.base import Param

    assert Param("k", "a gain [N m/rad]").unit == "N m/rad"  # not dropped from the listing

"""Disturbance observers composed with a law: estimation-error equations, convergence rates,
the composed law against its base, the scenario option, deployment and Monte Carlo."""

import csv
import dataclasses
import math

import numpy as np
import pytest

import smcarm
from smcarm.errors import ScenarioError
from smcarm.laws import OBSERVERS, get_law, with_observer
from smcarm.laws import observers as obs_mod
from smcarm.scenario.loader import load_scenarios, shipped_names, shipped_path

N = 2


def _composed(sc, kind, **gain):
    law = with_observer(sc.law, kind)
    g = {**sc.gains_input, **gain}
    return sc.with_law(law, **g)


def _lumped(sc, res):
    """D = q̈ − M̂⁻¹(τ − ĥ) per sample, from the plant's own acceleration (independent of the
    observer's arithmetic)."""
    D = np.empty_like(res.q)
    for k in range(len(res.t)):
        qdd = sc.plant.acceleration(res.t[k], res.q[k], res.dq[k], res.tau[k])
        Mh = sc.nominal.mass_matrix(res.q[k])
        hh = sc.nominal.bias(res.q[k], res.dq[k])
        D[k] = qdd - np.linalg.solve(Mh, res.tau[k] - hh)
    return D


def test_registry_builds_composed_law_on_demand():
    law = get_law("BIFTSMC+NDOB")
    assert law.key == "biftsmc+ndob" and law.label == "BIFTSMC+NDOB"
    base = get_law("biftsmc")
    assert law.gain_names == ("l",) + base.gain_names
    assert law.states == base.states + ("ndob_z",)
    assert get_law("biftsmc+ndob") is law
    assert get_law("smc+eso").states == ("eso_x1", "eso_x2")
    with pytest.raises(ScenarioError, match="unknown observer"):
        with_observer(base, "kalman")
    with pytest.raises(ScenarioError, match="already has an observer"):
        with_observer(law, "eso")


def test_ndob_estimation_error_equation():
    """Along a closed-loop run with the plant's q̈: D̂̇ = l (D − D̂), i.e.
    d/dt(D − D̂) = Ḋ − l (D − D̂), checked in integral form (trapezoid) sample by sample."""
    lg = 30.0
    # CTC: a smooth base law (a switching one kinks D every step, which the trapezoid cannot
    # integrate to this tolerance); the observer's arithmetic is the same for every law
    sc = _composed(smcarm.paper_scenario(2, "ctc").with_sim(t_end=2.0), "ndob", l=lg)
    res = smcarm.simulate(sc)
    D = _lumped(sc, res)
    Dh = res.z[:, 0:N] + lg * res.de          # D̂ = z + l ė
    h = np.diff(res.t)[:, None]
    rhs = lg * (D - Dh)
    lhs = np.diff(Dh, axis=0)
    pred = h * 0.5 * (rhs[1:] + rhs[:-1])
    scale = np.abs(lhs).max()
    assert np.abs(lhs - pred).max() < 1e-3 * scale
    # and the estimate is worth something: after 5/l it tracks D to a few per cent
    late = res.t > 5.0 / lg
    assert np.abs(D - Dh)[late].max() < 0.05 * np.abs(D[late]).max()


def test_eso_estimation_error_equation():
    """ESO: x̂2' = ω0² (ė − x̂1) and x̂1' = a + x̂2 + 2ω0(ė − x̂1) with ë = a + D: the error
    ε1 = ė − x̂1 obeys ε1' = D − x̂2 − 2ω0 ε1 (integral form along the run)."""
    w0 = 40.0
    sc = _composed(smcarm.paper_scenario(2, "ctc").with_sim(t_end=2.0), "eso", omega0=w0)
    res = smcarm.simulate(sc)
    D = _lumped(sc, res)
    x1, x2 = res.z[:, 0:N], res.z[:, N:2 * N]
    eps1 = res.de - x1
    h = np.diff(res.t)[:, None]
    r1 = D - x2 - 2 * w0 * eps1
    r2 = w0 ** 2 * eps1
    for x, r in ((eps1, r1), (x2, r2)):
        d = np.diff(x, axis=0)
        assert np.abs(d - h * 0.5 * (r[1:] + r[:-1])).max() < 1e-3 * np.abs(d).max()


def _synthetic(kind, gain, Dfun, t_end, h=1e-4):
    """A unit-inertia joint ë = a + D(t) (M̂ = I, ĥ = 0, q̈_ref = 0) under CTC+observer, RK4
    in Python through the composed law's compiled kernels. Returns t, D, D̂."""
    law = with_observer(get_law("ctc"), kind)
    g = law.pack({"kp": 25.0, "kd": 10.0, obs_mod.OBSERVERS[kind].params[0].name: gain}, 1)
    Mh, hh, zero = np.eye(1), np.zeros(1), np.zeros(1)
    nz = law.states_per_joint
    w = np.full(law.work_size(1), np.nan)

    def f(t, x):
        e, de, z = x[0:1], x[1:2], x[2:].copy()
        tau, dz = np.empty(1), np.empty(nz)
        law.torque(t, e, de, zero, z, Mh, hh, g, w, tau)
        law.zdot(t, e, de, zero, tau + Dfun(t), z, g, w, dz)
        return np.concatenate([de, tau + Dfun(t), dz])

    def dhat(x, t):
        z = x[2:]
        return z[0] + gain * x[1] if kind == "ndob" else z[1]

    x = np.zeros(2 + nz)
    ts, Ds, Dhs = [0.0], [Dfun(0.0)], [dhat(x, 0.0)]
    for k in range(int(round(t_end / h))):
        t = k * h
        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        ts.append(t + h)
        Ds.append(Dfun(t + h))
        Dhs.append(dhat(x, t + h))
    return np.array(ts), np.array(Ds), np.array(Dhs)


def _decay_rate(t, err, t0, t1):
    m = (t >= t0) & (t <= t1)
    return -np.polyfit(t[m], np.log(np.abs(err[m])), 1)[0]


def test_ndob_converges_on_constant_at_rate_l():
    lg = 40.0
    t, D, Dh = _synthetic("ndob", lg, lambda t: 2.0, 0.4)
    assert _decay_rate(t, D - Dh, 0.02, 0.3) == pytest.approx(lg, rel=0.01)


def test_eso_converges_on_constant_at_rate_omega0():
    """Double pole: for a step c, D − x̂2 = c (1 + ω0 t) e^{−ω0 t}, so log|err| − log(1 + ω0 t)
    decays at ω0."""
    w0 = 40.0
    t, D, Dh = _synthetic("eso", w0, lambda t: 2.0, 0.5)
    m = (t > 0.05) & (t < 0.4)
    rate = -np.polyfit(t[m], np.log(np.abs(D - Dh)[m] / (1 + w0 * t[m])), 1)[0]
    assert rate == pytest.approx(w0, rel=0.01)


@pytest.mark.parametrize("kind,gain", [("ndob", 40.0), ("eso", 40.0)])
def test_sinusoid_tracked_with_designed_error_gain(kind, gain):
    """Steady state on D = A sin(ωt): |D − D̂| / A is |s/(s+l)| (NDOB) or
    |s(s+2ω0)/(s+ω0)²| (ESO) at s = jω."""
    A, om = 1.5, 5.0
    t, D, Dh = _synthetic(kind, gain, lambda t: A * math.sin(om * t), 2.0)
    s = 1j * om
    G = s / (s + gain) if kind == "ndob" else s * (s + 2 * gain) / (s + gain) ** 2
    late = t > 1.0
    assert np.abs(D - Dh)[late].max() / A == pytest.approx(abs(G), rel=0.01)


@pytest.mark.parametrize("kind,name", [("ndob", "l"), ("eso", "omega0")])
def test_observer_gain_to_zero_is_base_law(kind, name):
    sc = smcarm.paper_scenario(2, "biftsmc").with_sim(t_end=1.0)
    base = smcarm.simulate(sc)
    comp = smcarm.simulate(_composed(sc, kind, **{name: 1e-9}))
    np.testing.assert_allclose(comp.q, base.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(comp.tau, base.tau, rtol=1e-6, atol=1e-6)


def test_a_base_law_with_declared_inputs_keeps_them():
    """PD+G reads the engine-written Ĝ from its work buffer: composed with an observer (gain
    → 0) it still does, so it equals PD+G (a misplaced input block would not)."""
    from smcarm.laws import get_law

    law = get_law("pdg")
    g = {"kp": 400.0, "kd": 40.0}
    sc = smcarm.paper_scenario(2, "ctc").with_law(law, **g).with_sim(t_end=1.0)
    assert with_observer(law, "ndob").inputs == law.inputs == ("gravity",)
    base = smcarm.simulate(sc)
    comp = smcarm.simulate(_composed(sc, "ndob", l=1e-9))
    np.testing.assert_allclose(comp.q, base.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(comp.tau, base.tau, rtol=1e-6, atol=1e-6)


def test_compiled_equals_python_path():
    sc = _composed(smcarm.paper_scenario(2, "biftsmc").with_sim(t_end=0.03), "ndob", l=50.0)
    res = smcarm.simulate(sc)
    plain = dataclasses.replace(sc.law, torque=sc.law.torque.py_func,
                                zdot=sc.law.zdot.py_func)
    py = smcarm.simulate(dataclasses.replace(sc, law=plain))
    np.testing.assert_allclose(py.q, res.q, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(py.tau, res.tau, rtol=1e-10, atol=1e-10)


def test_composed_kernels_live_in_a_generated_importable_module():
    from smcarm.engine.cache import cache_dir, importable

    law = get_law("nftsmc+ndob")
    mod, name = importable(law.torque)
    assert mod.startswith("smcarm_obs_") and name == "torque"
    text = (cache_dir() / f"{mod}.py").read_text()
    assert "from smcarm.laws.nftsmc import torque as base_torque" in text


def _with_option(tmp_path, body):
    text = shipped_path("paper-case2").read_text()
    head = text[:text.index("[laws.ctc]")]
    p = tmp_path / "obs.toml"
    p.write_text(head.replace("t_end = 15.0", "t_end = 0.5").replace(
        "window = [1.0, 15.0]", "window = [0.1, 0.5]") + body)
    return p


def test_scenario_option_and_its_errors(tmp_path):
    p = _with_option(tmp_path, '[laws.biftsmc]\nobserver = "ndob"\nl = 50\n'
                     'alpha1 = 10\nalpha2 = 7\nbeta1 = 5\nbeta2 = 0.3\nkappa = 0.8\n'
                     'Lambda = 18\nnu = 0.1\nxi1 = 40\nxi2 = 40\nxi3 = 40\n'
                     '[laws."smc+eso"]\nomega0 = 80\nc = 5\nXi = 18\nnu = 0.1\n')
    a, b = load_scenarios(p)
    assert a.law.label == "BIFTSMC+NDOB" and a.gains[a.law.row("l")][0] == 50.0
    assert b.law.label == "SMC+ESO"
    assert smcarm.simulate(a).status == "ok"
    bad = _with_option(tmp_path, '[laws.smc]\nobserver = "ndbo"\nc = 5\nXi = 1\n'
                       'nu = 0.1\n')
    with pytest.raises(ScenarioError, match="did you mean") as ei:
        load_scenarios(bad)
    assert "laws.smc.observer" in str(ei.value)
    bad = _with_option(tmp_path, '[laws.smc]\nobserver = "eso"\nc = 5\nXi = 1\nnu = 0.1\n'
                       'omega0 = -1\n')
    with pytest.raises(ScenarioError) as ei:
        load_scenarios(bad)
    assert "laws.smc.omega0" in str(ei.value)


@pytest.mark.parametrize("name", shipped_names())
def test_runs_on_every_shipped_scenario(name):
    for sc in load_scenarios(name):
        if sc.law.key not in ("biftsmc", "smc", "ctc"):
            continue
        sc = _composed(sc.with_sim(t_end=min(0.05, sc.sim.t_end)), "ndob", l=20.0)
        res = smcarm.simulate(sc)
        assert res.status == "ok" and np.all(np.isfinite(res.tau))
        break


def test_sampled_realistic_deployment():
    from smcarm.studies.compare import realistic_scenario as realistic

    sc = realistic(smcarm.paper_scenario(2, "biftsmc").with_sim(t_end=1.0))
    base = smcarm.simulate(sc)
    res = smcarm.simulate(_composed(sc, "ndob", l=50.0))
    assert res.status == "ok"
    # the observer's states advance under the sampled controller
    assert np.abs(res.z[:, 3 * N:]).max() > 0
    m, mb = res.metrics(0.5, 1.0), base.metrics(0.5, 1.0)
    assert np.isfinite(m["e_1"]) and m["e_1"] != mb["e_1"]
    eso = smcarm.simulate(_composed(sc, "eso", omega0=50.0))
    assert eso.status == "ok"


def test_two_worker_monte_carlo(tmp_path):
    from smcarm.studies.montecarlo import run_campaign

    text = shipped_path("paper-case2-montecarlo").read_text().replace(
        "t_end = 15.0", "t_end = 0.5").replace("window = [1.0, 15.0]", "window = [0.1, 0.5]")
    i = text.index("[laws.biftsmc]")
    j = text.index("\n", i)
    text = text[:j + 1] + 'observer = "ndob"\nl = 50\n' + text[j + 1:]
    p = tmp_path / "mc.toml"
    p.write_text(text)
    run_campaign(p, tmp_path / "out", runs=2, seed=1, workers=2, chunk=1, progress=False)
    with open(tmp_path / "out" / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    mine = [r for r in rows if r["law"] == "biftsmc+ndob"]
    assert {r["label"] for r in mine} == {"BIFTSMC+NDOB"}
    assert len(mine) == 2 and all(r["status"] == "ok" for r in mine), mine


def test_observers_table_names_each_gain_with_unit():
    for o in OBSERVERS.values():
        assert all(p.unit and p.tune for p in o.params)


def test_real_loop_controller_reproduces_the_sampled_simulator():
    """smcarm.Controller.update with a composed law, under the realistic deployment, gives the
    sampled simulator's trajectory (the observer's states advance in both the same way)."""
    from test_controller import REALISTIC, _assert_same, _sampled

    sc = _sampled(1, "biftsmc", t_end=0.3, **REALISTIC)
    _assert_same(_composed(sc, "ndob", l=50.0))


def test_loop_key_covers_the_observer_and_the_base_law():
    """The compiled loop's cache key hashes every file whose code it contains: editing the
    observer or the base law never loads stale machine code."""
    from pathlib import Path

    from smcarm.engine.cache import cache_dir, dependency_files

    law = get_law("biftsmc+eso")
    files = {p.name for p in dependency_files([law.torque, law.zdot])}
    mod = law.torque.__module__
    assert {"observers.py", "biftsmc.py", "linalg.py", f"{mod}.py"} <= files
    assert Path(cache_dir(), f"{mod}.py").is_file()


def test_fresh_process_builds_the_composed_law_by_name_and_unpickles_a_controller(tmp_path):
    import os
    import pickle
    import subprocess
    import sys

    sc = _composed(smcarm.paper_scenario(1, "biftsmc").with_sim(control_period=1e-3, dt=2e-4),
                   "ndob", l=50.0)
    ctrl = smcarm.Controller.from_scenario(sc)
    ctrl.reset(np.zeros(N))
    ctrl.update(0.0, np.zeros(N), np.zeros(N), qdd=np.zeros(N))
    (tmp_path / "c.pkl").write_bytes(pickle.dumps(ctrl))
    here = ctrl.update(1e-3, np.zeros(N), np.full(N, 0.1), qdd=np.zeros(N)).copy()
    code = ("import pickle, sys, numpy as np\n"
            f"c = pickle.load(open({str(tmp_path / 'c.pkl')!r}, 'rb'))\n"
            "print(c.law.label, repr(list(c.update(1e-3, np.zeros(2), np.full(2, 0.1), "
            "qdd=np.zeros(2)))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
                         check=True).stdout.split(maxsplit=1)
    assert out[0] == "BIFTSMC+NDOB"
    np.testing.assert_array_equal(np.array(eval(out[1])), here)  # noqa: S307 - our own repr

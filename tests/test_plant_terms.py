"""The plant's terms: what a scenario declares is what the closed loop applies.

The loops record the friction ``F(q̇)`` and the disturbance ``τ_d`` that entered the plant's
equation at every sample (``simulator.applied_plant_terms``); these tests hold them to the plant
objects' own plain definitions (``Friction.__call__``, ``Disturbance.__call__``) on every shipped
scenario and on random plant tables, for the compiled and the Python-path loops.
"""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest

import smcarm
from smcarm.engine.integrators import DP5
from smcarm.engine.simulator import applied_plant_terms, exogenous_signals, time_grid
from smcarm.plant.terms import Disturbance, Friction, Plant
from smcarm.scenario import scenarios_from_dict, shipped_names, shipped_path

TOL = 1e-12


def _as_python(sc):
    """The same scenario on the engine's Python path (its law's kernels as plain functions)."""
    law = dataclasses.replace(sc.law, torque=sc.law.torque.py_func, zdot=sc.law.zdot.py_func)
    return dataclasses.replace(sc, law=law)


def _check_applied(sc):
    """The loop's recorded F and τ_d equal the plant objects' values; the records are what
    entered M q̈ = τ − h − F − τ_d."""
    rec = applied_plant_terms(sc)
    t, dq = rec["t"], rec["dq"]
    np.testing.assert_allclose(rec["fric"], sc.plant.friction(dq), rtol=0, atol=TOL)
    np.testing.assert_allclose(rec["dist"], sc.plant.disturbance(t), rtol=0, atol=TOL)
    model = sc.plant.model
    for k in np.linspace(0, len(t) - 1, 7).astype(int):
        lhs = model.mass_matrix(rec["q"][k]) @ rec["qdd"][k]
        rhs = rec["tau"][k] - model.bias(rec["q"][k], dq[k]) - rec["fric"][k] - rec["dist"][k]
        np.testing.assert_allclose(lhs, rhs, rtol=1e-8, atol=1e-8 * (1 + np.abs(rhs).max()))
    return rec


@pytest.mark.parametrize("name", shipped_names())
def test_every_shipped_scenario_applies_its_declared_terms(name):
    sc = smcarm.load_scenarios(shipped_path(name))[-1]
    # long enough to pass ur5-circle's step at 5 s
    sc = sc.with_sim(t_end=min(sc.sim.t_end, 6.0))
    rec = _check_applied(sc)
    steps = sc.plant.disturbance.step_time
    if steps is not None and len(steps):
        after = rec["t"] >= steps.min()
        assert after.any() and np.abs(rec["dist"][after]).max() > 0


def _random_plant(model, rng, n_sines, n_steps, t_end):
    n = model.n
    fr = Friction(rng.normal(size=n), rng.normal(size=n), rng.normal(size=n))
    amp = rng.normal(size=(n_sines, n)) * 3
    freq = rng.uniform(0.1, 20.0, size=(n_sines, n))
    ph = rng.uniform(-np.pi, np.pi, size=(n_sines, n))
    st = np.sort(rng.uniform(0.0, t_end, n_steps))
    if n_steps:
        st[0] = 0.5  # exactly on a sample: t >= step_time holds there in both paths
    sa = rng.normal(size=(n_steps, n)) * 2
    dist = Disturbance(amp, freq, ph, rng.normal(size=n), st, sa)
    return Plant(model, fr, dist)


@pytest.mark.parametrize("seed", range(6))
def test_random_plant_tables_are_applied_by_both_loops(seed):
    rng = np.random.default_rng(seed)
    base = smcarm.paper_scenario(1 + seed % 2, ["ctc", "smc", "nftsmc", "biftsmc"][seed % 4])
    plant = _random_plant(base.plant.model, rng, seed % 4, (seed + 1) % 4, 1.0)
    sc = dataclasses.replace(base, plant=plant).with_sim(t_end=0.4)
    if seed % 3 == 2:
        sc = sc.with_sim(control_period=2e-3)  # sampled mode too
    a = _check_applied(sc)
    b = _check_applied(_as_python(sc))
    np.testing.assert_allclose(b["dist"], a["dist"], rtol=0, atol=TOL)


def test_friction_kernel_equals_friction_call_including_zero_velocity():
    from smcarm.plant.terms import friction_kernel

    rng = np.random.default_rng(3)
    fr = Friction(rng.normal(size=4), rng.normal(size=4), rng.normal(size=4))
    for dq in (rng.normal(size=4) * 5, np.zeros(4), np.array([0.0, -0.0, 1e-300, -3.0])):
        out = np.empty(4)
        friction_kernel(dq, fr.as_array(), out)
        np.testing.assert_allclose(out, fr(dq), rtol=0, atol=TOL)


def test_sample_equals_call_at_every_stage_and_its_cache_is_keyed_by_the_grid():
    rng = np.random.default_rng(0)
    d = Disturbance(rng.normal(size=(2, 3)), rng.uniform(0.5, 4, (2, 3)),
                    rng.normal(size=(2, 3)), rng.normal(size=3), np.array([0.25, 0.6]),
                    rng.normal(size=(2, 3)))
    t = time_grid(1.0, 1e-3)
    ts = (t[:, None] + DP5.c * 1e-3).ravel()
    np.testing.assert_allclose(d.sample(ts), d(ts), rtol=0, atol=TOL)
    # a Monte Carlo draw: new amplitudes on the same basis (a cache hit) are still exact
    d2 = dataclasses.replace(d, amplitude=2 * d.amplitude, offset=d.offset + 1)
    np.testing.assert_allclose(d2.sample(ts), d2(ts), rtol=0, atol=TOL)
    # another grid of the same length must not be served the cached sines
    ts2 = ts + 0.37
    np.testing.assert_allclose(d.sample(ts2), d(ts2), rtol=0, atol=TOL)
    # and the simulator's samples at every stage time are the same path
    ref_sc = smcarm.paper_scenario(1, "ctc")
    d3 = Disturbance(d.amplitude[:, :2], d.frequency[:, :2], d.phase[:, :2], d.offset[:2],
                     d.step_time, d.step_amplitude[:, :2])
    _, dist = exogenous_signals(ref_sc.reference, d3, t, 1e-3, DP5)
    np.testing.assert_allclose(dist.reshape(-1, 2), d3(ts), rtol=0, atol=TOL)


def _ur5_doc():
    doc = tomllib.loads(shipped_path("ur5-circle").read_text())
    doc["simulation"]["t_end"] = 7.0
    doc["metrics"]["window"] = [1.0, 7.0]
    doc["laws"] = {"ctc": doc["laws"]["ctc"]}
    return doc


def test_ur5_circle_step_push_is_applied_and_moves_the_metrics():
    (sc,) = scenarios_from_dict(_ur5_doc(), "ur5-circle.toml")
    rec = applied_plant_terms(sc)
    k = int(np.argmin(np.abs(rec["t"] - 7.0)))
    d = sc.plant.disturbance
    sines = (d.amplitude * np.sin(7.0 * d.frequency + d.phase)).sum(0) + d.offset
    # the file's push (1, -1, 0.5, 0.1, 0, 0) N m is in what the loop applied at 7 s
    np.testing.assert_allclose(rec["dist"][k] - sines, d.step_amplitude[0], atol=1e-12)
    np.testing.assert_allclose(rec["dist"][k], d(7.0), atol=1e-12)
    with_push = smcarm.simulate(sc).metrics()
    doc = _ur5_doc()
    doc["plant"]["disturbance"]["step"][0]["amplitude"] = [0.0] * 6
    (sc0,) = scenarios_from_dict(doc, "ur5-circle.toml")
    without = smcarm.simulate(sc0).metrics()
    assert abs(with_push["e_1"] - without["e_1"]) > 1e-3 * without["e_1"]
    assert with_push["e_1"] != without["e_1"] and with_push["e_x"] != without["e_x"]


def _plain_samples(d, ts):
    """Disturbance.sample's definition as one NumPy expression (its original form)."""
    out = np.einsum("mkn,kn->mn", np.sin(ts[:, None, None] * d.frequency + d.phase),
                    d.amplitude) + d.offset
    if d.step_time is not None and len(d.step_time):
        out = out + (ts[:, None] >= d.step_time).astype(float) @ d.step_amplitude
    return out


@pytest.mark.parametrize("K", [0, 1, 2, 3])
def test_sample_in_place_equals_the_plain_expression_bit_for_bit(K):
    """Joint by joint and in place (one sine: the product itself) the samples are the plain
    einsum-plus-offset bits, zero products and a -0 offset included, with and without
    ``out`` (NaN-filled) and with steps."""
    from smcarm.plant.terms import clear_basis_cache

    rng = np.random.default_rng(K)
    t = time_grid(0.5, 1e-3)
    ts = (t[:, None] + DP5.c * 1e-3).ravel()
    amp = rng.normal(size=(K, 3)) * [1.0, 0.0, -2.0]  # a zero amplitude: zero products
    ph = np.where(rng.random((K, 3)) < 0.5, 0.0, rng.normal(size=(K, 3)))  # sin(0) = 0
    for offset in (np.zeros(3), np.array([-0.0, 0.0, 1.5]), rng.normal(size=3)):
        for steps in ((None, None), (np.array([0.25]), rng.normal(size=(1, 3)))):
            d = Disturbance(amp, rng.uniform(0.5, 4, (K, 3)), ph, offset, *steps)
            want = _plain_samples(d, ts).tobytes()
            clear_basis_cache()
            assert d.sample(ts).tobytes() == want
            assert d.sample(ts).tobytes() == want  # the cached sines
            out = np.full((len(ts), 3), np.nan)
            assert d.sample(ts, out=out) is out and out.tobytes() == want
    with pytest.raises(ValueError, match="C-ordered float64"):
        d.sample(ts, out=np.empty((len(ts), 2)))


def test_exogenous_signals_sample_into_dist_out_and_keep_cached_samples():
    """A disturbance not cached yet is sampled into ``dist_out`` (and returned as a read-only
    view of it, dist_out itself staying writable); a cached one is returned as it is."""
    from smcarm.engine.prepare import clear_exogenous_cache

    sc = smcarm.paper_scenario(1, "ctc")
    t = time_grid(0.2, 1e-3)
    d = Disturbance(np.array([[2.0, 0.5]]), np.ones((1, 2)), np.zeros((1, 2)), np.zeros(2))
    clear_exogenous_cache()
    _, plain = exogenous_signals(sc.reference, d, t, 1e-3, DP5)
    clear_exogenous_cache()
    buf = np.full((3, len(t), DP5.stages, 2), np.nan)
    _, dist = exogenous_signals(sc.reference, d, t, 1e-3, DP5, dist_out=buf[1])
    assert dist.tobytes() == plain.tobytes() and np.shares_memory(dist, buf[1])
    assert not dist.flags.writeable and buf.flags.writeable
    assert np.isnan(buf[0]).all() and np.isnan(buf[2]).all()
    _, again = exogenous_signals(sc.reference, d, t, 1e-3, DP5, dist_out=buf[2])
    assert again is dist and np.isnan(buf[2]).all()
    with pytest.raises(ValueError, match="C-ordered float64"):  # a reshape would copy it
        exogenous_signals(sc.reference, dataclasses.replace(d, offset=np.ones(2)), t, 1e-3,
                          DP5, dist_out=np.zeros((len(t), DP5.stages, 4))[:, :, ::2])
    # prepare ignores a dist_out of another shape
    from smcarm.engine.prepare import prepare

    clear_exogenous_cache()
    p = prepare(sc.with_sim(t_end=0.01), dist_out=buf[0])
    assert not np.shares_memory(p.dist, buf) and np.isnan(buf[0]).all()

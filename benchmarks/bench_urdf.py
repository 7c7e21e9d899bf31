"""URDF robots in the compiled loop: 15-s runs, compile and cache-load times, kernel cost.

For UR5 (``ur5-circle``) and Panda (``panda-joint-sine``), 15 s at 1 ms with DP5:

* ``smcarm.simulate`` per controller (compiled loop with the rbd kernels, reference already
  sampled, law already compiled);
* the plain loop of the same algorithm (DP5, CTC, the plant) in NumPy with Pinocchio's
  ``crba``/``nonLinearEffects`` for the dynamics;
* the Pinocchio-from-Python floor: only the 4 Pinocchio calls per stage (plant and nominal M and
  bias) that any loop calling Pinocchio from Python makes, at the recorded states;
* the first compile of a (robot, law) pair (fresh cache, new process) and the load of the cached
  loop in another new process.

Then the cost of one call: ``pin.crba``, ``pin.nonLinearEffects`` and ``pin.aba`` in a tight
Python loop, minus the per-call overhead of a binding that does almost nothing
(``pin.isNormalized(model, q)``, same argument conversion), against the compiled kernels
(CRBA, RNEA, ABA) called from compiled code; and Pinocchio's own C++ time for the algorithms
one stage of the loop runs, times the stages: in continuous mode the plant's ABA and the
nominal CRBA and RNEA, in sampled mode (1 kHz) the plant's ABA alone.
Wall and CPU time are both printed: on a shared machine the wall time includes waiting for a
core. Run: ``python benchmarks/bench_urdf.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from numba import njit

import smcarm
from smcarm.engine.integrators import DP5
from smcarm.engine.simulator import exogenous_signals, time_grid
from smcarm.robots import rbd
from smcarm.robots.urdf import info, pinocchio_dynamics
from smcarm.scenario import load_scenarios, shipped_path

TARGETS = {"ur5-circle": 0.15, "panda-joint-sine": 0.15}
COMPILE_TARGET, LOAD_TARGET = 4.0, 0.2


def met(value: float, target: float) -> str:
    return "met" if value <= target else "NOT met"


def plain_loop(sc, ref, dist):
    """DP5 + CTC + plant in plain NumPy, Pinocchio for M and the bias (4 calls per stage)."""
    m, nom = pinocchio_dynamics(sc.plant.model), pinocchio_dynamics(sc.nominal)
    kp, kd = sc.gains
    fr = sc.plant.friction
    h = sc.sim.dt
    N = ref.shape[0] - 1
    n = m.n
    x = np.concatenate([ref[0, 0, 0], np.zeros(n)])
    for k in range(N):
        K = np.empty((6, 2 * n))
        for j in range(6):
            xs = x + h * (DP5.A[j, :j] @ K[:j]) if j else x
            q, dq = xs[:n], xs[n:]
            e, de = q - ref[k, j, 0], dq - ref[k, j, 1]
            tau = nom.mass_matrix(q) @ (ref[k, j, 2] - kp * e - kd * de) + nom.bias(q, dq)
            qdd = np.linalg.solve(m.mass_matrix(q), tau - m.bias(q, dq) - fr(dq) - dist[k, j])
            K[j] = np.concatenate([dq, qdd])
        x = x + h * (DP5.b @ K)
    return x


def pinocchio_floor(sc, q, dq, stages):
    """Seconds for 4 raw Pinocchio calls per stage (plant and nominal CRBA and bias)."""
    import pinocchio as pin

    be = info(sc.plant.model).backend
    pm, pd = be.get(sc.plant.model.params)
    nm, nd = be.get(sc.nominal.params)
    qc = be.configuration(q)
    idx = np.arange(stages) % len(q)
    t0 = time.process_time()
    for k in idx:
        pin.crba(pm, pd, qc[k])
        pin.nonLinearEffects(pm, pd, qc[k], dq[k])
        pin.crba(nm, nd, qc[k])
        pin.nonLinearEffects(nm, nd, qc[k], dq[k])
    return time.process_time() - t0


_CHILD = """
import sys, time
from smcarm.scenario import load_scenarios, shipped_path
import smcarm
sc = [s for s in load_scenarios(shipped_path(sys.argv[1])) if s.law.key == sys.argv[2]][0]
sc = sc.with_sim(t_end=0.01, control_period=0.0)  # the continuous loop, whatever the file's
from numba import njit
c0 = time.process_time()
njit(lambda x: x + 1)(1)  # Numba's own start-up in a process (any first compiled call pays it)
numba_start = time.process_time() - c0
t0, c0 = time.perf_counter(), time.process_time()
smcarm.simulate(sc)
print(numba_start, time.perf_counter() - t0, time.process_time() - c0)
"""


def compile_and_load(name: str, law: str) -> list[tuple[float, float, float]]:
    """(Numba start-up CPU, wall, CPU) seconds of the first compile and of the cached load of
    the loop for ``name``'s robot and ``law``, each in a new process, the first with an empty
    cache. Numba's start-up (its first compiled call in a process) is timed before, apart."""
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, SMCARM_CACHE_DIR=d, NUMBA_CACHE_DIR=d)
        out = []
        for _ in range(2):
            r = subprocess.run([sys.executable, "-c", _CHILD, name, law], env=env, check=True,
                               capture_output=True, text=True)
            out.append(tuple(float(v) for v in r.stdout.split()[-3:]))
    return out


@njit
def _loop_mass_matrix(qs, p, M, reps):
    for _ in range(reps):
        for k in range(qs.shape[0]):
            rbd.mass_matrix(qs[k], p, M)


@njit
def _loop_bias(qs, dqs, p, b, reps):
    for _ in range(reps):
        for k in range(qs.shape[0]):
            rbd.bias(qs[k], dqs[k], p, b)


@njit
def _loop_aba(qs, dqs, tau, p, b, reps):
    for _ in range(reps):
        for k in range(qs.shape[0]):
            rbd.forward_dynamics(qs[k], dqs[k], tau[k], p, b)


def kernel_costs(model, q, dq):
    """ns per call: compiled M and bias; Pinocchio's from Python, raw and minus the overhead."""
    import pinocchio as pin

    be = info(model).backend
    pm, pd = be.get(model.params)
    qc = be.configuration(q)
    n = model.n
    M, b = np.empty((n, n)), np.empty(n)
    tau = np.ascontiguousarray(np.random.default_rng(0).uniform(-5, 5, q.shape))
    _loop_mass_matrix(q, model.params, M, 1)     # compile
    _loop_bias(q, dq, model.params, b, 1)
    _loop_aba(q, dq, tau, model.params, b, 1)
    reps = 20
    calls = reps * len(q)

    def med(fn):
        ts = []
        for _ in range(5):
            t0 = time.process_time()
            fn()
            ts.append(time.process_time() - t0)
        return float(np.median(ts)) / calls * 1e9

    out = {"compiled M": med(lambda: _loop_mass_matrix(q, model.params, M, reps)),
           "compiled bias": med(lambda: _loop_bias(q, dq, model.params, b, reps)),
           "compiled ABA": med(lambda: _loop_aba(q, dq, tau, model.params, b, reps))}
    for label, call in (("pin.crba", lambda k: pin.crba(pm, pd, qc[k])),
                        ("pin.nonLinearEffects",
                         lambda k: pin.nonLinearEffects(pm, pd, qc[k], dq[k])),
                        ("pin.aba", lambda k: pin.aba(pm, pd, qc[k], dq[k], tau[k])),
                        ("empty binding", lambda k: pin.isNormalized(pm, qc[k]))):
        def loop(call=call):
            for _ in range(reps):
                for k in range(len(q)):
                    call(k)
        out[label] = med(loop)
    return out


def main():
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (wall times of a "
          f"loaded machine exceed the CPU times)")
    for name, target in TARGETS.items():
        # continuous, as measured (the files sample at 1 kHz; sampled is timed below)
        scs = [s.with_sim(control_period=0.0) for s in load_scenarios(shipped_path(name))]
        sc0 = scs[0]
        t = time_grid(sc0.sim.t_end, sc0.sim.dt)
        ref, dist = exogenous_signals(sc0.reference, sc0.plant.disturbance, t, sc0.sim.dt, DP5)
        stages = 6 * (len(t) - 1) + 1
        robot = sc0.plant.model
        print(f"\n{robot.name} ({name}), {robot.n} joints, 15 s at 1 ms, DP5: {stages} stages; "
              f"target <= {target:g} s per run")
        walls, cpus = {}, {}
        res = None
        for sc in scs:
            smcarm.simulate(sc.with_sim(t_end=0.01))  # compile or load the loop first
            t0, c0 = time.perf_counter(), time.process_time()
            r = smcarm.simulate(sc)
            walls[sc.law.label] = time.perf_counter() - t0
            cpu = cpus[sc.law.label] = time.process_time() - c0
            res = res or r
            print(f"  compiled loop {sc.law.label:8s} {walls[sc.law.label]:7.3f} s wall "
                  f"({cpu:.3f} s CPU)  {1e9 * walls[sc.law.label] / stages:6.0f} ns/stage  "
                  f"{met(walls[sc.law.label], target)} (wall), {met(cpu, target)} (CPU)")
        sampled = []
        for sc in scs[:1]:
            s1 = sc.with_sim(control_period=sc.sim.dt)
            smcarm.simulate(s1.with_sim(t_end=0.01))
            c0 = time.process_time()
            smcarm.simulate(s1)
            sampled.append(time.process_time() - c0)
        floor = pinocchio_floor(sc0, res.q, res.dq, stages)
        print(f"  Pinocchio-from-Python floor (4 calls/stage, nothing else): {floor:.3f} s CPU")
        t0 = time.process_time()
        plain_loop(sc0, ref, dist)
        t_plain = time.process_time() - t0
        print(f"  plain NumPy/Pinocchio loop (CTC): {t_plain:.3f} s CPU = "
              f"{t_plain / cpus['CTC']:.0f}x the compiled CTC run")
        (_, first, first_cpu), (start, load, load_cpu) = compile_and_load(name, "biftsmc")
        print(f"  first compile (robot, BIFTSMC), new process, empty cache: {first:.2f} s wall "
              f"({first_cpu:.2f} s CPU)  {met(first_cpu, COMPILE_TARGET)} (<= "
              f"{COMPILE_TARGET:g} s CPU)")
        print(f"  cached loop load + 10-step run, new process: {load:.3f} s wall "
              f"({load_cpu:.3f} s CPU)  {met(load_cpu, LOAD_TARGET)} (<= {LOAD_TARGET:g} s CPU); "
              f"before it, Numba's own start-up: {start:.3f} s CPU")
        costs = kernel_costs(robot, np.ascontiguousarray(res.q[::50]),
                             np.ascontiguousarray(res.dq[::50]))
        over = costs["empty binding"]
        cxx = {k: costs[k] - over for k in ("pin.crba", "pin.nonLinearEffects", "pin.aba")}
        print(f"  per call [ns CPU]: compiled CRBA {costs['compiled M']:.0f}, RNEA "
              f"{costs['compiled bias']:.0f}, ABA {costs['compiled ABA']:.0f}; Pinocchio "
              f"from Python minus the binding's overhead ({over:.0f}): crba "
              f"{cxx['pin.crba']:.0f}, nonLinearEffects {cxx['pin.nonLinearEffects']:.0f}, "
              f"aba {cxx['pin.aba']:.0f}")
        cont = stages * (cxx["pin.aba"] + cxx["pin.crba"] + cxx["pin.nonLinearEffects"]) * 1e-9
        print(f"  Pinocchio's C++ for the same algorithms x {stages} stages: continuous "
              f"(plant ABA + nominal CRBA and RNEA) {cont:.3f} s, sampled (plant ABA) "
              f"{stages * cxx['pin.aba'] * 1e-9:.3f} s; smcarm's compiled CTC run "
              f"{cpus['CTC']:.3f} s CPU, sampled at 1 kHz {sampled[0]:.3f} s CPU "
              f"({met(sampled[0], target)})")


if __name__ == "__main__":
    main()

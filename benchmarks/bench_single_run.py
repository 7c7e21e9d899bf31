"""Time one 15-s BIFTSMC run of paper case 1: smcarm against a plain NumPy loop and SciPy.

Three implementations of the same closed loop (plant Eq. (1) + (52) + (53), BIFTSMC
Eqs. (17)-(40), circle Eq. (50)):

1. ``smcarm.simulate`` (Numba-compiled, fixed-step DP5 at 1 ms), warm: once with the reference
   already sampled (the cached case of sweeps and Monte Carlo batches) and once with the
   reference cache cleared (a new scenario);
2. the same fixed-step DP5 written as a plain NumPy/Python loop;
3. ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-3, atol 1e-6, max_step 1 ms). Tighter
   tolerances stall on the sliding mode of ``u̇_sw = (Λ+ν) sgn(ϑ3)``: measured here, rtol 1e-6 /
   atol 1e-9 took 427 310 evaluations (67 s) for the first 0.05 s alone.

Prints wall times, ratios against smcarm, and the RMS joint errors of each (so that a fast but
wrong loop would show); then the CPU time per stage against the C floor (``benchmarks/c_floor.c``
compiled with ``cc -O3 -march=native`` and timed in the same run; "unavailable" without a C
compiler), and the cost of the local error estimate (``T_err``) in ns per stage: the loop with it
against the loop without it.
Run: ``python benchmarks/bench_single_run.py``; with ``--stages``, only the CPU time per stage of
CTC and BIFTSMC runs (for before/after comparisons of the engine); with ``--breakdown``, the
loop's parts per stage beside the C floor (``benchmarks/c_floor.c``, the same algorithm as one
tight C loop, compiled with ``cc -O2`` in the run; skipped with a message without a compiler).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

import smcarm
from smcarm.engine.integrators import DP5
from smcarm.engine.simulator import clear_signal_cache
from smcarm.engine.simulator import run_records as _run
from smcarm.linalg import lu_solve
from smcarm.robots.planar2r import PAPER_2R_PARAMS as P

SC = smcarm.paper_scenario(1, "biftsmc")
G = dict(alpha1=10.0, alpha2=7.0, beta1=5.0, beta2=0.3, kappa=0.8, Lam=7.0, nu=0.1,
         xi1=40.0, xi2=40.0, xi3=40.0, floor=1e-6)


def model(q, dq):
    l1, m1, m2, lc1, lc2, I1, I2, g = (P[k] for k in ("l1", "m1", "m2", "lc1", "lc2", "I1",
                                                         "I2", "g"))
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    M = np.array([[I1 + I2 + m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2),
                   I2 + m2 * (lc2**2 + l1 * lc2 * c2)],
                  [I2 + m2 * (lc2**2 + l1 * lc2 * c2), I2 + m2 * lc2**2]])
    h = m2 * l1 * lc2 * s2
    c12 = math.cos(q[0] + q[1])
    bias = np.array([-h * (2 * dq[0] * dq[1] + dq[1] ** 2) + (m1 * lc1 + m2 * l1) * g
                     * math.cos(q[0]) + m2 * lc2 * g * c12, h * dq[0] ** 2 + m2 * lc2 * g * c12])
    return M, bias


def reference(t):
    q, dq, ddq = SC.reference.sample(np.array([t]))
    return q[0], dq[0], ddq[0]


def surface(e, de):
    a1, a2, b1, b2, k = G["alpha1"], G["alpha2"], G["beta1"], G["beta2"], G["kappa"]
    phi = (a2 / a1) ** (1 / (1 + k))
    ae = np.abs(e)
    A1 = 2 * a1 / (1 + np.exp(-b1 * (ae - phi)))
    A2 = 2 * a2 / (1 + np.exp(b2 * (ae - phi)))
    sdot = de + A1 * e + A2 * ae**k * np.sign(e)
    E1, E2 = np.exp(-b1 * (ae - phi)), np.exp(b2 * (ae - phi))
    Z = (A1 * de + 2 * a1 * b1 * de * np.sign(e) * E1 / (1 + E1) ** 2 * e
         + 2 * a2 * k / (1 + E2) * np.maximum(ae, G["floor"]) ** (k - 1) * de
         - 2 * a2 * b2 * de * E2 / (1 + E2) ** 2 * ae**k)
    return sdot, Z


def rhs(t, x, ref=None):
    q, dq, s, I, usw = x[0:2], x[2:4], x[4:6], x[6:8], x[8:10]
    qr, dqr, ddqr = reference(t) if ref is None else ref
    e, de = q - qr, dq - dqr
    M, bias = model(q, dq)
    sdot, Z = surface(e, de)
    th2 = sdot + G["xi1"] * s
    vs2 = -s - G["xi2"] * th2 - G["xi1"] * sdot
    tau = M @ (-Z + ddqr + vs2 - I - usw) + bias
    F = np.array([-0.5 * math.sin(dq[0]) - 0.5 * dq[0], -0.1 * math.sin(dq[1]) - 0.5 * dq[1]])
    td = np.array([3 * math.sin(t), math.sin(t)])
    qdd = np.linalg.solve(M, tau - bias - F - td)
    th3 = qdd - ddqr + Z - vs2
    return np.concatenate([dq, qdd, sdot, G["xi3"] * th3 + th2,
                           (G["Lam"] + G["nu"]) * np.sign(th3)])


def x0():
    q, dq, _ = reference(0.0)
    return np.concatenate([q, np.zeros(2), np.zeros(6)])


def numpy_loop(t_end=15.0, h=1e-3):
    n = int(round(t_end / h))
    t = np.arange(n + 1) * h
    ts = (t[:, None] + DP5.c * h).ravel()
    qr, dqr, ddqr = SC.reference.sample(ts)            # precomputed, as smcarm does
    qr, dqr, ddqr = (a.reshape(n + 1, 6, 2) for a in (qr, dqr, ddqr))
    x = x0()
    X = np.empty((n + 1, 10))
    for k in range(n + 1):
        X[k] = x
        if k == n:
            break
        K = np.empty((6, 10))
        for j in range(6):
            xs = x + h * (DP5.A[j, :j] @ K[:j]) if j else x
            K[j] = rhs(t[k] + DP5.c[j] * h, xs, (qr[k, j], dqr[k, j], ddqr[k, j]))
        x = x + h * (DP5.b @ K)
    return t, X


def rms(t, q):
    m = (t >= 1.0) & (t <= 15.0 + 1e-9)
    qr, _, _ = SC.reference.sample(t[m])
    return np.sqrt(np.mean((q[m] - qr) ** 2, axis=0))


def best_of(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return min(ts), out


def per_stage(laws=("ctc", "biftsmc"), repeat: int = 7) -> None:
    """CPU time per stage of warm 15-s runs (reference cached), the loop's own cost: the
    figure to compare before and after an engine change (``--stages``)."""
    stages = 15000 * 6 + 1
    print(f"load average {os.getloadavg()[0]:.1f}; CPU time per warm 15-s run, reference cached "
          f"(simulate and the loop alone timed in turn, medians of {repeat}):")
    for key in laws:
        sc = smcarm.paper_scenario(1, key)
        smcarm.simulate(sc)
        loop_fn = _loop_call(sc)
        sims, loops = [], []
        for _ in range(repeat):  # in turn: a burst of other jobs hits both alike
            sims.append(_cpu(lambda sc=sc: smcarm.simulate(sc)))
            loops.append(_cpu(loop_fn))
        cpu, loop = _median(sims), _median(loops)
        print(f"  {key:8s} simulate {1e3 * cpu:6.2f} ms  {1e9 * cpu / stages:6.1f} ns/stage; "
              f"the loop alone {1e3 * loop:6.2f} ms  {1e9 * loop / stages:6.1f} ns/stage; "
              f"around the loop {1e3 * (cpu - loop):5.2f} ms ({100 * (cpu - loop) / loop:.0f} % "
              f"of the loop; target <= 10 %)", flush=True)


def _median(xs):
    return float(np.median(xs))


def _loop_call(sc):
    """The compiled loop of ``sc`` alone, as a call (prepared once, records reused), warm."""
    from smcarm.engine.cache import closed_loop
    from smcarm.engine.prepare import prepare

    p = prepare(sc)
    rec = p.records()
    args = p.loop_args(rec)
    mod = closed_loop(sc.plant.model.mass_matrix_kernel, sc.plant.model.bias_kernel, sc.law)
    mod.loop(*args)
    return lambda: mod.loop(*args)


def loop_only(sc, repeat: int = 15) -> float:
    """Median CPU seconds of the compiled loop alone (prepared once, records reused)."""
    fn = _loop_call(sc)
    return _median([_cpu(fn) for _ in range(repeat)])


def _drivers(M_k, bias_k, torque_k, zdot_k):
    """Compiled loops over recorded samples calling one part of the stage each, the kernels
    bound as constants (direct calls, as in the engine's loop)."""
    from smcarm.plant.terms import friction_kernel

    @njit
    def plant(qs, dqs, taus, dist, p, fr, solve, reps):
        n = qs.shape[1]
        M, b, f = np.empty((n, n)), np.empty(n), np.empty(n)
        rhs, qdd = np.empty(n), np.empty(n)
        acc = 0.0
        for _ in range(reps):
            for k in range(qs.shape[0]):
                M_k(qs[k], p, M)
                bias_k(qs[k], dqs[k], p, b)
                if solve:
                    friction_kernel(dqs[k], fr, f)
                    for i in range(n):
                        rhs[i] = taus[k, i] - b[i] - f[i] - dist[k, i]
                    lu_solve(M, rhs, qdd)
                    acc += qdd[0]
                acc += M[0, 0] + b[0]
        return acc

    @njit
    def law(es, des, ddrs, zs, qdds, Ms, hs, g, w, nz, with_zdot, reps):
        n = es.shape[1]
        out = np.empty(n)
        dz = np.empty(max(nz, 1))
        acc = 0.0
        for _ in range(reps):
            for k in range(es.shape[0]):
                torque_k(0.0, es[k], des[k], ddrs[k], zs[k], Ms[k], hs[k], g, w, out)
                acc += out[0]
                if with_zdot:
                    zdot_k(0.0, es[k], des[k], ddrs[k], qdds[k], zs[k], g, w, dz)
                    acc += dz[0]
        return acc

    return plant, law


def breakdown(key: str, repeat: int = 9) -> dict[str, float]:
    """ns per stage of each part of the 2R loop, each part run alone in a compiled loop over
    the run's own sampled states (so with the same branches and the same libm arguments), and
    the rest of the loop (stage sums, records, checks) as the difference to the loop alone."""

    sc = smcarm.paper_scenario(1, key)
    stages = 15000 * 6 + 1
    # the loop first: after the parts' drivers ran, the same loop measured up to 1.5x slower
    # in this process (BIFTSMC 206 -> 309 ns per stage; not seen in a process that runs loops
    # only, bench_single_run.py --stages, bench_montecarlo.py)
    loop = 1e9 * loop_only(sc, repeat) / stages
    rec, t, ref = _run(sc, False)
    model = sc.plant.model
    q, dq = np.ascontiguousarray(rec["q"]), np.ascontiguousarray(rec["dq"])
    tau, dist = np.ascontiguousarray(rec["tau"]), np.ascontiguousarray(rec["dist"])
    e = np.ascontiguousarray(q - ref[:, 0, 0])
    de = np.ascontiguousarray(dq - ref[:, 0, 1])
    ddr = np.ascontiguousarray(ref[:, 0, 2])
    z = np.ascontiguousarray(rec["z"]) if rec["z"].shape[1] else np.zeros((len(t), 1))
    qdd = np.ascontiguousarray(rec["qdd"])
    n = model.n
    Ms = np.empty((len(t), n, n))
    hs = np.empty((len(t), n))
    for k in range(len(t)):
        Ms[k] = model.mass_matrix(q[k])
        hs[k] = model.bias(q[k], dq[k])
    fr = sc.plant.friction.as_array()
    w = np.full(sc.law.work_size(n), np.nan)
    nz = rec["z"].shape[1]
    reps = 6  # 6 calls per sample: one per stage, as the loop makes them

    def timed(fn):
        fn()
        return 1e9 * _median([_cpu(fn) for _ in range(repeat)]) / (reps * len(t))

    # the law's kernels as the loop calls them: compiled without reference counting
    from smcarm.engine.cache import law_addresses, law_module

    law_addresses(sc.law)
    lean = law_module(sc.law)
    plant, law = _drivers(model.mass_matrix_kernel, model.bias_kernel, lean.torque, lean.zdot)
    parts = {}
    args = (q, dq, tau, dist, model.params, fr)
    parts["plant M, bias"] = timed(lambda: plant(*args, False, reps))
    parts["friction + LU solve"] = timed(lambda: plant(*args, True, reps)) \
        - parts["plant M, bias"]
    # consecutive calls get other samples' errors: the torque's memo misses, as in the loop,
    # and zdot, called after the torque of its own sample, hits it, as in the loop
    largs = (e, de, ddr, z, qdd, Ms, hs, sc.gains, w, nz)
    parts["law torque"] = timed(lambda: law(*largs, False, reps))
    parts["law zdot"] = timed(lambda: law(*largs, True, reps)) - parts["law torque"] \
        if nz else 0.0
    # negative when the parts alone cost more than in the loop: each is timed with its own call
    # and argument passing, which the loop pays for the law's kernels too but overlaps
    parts["rest (stage sums, records, checks)"] = loop - sum(parts.values())
    parts["loop"] = loop
    return parts


#: C compiler flags of the floors: the plain build, and the fastest this machine's compiler
#: makes, with and without contracting a * b + c into one rounding (FMA), which changes the
#: numbers (Numba, like NumPy, does not contract).
C_FLAGS = (("-O2",), ("-O3", "-march=native"), ("-O3", "-march=native", "-ffp-contract=off"))


def c_floor(key: str, repeat: int = 9, flags: tuple[str, ...] = ("-O2",)
            ) -> tuple[float, np.ndarray] | str:
    """CPU seconds of benchmarks/c_floor.c (cc ``flags``, compiled in this run) on paper case
    1's 15-s run of ``key``, and its final ``q, q̇, τ``; or why there is no floor (no C
    compiler, a failed compile): every ratio to C is measured in the run that prints it."""
    import shutil
    import subprocess
    import tempfile
    from pathlib import Path

    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        return "no C compiler found (cc, gcc or $CC)"
    sc = smcarm.paper_scenario(1, key)
    from smcarm.engine.prepare import prepare

    p = prepare(sc)
    fr = p.fric
    g = np.zeros((16, 2))
    g[:sc.gains.shape[0]] = sc.gains
    law = {"ctc": 0, "biftsmc": 1}[key]
    head = np.array([law, p.nsteps, sc.sim.dt], float)
    data = np.concatenate([head, p.tableau.A.ravel(), p.tableau.b, sc.plant.model.params,
                           fr[0], fr[1], fr[2], g.ravel(), p.q0, p.dq0,
                           p.ref[:, :, :, :].transpose(0, 1, 2, 3).ravel(), p.dist.ravel()])
    with tempfile.TemporaryDirectory() as d:
        exe, inp = Path(d) / "c_floor", Path(d) / "input.bin"
        src = Path(__file__).with_name("c_floor.c")
        r = subprocess.run([cc, *flags, "-o", str(exe), str(src), "-lm"], capture_output=True,
                           text=True)
        if r.returncode:
            return f"benchmarks/c_floor.c did not compile: {r.stderr.strip()[:200]}"
        data.astype("<f8").tofile(inp)
        out = subprocess.run([str(exe), str(inp), str(repeat)], capture_output=True,
                             text=True, check=True).stdout.split()
    return float(out[0]), np.array([float(v) for v in out[1:]])


def print_breakdown(laws=("ctc", "biftsmc")) -> None:
    """The per-stage breakdown of the 2R loop beside the C floor (ns per stage, CPU time)."""
    stages = 15000 * 6 + 1
    print(f"load average {os.getloadavg()[0]:.1f}; the 2R loop per stage, paper case 1, 15 s "
          f"(CPU ns, median), parts timed alone, each in its own compiled loop with its call "
          f"(the rest: the loop minus the parts):")
    for key in laws:
        sc = smcarm.paper_scenario(1, key)
        res = smcarm.simulate(sc)
        sim = _median([_cpu(lambda sc=sc: smcarm.simulate(sc)) for _ in range(9)])
        parts = breakdown(key)  # after simulate's timing: see breakdown
        print(f"  {key}:")
        for name, ns in parts.items():
            print(f"    {name:38s} {ns:7.1f}")
        over = 1e9 * sim / stages - parts["loop"]
        print(f"    {'smcarm.simulate around the loop':38s} {over:7.1f}  "
              f"({100 * over / parts['loop']:.0f} % of the loop; target <= 10 %)")
        for flags in C_FLAGS:
            floor = c_floor(key, flags=flags)
            if isinstance(floor, str):
                print(f"    C floor unavailable ({floor}): no loop / C ratio")
                break
            cns = 1e9 * floor[0] / stages
            last = np.concatenate([res.q[-1], res.dq[-1], res.tau[-1]])
            agree = np.abs(floor[1] - last).max() / np.abs(last).max()
            ratio = parts["loop"] / cns
            name = f"C floor (cc {' '.join(flags)})"
            print(f"    {name:38s} {cns:7.1f}  loop / C = {ratio:.2f}x "
                  f"(target <= 1.5x: {'met' if ratio <= 1.5 else 'NOT met'}); final state "
                  f"agrees to {agree:.0e}")


def main():
    import sys

    if "--stages" in sys.argv[1:]:
        per_stage(repeat=31)
        return
    if "--breakdown" in sys.argv[1:]:
        print_breakdown()
        return
    smcarm.simulate(SC)  # compile / load from cache
    print("15-s BIFTSMC run, paper case 1, DP5 fixed step 1 ms (solve_ivp: RK45 adaptive)")
    print(f"{'implementation':40s} {'wall [s]':>9s} {'ratio':>8s}   e_1 RMS     e_2 RMS",
          flush=True)
    t_cached, res = best_of(lambda: smcarm.simulate(SC), 10)
    e = res.rms_errors()

    def row(name, tt, a, b):
        print(f"{name:40s} {tt:9.4f} {tt / t_cached:7.1f}x  {a:.4e}  {b:.4e}", flush=True)

    row("smcarm (reference cached)", t_cached, e["e_1"], e["e_2"])

    def fresh():
        clear_signal_cache()
        return smcarm.simulate(SC)

    t_fresh, _ = best_of(fresh, 5)
    row("smcarm (reference sampled anew)", t_fresh, e["e_1"], e["e_2"])
    t_np, (tn, Xn) = best_of(numpy_loop, 1)
    e_np = rms(tn, Xn[:, :2])
    row("plain NumPy loop (same DP5)", t_np, e_np[0], e_np[1])
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, 15.0), x0(), method="RK45", rtol=1e-3, atol=1e-6,
                    max_step=1e-3, t_eval=np.arange(15001) * 1e-3)
    t_ivp = time.perf_counter() - t0
    e_ivp = rms(sol.t, sol.y[:2].T)
    row(f"scipy solve_ivp RK45 ({sol.nfev} evals)", t_ivp, e_ivp[0], e_ivp[1])
    print(f"target: <= 0.020 s per warm run -> smcarm {1e3 * t_cached:.1f} ms "
          f"({'met' if t_cached <= 0.02 else 'NOT met'})")
    # per stage, CPU time (robust to other jobs), against the tight-C floor compiled and timed
    # here, in this run (the build issue 9 quoted, reference and disturbance precomputed):
    # target <= 1.5x
    stages = 15000 * 6 + 1
    flags = C_FLAGS[1]
    print(f"load average {os.getloadavg()[0]:.1f}; CPU time per warm 15-s run, reference cached; "
          f"C floor: benchmarks/c_floor.c, cc {' '.join(flags)}, compiled and run now:")
    for key in ("ctc", "biftsmc"):
        sc = smcarm.paper_scenario(1, key)
        smcarm.simulate(sc)
        cpu = min(_cpu(lambda sc=sc: smcarm.simulate(sc)) for _ in range(7))
        floor = c_floor(key, flags=flags)
        if isinstance(floor, str):
            vs = f"C floor unavailable ({floor}): no ratio"
        else:
            vs = (f"C floor {1e3 * floor[0]:.1f} ms -> {cpu / floor[0]:.1f}x (target <= 1.5x: "
                  f"{'met' if cpu <= 1.5 * floor[0] else 'NOT met'})")
        print(f"  {key:8s} {1e3 * cpu:6.1f} ms  {1e9 * cpu / stages:6.0f} ns/stage   {vs}")
    # the local error estimate (T_err, docs/numerics.md): the loop with it against the loop
    # without it, the same run otherwise (CPU time, best of 25 alternating pairs)
    print("local error estimate (DP5's embedded pair), loop with it against without it:")
    for key in ("ctc", "biftsmc"):
        sc = smcarm.paper_scenario(1, key)
        _run(sc, True)
        _run(sc, False)
        on, off = [], []
        for _ in range(25):
            on.append(_cpu(lambda sc=sc: _run(sc, True)))
            off.append(_cpu(lambda sc=sc: _run(sc, False)))
        a, b = min(on), min(off)
        print(f"  {key:8s} with {1e3 * a:6.2f} ms, without {1e3 * b:6.2f} ms: "
              f"{1e9 * (a - b) / stages:+5.1f} ns/stage ({100 * (a / b - 1):+.1f} %)")
    # a law Numba cannot compile runs the same engine as plain Python (docs/own-law.md)
    import dataclasses

    for key in ("ctc", "biftsmc"):
        sc = smcarm.paper_scenario(1, key).with_sim(t_end=1.0)
        law = dataclasses.replace(sc.law, torque=sc.law.torque.py_func, zdot=sc.law.zdot.py_func)
        py = dataclasses.replace(sc, law=law)
        smcarm.simulate(sc)
        smcarm.simulate(py)  # the notice line, once
        fast = min(_cpu(lambda sc=sc: smcarm.simulate(sc)) for _ in range(5))
        slow = _cpu(lambda py=py: smcarm.simulate(py))
        print(f"  {key:8s} Python-path fallback, 1-s run: {slow:.2f} s CPU against "
              f"{1e3 * fast:.2f} ms compiled = {slow / fast:.0f}x")


def _cpu(fn) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


if __name__ == "__main__":
    main()

"""The numbers of docs/observers.md: does a disturbance observer help BIFTSMC and SMC?

    python benchmarks/study_observers.py [section ...]   (sections: realistic lambda panda smc)

Prints one table per section; every run is a shipped scenario with one gain changed.
"""

from __future__ import annotations

import sys
import time

import numpy as np

import smcarm
from smcarm.laws import with_observer
from smcarm.scenario.loader import load_scenarios
from smcarm.studies.compare import realistic_scenario

HEAD = "| law | status | e_1 | e_2 | tau_max | tv_tau | wall |\n|---|---|---|---|---|---|---|"


def composed(sc, kind, **gain):
    law = with_observer(sc.law, kind)
    g = {**sc.gains_input, **gain}
    return sc.with_law(law, **g)


def row(name, sc):
    t0 = time.perf_counter()
    res = smcarm.simulate(sc)
    m = res.metrics()
    es = [m[k] for k in sorted(m) if k.startswith("e_") and k[2:].isdigit()]
    print(f"| {name} | {res.status} | " + " | ".join(f"{x:.3g}" for x in es)
          + f" | {m['tau_max']:.3g} | {m['tv_tau']:.3g} | {time.perf_counter() - t0:.1f} s |",
          flush=True)
    return res


def realistic():
    print("\n## realistic deployment (study.REALISTIC_*), IAE-type e_i of Eq. (51)")
    for case in (1, 2):
        sc = realistic_scenario(smcarm.paper_scenario(case, "biftsmc"))
        print(f"\ncase {case}\n{HEAD}")
        row("BIFTSMC", sc)
        for lg in (10.0, 50.0, 200.0):
            row(f"BIFTSMC+NDOB l={lg:g}", composed(sc, "ndob", l=lg))
        for w0 in (25.0, 100.0):
            row(f"BIFTSMC+ESO omega0={w0:g}", composed(sc, "eso", omega0=w0))
        for case_ideal in (True,):
            if case_ideal:
                ideal = smcarm.paper_scenario(case, "biftsmc")
                row("ideal BIFTSMC", ideal)
                row("ideal BIFTSMC+NDOB l=50", composed(ideal, "ndob", l=50.0))


def lam():
    for real in (False, True):
        print(f"\n## case 2, {'realistic' if real else 'ideal'}: decreasing Lambda\n"
              f"{HEAD}")
        sc = smcarm.paper_scenario(2, "biftsmc")
        lam_rows(realistic_scenario(sc) if real else sc)


def lam_rows(sc):
    for L in (18.0, 3.0, 0.5, 0.05):
        s = sc.with_gains(Lambda=L)
        row(f"BIFTSMC Lambda={L:g}", s)
        row(f"BIFTSMC+NDOB l=50 Lambda={L:g}", composed(s, "ndob", l=50.0))


def metric_errors(res):
    m = res.metrics()
    return [m[f"e_{i + 1}"] for i in range(res.q.shape[1])]


def panda():
    print("\n## panda-joint-sine (Coulomb friction): max |e_i| over [1, 15] s, rad")
    (sc,) = [s for s in load_scenarios("panda-joint-sine") if s.law.key == "biftsmc"]
    sc = sc.with_sim(control_period=0.0)  # the ideal continuous loop (the file samples at 1 kHz)
    for name, s in (("BIFTSMC", sc), ("BIFTSMC+NDOB l=50", composed(sc, "ndob", l=50.0)),
                    ("BIFTSMC+NDOB l=200", composed(sc, "ndob", l=200.0))):
        t0 = time.perf_counter()
        res = smcarm.simulate(s)
        m = (res.t >= 1.0)
        emax = np.abs(res.e[m]).max(axis=0)
        # bursts: max |e| within 50 ms of a velocity reversal, against the rest
        rev = np.zeros_like(res.dq[m], dtype=bool)
        dq = res.dq[m]
        flip = np.sign(dq[1:]) != np.sign(dq[:-1])
        k = int(round(0.05 / (res.t[1] - res.t[0])))
        for j in range(dq.shape[1]):
            for i in np.flatnonzero(flip[:, j]):
                rev[max(0, i - k):i + k + 1, j] = True
        near = np.where(rev, np.abs(res.e[m]), 0).max(axis=0)
        away = np.where(~rev, np.abs(res.e[m]), 0).max(axis=0)
        print(f"{name}: status {res.status}, {time.perf_counter() - t0:.1f} s\n"
              f"  max|e|      {' '.join(f'{x:.2e}' for x in emax)}\n"
              f"  near reversal {' '.join(f'{x:.2e}' for x in near)}\n"
              f"  elsewhere   {' '.join(f'{x:.2e}' for x in away)}\n"
              f"  metrics e_i {' '.join(f'{x:.2e}' for x in metric_errors(res))}",
              flush=True)


def smc():
    print(f"\n## case 2, ideal: SMC with lower Xi\n{HEAD}")
    sc = smcarm.paper_scenario(2, "smc")
    for xi in (18.0, 6.0, 2.0, 0.5):
        s = sc.with_gains(Xi=xi)
        row(f"SMC Xi={xi:g}", s)
        row(f"SMC+NDOB l=50 Xi={xi:g}", composed(s, "ndob", l=50.0))


if __name__ == "__main__":
    todo = sys.argv[1:] or ["realistic", "lambda", "panda", "smc"]
    for name in todo:
        {"realistic": realistic, "lambda": lam, "panda": panda, "smc": smc}[name]()

"""The numbers of docs/deployment.md: the realistic study, the two velocity measurements, and
what each deployment condition contributes, attributed in both orders.

    python benchmarks/study_deployment.py [section ...]
        (sections: realistic velocity attribution start extended; default: all)

Every run is a paper scenario (15 s, metrics over [1, 15] s) under ``study.REALISTIC_SIM`` and
some or all of ``study.REALISTIC_DEPLOYMENT``; RMS errors e_i [rad] and tv_tau [N m].
"""

from __future__ import annotations

import sys
import time

import numpy as np

import smcarm
from smcarm.studies.compare import REALISTIC_DEPLOYMENT, REALISTIC_SIM, realistic_scenario

LAWS = ("ctc", "smc", "nftsmc", "biftsmc")

#: The realistic setting's conditions, in the order docs/deployment.md adds them, each with the
#: REALISTIC_DEPLOYMENT keys it sets (everything else at Deployment's "off" defaults).
CONDITIONS = (
    ("one-sample delay", ("delay_samples",)),
    ("17-bit encoder", ("counts_per_rev",)),
    ("noise on q, dq", ("noise_q", "noise_dq", "seed")),
    ("Levant acceleration (L = 20) instead of the plant's", ("acceleration", "levant_L")),
    ("torque and rate limits, anti-windup", ("torque_limit", "torque_rate_limit",
                                             "anti_windup")),
)


def metrics(sc) -> tuple[dict, float]:
    t0 = time.perf_counter()
    m = smcarm.simulate(sc).metrics()
    return m, time.perf_counter() - t0


def deployed(sc, keys) -> smcarm.Scenario:
    """``sc`` sampled as in the realistic study, with only the REALISTIC_DEPLOYMENT ``keys``."""
    return sc.with_sim(**REALISTIC_SIM).with_deployment(
        **{k: REALISTIC_DEPLOYMENT[k] for k in keys})


def fmt(m: dict) -> str:
    return f"{m['e_1']:.3g} | {m['e_2']:.3g} | {m['tv_tau']:.4g}"


def realistic():
    print("\n## ideal against realistic (study.REALISTIC_*), ratio = realistic / ideal")
    print("| case | controller | e_1 ideal | e_1 realistic | e_2 ideal | e_2 realistic | e_x ratio "
          "| tv_tau ideal | tv_tau realistic | tau_max realistic |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for case in (1, 2):
        for key in LAWS:
            sc = smcarm.paper_scenario(case, key)
            a, _ = metrics(sc)
            b, wall = metrics(realistic_scenario(sc))
            print(f"| {case} | {sc.law.label} | {a['e_1']:.3g} | {b['e_1']:.3g} | {a['e_2']:.3g} "
                  f"| {b['e_2']:.3g} | {b['e_x'] / a['e_x']:.2g} | {a['tv_tau']:.3g} "
                  f"| {b['tv_tau']:.4g} ({b['tv_tau'] / a['tv_tau']:.2g}x) "
                  f"| {b['tau_max']:.3g} |", flush=True)


def velocity():
    print("\n## the measured velocity, realistic setting: a velocity sensor (q' + 1e-3 rad/s "
          "noise, the study's choice) against the encoder's position differenced over 1 ms")
    print("| case | controller | sensor e_1 | difference e_1 | difference, 100 Hz low-pass e_1 "
          "| sensor tv_tau | difference tv_tau | difference, 100 Hz tv_tau |")
    print("|---|---|---|---|---|---|---|---|")
    for case in (1, 2):
        for key in LAWS:
            sc = realistic_scenario(smcarm.paper_scenario(case, key))
            s, _ = metrics(sc)
            d, _ = metrics(sc.with_deployment(velocity="difference", noise_dq=0.0))
            f, _ = metrics(sc.with_deployment(velocity="difference", noise_dq=0.0,
                                              velocity_cutoff_hz=100.0))
            print(f"| {case} | {sc.law.label} | {s['e_1']:.3g} | {d['e_1']:.3g} | {f['e_1']:.3g} "
                  f"| {s['tv_tau']:.4g} | {d['tv_tau']:.4g} | {f['tv_tau']:.4g} |", flush=True)


def attribution():
    base = smcarm.paper_scenario(2, "biftsmc")
    every = [k for _, keys in CONDITIONS for k in keys]
    head = "| condition | e_1 | e_2 | tv_tau |\n|---|---|---|---|"
    print("\n## case 2, BIFTSMC: adding one condition at a time to the ideal sampled controller")
    print(head)
    m, _ = metrics(deployed(base, ()))
    print(f"| sampled 1 kHz, ZOH, plant at 0.2 ms | {fmt(m)} |")
    keys: list[str] = []
    for name, cond in CONDITIONS:
        keys += cond
        m, _ = metrics(deployed(base, keys))
        print(f"| + {name} | {fmt(m)} |", flush=True)
    print("\n## case 2, BIFTSMC: removing one condition at a time from the full setting")
    print(head)
    full, _ = metrics(deployed(base, every))
    print(f"| full setting | {fmt(full)} |")
    for name, cond in CONDITIONS:
        m, _ = metrics(deployed(base, [k for k in every if k not in cond]))
        print(f"| - {name} | {fmt(m)} |", flush=True)
    m, _ = metrics(deployed(base, every).with_deployment(acceleration="filtered_difference"))
    print(f"| full setting with the filtered difference (50 Hz) for the acceleration "
          f"| {fmt(m)} |")


def start():
    print("\n## the first samples under the realistic rate limit (5000, 2000 N m/s at 1 kHz: "
          "5 and 2 N m per sample, from the actuator at rest)")
    print("| case | controller | tau_1 at t = 0, 1, 2 ms | largest step (N m) | samples until "
          "|tau_1| > 40 N m |")
    print("|---|---|---|---|---|")
    for case in (1, 2):
        for key in LAWS:
            sc = realistic_scenario(smcarm.paper_scenario(case, key)).with_sim(t_end=0.2)
            r = smcarm.simulate(sc)
            tau = r.tau[::5]                              # the control samples (dt = 0.2 ms)
            steps = np.abs(np.diff(np.vstack([np.zeros(2), tau]), axis=0)).max()
            big = np.flatnonzero(np.abs(tau[:, 0]) > 40.0)
            print(f"| {case} | {sc.law.label} | {tau[0, 0]:.3g}, {tau[1, 0]:.3g}, "
                  f"{tau[2, 0]:.3g} | {steps:.3g} | {big[0] if len(big) else '-'} |", flush=True)


def extended():
    print("\n## the extended laws under the realistic setting (study.extended_scenarios, gains by "
          "study.EXTENDED_RULE); last n states at 15 s for the adaptive laws")
    print("| case | law | e_1 | e_2 | tau_max | tv_tau | last states |")
    print("|---|---|---|---|---|---|---|")
    from smcarm.studies.compare import extended_scenarios

    for case in (1, 2):
        for sc in extended_scenarios(smcarm.paper_scenarios(case)):
            r = smcarm.simulate(realistic_scenario(sc))
            m = r.metrics()
            last = ", ".join(f"{v:.3g}" for v in r.z[-1, -sc.n:]) if sc.law.key in (
                "asmc", "abiftsmc") else ""
            print(f"| {case} | {sc.law.label} | {m['e_1']:.3g} | {m['e_2']:.3g} "
                  f"| {m['tau_max']:.3g} | {m['tv_tau']:.4g} | {last} |", flush=True)
            variants = []
            if sc.law.key == "stsmc":                     # docs/extensions.md: L = 100
                variants.append(("STSMC L = 100", sc.with_gains(k1=1.5 * 100 ** 0.5, k2=110.0)))
            if sc.law.key == "abiftsmc" and case == 2:    # the grid's next gamma
                variants.append(("ABIFTSMC gamma = 100", sc.with_gains(gamma=100.0)))
            for label, v in variants:
                r = smcarm.simulate(realistic_scenario(v))
                m = r.metrics()
                last = ", ".join(f"{x:.3g}" for x in r.z[-1, -sc.n:]) if "ABIF" in label else ""
                print(f"| {case} | {label} | {m['e_1']:.3g} | {m['e_2']:.3g} "
                      f"| {m['tau_max']:.3g} | {m['tv_tau']:.4g} | {last} |", flush=True)


SECTIONS = {"realistic": realistic, "velocity": velocity, "attribution": attribution,
            "start": start, "extended": extended}

if __name__ == "__main__":
    names = sys.argv[1:] or list(SECTIONS)
    for name in names:
        if name not in SECTIONS:
            sys.exit(f"unknown section {name!r}; sections: {', '.join(SECTIONS)}")
    t0 = time.perf_counter()
    for name in names:
        SECTIONS[name]()
    print(f"\n({time.perf_counter() - t0:.0f} s)")

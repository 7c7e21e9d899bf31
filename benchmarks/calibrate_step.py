"""Calibrate ``step_err`` against dt/2 re-runs: the table of docs/numerics.md.

For every shipped scenario (``smcarm scenarios``) and every law in it, in the scenario's own
(continuous) mode and with the controller sampled every ``dt`` (``control_period = dt``), the
run is repeated at dt/2. Each row prints ``step_err`` at dt and at dt/2 (the mean local error
estimate of the joint positions over the largest window RMS joint error, metrics.py), its peak
form (the largest estimate over the same error: not used, shown for comparison), the ratio
dt/2 / dt of every RMS error ``e_*`` and ``ev_*`` (min and max over them) and of ``tv_tau``,
whether the run is step-dependent (one of those ratios outside [0.99, 1.01]) and whether
``step_err`` flags it at ``--tol`` (default ``DEFAULT_STEP_TOL``). In sampled mode the ``ev_*``
ratios are shown but not counted: there the velocity error's RMS depends on where the samples
fall within a control period (at dt/2 half of them fall mid-period); on the dt grid's own
samples the dt/2 run's ``ev_*`` equal the dt run's. Two stiff CTC rows end the table
(paper-case1, kp = kd^2/4 with kd = 6600 and 3000: the closed loop's double pole at -kd/2, on
and well inside DP5's real stability limit at 1 ms). MuJoCo scenarios have no estimate
(their step_err is NaN).

Run: ``python benchmarks/calibrate_step.py [--markdown] [--scenarios a,b] [--no-mujoco]``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import smcarm
from smcarm.analysis.metrics import DEFAULT_STEP_TOL, window_mask
from smcarm.errors import SimulationDiverged
from smcarm.scenario import load_scenarios, shipped_names

#: A metric whose dt/2 / dt ratio leaves [1 - BAND, 1 + BAND] is step-dependent.
BAND = 0.01


def run(sc):
    """``(metrics, status)`` or ``(None, "diverged")``; the metrics get ``peak``: the largest
    estimate over the window over the largest window RMS joint error."""
    try:
        r = smcarm.simulate(sc)
    except SimulationDiverged:
        return None, "diverged"
    m = r.metrics()
    w = window_mask(r.t, *r.window)
    e = max(v for k, v in m.items() if k.startswith("e_") and k[2:].isdigit())
    est = np.full(len(r.t), np.nan) if r.err is None else r.err  # MuJoCo: no estimate
    m["peak"] = float(np.nanmax(est[w])) / e if not np.all(np.isnan(est[w])) else math.nan
    return m, r.status


def row(name, label, mode, sc, tol):
    """One table row of ``sc`` at its dt against dt/2."""
    t0 = time.perf_counter()
    m1, s1 = run(sc)
    m2, s2 = run(sc.with_sim(dt=sc.sim.dt / 2))
    sec = time.perf_counter() - t0
    out = {"scenario": name, "law": label, "mode": mode, "dt": sc.sim.dt, "sec": sec,
           "status": s1 if m2 is not None else f"{s1} / {s2} at dt/2"}
    if m1 is None or m2 is None:  # a run that diverged at one step only depends on it
        out.update(step_err=m1["step_err"] if m1 else math.nan, peak=math.nan,
                   step_err_half=m2["step_err"] if m2 else math.nan,
                   e_lo=math.nan, e_hi=math.nan, tv=math.nan, ev_lo=math.nan, ev_hi=math.nan,
                   dependent=None if m1 is None and m2 is None else True,
                   flagged=bool(m1 and m1["step_err"] > tol))
        return out
    ratio = {k: m2[k] / m1[k] for k in m1 if k.startswith(("e_", "ev_", "tv_")) and m1[k]}
    e = [v for k, v in ratio.items() if k.startswith("e_")]
    ev = [v for k, v in ratio.items() if k.startswith("ev_")]
    counted = [*e, ratio.get("tv_tau", 1.0), *(ev if mode == "continuous" else ())]
    dep = any(abs(v - 1) > BAND for v in counted)
    out.update(step_err=m1["step_err"], step_err_half=m2["step_err"], peak=m1["peak"],
               e_lo=min(e),
               e_hi=max(e), tv=ratio.get("tv_tau", math.nan), ev_lo=min(ev), ev_hi=max(ev),
               dependent=dep, flagged=m1["step_err"] > tol)
    return out


def rows(names, tol, modes):
    """Every scenario and law, then the stiff CTC cases."""
    for name in names:
        for sc in load_scenarios(name):
            for mode in modes:
                # each mode asked for, whatever the file's own (the URDF files sample at 1 kHz)
                s = sc.with_sim(control_period=0.0 if mode == "continuous" else sc.sim.dt)
                yield row(name, sc.law.label, mode, s, tol)
    ctc = [sc for sc in load_scenarios("paper-case1") if sc.law.key == "ctc"][0]
    for kd in (6600.0, 3000.0):
        stiff = ctc.with_gains(kp=kd * kd / 4, kd=kd)
        for mode in modes:
            s = stiff if mode == "continuous" else stiff.with_sim(control_period=stiff.sim.dt)
            yield row("paper-case1", f"CTC kd={kd:g}", mode, s, tol)


def fmt(v: float) -> str:
    return "-" if v != v else f"{v:.2e}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--markdown", action="store_true", help="print a Markdown table")
    ap.add_argument("--scenarios", help="comma-separated shipped names (default: all)")
    ap.add_argument("--no-mujoco", action="store_true", help="skip the MuJoCo scenarios")
    ap.add_argument("--tol", type=float, default=DEFAULT_STEP_TOL, help="step_tol to test")
    ap.add_argument("--modes", default="continuous,sampled",
                    help="continuous, sampled or both (default)")
    args = ap.parse_args()
    names = args.scenarios.split(",") if args.scenarios else shipped_names()
    if args.no_mujoco:
        names = [n for n in names if "mujoco" not in n]
    modes = args.modes.split(",")
    head = ["scenario", "law", "mode", "step_err dt", "step_err dt/2", "peak dt", "e_* ratio",
            "tv_tau ratio", "ev_* ratio", "step-dependent", "flagged", "status"]
    if args.markdown:
        print("| " + " | ".join(head) + " |")
        print("|---" * len(head) + "|")
    else:
        print(f"step_tol = {args.tol:g}; step-dependent: an e_* or tv_tau ratio dt/2 / dt "
              f"outside [{1 - BAND:g}, {1 + BAND:g}]")
    agree = total = 0
    for r in rows(names, args.tol, modes):
        if r["dependent"] is not None:  # diverged at both steps: nothing to compare
            total += 1
            agree += r["dependent"] == r["flagged"]
        cells = [r["scenario"], r["law"], r["mode"], fmt(r["step_err"]),
                 fmt(r["step_err_half"]), fmt(r["peak"]), f"{r['e_lo']:.3f}–{r['e_hi']:.3f}",
                 f"{r['tv']:.3f}", f"{r['ev_lo']:.3f}–{r['ev_hi']:.3f}",
                 {True: "yes", False: "no", None: "-"}[r["dependent"]],
                 "yes" if r["flagged"] else "no",
                 r["status"]]
        if args.markdown:
            print("| " + " | ".join(cells) + " |", flush=True)
        else:
            print("  ".join(cells) + f"  ({r['sec']:.1f} s)", flush=True)
    print(f"\nflag agrees with the dt/2 re-run on {agree} of {total} rows "
          f"(step_tol = {args.tol:g})")


if __name__ == "__main__":
    main()

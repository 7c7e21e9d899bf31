"""Time per ``Controller.update`` called from Python: median and tail, against real-loop budgets.

The budgets are a robot's control period: Franka FCI runs at 1 kHz (1 ms), UR RTDE at 500 Hz
(2 ms). Targets (issue 14): on the paper's 2R arm, a median of at most 5 µs and a 99.9th
percentile of at most 20 µs; UR5 is printed beside. Each update is timed on its own
(``perf_counter_ns`` around one call), so the percentiles show the tail a real loop sees;
``update`` is timed with the reference passed and with the controller's own reference (sampled
into its buffers). Printed beside them, in the same run: the timer alone, an empty Python call,
and a bare call of the compiled function with the same arguments (Numba's own dispatch plus the
law), whose difference to ``update`` is what the Python side costs (input checks, bookkeeping,
and for the own reference the sampling).

Then the first update against the others (issue 22): each case in a fresh process (as a robot's
node starts), with the compiled code in the disk cache. ``configure()`` is timed, then the first
``update`` after ``activate`` and the median of the next ones. Before ``configure`` existed, the
first update did its work itself (loading the compiled update; configure adds only its ten dry
updates, a few percent of its time at most: on UR5 each one solves the IK reference, 0.35 ms):
"before" is configure + first update, "after" the first update alone, both as multiples of the
median update of the same process. Last, the median of updates that
each come two periods after the last one (the missed-period policy's path).

Usage: ``python benchmarks/bench_controller.py [--n 20000] [--repeat 3] [--first-only]``
"""

from __future__ import annotations

import argparse
import gc
import json
import subprocess
import sys
import time
import warnings

import numpy as np

import smcarm


def timed(fn, n: int) -> np.ndarray:
    """Seconds of each of ``n`` calls of ``fn(k)`` (``k`` = call index), garbage collector off
    (a real-time loop would not let it run either; its pauses are not the controller's)."""
    out = np.empty(n)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k in range(n):
            t0 = clock()
            fn(k)
            out[k] = clock() - t0
    finally:
        gc.enable()
    return out * 1e-9


def stats(samples: np.ndarray) -> tuple[float, float, float]:
    """Median, 99th and 99.9th percentile, in µs."""
    return tuple(float(x) * 1e6 for x in np.percentile(samples, [50, 99, 99.9]))


def best(fn, n: int, repeat: int) -> tuple[float, float, float]:
    """:func:`stats` of the repetition with the lowest median (the least disturbed by the other
    processes on the machine)."""
    return min((stats(timed(fn, n)) for _ in range(repeat)), key=lambda s: s[0])


def bench(sc, n: int, repeat: int) -> dict:
    ctrl = smcarm.Controller.from_scenario(sc)
    m, P = sc.n, ctrl.period
    q, dq = np.full(m, 0.1), np.zeros(m)
    ref = [np.full(m, 0.1), np.zeros(m), np.zeros(m)]
    qdd = np.zeros(m)
    ctrl.reset(q)
    ctrl.update(0.0, q, dq, *ref, qdd=qdd)  # compile or load
    ctrl.reset(q)
    ctrl.update(0.0, q, dq, qdd=qdd)  # and the own reference's first sample
    out = {}
    start = [1]

    def passed(k):
        ctrl.update((start[0] + k) * P, q, dq, *ref, qdd=qdd)

    def own(k):
        ctrl.update((start[0] + k) * P, q, dq, qdd=qdd)

    for name, fn in (("passed", passed), ("own", own)):
        results = []
        for _ in range(repeat):
            ctrl.reset(q)
            ctrl.update(0.0, q, dq, *ref, qdd=qdd)
            results.append(stats(timed(fn, n)))
        out[name] = min(results, key=lambda s: s[0])
    args = (False, 0.001, q, dq, *ref, qdd, *ctrl._tail)  # what update passes, the law last
    fn = ctrl._fn
    out["compiled"] = best(lambda k: fn(*args), n, repeat)
    return out


def _cases() -> list:
    """(name, scenario, target) of the benchmarked cases (UR5 where Pinocchio is installed)."""
    cases = [("paper 2R, BIFTSMC", smcarm.paper_scenario(1, "biftsmc"), (5.0, 20.0)),
             ("paper 2R, CTC", smcarm.paper_scenario(1, "ctc"), (5.0, 20.0))]
    try:
        from smcarm.scenario import shipped_path

        ur5 = {s.law.key: s for s in smcarm.load_scenarios(shipped_path("ur5-circle"))}
        cases += [("UR5, BIFTSMC", ur5["biftsmc"], None), ("UR5, CTC", ur5["ctc"], None)]
    except smcarm.ScenarioError as err:  # Pinocchio not installed
        print(f"UR5 skipped: {err}")
    return [(name, sc.with_sim(control_period=1e-3).with_deployment(acceleration="levant"),
             target) for name, sc, target in cases]


def first_update(index: int, n: int) -> dict:
    """In this (fresh) process: configure's time [s], the first update's and the median of
    the ``n`` next ones [µs], reference passed."""
    name, sc, _ = _cases()[index]
    ctrl = smcarm.Controller.from_scenario(sc)
    m, P = sc.n, ctrl.period
    q, dq = np.full(m, 0.1), np.zeros(m)
    ref = [np.full(m, 0.1), np.zeros(m), np.zeros(m)]
    t0 = time.perf_counter()
    ctrl.configure()
    configure = time.perf_counter() - t0
    ctrl.activate(q)
    times = timed(lambda k: ctrl.update(k * P, q, dq, *ref), n + 1)
    # then updates two periods apart: each one misses a period (the first one warns)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", smcarm.controller.MissedPeriodWarning)
        late = timed(lambda k: ctrl.update((n + 2 * (k + 1)) * P, q, dq, *ref), 201)[1:]
    assert ctrl.missed_periods == 201
    return {"case": name, "configure_s": configure, "first_us": times[0] * 1e6,
            "median_us": float(np.median(times[1:])) * 1e6,
            "late_us": float(np.median(late)) * 1e6}


def print_first_updates(n: int) -> None:
    print(f"\nfirst update against the median of the next {n}, each case in a fresh process")
    print(f"{'case':18s} {'configure':>10s} {'first':>9s} {'median':>8s}  "
          f"{'before: first / median':>23s} {'after':>7s} {'late update':>12s}")
    for i in range(len(_cases())):
        run = subprocess.run([sys.executable, __file__, "--first-case", str(i), "--n",
                              str(n)], capture_output=True, text=True, check=True)
        r = json.loads(run.stdout.strip().splitlines()[-1])
        before = (r["configure_s"] * 1e6 + r["first_us"]) / r["median_us"]
        print(f"{r['case']:18s} {r['configure_s'] * 1e3:8.1f} ms {r['first_us']:6.1f} µs "
              f"{r['median_us']:5.2f} µs  {before:23.0f} {r['first_us'] / r['median_us']:7.1f} "
              f"{r['late_us']:9.1f} µs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="timed calls per repetition")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions (the best is shown)")
    ap.add_argument("--first-only", action="store_true",
                    help="only the first update against the others")
    ap.add_argument("--first-case", type=int, help=argparse.SUPPRESS)  # the fresh process
    a = ap.parse_args()
    if a.first_case is not None:
        print(json.dumps(first_update(a.first_case, min(a.n, 2000))))
        return
    if a.first_only:
        print_first_updates(min(a.n, 2000))
        return
    timer = best(lambda k: None, a.n, a.repeat)

    def empty(k):
        return None

    call = best(lambda k: empty(k), a.n, a.repeat)
    print(f"timer alone:       median {timer[0]:.2f} µs, p99.9 {timer[2]:.2f} µs")
    print(f"empty Python call: median {call[0]:.2f} µs, p99.9 {call[2]:.2f} µs")
    print(f"\n{'case':18s} {'call':26s} {'median':>7s} {'p99':>7s} {'p99.9':>7s}  "
          f"{'target [µs]':>17s} {'met':>4s} {'median of 1 ms':>15s}")
    for name, sc, target in _cases():
        r = bench(sc, a.n, a.repeat)
        for call_name in ("passed", "own", "compiled"):
            med, p99, p999 = r[call_name]
            label = {"passed": "update, reference passed", "own": "update, own reference",
                     "compiled": "compiled call alone"}[call_name]
            if target is not None and call_name != "compiled":
                tgt = f"≤ {target[0]:g}, ≤ {target[1]:g}"
                met = "yes" if med <= target[0] and p999 <= target[1] else "no"
            else:
                tgt, met = "", ""
            print(f"{name:18s} {label:26s} {med:7.2f} {p99:7.2f} {p999:7.2f}  {tgt:>17s} "
                  f"{met:>4s} {med / 10:14.2f}%")
        checks = r["passed"][0] - r["compiled"][0]
        sampling = r["own"][0] - r["passed"][0]
        print(f"{name:18s} Python side of update (median): {checks:.2f} µs checks and "
              f"bookkeeping, {sampling:+.2f} µs sampling the own reference")
    print_first_updates(min(a.n, 2000))


if __name__ == "__main__":
    main()

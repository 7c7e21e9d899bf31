"""First compile of a closed loop: CPU seconds in a new process on an empty cache, per law.

Each row is one new Python process with ``SMCARM_CACHE_DIR`` and ``NUMBA_CACHE_DIR`` pointing
at a folder that is empty for the first row of a group and kept for the next ones, so that:

* the first row of each group is what a new user waits for (a fresh clone, nothing compiled):
  the closed loop of the model kind (compiled once, shared by every law) and the law's kernels;
* a second law in the same cache shows what one more law costs: its kernels alone;
* a second URDF robot with a law already compiled shows that the loop is per model kind,
  not per robot: it compiles nothing (0 new cache files);
* the last row reloads the cached loop.

Numba's own start-up (its first compiled call in a process, about 0.5 s) is timed apart, before.
The figure to hold against the target (4 s CPU per first compile of a law) is the compile
column of the rows that compile a law's kernels alone; the loop's compile, once per model kind,
is printed beside them. Run: ``python benchmarks/bench_compile.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

TARGET = 4.0

_CHILD = """
import sys, time
from numba import njit
c0 = time.process_time()
njit(lambda x: x + 1)(1)
start = time.process_time() - c0
import smcarm
from smcarm.scenario import load_scenarios, shipped_path
name, law = sys.argv[1], sys.argv[2]
sc = next(s for s in load_scenarios(shipped_path(name)) if s.law.key == law)
sc = sc.with_sim(t_end=0.01, window=(0.0, 0.01))
from smcarm.engine.prepare import prepare
prepare(sc)  # the reference's own kernels, apart from the loop
c0, t0 = time.process_time(), time.perf_counter()
smcarm.simulate(sc)
print(start, time.process_time() - c0, time.perf_counter() - t0)
"""

GROUPS = (
    ("2R arm", (("paper-case1", "ctc"), ("paper-case1", "biftsmc"), ("paper-case1", "smc"),
                ("paper-case1", "ctc"))),
    ("URDF arms", (("ur5-circle", "biftsmc"), ("panda-joint-sine", "biftsmc"),
                   ("ur5-circle", "ctc"), ("ur5-circle", "biftsmc"))),
)


def _files(d: Path, pattern: str = "*") -> int:
    return sum(1 for p in d.rglob(pattern) if p.is_file())


def main() -> None:
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; CPU seconds of a "
          f"new process's first call (a 10-step run); target <= {TARGET:g} s per first "
          f"compile of a law")
    print(f"  {'scenario':18s} {'law':8s} {'compile [s CPU]':>16s} {'wall [s]':>9s} "
          f"{'new files':>10s}  {'compiled':22s} Numba start-up")
    for group, rows in GROUPS:
        print(f" {group}:")
        with tempfile.TemporaryDirectory() as d:
            env = dict(os.environ, SMCARM_CACHE_DIR=d, NUMBA_CACHE_DIR=d,
                       SMCARM_COMPILE_NOTICE="0")
            for name, law in rows:
                before = _files(Path(d))
                loops = _files(Path(d), "smcarm_loop_*.py")
                laws = _files(Path(d), "smcarm_law_*.py")
                r = subprocess.run([sys.executable, "-c", _CHILD, name, law], env=env,
                                   capture_output=True, text=True, check=True)
                start, cpu, wall = (float(v) for v in r.stdout.split()[-3:])
                new = _files(Path(d)) - before
                new_loop = _files(Path(d), "smcarm_loop_*.py") > loops
                new_law = _files(Path(d), "smcarm_law_*.py") > laws
                if new_loop:  # once per model kind, whichever law comes first
                    what, verdict = "model kind's loop + law", ""
                elif new_law:
                    what, verdict = "law's kernels", "met" if cpu <= TARGET else "NOT met"
                else:
                    what, verdict = "nothing", ""
                print(f"  {name:18s} {law:8s} {cpu:16.2f} {wall:9.2f} {new:10d}  {what:22s} "
                      f"{start:.2f}   {verdict}", flush=True)


if __name__ == "__main__":
    main()

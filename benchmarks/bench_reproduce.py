"""Wall time of ``smcarm reproduce`` from a cold start (empty Numba cache) and warm.

Runs the command twice in subprocesses with ``NUMBA_CACHE_DIR`` pointing at a fresh temporary
directory: the first run compiles every kernel, the second loads them from that cache.
Run: ``python benchmarks/bench_reproduce.py``. Target: cold <= 15 s wall on a 2-core machine
(install excluded). The load average is printed beside: other jobs on the machine lengthen
both runs.
"""

import os
import subprocess
import sys
import tempfile
import time


def run(out, env):
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "smcarm.cli", "reproduce", "--out", out, "--quiet",
                    "--force"], check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main():
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "NUMBA_CACHE_DIR": os.path.join(tmp, "numba-cache")}
        cold = run(os.path.join(tmp, "out1"), env)
        warm = run(os.path.join(tmp, "out2"), env)
    print(f"smcarm reproduce: cold start {cold:.1f} s, warm cache {warm:.1f} s "
          f"(compile share {100 * (cold - warm) / cold:.0f} %); target cold <= 15 s: "
          f"{'met' if cold <= 15 else 'NOT met'} (load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()

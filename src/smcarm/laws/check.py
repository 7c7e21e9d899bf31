"""``smcarm laws --check NAME``: run a law's kernels where a mistake cannot hide.

A law's kernels are compiled Numba code: an index past the end of an array reads garbage or
writes over memory (a segfault, or a wrong torque with no message), an entry the kernel forgets
to write keeps whatever the buffer held, and an ``np.empty`` inside a kernel allocates at every
call of a 1 kHz loop. :func:`check_law` runs the law's ``torque`` and ``zdot`` in a fresh process
compiled with Numba's bounds checking (``NUMBA_BOUNDSCHECK=1``) and its allocation counters
(``NUMBA_NRT_STATS=1``), for every joint count of smcarm's shipped robots, on random states,
with every output buffer filled with NaN first. It reports:

* out-of-bounds reads and writes (Numba names the kernel and the index);
* outputs left unwritten or not finite;
* allocations per call (a law in a real loop should make none);
* a crash of the process (its signal), should the kernel still manage one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field

import numpy as np

#: Random states tried per joint count.
SAMPLES = 20


@dataclass
class CheckReport:
    """What :func:`check_law` found.

    Attributes
    ----------
    law : str
        The law's key.
    sizes : list of int
        Joint counts checked.
    problems : list of str
        One line per problem found (empty: the law passed).
    allocations : dict
        NRT allocations per call made by the kernel itself (beyond Numba's wrapping of the
        array arguments), per kernel (``torque``, ``zdot``), largest over sizes.
    """

    law: str
    sizes: list[int] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    allocations: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """No problem found."""
        return not self.problems

    def lines(self) -> list[str]:
        """The report as console lines."""
        sizes = ", ".join(map(str, self.sizes)) or "-"
        out = [f"law {self.law!r}: checked n = {sizes} joints, {SAMPLES} random states each, "
               "bounds checking on, outputs NaN-filled"]
        out += [f"  problem: {p}" for p in self.problems]
        alloc = ", ".join(f"{k} {v:g}" for k, v in self.allocations.items())
        if alloc:
            out.append(f"  allocations per call: {alloc}")
        out.append("  ok" if self.ok else f"  {len(self.problems)} problem(s) found")
        return out


def robot_sizes() -> list[int]:
    """Joint counts of smcarm's shipped robots (the paper's arm and the built-in URDF arms)."""
    from smcarm.robots.urdf import BUILTIN

    return sorted({2} | {len(s.joints) for s in BUILTIN.values() if s.joints})


def sample_gains(law, n: int) -> np.ndarray:
    """Defaults, and for gains without one the middle of their tuning range (log-middle for
    log-scale gains), else a value inside their allowed interval."""
    given = {}
    for p in law.params:
        if p.default is not None:
            continue
        if p.tune is not None:
            lo, hi = p.tune
            given[p.name] = float(np.sqrt(lo * hi)) if p.log else 0.5 * (lo + hi)
        else:
            hi = p.hi if np.isfinite(p.hi) else p.lo + 2.0
            given[p.name] = 0.5 * (p.lo + hi)
    return law.pack(given, n)


def random_arguments(law, n: int, rng) -> tuple[np.ndarray, ...]:
    """Finite random kernel arguments for ``n`` joints: ``e, ė, q̈_ref, q̈, z, M̂, ĥ, w``, with
    ``M̂`` symmetric positive definite and ``w`` NaN-filled (as the engine starts it) except
    the law's declared inputs, which hold random values (the task dimension ``min(3, n)``)."""
    from smcarm.laws.base import INPUTS, input_size

    e, de, ddr, qdd = (rng.normal(0, 0.1, n) for _ in range(4))
    z = rng.normal(0, 0.01, law.states_per_joint * n)
    A = rng.normal(size=(n, n))
    Mh = A @ A.T + n * np.eye(n)
    hh = rng.normal(0, 5.0, n)
    w = np.full(law.work_size(n), np.nan)
    for name, off in zip(INPUTS, law.input_offsets(n), strict=True):
        if off >= 0:
            size = input_size(name, n)
            w[off:off + size] = rng.normal(0, 1.0, size)
            if name == "task":  # its first entry is the task dimension (1 to 3)
                w[off] = min(3, n)
    return e, de, ddr, qdd, z, Mh, hh, w


def _probe(key: str, sizes: list[int], samples: int, seed: int) -> dict:
    """The check itself; runs inside the checking process (see :func:`check_law`)."""
    from numba import njit
    from numba.core.runtime import rtsys

    from smcarm.laws import get_law

    njit(lambda: 0)()  # the runtime (and its counters) starts with the first compile
    law = get_law(key)
    rng = np.random.default_rng(seed)
    problems: list[str] = []
    alloc = {"torque": 0.0, "zdot": 0.0}

    def run(kernel, name, args, out, n, count):
        before = rtsys.get_allocation_stats().alloc
        try:
            kernel(*args)
        except IndexError as err:
            problems.append(f"{name}, n = {n}: out-of-bounds access ({err})")
            return False
        except Exception as err:  # a Numba typing error, a ZeroDivisionError...
            first = str(err).strip().splitlines()[0] if str(err).strip() else ""
            problems.append(f"{name}, n = {n}: {type(err).__name__}: {first}"[:300])
            return False
        if count:  # the first call of a size compiles: allocations are counted after it
            # calling from Python wraps each array argument once (one NRT allocation each):
            # what is left is the kernel's own
            wrap = sum(isinstance(a, np.ndarray) for a in args)
            alloc[name] = max(alloc[name],
                              float(rtsys.get_allocation_stats().alloc - before - wrap))
        bad = np.flatnonzero(~np.isfinite(out))
        if bad.size:
            problems.append(f"{name}, n = {n}: output entries {bad[:8].tolist()} left "
                            "unwritten or not finite (buffer was NaN-filled)")
            return False
        return True

    for n in sizes:
        g = sample_gains(law, n)
        nz = law.states_per_joint * n
        for k in range(samples):
            e, de, ddr, qdd, z, Mh, hh, w = random_arguments(law, n, rng)
            tau = np.full(n, np.nan)
            t = 0.01 * k
            if not run(law.torque, "torque", (t, e, de, ddr, z, Mh, hh, g, w, tau), tau, n,
                       k > 0):
                break
            if nz:
                dz = np.full(nz, np.nan)
                if not run(law.zdot, "zdot", (t, e, de, ddr, qdd, z, g, w, dz), dz, n,
                           k > 0):
                    break
    return {"problems": problems, "allocations": alloc}


def check_law(key: str, samples: int = SAMPLES, seed: int = 0,
              timeout: float = 600.0) -> CheckReport:
    """Check a registered law's kernels (see the module docstring).

    Parameters
    ----------
    key : str
        A law in the registry (built-in or plugin). Laws registered at run time in this
        process are checked too when their module can be imported by name.
    samples : int
        Random states per joint count.
    seed : int
        Seed of the random states.
    timeout : float
        Seconds the checking process may take (compiling included).

    Returns
    -------
    CheckReport
    """
    from smcarm.laws import get_law

    law = get_law(key)
    sizes = robot_sizes()
    report = CheckReport(law.key, sizes)
    mods = sorted({getattr(law.torque, "__module__", ""), getattr(law.zdot, "__module__", "")}
                  - {"", "__main__"})
    mods = [m for m in mods if not m.startswith(("smcarm_obs_", "smcarm_loop_"))]  # generated
    with tempfile.TemporaryDirectory(prefix="smcarm-check-") as tmp:
        env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "NUMBA_NRT_STATS": "1",
               "NUMBA_CACHE_DIR": tmp, "SMCARM_CACHE_DIR": tmp}
        code = ("import json, sys\n"
                "from smcarm.laws.registry import import_law_modules\n"
                f"import_law_modules({mods!r})\n"
                "from smcarm.laws.check import _probe\n"
                f"r = _probe({law.key!r}, {sizes!r}, {int(samples)}, {int(seed)})\n"
                "print('SMCARM-CHECK ' + json.dumps(r))\n")
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, timeout=timeout)
    line = next((x for x in proc.stdout.splitlines() if x.startswith("SMCARM-CHECK ")), None)
    if proc.returncode < 0:
        report.problems.append(f"the kernels crashed the checking process (signal "
                               f"{-proc.returncode}); bounds checking did not catch it")
    elif line is None:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        report.problems.append(f"the checking process failed (exit {proc.returncode}): "
                               f"{tail}"[:300])
    else:
        found = json.loads(line[len("SMCARM-CHECK "):])
        report.problems += found["problems"]
        report.allocations = found["allocations"]
        for name, count in report.allocations.items():
            if count > 0:
                report.problems.append(f"{name} allocates ({count:g} NRT allocations in one "
                                       "call): a real-time loop should allocate nothing")
    return report

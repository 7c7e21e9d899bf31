"""Compile estimates: whether a call will compile, and the one line that announces it.

When a call has to compile a closed loop (nothing of it in this process nor in the disk cache),
one line on stderr says so first (on a terminal, or with ``SMCARM_COMPILE_NOTICE=1``): a
one-time cost, and how long the last compile on this machine took (:func:`compile_estimate`,
kept in the cache folder).
"""

from __future__ import annotations

import os
import sys
import types

from smcarm.engine.integrity import _GENERATED, _entries, _write_atomic, cache_dir, numba_cache_path
from smcarm.engine.keys import is_compiled

#: CPU seconds a first compile of a closed loop takes here before one was measured (a 2-core
#: machine: benchmarks/bench_compile.py).
COMPILE_SECONDS = 8.0
_COMPILE_FILE = "compile-seconds.json"
_NOTICED_COMPILE: set[str] = set()


def _will_compile(module: types.ModuleType, fn) -> bool:
    """Whether calling ``fn`` of ``module`` compiles: no machine code of it in this process and,
    for a disk-cached module, no index of it in Numba's cache."""
    if not is_compiled(fn) or fn.overloads:
        return False
    if module.__name__ not in _GENERATED:
        return True                       # compiled in memory: every new process compiles
    path = numba_cache_path(module)
    if path is None:
        return True
    stem = f"{module.__name__}.{fn.py_func.__name__}-"
    return not any(p.name.startswith(stem) and p.suffix == ".nbi"
                   for p in _entries(path, module.__name__))


def compile_estimate() -> float:
    """CPU seconds of the last first compile of a closed loop measured on this machine (kept
    in :func:`cache_dir`), else :data:`COMPILE_SECONDS`."""
    import json

    try:
        v = float(json.loads((cache_dir() / _COMPILE_FILE).read_text())["seconds"])
        return v if 0.0 < v < 1e4 else COMPILE_SECONDS
    except (OSError, ValueError, KeyError, TypeError):
        return COMPILE_SECONDS


def _remember_compile(seconds: float) -> None:
    import json

    try:
        _write_atomic(cache_dir() / _COMPILE_FILE, json.dumps({"seconds": round(seconds, 2)})
                      .encode())
    except OSError:
        pass  # an unwritable cache keeps the default estimate


def _compile_notices() -> bool:
    """Whether to announce compiles: on a terminal (``SMCARM_COMPILE_NOTICE`` = 1 / 0 forces it
    on / off), so that logs and pipes that parse stderr see only warnings and errors."""
    env = os.environ.get("SMCARM_COMPILE_NOTICE")
    if env in ("0", "1"):
        return env == "1"
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def _notice_compile(module: types.ModuleType, label: str | None) -> None:
    if module.__name__ in _NOTICED_COMPILE or not _compile_notices():
        return
    _NOTICED_COMPILE.add(module.__name__)
    what = f" ({label})" if label else ""
    kept = (f"kept in {cache_dir()} for later runs" if module.__name__ in _GENERATED
            else "not kept: the cache cannot be written")
    print(f"smcarm: compiling a closed loop{what}: a one-time cost of about "
          f"{compile_estimate():.0f} s of CPU, {kept}", file=sys.stderr, flush=True)

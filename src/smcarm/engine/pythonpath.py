"""The Python path: the template as plain Python, for kernels Numba cannot compile.

A law in plain NumPy, a model over Python bindings, a law kernel that breaks the kernel contract
or one Numba fails to compile runs on the same template text executed with ``jit`` = identity:
slow (100-150x), for prototyping, announced once per law and reason (:func:`_notice`).
"""

from __future__ import annotations

import sys
import types
from collections.abc import Callable
from pathlib import Path

from smcarm.engine import template
from smcarm.engine.codegen import KERNELS, _exec, _with_fd
from smcarm.engine.integrity import _LOADED


def python_module(M_k: Callable, bias_k: Callable) -> types.ModuleType:
    """The template as plain Python, for kernels Numba cannot compile.

    Compiled model kernels are called through their Python functions, so that the whole loop
    runs in one interpreter (a compiled call per stage would not be faster than the
    interpreted arithmetic around it); the law's kernels enter as Python functions too
    (:func:`closed_loop`).
    """
    kernels = {k: getattr(f, "py_func", f) for k, f in _with_fd(
        dict(zip(KERNELS, (M_k, bias_k), strict=True))).items()}
    key = ("python",) + tuple(id(f) for f in kernels.values())
    hit = _LOADED.get(key)
    if hit is None:  # the template as it stands: its kernels block is the Python path's
        hit = _exec(f"smcarm_loop_py_{abs(hash(key))}",
                    Path(template.__file__).read_text(encoding="utf-8"), template.__file__,
                    kernels)
        _LOADED[key] = hit
    return hit


_FAILED: dict[tuple, str] = {}   # kernels Numba could not compile → why
_NOTICED: set[tuple] = set()


def _notice(law, why: str) -> None:
    key = (law.key, why)
    if key not in _NOTICED:
        _NOTICED.add(key)
        print(f"smcarm: notice: law {law.key!r} runs on the Python-path loop ({why}); expect "
              f"it to be 100-150x slower than a compiled law (docs/own-law.md)", file=sys.stderr)


def _failure_key(M_k, bias_k, law) -> tuple:
    return tuple(id(k) for k in (M_k, bias_k, law.torque, law.zdot))

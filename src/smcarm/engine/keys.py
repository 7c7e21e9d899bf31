"""The keys of the compiled-code cache: which source a compiled loop or law module contains.

A generated module's name hashes the kernels' qualified names and the source of every file
whose compiled code it holds (:func:`dependency_files`): the template, the kernels' modules (a
plugin law's included) and, transitively, the modules of every compiled function they call.
Editing a law, a model or the engine therefore never loads stale machine code, while editing
code the loop does not contain (plots, reports, the CLI, the cache's own Python modules) keeps
every compiled loop. :func:`importable` says whether a kernel can be named in a generated
module's imports, i.e. whether its module can be cached on disk at all.
"""

from __future__ import annotations

import hashlib
import inspect
import sys
from pathlib import Path

from smcarm.engine import template


def _code_names(code) -> set[str]:
    """Global names a code object (and the code nested in it) refers to."""
    names = set(code.co_names)
    for const in code.co_consts:
        if inspect.iscode(const):
            names |= _code_names(const)
    return names


def is_compiled(fn) -> bool:
    """Whether ``fn`` is a Numba dispatcher (usable inside a compiled loop)."""
    from numba.extending import is_jitted

    return is_jitted(fn)


def dependency_files(funcs) -> list[Path]:
    """Source files of ``funcs`` and of every compiled function they reach through their
    globals (the code a Numba compile of ``funcs`` contains), sorted. Plain functions of the
    same module are followed too (the template's, before ``jit`` makes them compiled), and so
    are modules named as globals (``biftsmc.torque``): the module's file and the compiled
    functions reached as its attributes."""
    files: set[Path] = set()
    seen: set[int] = set()
    stack = list(funcs)
    while stack:
        obj = stack.pop()
        py = getattr(obj, "py_func", obj)
        if not inspect.isfunction(py) or id(py) in seen:
            continue
        seen.add(id(py))
        try:
            files.add(Path(inspect.getsourcefile(py)).resolve())
        except TypeError:
            continue
        glb = py.__globals__
        names = _code_names(py.__code__)
        for k in names:
            f = glb.get(k)
            if inspect.ismodule(f):
                # ``module.fn`` (ABIFTSMC calls ``biftsmc.torque``): the module's source (its
                # constants compile in too) and every compiled function the code names in it
                # (numpy, math: only when the code reaches a compiled function in them)
                reached = [a for a in (getattr(f, m, None) for m in names) if is_compiled(a)]
                src = getattr(f, "__file__", None)
                ours = f.__name__.partition(".")[0] == py.__module__.partition(".")[0]
                if src and src.endswith(".py") and (reached or ours):
                    files.add(Path(src).resolve())
                stack.extend(reached)
            elif is_compiled(f) or (inspect.isfunction(f) and f.__module__ == py.__module__):
                stack.append(f)
    return sorted(files)


def _template_functions() -> list:
    return [f for f in vars(template).values() if inspect.isfunction(f)
            and f.__module__ == template.__name__]


def _source_digest(funcs, extra: tuple[Path, ...] = ()) -> str:
    """A hash of the source of every file :func:`dependency_files` finds for ``funcs``, and
    of ``extra``."""
    h = hashlib.sha1()
    for path in sorted({*dependency_files(funcs), *extra}):
        h.update(str(path).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _code_digest(kernels) -> str:
    """The source digest of a loop module: the template, the intrinsics its header imports
    and the model ``kernels``."""
    from smcarm import _numba as numba_internals
    from smcarm.engine import firstclass

    return _source_digest([*_template_functions(), *kernels],
                          (Path(firstclass.__file__).resolve(),
                           Path(numba_internals.__file__).resolve()))


def law_digest(law) -> str:
    """The source digest of a law's kernel module: its kernels and what they call."""
    return _source_digest([law.torque, law.zdot])


def importable(fn) -> tuple[str, str] | None:
    """``(module, name)`` under which ``fn`` can be imported, or None."""
    py = getattr(fn, "py_func", fn)
    mod, qual = getattr(py, "__module__", None), getattr(py, "__qualname__", "")
    if not mod or mod == "__main__" or "<" in qual or "." in qual:
        return None
    m = sys.modules.get(mod)
    if m is None or getattr(m, qual, None) is not fn:
        return None
    return mod, qual

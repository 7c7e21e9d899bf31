"""One compiled closed loop per (model, law) pair, generated from :mod:`smcarm.engine.template`
and kept on disk.

Why generated modules: Numba can compile a loop that takes kernels as arguments, but a cache
entry keyed by a dispatcher-typed argument never matches in a new process (the dispatcher is
rebuilt as a new object), so such a loop would be recompiled in every process. Instead, for each
pair, :func:`loop_module` writes the template's text with the block between its ``kernels``
markers replaced by imports of the pair's four kernels and by ``jit = njit(cache=True, …)``. The
functions' signatures then hold only arrays and numbers, and Numba's on-disk cache works.

The file name hashes the kernels' qualified names and the source of every module whose compiled
code the loop contains: the template, the kernels' modules (a plugin law's included) and,
transitively, the modules of every compiled function they call (:func:`dependency_files`).
Editing a law, a model or the engine therefore never loads stale machine code, while editing
code the loop does not contain (plots, reports, the CLI) keeps every compiled loop.

Two fallbacks run the same template text:

* kernels that are compiled but cannot be imported by name (defined in ``__main__`` or a
  closure): the module is executed in memory with the kernels as globals and compiled without
  the disk cache;
* kernels that Numba cannot compile (a law in plain NumPy, a model over Python bindings): the
  module is executed with ``jit`` = identity and the kernels' Python functions, i.e. the loop
  runs as plain Python (slow; for prototyping; :func:`python_module`).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import os
import sys
import types
from collections.abc import Callable
from pathlib import Path

from . import template

#: Names of the kernels the template expects, in the order :func:`loop_module` takes them.
KERNELS = ("M_k", "bias_k", "torque_k", "zdot_k")
_BEGIN = "# ---- kernels:"
_END = "# ---- end of kernels"

_LOADED: dict[tuple, types.ModuleType] = {}


def cache_dir() -> Path:
    """Where generated modules live: ``$SMCARM_CACHE_DIR``, else ``$NUMBA_CACHE_DIR/smcarm``,
    else ``$XDG_CACHE_HOME/smcarm`` (``~/.cache/smcarm``)."""
    if os.environ.get("SMCARM_CACHE_DIR"):
        return Path(os.environ["SMCARM_CACHE_DIR"])
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"]) / "smcarm"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "smcarm"


def _code_names(code) -> set[str]:
    """Global names a code object (and the code nested in it) refers to."""
    names = set(code.co_names)
    for const in code.co_consts:
        if inspect.iscode(const):
            names |= _code_names(const)
    return names


def is_compiled(fn) -> bool:
    """Whether ``fn`` is a Numba dispatcher (usable inside a compiled loop)."""
    from numba.core.registry import CPUDispatcher

    return isinstance(fn, CPUDispatcher)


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


def _code_digest(kernels) -> str:
    h = hashlib.sha1()
    for path in dependency_files([*_template_functions(), *kernels]):
        h.update(str(path).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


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


def generated_source(header: str) -> str:
    """The template's text with its kernels block replaced by ``header``."""
    src = Path(template.__file__).read_text(encoding="utf-8")
    begin = src.index(_BEGIN)
    end = src.index("\n", src.index(_END)) + 1
    return src[:begin] + header + src[end:]


def _exec(name: str, source: str, path: str, bound: dict) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__file__ = path
    module.__dict__.update(bound)
    exec(compile(source, path, "exec"), module.__dict__)
    module.__dict__.update(bound)  # the kernels, over the template's placeholders
    return module


def loop_module(M_k: Callable, bias_k: Callable, torque_k: Callable,
                zdot_k: Callable) -> types.ModuleType:
    """The compiled template for these four Numba kernels.

    Cached on disk when every kernel is importable by name, compiled in memory otherwise (see
    the module docstring). Use :func:`python_module` for kernels Numba cannot compile.
    """
    kernels = dict(zip(KERNELS, (M_k, bias_k, torque_k, zdot_k), strict=True))
    names = {k: importable(f) for k, f in kernels.items()}
    key = tuple((k, names[k] or id(f)) for k, f in kernels.items())
    hit = _LOADED.get(key)
    if hit is not None:
        return hit
    module = None
    if all(names.values()):
        module = _on_disk(key, names, kernels)
    if module is None:
        header = ("from numba import njit\n\n"
                  "jit = njit(error_model='numpy')\n")
        module = _exec(f"smcarm_loop_mem_{abs(hash(key))}", generated_source(header),
                       template.__file__, kernels)
    _LOADED[key] = module
    return module


def _on_disk(key, names, kernels) -> types.ModuleType | None:
    digest = hashlib.sha1(repr((key, _code_digest(kernels.values()))).encode()).hexdigest()
    modname = f"smcarm_loop_{digest[:20]}"
    imports = "\n".join(f"from {m} import {q} as {k}" for k, (m, q) in names.items())
    header = (f'"""Generated by smcarm.engine.cache from smcarm.engine.template; safe to '
              f'delete."""\nfrom numba import njit\n\n{imports}\n\n'
              f"jit = njit(cache=True, error_model='numpy')\n")
    try:
        return import_generated(modname, generated_source(header))
    except OSError:
        return None  # read-only home, full disk: compile in memory instead


def import_generated(modname: str, source: str) -> types.ModuleType:
    """Module ``modname`` with ``source``, written once into :func:`cache_dir` (atomically) and
    imported under that name, as Numba's disk cache needs to re-import it. Raises ``OSError``
    where the cache directory cannot be written."""
    d = cache_dir()
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{modname}.py"
    if not path.exists():
        tmp = d / f".{modname}.{os.getpid()}.tmp"
        tmp.write_text(source, encoding="utf-8")
        os.replace(tmp, path)
    spec = importlib.util.spec_from_file_location(modname, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[modname] = module
    spec.loader.exec_module(module)
    return module


def python_module(M_k: Callable, bias_k: Callable, torque_k: Callable,
                  zdot_k: Callable) -> types.ModuleType:
    """The template as plain Python, for kernels Numba cannot compile.

    Compiled kernels among the four are called through their Python functions, so that the
    whole loop runs in one interpreter (a compiled call per stage would not be faster than the
    interpreted arithmetic around it).
    """
    kernels = {k: getattr(f, "py_func", f)
               for k, f in zip(KERNELS, (M_k, bias_k, torque_k, zdot_k), strict=True)}
    key = ("python",) + tuple(id(f) for f in kernels.values())
    hit = _LOADED.get(key)
    if hit is None:
        header = "def jit(f):\n    return f\n"
        hit = _exec(f"smcarm_loop_py_{abs(hash(key))}", generated_source(header),
                    template.__file__, kernels)
        _LOADED[key] = hit
    return hit


_FAILED: dict[tuple, str] = {}   # kernels Numba could not compile → why
_NOTICED: set[tuple] = set()


def _notice(law, why: str) -> None:
    key = (law.key, why)
    if key not in _NOTICED:
        _NOTICED.add(key)
        print(f"smcarm: notice: law {law.key!r} runs on the Python-path loop ({why}); expect "
              f"it to be about 100x slower than a compiled law (docs/own-law.md)", file=sys.stderr)


def closed_loop(M_k: Callable, bias_k: Callable, law) -> types.ModuleType:
    """The engine module (compiled, or the Python fallback) for a model's kernels and a law."""
    kernels = (M_k, bias_k, law.torque, law.zdot)
    key = tuple(id(k) for k in kernels)
    if key in _FAILED:
        _notice(law, _FAILED[key])
        return python_module(*kernels)
    if all(is_compiled(k) for k in kernels):
        return loop_module(*kernels)
    _notice(law, "its kernels are not Numba functions")
    return python_module(*kernels)


def call(name: str, M_k: Callable, bias_k: Callable, law, *args):
    """``closed_loop(M_k, bias_k, law).<name>(*args)``; a law that Numba fails to compile
    falls back to the Python path (with one notice line) instead of failing."""
    module = closed_loop(M_k, bias_k, law)
    try:
        return getattr(module, name)(*args)
    except Exception as err:
        if not type(err).__module__.startswith("numba.core.errors"):
            raise  # not a compile failure
        key = tuple(id(k) for k in (M_k, bias_k, law.torque, law.zdot))
        if key in _FAILED or not all(is_compiled(k) for k in (M_k, bias_k, law.torque,
                                                                 law.zdot)):
            raise
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        _FAILED[key] = f"Numba could not compile it: {type(err).__name__}: {first}"[:200]
        return call(name, M_k, bias_k, law, *args)

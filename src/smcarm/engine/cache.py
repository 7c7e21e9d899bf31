"""One compiled closed loop per model kind and one compiled kernel module per law, generated
and kept on disk: the registry the package imports (which loop a model and a law run in).

Why generated modules: Numba can compile a loop that takes kernels as arguments, but a cache
entry keyed by a dispatcher-typed argument never matches in a new process (the dispatcher is
rebuilt as a new object), so such a loop would be recompiled in every process. Instead:

* for each model kind, :func:`loop_module` writes the template's text with the block between
  its ``kernels`` markers replaced by imports of the model's kernels and by
  ``jit = njit(cache=True, …)`` (:mod:`smcarm.engine.codegen`): the model's kernels are
  compile-time constants of the loop;
* for each law, :func:`~smcarm.engine.lawcompile.law_module` writes a module that compiles the
  law's two kernels, and :func:`~smcarm.engine.lawcompile.law_addresses` hands the loop their
  addresses, two integers (:mod:`smcarm.engine.firstclass`).

Every compiled signature then holds only arrays and numbers, and Numba's on-disk cache works;
a model kind's loop (5–13 s of CPU) is compiled once for all laws and robots of that kind, and
a new law costs its kernels' compile alone (under a second; ``benchmarks/bench_compile.py``).

The cache is split by concept, and this module re-exports the public names of each:

* :mod:`smcarm.engine.keys`: the digests that name each generated module (the source of the
  code it contains, :func:`~smcarm.engine.keys.dependency_files`);
* :mod:`smcarm.engine.codegen`: the generated modules' text;
* :mod:`smcarm.engine.lawcompile`: a law's kernels compiled, and their addresses;
* :mod:`smcarm.engine.integrity`: the folder, its index, atomic writes and healing;
* :mod:`smcarm.engine.estimates`: whether a call compiles, and the line announcing it;
* :mod:`smcarm.engine.pythonpath`: the template as plain Python;
* :mod:`smcarm.engine.listing`: ``smcarm cache`` (list and clear by the index).

Every use of Numba's internals (addresses of compile results, ``_nrt``, the disk cache's
classes) goes through :mod:`smcarm._numba`; where its guard fails, :func:`public_loop` runs the
template on Numba's public API.

Two fallbacks run the same template text:

* kernels that are compiled but cannot be imported by name (defined in ``__main__`` or a
  closure): their module (the loop's, or the law's) is executed in memory with the kernels as
  globals and compiled without the disk cache;
* kernels that Numba cannot compile (a law in plain NumPy, a model over Python bindings): the
  module is executed with ``jit`` = identity and the kernels' Python functions, i.e. the loop
  runs as plain Python (slow; for prototyping; :func:`~smcarm.engine.pythonpath.python_module`).
"""

from __future__ import annotations

import hashlib
import inspect
import sys
import time
import types
from collections.abc import Callable

from smcarm.engine import template
from smcarm.engine.codegen import (
    _FIRST_CLASS,
    _PUBLIC_HEADER,
    FD,
    KERNELS,
    _exec,
    _with_fd,
    generated_source,
    relocated,
)
from smcarm.engine.estimates import (
    COMPILE_SECONDS,
    _notice_compile,
    _remember_compile,
    _will_compile,
    compile_estimate,
)
from smcarm.engine.integrity import (
    _IN_MEMORY,
    _LOADED,
    INDEX_FILE,
    _heal,
    _notice_unwritable,
    _record_all,
    cache_dir,
    drop_entries,
    import_generated,
    numba_cache_path,
    read_index,
    record_sums,
    verify_entries,
)
from smcarm.engine.keys import _code_digest, dependency_files, importable, is_compiled, law_digest
from smcarm.engine.lawcompile import (
    KernelContractError,
    _inputs_address,
    _numba_failure,
    law_addresses,
    law_module,
)
from smcarm.engine.listing import Cleared, cache_entries, clear_cache
from smcarm.engine.pythonpath import _FAILED, _failure_key, _notice, python_module

#: The public names of the cache's modules, importable from here as before the split.
__all__ = [
    "COMPILE_SECONDS", "FD", "INDEX_FILE", "KERNELS", "Cleared", "ClosedLoop",
    "KernelContractError", "cache_dir", "cache_entries", "call", "call_generated",
    "clear_cache", "closed_loop", "compile_estimate", "dependency_files", "drop_entries",
    "generated_source", "import_generated", "importable", "is_compiled", "law_addresses",
    "law_digest", "law_module", "loop_module", "numba_cache_path", "public_loop",
    "python_module", "read_index", "record_sums", "relocated", "verify_entries",
]


def loop_module(M_k: Callable, bias_k: Callable) -> types.ModuleType:
    """The compiled template for a model kind's kernels (every law runs in it).

    Cached on disk when the kernels are importable by name, compiled in memory otherwise (see
    the module docstring). Use :func:`python_module` for kernels Numba cannot compile.
    """
    kernels = _with_fd(dict(zip(KERNELS, (M_k, bias_k), strict=True)))
    names = {k: importable(f) for k, f in kernels.items()}
    key = tuple((k, names[k] or id(f)) for k, f in kernels.items())
    hit = _LOADED.get(key)
    if hit is not None:
        return hit
    module = None
    if all(names.values()):
        module = _on_disk(key, names, kernels)
    if module is None:
        header = ("from numba import njit\n\n" + _FIRST_CLASS
                  + "\njit = njit(error_model='numpy')\n")
        module = _exec(f"smcarm_loop_mem_{abs(hash(key))}", generated_source(header),
                       template.__file__, kernels)
    _LOADED[key] = module
    return module


def _on_disk(key, names, kernels) -> types.ModuleType | None:
    digest = hashlib.sha1(repr((key, _code_digest(kernels.values()))).encode()).hexdigest()
    modname = f"smcarm_loop_{digest[:20]}"
    imports = "\n".join(f"from {m} import {q} as {k}" for k, (m, q) in names.items())
    header = (f'"""Generated by smcarm.engine.cache from smcarm.engine.template; safe to '
              f'delete."""\nfrom numba import njit\n\n{imports}\n{_FIRST_CLASS}\n'
              f"jit = njit(cache=True, error_model='numpy')\n")
    if modname in _IN_MEMORY:
        return None
    try:
        return import_generated(modname, generated_source(header))
    except OSError as err:  # read-only home, full disk: compile in memory instead
        _notice_unwritable(err)
        return None


class ClosedLoop:
    """An engine module with one law's kernels bound: ``cl.loop(*args)`` is
    ``cl.module.loop(*args, cl.law)`` (the template's functions that call the law take it
    last; the others are the module's own).

    Attributes
    ----------
    module : module
        The generated module of the model kind (compiled, or the Python-path fallback).
    law : tuple
        Its last argument: the addresses of the law's compiled kernels
        (:func:`law_addresses`) and of the module's ``law_inputs`` (0 for a law without
        inputs), or, on the Python path, those functions themselves.
    compiled : bool
        Whether the module is compiled.
    """

    __slots__ = ("module", "law", "compiled")

    def __init__(self, module: types.ModuleType, law: tuple, compiled: bool):
        self.module, self.law, self.compiled = module, law, compiled

    def __getattr__(self, name: str):
        fn, law = getattr(self.module, name), self.law
        if "law" not in inspect.signature(getattr(fn, "py_func", fn)).parameters:
            return fn  # a helper that calls no law kernel (law_inputs, controller_views)
        return lambda *args: fn(*args, law)


def closed_loop(M_k: Callable, bias_k: Callable, law) -> ClosedLoop:
    """The engine module (compiled, or the Python fallback) for a model's kernels, with the
    law's kernels bound (:class:`ClosedLoop`)."""
    from smcarm import _numba as numba_internals

    kernels = (M_k, bias_k, law.torque, law.zdot)
    key = _failure_key(M_k, bias_k, law)
    if key not in _FAILED and all(is_compiled(k) for k in kernels):
        why = numba_internals.problem()
        if why is not None:
            return public_loop(M_k, bias_k, law, why)
        try:
            module = loop_module(M_k, bias_k)
            return ClosedLoop(module, law_addresses(law) + (_inputs_address(module, law),),
                              True)
        except Exception as err:  # noqa: BLE001 - a Numba failure means "cannot compile"
            why = _numba_failure(err)
            if why is None:
                raise
            _FAILED[key] = (str(err) if isinstance(err, KernelContractError)
                            else f"Numba could not compile it: {why}")[:200]
    _notice(law, _FAILED.get(key, "its kernels are not Numba functions"))
    module = python_module(M_k, bias_k)
    return ClosedLoop(module, (getattr(law.torque, "py_func", law.torque),
                               getattr(law.zdot, "py_func", law.zdot), module.law_inputs), False)


_NOTICED_PUBLIC: set[str] = set()


def public_loop(M_k: Callable, bias_k: Callable, law, why: str) -> ClosedLoop:
    """The closed loop on Numba's public API alone, for a Numba whose internals differ from
    those the engine was tested on (:func:`smcarm._numba.problem` says how):
    the template compiled in memory with the law's dispatchers passed in as its last argument
    (Numba types each as its own dispatcher, so the loop compiles for each law, in every
    process: 5-13 s of CPU, and nothing is kept on disk). The same operations in the same
    order as the address path: results equal bit for bit (tests/test_engine_firstclass.py)."""
    import warnings

    if why not in _NOTICED_PUBLIC:
        _NOTICED_PUBLIC.add(why)
        print(f"smcarm: notice: {why}; the closed loop runs on Numba's public dispatcher "
              "path instead (compiled per law in every process, not kept on disk)",
              file=sys.stderr)
        # Numba flags a dispatcher passed as a value as experimental, once per compile
        warnings.filterwarnings("ignore", message=r".*First-class function type feature")
    kernels = _with_fd(dict(zip(KERNELS, (M_k, bias_k), strict=True)))
    key = ("public",) + tuple(id(f) for f in kernels.values())
    module = _LOADED.get(key)
    if module is None:
        module = _exec(f"smcarm_loop_pub_{abs(hash(key))}", generated_source(_PUBLIC_HEADER),
                       template.__file__, kernels)
        _LOADED[key] = module
    return ClosedLoop(module, (law.torque, law.zdot, module.law_inputs), True)


def _kernel_failure(M_k: Callable, bias_k: Callable) -> str | None:
    """Compile the model kernels alone for the argument types the template gives them
    (float64, C-contiguous): the Numba error of the first one that fails, or None when both
    compile (an error of the enclosing call then came from its arguments, not the model)."""
    from numba import types as nt

    v, m = nt.float64[::1], nt.float64[:, ::1]
    for kern, sig in ((M_k, (v, v, m)), (bias_k, (v, v, v, v))):
        try:
            kern.compile(sig)
        except Exception as err:  # noqa: BLE001 - any Numba failure means "cannot compile"
            why = _numba_failure(err)
            if why is None:
                raise
            return why
    return None


def call(name: str, M_k: Callable, bias_k: Callable, law, *args):
    """``closed_loop(M_k, bias_k, law).<name>(*args)``; a law or model that Numba fails to
    compile falls back to the Python path (with one notice line) instead of failing.

    A law's kernels are compiled alone first (:func:`law_addresses`). After a Numba error of
    the loop itself, the model's kernels are compiled alone for their canonical argument
    types (:func:`_kernel_failure`); when they compile, the error came from the arguments of
    this call (a wrong shape or dtype) and is raised, and the pair keeps its compiled loop.
    """
    cl = closed_loop(M_k, bias_k, law)
    if not cl.compiled or cl.module.__name__.startswith("smcarm_loop_pub_"):
        return getattr(cl.module, name)(*args, cl.law)
    try:
        return call_generated(lambda: loop_module(M_k, bias_k), name, *args, cl.law,
                              label=f"{_kind_label(M_k)} models, which every law shares")
    except Exception as err:
        from smcarm._numba import is_numba_error

        if not is_numba_error(err):
            raise  # not a compile failure
        why = _kernel_failure(M_k, bias_k)
        if why is None:
            raise  # the kernels compile: these arguments are wrong, the model is fine
        _FAILED[_failure_key(M_k, bias_k, law)] = f"Numba could not compile it: {why}"[:200]
        return call(name, M_k, bias_k, law, *args)


def _kind_label(M_k) -> str:
    py = getattr(M_k, "py_func", M_k)
    return getattr(py, "__module__", "?").rpartition(".")[2]


def call_generated(resolve: Callable[[], types.ModuleType], name: str, *args,
                   label: str | None = None):
    """``resolve().<name>(*args)`` for a generated module, healing its disk cache: after a
    failure that :func:`_heal` can repair, the module is resolved again and the call retried
    once; after a success, the checksums of new cache files are recorded.

    When the call has to compile (nothing of ``name`` in this process nor in the disk cache),
    one line on stderr says so first (on a terminal, or with ``SMCARM_COMPILE_NOTICE=1``): a
    one-time cost, and how long the last compile on this machine took
    (:func:`compile_estimate`); ``label`` names what is compiled."""
    module = resolve()
    fn = getattr(module, name)
    compiling = _will_compile(module, fn)
    if compiling:
        _notice_compile(module, label)
    loaded = len(getattr(fn, "overloads", ()))
    c0 = time.process_time()
    try:
        out = fn(*args)
    except Exception as err:
        if _heal(module, err):
            return call_generated(resolve, name, *args, label=label)
        raise
    if compiling:
        _remember_compile(time.process_time() - c0)
    if compiling or len(getattr(fn, "overloads", ())) != loaded:
        _record_all()  # new machine code (compiled or loaded): a folder listing, not per call
    return out
